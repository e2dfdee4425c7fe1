"""What a frame directory holds: vehicles, frames, points and who sees which object.

The visibility counts use the cooperative ground-truth rule of docs/evaluation.md: an object counts
as seen by a vehicle when at least ``min_points`` of that vehicle's LiDAR returns hit it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from fcooper.frames import FrameSource

__all__ = [
    "DEFAULT_MIN_POINTS",
    "SceneSummary",
    "VehicleSummary",
    "natural_order",
    "summarize",
    "visibility_text",
]

# Five returns is about the least a detector can place a car box on (a VLP-16 car at 40 m gets
# 5-15); the same threshold is the default min_points of the evaluation protocol.
DEFAULT_MIN_POINTS = 5


def natural_order(vehicle_ids: Iterable[str]) -> list[str]:
    """``vehicle_ids`` sorted with digit runs as numbers: ``car2`` before ``car10`` (a
    corridor's fleet), the same order as plain sorting for ``car0`` .. ``car9``."""

    def key(vid: str) -> list[tuple[int, int | str]]:
        return [(0, int(t)) if t.isdigit() else (1, t) for t in re.split(r"(\d+)", vid) if t]

    return sorted(vehicle_ids, key=key)


@dataclass(frozen=True)
class VehicleSummary:
    """Per-vehicle statistics over all its frames."""

    vehicle_id: str
    frames: int
    points_median: float
    points_min: int
    points_max: int
    objects_seen: int  # distinct objects with >= min_points of this vehicle's hits in some frame
    seen_per_frame: float  # objects seen per labelled frame of this vehicle, mean


@dataclass(frozen=True)
class SceneSummary:
    """Statistics of a whole directory.

    ``objects`` counts distinct labelled objects (by label id) and ``object_frames`` the
    (object, frame) pairs, one per object per labelled frame it appears in. Visibility is per
    frame: ``visible_by[k]`` counts the object-frames seen by exactly k vehicles for k = 0, 1
    and ``visible_by[2]`` those seen by two or more (they sum to ``object_frames``); connected
    vehicles' own labels are included.
    """

    name: str
    lidar: str
    scenario: str | None
    frames: int
    vehicles: tuple[VehicleSummary, ...]
    labelled_frames: int
    objects: int  # distinct object ids in the labels
    object_frames: int  # (object, frame) pairs in the labels
    visible_by: tuple[int, int, int]  # object-frames seen by 0, exactly 1, >= 2 vehicles
    min_points: int


def summarize(source: FrameSource, min_points: int = DEFAULT_MIN_POINTS) -> SceneSummary:
    """Read every frame of ``source`` once and count points and visibility."""
    seen_ids: dict[str, set[str]] = {vid: set() for vid in source.vehicle_ids}
    seen_pairs = dict.fromkeys(source.vehicle_ids, 0)  # object-frames seen, per vehicle
    labelled_of = dict.fromkeys(source.vehicle_ids, 0)  # labelled frames, per vehicle
    seen_by = [0, 0, 0]
    ids: set[str] = set()
    object_frames = labelled = 0
    for index in source.indices():
        labels = source.labels(index)
        if labels is None:
            continue
        labelled += 1
        for vid in source.vehicle_ids:
            if index in source.indices(vid):
                labelled_of[vid] += 1
        for label in labels:
            ids.add(label.id)
            object_frames += 1
            seers = [vid for vid, n in label.points.items() if n >= min_points]
            seen_by[min(len(seers), 2)] += 1
            for vid in seers:
                if vid in seen_ids:
                    seen_ids[vid].add(label.id)
                    seen_pairs[vid] += 1
    vehicles = []
    for vid in natural_order(source.vehicle_ids):
        counts = np.array([len(source.read(vid, i).points) for i in source.indices(vid)] or [0])
        vehicles.append(
            VehicleSummary(
                vehicle_id=vid,
                frames=len(source.indices(vid)),
                points_median=float(np.median(counts)),
                points_min=int(counts.min()),
                points_max=int(counts.max()),
                objects_seen=len(seen_ids[vid]),
                seen_per_frame=seen_pairs[vid] / labelled_of[vid] if labelled_of[vid] else 0.0,
            )
        )
    return SceneSummary(
        name=source.scene.name,
        lidar=source.scene.lidar,
        scenario=source.scene.scenario,
        frames=len(source.indices()),
        vehicles=tuple(vehicles),
        labelled_frames=labelled,
        objects=len(ids),
        object_frames=object_frames,
        visible_by=(seen_by[0], seen_by[1], seen_by[2]),
        min_points=min_points,
    )


def visibility_text(summary: SceneSummary) -> str:
    """One sentence on what the labels hold and who sees it, as ``fcooper inspect`` prints it:
    distinct objects, then the per-frame visibility of the object-frames."""
    if not summary.labelled_frames:
        return "no labels in this directory"
    n0, n1, n2 = summary.visible_by
    total = max(summary.object_frames, 1)
    frames = "frame" if summary.labelled_frames == 1 else "frames"
    return (
        f"{summary.objects} distinct labelled objects in {summary.labelled_frames} {frames} "
        f"({summary.object_frames} object-frames). Per frame, seen (≥{summary.min_points} hits) "
        f"by no vehicle {n0} ({n0 / total:.0%}), by exactly one {n1} ({n1 / total:.0%}), "
        f"by two or more {n2} ({n2 / total:.0%}) of the object-frames"
    )
