"""Evaluation protocol of docs/evaluation.md (``fcooper evaluate``).

For every receiver sample of a split, the detector's boxes are matched against two ground
truths at once — the cars the receiver itself sees (``own``) and those any connected vehicle
sees (``cooperative``) — with rotated BEV IoU and 3D IoU at 0.7 and 0.5. Detections of a group
(scenario x sensor x range) are ranked globally and AP is computed by :mod:`fcooper.lab.metrics`.
Ranges: ``near`` is a ground-truth (or unmatched detection) centre closer than 20 m to the
receiver in BEV, ``far`` the rest, as in the paper's Table 1.

Where a sample's labels cover only a camera's view (KITTI, DAIR-V2X), a detection that matches
no car is judged only inside that view and outside its DontCare regions
(:func:`excluded_detections`); elsewhere nobody knows whether it is false.
:func:`operating_points` gives the figure the real-data target is stated in: false positives
per frame at score >= 0.5 (matching at BEV IoU 0.5, inside the evaluated region) and the
recall at that score.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fcooper.cooperative import FUSION_MODES, CooperativeDetector
from fcooper.geometry import bev_iou_paired, pose_to_matrix, transform_boxes, wrap_angle
from fcooper.lab.metrics import IOU_FUNCTIONS, average_precision, match_frame
from fcooper.lab.samples import Sample
from fcooper.model import Detector

__all__ = [
    "FUSION_MODES",
    "NEAR_M",
    "APRow",
    "EvalFrame",
    "OperatingPoint",
    "compute_ap_table",
    "detect_sample",
    "eval_frames",
    "excluded_detections",
    "frame_ap",
    "localisation_errors",
    "operating_points",
    "overall_ap",
    "quick_ap",
]

NEAR_M = 20.0  # paper Table 1: near < 20 m
THRESHOLDS = (0.7, 0.5)

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EvalFrame:
    """Detections of one receiver sample and the truths they are judged against (LiDAR frame)."""

    scenario: str
    lidar: str
    boxes: Array  # (D, 7)
    scores: Array  # (D,)
    truths: dict[str, tuple[Array, Array]]  # rule -> (gt (G, 7), ignore (I, 7))
    # (D,) bool: detections outside the region the labels cover (not judged unless matched)
    excluded: npt.NDArray[np.bool_] | None = None


@dataclass(frozen=True)
class APRow:
    """One AP figure and the counts behind it."""

    scenario: str
    lidar: str
    truth: str
    range: str
    iou: str
    threshold: float
    ap: float
    num_gt: int
    num_det: int


def detect_sample(
    model: Detector | CooperativeDetector, sample: Sample, fusion: str = "none"
) -> tuple[Array, Array]:
    """Boxes ``(D, 7)`` and scores ``(D,)`` for one receiver (its LiDAR frame)."""
    coop = model if isinstance(model, CooperativeDetector) else CooperativeDetector(model)
    dets = coop.detect(sample.receiver, sample.neighbours, fusion)
    return dets.boxes.cpu().double().numpy(), dets.scores.cpu().double().numpy()


def excluded_detections(sample: Sample, boxes: Array) -> npt.NDArray[np.bool_] | None:
    """``(D,)`` which of ``boxes (D, 7)`` (receiver LiDAR frame) lie outside the region where
    ``sample``'s labels are complete (its camera view, or in a DontCare box); ``None`` when
    the labels cover everything."""
    if sample.view is None:
        return None
    world = transform_boxes(boxes, pose_to_matrix(sample.receiver.true_pose))
    return sample.view.excludes(world)


def _near(boxes: Array) -> npt.NDArray[np.bool_]:
    return np.hypot(boxes[:, 0], boxes[:, 1]) < NEAR_M


def _accumulate(
    frames: Iterable[EvalFrame], truth: str, iou: str, threshold: float
) -> dict[tuple[str, str, str], tuple[list[float], list[bool], int]]:
    """Per (scenario, lidar, range): scores, TP flags and ground-truth count."""
    acc: dict[tuple[str, str, str], tuple[list[float], list[bool], int]] = defaultdict(
        lambda: ([], [], 0)
    )
    for f in frames:
        gt, ignore = f.truths[truth]
        m = match_frame(f.boxes, f.scores, gt, threshold, IOU_FUNCTIONS[iou], ignore, f.excluded)
        det_near = _near(f.boxes[np.argsort(-f.scores, kind="stable")])  # in m's order
        gt_near = _near(gt)
        # A matched detection is near or far with its ground-truth box, an unmatched one by its
        # own centre, so a car at the border is never counted in both ranges.
        matched_near = det_near.copy()
        matched_near[m.tp] = gt_near[m.matched[m.tp]]
        counted = ~m.ignored
        for rng_name, in_range, n_gt in (
            ("all", np.ones(len(m.tp), dtype=bool), len(gt)),
            ("near", matched_near, int(gt_near.sum())),
            ("far", ~matched_near, int((~gt_near).sum())),
        ):
            for key in ((f.scenario, f.lidar, rng_name), ("all", f.lidar, rng_name)):
                scores, tps, count = acc[key]
                keep = counted & in_range
                scores.extend(m.scores[keep].tolist())
                tps.extend(m.tp[keep].tolist())
                acc[key] = (scores, tps, count + n_gt)
    return acc


def compute_ap_table(frames: Sequence[EvalFrame], truths: Sequence[str]) -> list[APRow]:
    """Every AP of the protocol: truth x IoU kind x threshold x scenario x sensor x range."""
    rows = []
    for truth in truths:
        for iou in IOU_FUNCTIONS:
            for thr in THRESHOLDS:
                acc = _accumulate(frames, truth, iou, thr)
                for (scenario, lidar, rng_name), (scores, tps, n_gt) in sorted(acc.items()):
                    rows.append(
                        APRow(
                            scenario,
                            lidar,
                            truth,
                            rng_name,
                            iou,
                            thr,
                            average_precision(scores, tps, n_gt),
                            n_gt,
                            len(scores),
                        )
                    )
    return rows


def eval_frames(
    model: Detector | CooperativeDetector,
    samples: Sequence[Sample],
    mode: str = "none",
    truth: str = "gt",
    progress: Callable[[int, int], None] | None = None,
) -> list[EvalFrame]:
    """Detect every sample under ``mode``; each frame is judged by its sample's own truth."""
    frames = []
    for k, sample in enumerate(samples):
        boxes, scores = detect_sample(model, sample, mode)
        frames.append(
            EvalFrame(
                sample.scenario,
                sample.lidar,
                boxes,
                scores,
                {truth: (sample.gt_boxes, sample.ignore_boxes)},
                excluded_detections(sample, boxes),
            )
        )
        if progress is not None:
            progress(k + 1, len(samples))
    return frames


