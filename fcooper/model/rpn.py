"""Region proposal network (VoxelNet §2.1.3; paper §3.3.1): spatial map -> score and box maps.

Three blocks, each a stride-2 conv followed by ``n`` convs; each block's output is upsampled to
half the input resolution, the three are concatenated and two 1x1 heads give, per anchor, a
score logit and the 7 box residuals of the box coder (paper eq. 2). The output stride is fixed
at :data:`RPN_STRIDE` (anchors every two voxels, as in VoxelNet).
"""

from __future__ import annotations

import torch
from torch import nn

from fcooper.model.config import DetectorConfig

__all__ = ["RPN", "RPN_STRIDE"]

# Input cells per RPN output cell along x and y (VoxelNet's 2). A stride-1 RPN (anchors on
# every BEV cell) was tried and was over the edge budget.
RPN_STRIDE = 2


def _conv(cin: int, cout: int, stride: int) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False),
        nn.BatchNorm2d(cout, eps=1e-3, momentum=0.01),
        nn.ReLU(inplace=True),
    ]


class RPN(nn.Module):
    """``(B, S, H, W)`` -> scores ``(B, A, H/2, W/2)`` logits, boxes ``(B, 7A, H/2, W/2)``
    (stride :data:`RPN_STRIDE`)."""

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
        """``(B, S, H, W)`` -> the heads' input ``(B, up * blocks, H/2, W/2)``."""
        x = spatial
        ups = []
        for block, up in zip(self.blocks, self.ups, strict=True):
            x = block(x)
            ups.append(up(x))
        return torch.cat(ups, dim=1)
