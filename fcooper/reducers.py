"""Payload reducers a vehicle applies before upload (combinable; the codec then quantises).

- channel selection (SFF): :func:`channel_range` (a range such as the paper's 55-99) or
  :func:`top_k` of the ranking that ``fcooper rank-channels`` stores in the weights' manifest;
- foreground selection (VFF and SFF): keep only the BEV cells where the vehicle's *own* RPN sees
  something at a low score, dilated by a margin — the cheap importance mask of Where2comm's
  confidence maps. A neighbour's features matter where an object may be: elsewhere they are
  road, walls and empty space, which the receiver's RPN does not need.

Masks are over the detector's BEV grid ``(ny, nx)`` in the sender's LiDAR frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch.nn import functional

from fcooper.model import Detector, VoxelFeatures
from fcooper.model.rpn import RPN_STRIDE

__all__ = ["channel_range", "foreground_mask", "select_cells", "select_voxels", "top_k"]


@torch.no_grad()
def foreground_mask(
    detector: Detector, spatial: torch.Tensor, threshold: float = 0.05, margin: int = 2
) -> torch.Tensor:
    """Bool ``(ny, nx)``: cells within ``margin`` cells of an anchor scoring >= ``threshold``.

    spatial: (S, ny, nx) the vehicle's own spatial map. Costs one RPN pass on the vehicle.
    """
    scores, _ = detector.rpn(spatial[None])  # (1, A, ny/2, nx/2) logits
    hot = (torch.sigmoid(scores).amax(dim=1, keepdim=True) >= threshold).float()
    hot = functional.interpolate(hot, scale_factor=RPN_STRIDE, mode="nearest")  # (1, 1, ny, nx)
    if margin > 0:
        hot = functional.max_pool2d(hot, 2 * margin + 1, stride=1, padding=margin)
    return hot[0, 0] > 0


def select_voxels(table: VoxelFeatures, mask: torch.Tensor) -> VoxelFeatures:
    """The voxels of ``table`` whose BEV cell ``(iy, ix)`` is set in ``mask (ny, nx)``."""
    keep = mask[table.coords[:, 1], table.coords[:, 0]]
    return VoxelFeatures(table.coords[keep], table.keys[keep], table.features[keep])


def select_cells(spatial: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``spatial (S, ny, nx)`` with every cell outside ``mask`` zeroed (a new tensor)."""
    return spatial * mask[None].to(spatial.dtype)


def top_k(ranking: Sequence[int], k: int) -> tuple[int, ...]:
    """The ``k`` most important channels, in increasing index order (the order they are sent)."""
    return tuple(sorted(ranking[:k]))


def channel_range(first: int, last: int) -> tuple[int, ...]:
    """Channels ``first..last`` inclusive, like the paper's 55-99."""
    return tuple(range(first, last + 1))
