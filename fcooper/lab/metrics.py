"""Average precision for 3D car detection (docs/evaluation.md).

Per frame, detections are matched greedily by descending score to the unmatched ground-truth
box of highest IoU (rotated BEV or 3D) at or above the threshold. Detections that instead
overlap an *ignored* box (a van or truck, a car too few points hit, a car outside the range)
count neither as true nor false positives, like KITTI's DontCare. All matched detections of a
split are then ranked globally by score and AP is the area under the all-point interpolated
precision-recall curve (the VOC 2010+ definition).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fcooper.geometry import bev_iou, iou_3d

__all__ = ["IOU_FUNCTIONS", "FrameMatch", "average_precision", "match_frame"]

Array = npt.NDArray[np.float64]
IouFn = Callable[[npt.ArrayLike, npt.ArrayLike], Array]
IOU_FUNCTIONS: dict[str, IouFn] = {"bev": bev_iou, "3d": iou_3d}

# A detection lying at least this much (share of its BEV area) inside an ignored box is not a
# false positive: a car-sized box on a truck covers 0.3 of the truck's area but all of its own.
_IGNORE_COVER = 0.5


@dataclass(frozen=True)
class FrameMatch:
    """Matching result of one frame.

    scores:   (D,) detection scores, descending.
    tp:       (D,) bool, True where the detection matched a ground-truth box.
    ignored:  (D,) bool, True where it matched nothing but overlaps an ignored box.
    matched:  (D,) int, index of the matched ground-truth box or -1.
    order:    (D,) int, the input index of each row (rows are sorted by descending score).
    """

    scores: Array
    tp: npt.NDArray[np.bool_]
    ignored: npt.NDArray[np.bool_]
    matched: npt.NDArray[np.int64]
    order: npt.NDArray[np.int64]


def match_frame(
    det_boxes: npt.ArrayLike,
    det_scores: npt.ArrayLike,
    gt_boxes: npt.ArrayLike,
    threshold: float,
    iou: IouFn = bev_iou,
    ignore_boxes: npt.ArrayLike | None = None,
    excluded: npt.ArrayLike | None = None,
) -> FrameMatch:
    """Match ``det_boxes (D, 7)`` with scores ``(D,)`` to ``gt_boxes (G, 7)``, same frame.

    excluded: ``(D,)`` bool in the order of ``det_boxes``: detections outside the region
        where the labels are complete (KITTI's camera view, its DontCare boxes); those that
        match no ground truth are ignored rather than false positives.
    """
    boxes = np.asarray(det_boxes, dtype=np.float64).reshape(-1, 7)
    scores = np.asarray(det_scores, dtype=np.float64).reshape(-1)
    gts = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 7)
    order = np.argsort(-scores, kind="stable")
    boxes, scores = boxes[order], scores[order]
    d = len(boxes)
    matched = np.full(d, -1, dtype=np.int64)
    if d and len(gts):
        overlap = iou(boxes, gts)  # (D, G)
        free = np.ones(len(gts), dtype=bool)
        for i in range(d):  # greedy by score: the standard definition, D is small per frame
            candidates = np.where(free & (overlap[i] >= threshold), overlap[i], -1.0)
            j = int(np.argmax(candidates))
            if candidates[j] >= threshold:
                matched[i] = j
                free[j] = False
    tp = matched >= 0
    ignored = np.zeros(d, dtype=bool)
    ign = np.asarray(
        ignore_boxes if ignore_boxes is not None else np.zeros((0, 7)), dtype=np.float64
    )
    ign = ign.reshape(-1, 7)
    if d and len(ign):
        # intersection = IoU * (A + B) / (1 + IoU), from IoU = I / (A + B - I)
        ratio = bev_iou(boxes, ign)
        areas = (boxes[:, 3] * boxes[:, 4])[:, None] + (ign[:, 3] * ign[:, 4])[None, :]
        cover = ratio * areas / (1.0 + ratio) / (boxes[:, 3] * boxes[:, 4])[:, None]
        ignored = ~tp & (cover.max(axis=1) >= _IGNORE_COVER)
    if excluded is not None and d:
        outside = np.asarray(excluded, dtype=bool).reshape(-1)[order]
        ignored = ignored | (~tp & outside)
    return FrameMatch(scores=scores, tp=tp, ignored=ignored, matched=matched, order=order)


def average_precision(scores: npt.ArrayLike, tp: npt.ArrayLike, num_gt: int) -> float:
    """All-point interpolated AP of detections ranked globally by ``scores``.

    scores: (D,) over the whole split (ignored detections already removed); tp: (D,) bool.
    Returns NaN when there is no ground truth (AP is undefined), 0.0 when there are ground-truth
    boxes but no detections. Tied scores are ranked true positives last (the pessimistic
    order), so AP never depends on input order.
    """
    if num_gt == 0:
        return float("nan")
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    hits = np.asarray(tp, dtype=bool).reshape(-1)
    if s.size == 0:
        return 0.0
    order = np.lexsort((hits, -s))  # by score descending, FPs before TPs on ties
    hits = hits[order]
    ctp = np.cumsum(hits)
    cfp = np.cumsum(~hits)
    recall = ctp / num_gt
    precision = ctp / np.maximum(ctp + cfp, 1)
    # Precision envelope, then area under the step curve at each recall change.
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    r = np.concatenate([[0.0], recall])
    return float(np.sum((r[1:] - r[:-1]) * envelope))
