"""The run's report: every frame, medians and p95 per stage, bytes, alone versus fused, AP.

The JSON layout is documented in docs/client.md. Stages are milliseconds per frame (answered
frames only): ``extract``, ``encode``, ``uplink`` (its ``_queue``, ``_airtime``, ``_latency``
parts, from the emulated link), ``server.<stage>`` (the edge's ``times_ms``: ``slot_wait``,
``fuse``, ``rpn``, ...), ``downlink``, ``round_trip`` (POST to answer, as the vehicle sees it),
``network`` (round trip less the edge's own time, i.e. its ``total`` less ``receive``: the
link and HTTP), ``total`` (extraction start
to the answer), and ``lag`` (how late the capture started against the wall clock).

AP follows docs/evaluation.md through the lab's own functions
(:func:`fcooper.lab.evaluate.overall_ap` as ``fcooper evaluate`` runs it): rotated BEV IoU 0.7,
each frame judged by the *cooperative* ground truth (cars inside the grid hit by at least
``DEFAULT_MIN_POINTS`` returns of any replayed vehicle; the vehicle's own car and everything
else an ignore box), alone and fused over the same answered frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from fcooper.frames import FrameSource
from fcooper.lab.evaluate import EvalFrame, overall_ap
from fcooper.lab.inspection import DEFAULT_MIN_POINTS
from fcooper.lab.metrics import match_frame
from fcooper.lab.samples import GroundTruth, receiver_truth
from fcooper.voxel import VoxelGrid
from vehicle_client.replay import FrameRecord

__all__ = ["REPORT_VERSION", "STAGES", "accuracy", "frame_json", "stage_summary", "summarize"]

REPORT_VERSION = 1
TRUTH = "cooperative"
IOU_THRESHOLD = 0.7
# Detections counted in the summary: score >= this (the detector returns boxes down to its
# score threshold, 0.3 for lite, which AP needs but a count of "cars seen" does not).
CONFIDENT = 0.5
# The order of the printed stage table; server stages follow the edge's times_ms order.
STAGES = (
    "lag",
    "read",
    "extract",
    "encode",
    "uplink",
    "server",
    "downlink",
    "round_trip",
    "network",
    "total",
)


def _stat(values: Sequence[float]) -> dict[str, float | int]:
    a = np.asarray(values, dtype=np.float64)
    return {
        "median": round(float(np.median(a)), 3),
        "p95": round(float(np.percentile(a, 95)), 3),
        "max": round(float(a.max()), 3),
        "n": int(a.size),
    }


def stage_summary(records: Sequence[FrameRecord]) -> dict[str, dict[str, float | int]]:
    """Median, p95, max and count per stage over the answered frames (ms)."""
    values: dict[str, list[float]] = {}
    for r in records:
        if r.status not in ("ok", "local"):
            continue
        flat = dict(r.times_ms) | {f"server.{k}": v for k, v in r.server_ms.items()}
        for name, value in flat.items():
            values.setdefault(name, []).append(value)
    return {name: _stat(v) for name, v in _ordered(values).items()}


def _ordered(values: dict[str, list[float]]) -> dict[str, list[float]]:
    """Stages in :data:`STAGES` order, each followed by its parts (``uplink_queue``, ...)."""

    def rank(name: str) -> int:
        heads = [i for i, stage in enumerate(STAGES) if name.startswith(stage)]
        return heads[-1] if heads else len(STAGES)

    return {n: values[n] for n in sorted(values, key=rank)}


def _boxes(rows: list[list[float]] | None) -> np.ndarray:
    return np.asarray(rows or [], dtype=np.float64).reshape(-1, 7)


def _scores(rows: list[float] | None) -> np.ndarray:
    return np.asarray(rows or [], dtype=np.float64).reshape(-1)


def accuracy(
    records: Sequence[FrameRecord],
    source: FrameSource,
    grid: VoxelGrid,
    vehicles: Sequence[str],
) -> dict[str, Any] | None:
    """AP and cars found, alone and fused, against the directory's labels (None without).

    Only frames with both results count (answered frames; mode ``none``: alone only), so the
    two sides are judged on the same captures.
    """
    judged: dict[str, list[EvalFrame]] = {"alone": [], "fused": []}
    per_vehicle: dict[str, dict[str, int]] = {}
    lidar = source.scene.lidar
    scenario = source.scene.scenario or source.scene.name
    labels_cache: dict[int, Any] = {}
    for r in records:
        if r.status not in ("ok", "local") or r.alone_boxes is None:
            continue
        if r.index not in labels_cache:
            labels_cache[r.index] = source.labels(r.index)
        labels = labels_cache[r.index]
        if labels is None:
            continue
        frame = source.read(r.vehicle_id, r.index)
        gt, ignore = receiver_truth(
            frame, labels, grid, DEFAULT_MIN_POINTS, GroundTruth.COOPERATIVE, tuple(vehicles)
        )
        counts = per_vehicle.setdefault(r.vehicle_id, {"gt": 0, "alone": 0, "fused": 0})
        counts["gt"] += len(gt)
        sides: dict[str, tuple[list[list[float]] | None, list[float] | None]] = {
            "alone": (r.alone_boxes, r.alone_scores)
        }
        if r.status == "ok":
            sides["fused"] = (r.fused_boxes, r.fused_scores)
        for side, (boxes, scores) in sides.items():
            b, s = _boxes(boxes), _scores(scores)
            judged[side].append(EvalFrame(scenario, lidar, b, s, {TRUTH: (gt, ignore)}))
            counts[side] += int(match_frame(b, s, gt, IOU_THRESHOLD, ignore_boxes=ignore).tp.sum())
    if not judged["alone"]:
        return None
    ap = {
        side: {k.split("/", 1)[1]: _finite(v) for k, v in overall_ap(frames, TRUTH).items()}
        for side, frames in judged.items()
        if frames
    }
    return {
        "truth": TRUTH,
        "iou": "bev",
        "threshold": IOU_THRESHOLD,
        "min_points": DEFAULT_MIN_POINTS,
        "frames": len(judged["alone"]),
        "ap": ap,
        "found": per_vehicle,
    }


def _finite(value: float) -> float | None:
    return None if math.isnan(value) else round(100 * value, 2)


def frame_json(r: FrameRecord) -> dict[str, Any]:
    """One frame of the report (boxes rounded to the centimetre / milliradian)."""
    out = asdict(r)
    for name in ("fused_boxes", "fused_world", "alone_boxes"):
        if out[name] is not None:
            out[name] = [[round(v, 3) for v in box] for box in out[name]]
    for name in ("fused_scores", "alone_scores"):
        if out[name] is not None:
            out[name] = [round(v, 4) for v in out[name]]
    out["times_ms"] = {k: round(v, 3) for k, v in r.times_ms.items()}
    out["extract_stages_ms"] = {k: round(v, 3) for k, v in r.extract_stages_ms.items()}
    out["alone"] = None if r.alone_scores is None else len(r.alone_scores)
    out["fused_detections"] = None if r.fused_scores is None else len(r.fused_scores)
    return out


def summarize(records: Sequence[FrameRecord], vehicles: Sequence[str]) -> dict[str, Any]:
    """Counts by status, stages, bytes, and per vehicle: frames, detections alone/fused."""
    statuses: dict[str, int] = {}
    for r in records:
        statuses[r.status] = statuses.get(r.status, 0) + 1
    answered = [r for r in records if r.status in ("ok", "local")]
    wire = [r.wire_bytes for r in answered if r.wire_bytes]
    per_vehicle = {}
    for vid in vehicles:
        mine = [r for r in answered if r.vehicle_id == vid]
        alone = [_confident(r.alone_scores) for r in mine if r.alone_scores is not None]
        fused = [_confident(r.fused_scores) for r in mine if r.fused_scores is not None]
        neighbours = [len(r.fused) for r in mine if r.status == "ok"]
        totals = [r.times_ms["total"] for r in mine if "total" in r.times_ms]
        per_vehicle[vid] = {
            "frames": sum(r.vehicle_id == vid for r in records),
            "answered": len(mine),
            "alone_mean": _mean(alone),  # detections with score >= CONFIDENT
            "fused_mean": _mean(fused),
            "neighbours_mean": _mean(neighbours),
            "wire_bytes_median": _median([r.wire_bytes for r in mine if r.wire_bytes]),
            "total_ms_median": _median(totals),
        }
    return {
        "frames": len(records),
        "by_status": statuses,
        "stages_ms": stage_summary(records),
        "wire_bytes": None if not wire else _stat([float(b) for b in wire]) | {"sum": sum(wire)},
        "per_vehicle": per_vehicle,
    }


def _confident(scores: Sequence[float]) -> int:
    return sum(s >= CONFIDENT for s in scores)


def _mean(values: Sequence[float]) -> float | None:
    return round(float(np.mean(values)), 2) if values else None


def _median(values: Sequence[float | int | None]) -> float | None:
    kept = [float(v) for v in values if v is not None]
    return round(float(np.median(kept)), 3) if kept else None
