"""Region proposal network (VoxelNet §2.1.3; paper §3.3.1): spatial map -> score and box maps.

Three blocks, each a stride-2 conv followed by ``n`` convs; each block's output is upsampled to
half the input resolution, the three are concatenated and two 1x1 heads give, per anchor, a
score logit and the 7 box residuals of the box coder (paper eq. 2). With ``output_stride`` 1
the blocks are upsampled to the input resolution instead and concatenated with the input map
itself, and a 1x1 conv mixes them before the heads.
"""

from __future__ import annotations

import torch
from torch import nn

from fcooper.model.config import DetectorConfig

__all__ = ["RPN"]


def _conv(cin: int, cout: int, stride: int) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
        nn.BatchNorm2d(cout, eps=1e-3, momentum=0.01),
        nn.ReLU(inplace=True),
    ]


class RPN(nn.Module):
    """``(B, S, H, W)`` -> scores ``(B, A, H/s, W/s)`` logits, boxes ``(B, 7A, H/s, W/s)``,
    ``s = config.output_stride``."""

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
            factor = 2 ** (k + 1) // config.output_stride  # block k sits at stride 2^(k+1)
            self.ups.append(
                nn.Sequential(
                    nn.ConvTranspose2d(channels, config.rpn_up, factor, factor, bias=False),
                    nn.BatchNorm2d(config.rpn_up, eps=1e-3, momentum=0.01),
                    nn.ReLU(inplace=True),
                )
            )
            cin = channels
        width = config.rpn_up * len(config.rpn_blocks)
        self.fine: nn.Module | None = None
        if config.output_stride == 1:
            self.fine = nn.Sequential(
                nn.Conv2d(width + config.spatial_channels, width, 1, bias=False),
                nn.BatchNorm2d(width, eps=1e-3, momentum=0.01),
                nn.ReLU(inplace=True),
            )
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
        """``(B, S, H, W)`` -> the heads' input ``(B, up * blocks, H/s, W/s)``."""
        x = spatial
        ups = []
        for block, up in zip(self.blocks, self.ups, strict=True):
            x = block(x)
            ups.append(up(x))
        if self.fine is not None:
            features = self.fine(torch.cat([*ups, spatial], dim=1))  # (B, up * blocks, H, W)
        else:
            features = torch.cat(ups, dim=1)  # (B, up * blocks, H/2, W/2)
        return features
