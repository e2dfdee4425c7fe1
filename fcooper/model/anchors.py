"""Anchors and their training targets (VoxelNet §3.1).

Anchors sit at the centres of the RPN output cells (:data:`~fcooper.model.rpn.RPN_STRIDE`
voxels: 2, as in VoxelNet), one per yaw of the :class:`~fcooper.model.config.AnchorConfig`.
Flattened order is ``(H', W', A)``, matching the heads' ``(B, A, H', W')`` outputs permuted to
``(B, H', W', A)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from fcooper.geometry import bev_iou
from fcooper.model.coder import encode_boxes
from fcooper.model.config import DetectorConfig
from fcooper.model.rpn import RPN_STRIDE

__all__ = ["AnchorTargets", "assign_targets", "make_anchors"]


def make_anchors(config: DetectorConfig) -> torch.Tensor:
    """All anchors ``(H' * W' * A, 7)`` float32: x, y, z, l, w, h, yaw — LiDAR frame, metres."""
    grid = config.grid
    nx, ny, _ = grid.grid_size
    s = RPN_STRIDE
    xs = grid.range_min[0] + (np.arange(nx // s) + 0.5) * s * grid.voxel_size[0]
    ys = grid.range_min[1] + (np.arange(ny // s) + 0.5) * s * grid.voxel_size[1]
    yaws = np.asarray(config.anchors.yaws)
    yy, xx, aa = np.meshgrid(ys, xs, yaws, indexing="ij")  # (H', W', A)
    length, width, height = config.anchors.size
    anchors = np.stack(
        [
            xx,
            yy,
            np.full_like(xx, config.anchors.z),
            np.full_like(xx, length),
            np.full_like(xx, width),
            np.full_like(xx, height),
            aa,
        ],
        axis=-1,
    )
    return torch.from_numpy(anchors.reshape(-1, 7).astype(np.float32))


@dataclass(frozen=True)
class AnchorTargets:
    """Per-anchor labels of one sample.

    labels:  (K,) int64 — 1 positive, 0 negative, -1 ignored (IoU between the thresholds).
    deltas:  (K, 7) float32 box-coder targets, meaningful where labels == 1.
    clear:   (K,) bool — the anchor overlaps no box at all (background, not a car's margin:
             the pool hard negatives are mined from, fcooper.model.loss).
    """

    labels: torch.Tensor
    deltas: torch.Tensor
    clear: torch.Tensor


def assign_targets(
    anchors: torch.Tensor, gt_boxes: torch.Tensor, config: DetectorConfig
) -> AnchorTargets:
    """Label ``anchors (K, 7)`` against ``gt_boxes (G, 7)`` (same frame) by rotated BEV IoU.

    Positive: IoU >= pos_iou, or the best anchor of a ground-truth box (so every car gets one);
    negative: IoU < neg_iou with every box; the rest are ignored.
    """
    k = len(anchors)
    labels = torch.zeros(k, dtype=torch.long)
    deltas = torch.zeros((k, 7), dtype=torch.float32)
    if len(gt_boxes) == 0:
        return AnchorTargets(labels, deltas, torch.ones(k, dtype=torch.bool))
    iou = torch.from_numpy(bev_iou(anchors.numpy(), gt_boxes.numpy())).float()  # (K, G)
    best_iou, best_gt = iou.max(dim=1)
    labels[(best_iou >= config.anchors.neg_iou)] = -1
    positive = best_iou >= config.anchors.pos_iou
    per_gt_best = iou.argmax(dim=0)  # (G,)
    has_overlap = iou[per_gt_best, torch.arange(len(gt_boxes))] > 0
    positive[per_gt_best[has_overlap]] = True
    best_gt[per_gt_best[has_overlap]] = torch.arange(len(gt_boxes))[has_overlap]
    labels[positive] = 1
    deltas[positive] = encode_boxes(gt_boxes[best_gt[positive]], anchors[positive])
    return AnchorTargets(labels, deltas, best_iou == 0)
