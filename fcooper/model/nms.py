"""Rotated non-maximum suppression in bird's-eye view, and box voting after it.

:func:`nms_vote` is what post-processing calls (the detector, late fusion): one IoU matrix of
the candidates serves both the suppression and the vote. :func:`rotated_nms` and
:func:`vote_boxes` are the two steps on their own.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import torch

from fcooper.geometry import bev_iou

__all__ = ["nms_vote", "rotated_nms", "vote_boxes"]


def _sorted_iou(
    boxes: torch.Tensor, scores: torch.Tensor
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Candidate order by decreasing score (ties: lower index first) and the ``(N, N)`` rotated
    BEV IoU of the candidates in that order."""
    order = torch.sort(scores, descending=True, stable=True).indices.cpu().numpy()
    ordered = boxes[order].detach().cpu().double().numpy()
    return order, bev_iou(ordered)


def _greedy_keep(iou: npt.NDArray[np.float64], iou_threshold: float) -> list[int]:
    """Positions (in score order) that greedy NMS keeps, given the score-ordered IoU matrix."""
    suppressed = np.zeros(len(iou), dtype=bool)
    keep = []
    # One pass over the score-ordered candidates (at most config.max_candidates of them); each
    # step is a vector operation over the IoU row, the same algorithm as torchvision's nms.
    for i in range(len(iou)):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou[i] > iou_threshold
    return keep


def rotated_nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Indices (into ``boxes``) of the kept boxes, by decreasing score.

    boxes: (N, 7) x, y, z, l, w, h, yaw — one frame; scores: (N,). A box is dropped when its
    rotated BEV IoU with a higher-scored kept box exceeds ``iou_threshold``. Equal scores keep
    the lower index first (stable sort), so the result is deterministic.
    """
    if len(boxes) == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    order, iou = _sorted_iou(boxes, scores)
    keep = order[_greedy_keep(iou, iou_threshold)]
    return torch.as_tensor(keep, dtype=torch.long, device=boxes.device)


def _vote(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    keep: torch.Tensor,
    iou: npt.NDArray[np.float64],
    vote_iou: float,
) -> torch.Tensor:
    """Box voting of ``boxes[keep]`` given their ``(K, N)`` IoU with every candidate."""
    kept = boxes[keep]
    votes = torch.as_tensor(iou >= vote_iou, device=boxes.device).to(boxes.dtype)  # (K, N)
    votes[torch.arange(len(keep)), keep] = 1.0  # a box always votes for itself
    w = votes * scores[None, :]
    w = w / w.sum(dim=1, keepdim=True)
    out = w @ boxes  # (K, 7); the yaw column is redone below
    turn = torch.remainder(boxes[None, :, 6] - kept[:, 6:7] + np.pi / 2, np.pi) - np.pi / 2
    out[:, 6] = kept[:, 6] + (w * turn).sum(dim=1)
    return out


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
    iou = bev_iou(
        boxes[keep].detach().cpu().double().numpy(), boxes.detach().cpu().double().numpy()
    )
    return _vote(boxes, scores, keep, iou, vote_iou)


def nms_vote(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    iou_threshold: float,
    vote_iou: float = 0.0,
    limit: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`rotated_nms` (at most ``limit`` boxes kept), then :func:`vote_boxes` if
    ``vote_iou``; the candidates' IoU is computed once for both. Returns the boxes ``(K, 7)``
    and their scores ``(K,)``, by decreasing score."""
    if len(boxes) == 0:
        return boxes, scores
    order, iou = _sorted_iou(boxes, scores)
    positions = _greedy_keep(iou, iou_threshold)[:limit]
    keep = torch.as_tensor(order[positions], dtype=torch.long, device=boxes.device)
    if not vote_iou:
        return boxes[keep], scores[keep]
    rows = np.empty((len(positions), len(order)), dtype=np.float64)
    rows[:, order] = iou[positions]  # the kept boxes' IoU, columns back in candidate order
    return _vote(boxes, scores, keep, rows, vote_iou), scores[keep]