def overall_ap(
    frames: Sequence[EvalFrame], truth: str = "gt", threshold: float = 0.7
) -> dict[str, float]:
    """AP at IoU ``threshold`` (0.7 or 0.5), rotated BEV, over every scenario, keyed
    ``"<lidar>/<range>"`` (range: all/near/far)."""
    return {
        f"{r.lidar}/{r.range}": r.ap
        for r in compute_ap_table(frames, [truth])
        if r.scenario == "all" and r.iou == "bev" and r.threshold == threshold
    }


def quick_ap(
    detector: Detector,
    samples: Sequence[Sample],
    progress: Callable[[int, int], None] | None = None,
) -> float:
    """AP@0.7 (rotated BEV) over all ``samples`` against their own ground truth (for training)."""
    frames = eval_frames(detector, samples, progress=progress)
    acc = _accumulate(frames, "gt", "bev", 0.7)
    total_scores: list[float] = []
    total_tp: list[bool] = []
    total_gt = 0
    for (scenario, _lidar, rng_name), (group_scores, group_tp, n_gt) in acc.items():
        if scenario == "all" and rng_name == "all":
            total_scores += group_scores
            total_tp += group_tp
            total_gt += n_gt
    return average_precision(total_scores, total_tp, total_gt)


def frame_ap(frame: EvalFrame, truth: str, iou: str = "bev", threshold: float = 0.7) -> float:
    """AP of a single receiver sample (NaN when it has no ground truth), for the paper's Fig. 10."""
    gt, ignore = frame.truths[truth]
    m = match_frame(
        frame.boxes, frame.scores, gt, threshold, IOU_FUNCTIONS[iou], ignore, frame.excluded
    )
    keep = ~m.ignored
    return average_precision(m.scores[keep], m.tp[keep], len(gt))


def _share_iou70(det: Array, gt: Array, exact: list[int]) -> float:
    """Share of the pairs ``det[i], gt[i]`` at BEV IoU >= 0.7 once ``exact`` columns are true."""
    boxes = det.copy()
    boxes[:, exact] = gt[:, exact]
    return float(np.mean(bev_iou_paired(boxes, gt) >= 0.7))


