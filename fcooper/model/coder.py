"""The VoxelNet box coder (paper eq. 2): boxes <-> residuals relative to anchors.

    dx = (xg - xa) / da, dy = (yg - ya) / da, dz = (zg - za) / ha, da = sqrt(la^2 + wa^2)
    dl = log(lg / la),   dw = log(wg / wa),   dh = log(hg / ha),  dyaw = yaw_g - yaw_a

One deviation from eq. 2, on purpose: ``dyaw`` is wrapped into ``[-pi/2, pi/2)``. A box and the
same box turned by pi are the same box for IoU-based evaluation, and without the wrap a car
driving the other way would ask the regressor for a residual of pi.
"""

from __future__ import annotations

import math

import torch

__all__ = ["decode_boxes", "encode_boxes", "wrap_half_pi"]


def wrap_half_pi(angle: torch.Tensor) -> torch.Tensor:
    """``angle`` (radians) wrapped into ``[-pi/2, pi/2)``: a box turned by pi is the same box."""
    return torch.remainder(angle + math.pi / 2, math.pi) - math.pi / 2


def encode_boxes(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Residuals ``(N, 7)`` of ``boxes (N, 7)`` against ``anchors (N, 7)`` (same frame)."""
    diag = torch.sqrt(anchors[:, 3] ** 2 + anchors[:, 4] ** 2)
    return torch.stack(
        [
            (boxes[:, 0] - anchors[:, 0]) / diag,
            (boxes[:, 1] - anchors[:, 1]) / diag,
            (boxes[:, 2] - anchors[:, 2]) / anchors[:, 5],
            torch.log(boxes[:, 3] / anchors[:, 3]),
            torch.log(boxes[:, 4] / anchors[:, 4]),
            torch.log(boxes[:, 5] / anchors[:, 5]),
            wrap_half_pi(boxes[:, 6] - anchors[:, 6]),
        ],
        dim=1,
    )


def decode_boxes(deltas: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Boxes ``(N, 7)`` from residuals ``deltas (N, 7)`` and ``anchors (N, 7)``; mirrors encode.

    Size residuals are clamped so that an untrained head cannot overflow ``exp``.
    """
    diag = torch.sqrt(anchors[:, 3] ** 2 + anchors[:, 4] ** 2)
    size = torch.exp(deltas[:, 3:6].clamp(max=4.0)) * anchors[:, 3:6]
    return torch.stack(
        [
            deltas[:, 0] * diag + anchors[:, 0],
            deltas[:, 1] * diag + anchors[:, 1],
            deltas[:, 2] * anchors[:, 5] + anchors[:, 2],
            size[:, 0],
            size[:, 1],
            size[:, 2],
            deltas[:, 6] + anchors[:, 6],
        ],
        dim=1,
    )
