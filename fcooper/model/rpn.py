"""Region proposal network (VoxelNet §2.1.3; paper §3.3.1): spatial map -> score and box maps.

Three blocks, each a stride-2 conv followed by ``n`` convs; each block's output is upsampled to
half the input resolution, the three are concatenated and two 1x1 heads give, per anchor, a
score logit and the 7 box residuals of the box coder (paper eq. 2). The output stride is fixed
at :data:`RPN_STRIDE` (anchors every two voxels, as in VoxelNet).

In inference the blocks and heads may run in bfloat16 (:attr:`RPN.precision`, ``bf16``):
channels-last convolutions on a CPU with AVX-512 BF16 (or a GPU) take less than half the
float32 time; the heads' outputs and everything after them are float32. Training always runs
in float32.
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional

from fcooper.errors import ConfigError
from fcooper.model.config import DetectorConfig

__all__ = ["PRECISIONS", "RPN", "RPN_STRIDE", "bf16_native", "resolve_precision"]

# Input cells per RPN output cell along x and y (VoxelNet's 2). A stride-1 RPN (anchors on
# every BEV cell) was tried and was over the edge budget.
RPN_STRIDE = 2
# Inference precisions of the RPN's blocks (:attr:`RPN.precision`).
PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16}


@functools.cache
def bf16_native(device: torch.device | str = "cpu") -> bool:
    """Whether ``device`` computes bfloat16 convolutions in hardware: a CUDA device that
    supports bf16, or a CPU with AVX-512 BF16 or AMX (elsewhere oneDNN emulates it, slower
    than float32). Asked once per device (the CPU's flags do not change)."""
    device = torch.device(device)
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return any(f in flags.split() for f in ("avx512_bf16", "amx_bf16"))


def _conv(cin: int, cout: int, stride: int) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
        nn.BatchNorm2d(cout, eps=1e-3, momentum=0.01),
        nn.ReLU(inplace=True),
    ]


def resolve_precision(name: str, device: torch.device | str = "cpu") -> str:
    """``fp32``, ``bf16``, or ``auto`` -> ``bf16`` where :func:`bf16_native`, else ``fp32``.

    Raises: :class:`~fcooper.errors.ConfigError` for another name."""
    if name == "auto":
        return "bf16" if bf16_native(device) else "fp32"
    if name not in PRECISIONS:
        raise ConfigError(f"precision must be auto, {' or '.join(PRECISIONS)}, got {name!r}")
    return name


class RPN(nn.Module):
    """``(B, S, H, W)`` -> scores ``(B, A, H/2, W/2)`` logits, boxes ``(B, 7A, H/2, W/2)``
    (stride :data:`RPN_STRIDE`)."""

    precision = "fp32"
    """The inference precision, a key of :data:`PRECISIONS` (shared by every tile detector of
    :mod:`fcooper.area`, which share this module)."""

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        anchors = config.num_anchors_per_cell
        cin = config.spatial_channels
        self.blocks = nn.ModuleList()
        self.ups = nn.ModuleList()
        for k, (channels, repeats) in enumerate(config.rpn_blocks):
            layers = _conv(cin, channels, 2)
            for _ in range(repeats):
                layers += _conv(channels, channels, 1)
            self.blocks.append(nn.Sequential(*layers))
            factor = 2 ** (k + 1) // RPN_STRIDE  # block k sits at stride 2^(k+1)
            self.ups.append(
                nn.Sequential(
                    nn.ConvTranspose2d(channels, config.rpn_up, factor, factor, bias=False),
                    nn.BatchNorm2d(config.rpn_up, eps=1e-3, momentum=0.01),
                    nn.ReLU(inplace=True),
                )
            )
            cin = channels
        width = config.rpn_up * len(config.rpn_blocks)
        self.score = nn.Conv2d(width, anchors, 1, bias=True)
        self.box = nn.Conv2d(width, 7 * anchors, 1)
        # Start with a low objectness prior (~1%) so the negatives' loss does not swamp the
        # first steps (the usual focal/RetinaNet initialisation).
        assert self.score.bias is not None  # created with bias=True above
        nn.init.constant_(self.score.bias, -4.6)

    @property
    def feature_channels(self) -> int:
        """Channels of :meth:`features` (what the heads and the box refiner read)."""
        return int(self.score.in_channels)

    def forward(self, spatial: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.features(spatial)
        return self.score(features), self.box(features)

    def features(self, spatial: torch.Tensor) -> torch.Tensor:
        """``(B, S, H, W)`` -> the heads' input ``(B, up * blocks, H/2, W/2)``: float32, or
        in bfloat16 inference bfloat16 and channels-last (:meth:`heads` and the box refiner
        read either; a transpose back would cost a third of the blocks' time)."""
        dtype = PRECISIONS[self.precision]
        if self.training or dtype == torch.float32:
            return self._features(spatial)
        with torch.autocast(spatial.device.type, dtype=dtype):
            return self._features(spatial.to(dtype, memory_format=torch.channels_last))

    def heads(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`features` -> score logits ``(B, H, W, A)`` and residuals ``(B, H, W, 7A)``
        (channel ``7a + k``: residual ``k`` of anchor ``a``), float32, cells last. On
        channels-last features each head is one matrix product over the cells' rows."""
        if features.dtype == torch.float32 and features.is_contiguous():
            return self.score(features).permute(0, 2, 3, 1), self.box(features).permute(0, 2, 3, 1)
        rows = features.permute(0, 2, 3, 1)  # (B, H, W, C), no copy when channels-last
        low = rows.dtype != torch.float32
        with torch.autocast(rows.device.type, dtype=rows.dtype, enabled=low):
            heads = [
                functional.linear(rows, head.weight.flatten(1), head.bias).float()
                for head in (self.score, self.box)
            ]
        return heads[0], heads[1]

    def _features(self, spatial: torch.Tensor) -> torch.Tensor:
        x = spatial
        ups = []
        for block, up in zip(self.blocks, self.ups, strict=True):
            x = block(x)
            ups.append(up(x))
        return torch.cat(ups, dim=1)