def localisation_errors(frames: Sequence[EvalFrame], truth: str) -> dict[str, dict[str, float]]:
    """Where AP@0.7 goes, per sensor: how far the detections matched at BEV IoU 0.5 are off.

    For every such (detection, car) pair: median absolute error of the centre along and across
    the car's heading, of length, width, height (m) and yaw (deg, modulo 180); the share that
    also reaches BEV IoU 0.7; and that share again with the centre, the size or the yaw
    replaced by the truth's, which says which error keeps the others out. Keyed by lidar, then
    by ``pairs``, ``along_m``, ..., ``iou70``, ``iou70_exact_centre``, ``iou70_exact_size``,
    ``iou70_exact_yaw``.
    """
    pairs: dict[str, list[tuple[Array, Array]]] = defaultdict(list)
    for f in frames:
        gt, _ = f.truths[truth]
        m = match_frame(f.boxes, f.scores, gt, 0.5, IOU_FUNCTIONS["bev"])
        ordered = f.boxes[np.argsort(-f.scores, kind="stable")]
        for i in np.flatnonzero(m.tp):
            pairs[f.lidar].append((ordered[i], gt[m.matched[i]]))
    out: dict[str, dict[str, float]] = {}
    for lidar, group in sorted(pairs.items()):
        det = np.array([d for d, _ in group], dtype=np.float64)
        gt = np.array([g for _, g in group], dtype=np.float64)
        cos, sin = np.cos(gt[:, 6]), np.sin(gt[:, 6])
        dx, dy = det[:, 0] - gt[:, 0], det[:, 1] - gt[:, 1]
        yaw = np.degrees(np.abs(wrap_angle(2 * (det[:, 6] - gt[:, 6])) / 2))

        errors = {
            "along_m": cos * dx + sin * dy,
            "across_m": -sin * dx + cos * dy,
            "length_m": det[:, 3] - gt[:, 3],
            "width_m": det[:, 4] - gt[:, 4],
            "height_m": det[:, 5] - gt[:, 5],
            "yaw_deg": yaw,
        }
        out[lidar] = {"pairs": float(len(group))}
        out[lidar].update({k: float(np.median(np.abs(v))) for k, v in errors.items()})
        out[lidar].update(
            {
                "iou70": _share_iou70(det, gt, []),
                "iou70_exact_centre": _share_iou70(det, gt, [0, 1]),
                "iou70_exact_size": _share_iou70(det, gt, [3, 4]),
                "iou70_exact_yaw": _share_iou70(det, gt, [6]),
            }
        )
    return out


@dataclass(frozen=True)
class OperatingPoint:
    """The detections at or above one score, over a set of receiver samples (one sensor).

    false_positives: detections at score >= ``min_score`` that match no ground-truth car at
        BEV IoU 0.5 and are not ignored (ignore boxes, outside the evaluated region).
    recall: ``{0.5: r, 0.7: r}`` share of the ground-truth cars matched by a detection at
        score >= ``min_score``, at BEV IoU 0.5 and 0.7.
    """

    lidar: str
    min_score: float
    frames: int
    false_positives: int
    num_gt: int
    recall: dict[float, float]

    @property
    def fp_per_frame(self) -> float:
        return self.false_positives / self.frames if self.frames else float("nan")


def operating_points(
    frames: Sequence[EvalFrame], truth: str, min_score: float = 0.5
) -> dict[str, OperatingPoint]:
    """Per sensor (and ``"all"``): false positives per frame and recall at score >= ``min_score``
    (the real-data budget: docs/benchmarks.md, "Budgets")."""
    fps: dict[str, int] = defaultdict(int)
    count: dict[str, int] = defaultdict(int)
    n_gt: dict[str, int] = defaultdict(int)
    found: dict[tuple[str, float], int] = defaultdict(int)
    for f in frames:
        gt, ignore = f.truths[truth]
        keep = f.scores >= min_score
        boxes, scores = f.boxes[keep], f.scores[keep]
        excluded = None if f.excluded is None else f.excluded[keep]
        for lidar in (f.lidar, "all"):
            count[lidar] += 1
            n_gt[lidar] += len(gt)
        for thr in THRESHOLDS:
            m = match_frame(boxes, scores, gt, thr, IOU_FUNCTIONS["bev"], ignore, excluded)
            for lidar in (f.lidar, "all"):
                found[(lidar, thr)] += int(m.tp.sum())
                if thr == 0.5:
                    fps[lidar] += int((~m.tp & ~m.ignored).sum())
    return {
        lidar: OperatingPoint(
            lidar,
            min_score,
            count[lidar],
            fps[lidar],
            n_gt[lidar],
            {
                thr: found[(lidar, thr)] / n_gt[lidar] if n_gt[lidar] else float("nan")
                for thr in THRESHOLDS
            },
        )
        for lidar in sorted(count, key=lambda k: (k == "all", k))
    }
