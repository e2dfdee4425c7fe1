"""Rotated non-maximum suppression in bird's-eye view, and box voting after it.

:func:`nms_vote` is what post-processing calls (the detector, late fusion): the IoUs that
greedy NMS computes (every near pair with a kept box, :func:`_greedy`) serve the vote too.
:func:`rotated_nms` and :func:`vote_boxes` are the two steps on their own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from fcooper.geometry import bev_iou, bev_iou_pairs, bev_near_pairs

__all__ = ["nms_vote", "rotated_nms", "vote_boxes"]


@dataclass(frozen=True)
class _Greedy:
    """Greedy NMS over candidates in score order (position 0 the best), from their near pairs.

    kept:  positions kept, increasing (by decreasing score).
    u, v:  position pairs ``u < v`` whose IoU was computed: every pair with a kept end.
    iou:   their IoU.
    """

    kept: npt.NDArray[np.int64]
    u: npt.NDArray[np.int64]
    v: npt.NDArray[np.int64]
    iou: npt.NDArray[np.float64]


def _greedy(ordered: npt.NDArray[np.float64], iou_threshold: float) -> _Greedy:
    """Greedy NMS of ``ordered (N, 7)`` (by decreasing score), exactly the loop "keep the best
    candidate left, drop every later one overlapping it above the threshold", in rounds: a
    candidate whose better near neighbours (circles overlapping, :func:`bev_near_pairs`) are all
    decided is kept unless a kept one dropped it, and the IoU of a pair is computed only once
    one of its ends is kept (a few per car, not every pair of the candidates around it)."""
    n = len(ordered)
    u, v = bev_near_pairs(ordered)  # boxes in score order: pairs are position pairs, u < v
    status = np.zeros(n, dtype=np.int8)  # 0 undecided, 1 kept, 2 dropped
    done = np.zeros(len(u), dtype=bool)
    iou = np.zeros(len(u), dtype=np.float64)
    while (undecided := status == 0).any():
        waiting = np.zeros(n, dtype=bool)
        waiting[v[undecided[u]]] = True  # a better neighbour is still undecided
        ready = undecided & ~waiting
        status[ready] = 1
        pairs = np.flatnonzero(~done & (ready[u] | ready[v]))
        done[pairs] = True
        iou[pairs] = bev_iou_pairs(ordered, u[pairs], v[pairs])
        hit = pairs[ready[u[pairs]] & (iou[pairs] > iou_threshold)]
        dropped = v[hit]
        status[dropped[status[dropped] == 0]] = 2
    return _Greedy(np.flatnonzero(status == 1), u[done], v[done], iou[done])


def _score_order(scores: torch.Tensor) -> npt.NDArray[np.int64]:
    """Candidate indices by decreasing score, ties lower index first."""
    return torch.sort(scores, descending=True, stable=True).indices.cpu().numpy()


def _as_numpy(boxes: torch.Tensor) -> npt.NDArray[np.float64]:
    return boxes.detach().cpu().double().numpy()


def rotated_nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Indices (into ``boxes``) of the kept boxes, by decreasing score.

    boxes: (N, 7) x, y, z, l, w, h, yaw — one frame; scores: (N,). A box is dropped when its
    rotated BEV IoU with a higher-scored kept box exceeds ``iou_threshold``. Equal scores keep
    the lower index first (stable sort), so the result is deterministic.
    """
    if len(boxes) == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    order = _score_order(scores)
    keep = order[_greedy(_as_numpy(boxes[order]), iou_threshold).kept]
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
    order = _score_order(scores)
    greedy = _greedy(_as_numpy(boxes[order]), iou_threshold)
    positions = greedy.kept[:limit]
    keep = torch.as_tensor(order[positions], dtype=torch.long, device=boxes.device)
    if not vote_iou:
        return boxes[keep], scores[keep]
    # The kept boxes' IoU with every candidate (columns in candidate order): the computed
    # pairs with a kept end; any other pair's circles do not overlap, its IoU is 0.
    row = np.full(len(order), -1)
    row[positions] = np.arange(len(positions))
    rows = np.zeros((len(positions), len(order)), dtype=np.float64)
    for mine, other in ((greedy.u, greedy.v), (greedy.v, greedy.u)):
        at = row[mine] >= 0
        rows[row[mine[at]], order[other[at]]] = greedy.iou[at]
    return _vote(boxes, scores, keep, rows, vote_iou), scores[keep]
