"""Rotated non-maximum suppression in bird's-eye view, and box voting after it."""

from __future__ import annotations

import numpy as np
import torch

from fcooper.geometry import bev_iou

__all__ = ["rotated_nms", "vote_boxes"]


def rotated_nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Indices (into ``boxes``) of the kept boxes, by decreasing score.

    boxes: (N, 7) x, y, z, l, w, h, yaw — one frame; scores: (N,). A box is dropped when its
    rotated BEV IoU with a higher-scored kept box exceeds ``iou_threshold``. Equal scores keep
    the lower index first (stable sort), so the result is deterministic.
    """
    if len(boxes) == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    order = torch.sort(scores, descending=True, stable=True).indices.cpu().numpy()
    iou = bev_iou(
        boxes[order].detach().cpu().double().numpy(), boxes[order].detach().cpu().double().numpy()
    )
    suppressed = np.zeros(len(order), dtype=bool)
    keep = []
    # One pass over the score-ordered candidates (at most config.max_candidates of them); each
    # step is a vector operation over the IoU row, the same algorithm as torchvision's nms.
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou[i] > iou_threshold
    return torch.as_tensor(order[keep], dtype=torch.long, device=boxes.device)


def vote_boxes(
    boxes: torch.Tensor, scores: torch.Tensor, keep: torch.Tensor, vote_iou: float
) -> torch.Tensor:
    """The kept boxes ``boxes[keep]`` refined by score-weighted box voting, ``(len(keep), 7)``.

    Each kept box becomes the score-weighted mean of every candidate (itself included) whose
    rotated BEV IoU with it is at least ``vote_iou``: the anchors around a car each regress it,
    and their mean is steadier than the single best-scored one. Yaw is averaged as an offset
    from the kept box's yaw wrapped into ``[-pi/2, pi/2)`` (a box turned by pi is the same box).
    """
    if len(keep) == 0:
        return boxes[keep]
    kept = boxes[keep]
    iou = bev_iou(kept.detach().cpu().double().numpy(), boxes.detach().cpu().double().numpy())
    votes = torch.as_tensor(iou >= vote_iou, device=boxes.device).to(boxes.dtype)  # (K, N)
    votes[torch.arange(len(keep)), keep] = 1.0  # a box always votes for itself
    w = votes * scores[None, :]
    w = w / w.sum(dim=1, keepdim=True)
    out = w @ boxes  # (K, 7); the yaw column is redone below
    turn = torch.remainder(boxes[None, :, 6] - kept[:, 6:7] + np.pi / 2, np.pi) - np.pi / 2
    out[:, 6] = kept[:, 6] + (w * turn).sum(dim=1)
    return out
