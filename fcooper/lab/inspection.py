"""What a frame directory holds: vehicles, frames, points and who sees which object.

The visibility counts use the cooperative ground-truth rule of DESIGN.md §10: an object counts
as seen by a vehicle when at least ``min_points`` of that vehicle's LiDAR returns hit it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fcooper.frames import FrameSource

__all__ = ["DEFAULT_MIN_POINTS", "SceneSummary", "VehicleSummary", "summarize"]

# Five returns is about the least a detector can place a car box on (a VLP-16 car at 40 m gets
# 5-15); the same threshold is the default min_points of the evaluation protocol.
DEFAULT_MIN_POINTS = 5


@dataclass(frozen=True)
class VehicleSummary:
    """Per-vehicle statistics over all its frames."""

    vehicle_id: str
    frames: int
    points_median: float
    points_min: int
    points_max: int
    objects_seen: int  # (object, frame) pairs with >= min_points of this vehicle's hits


@dataclass(frozen=True)
class SceneSummary:
    """Statistics of a whole directory.

    ``visible_by[k]`` counts (object, frame) pairs seen by exactly k vehicles for k = 0, 1 and
    ``visible_by[2]`` those seen by two or more; connected vehicles' own labels are included.
    """

    name: str
    lidar: str
    scenario: str | None
    frames: int
    vehicles: tuple[VehicleSummary, ...]
    labelled_frames: int
    objects: int  # (object, frame) pairs in the labels
    visible_by: tuple[int, int, int]
    min_points: int


def summarize(source: FrameSource, min_points: int = DEFAULT_MIN_POINTS) -> SceneSummary:
    """Read every frame of ``source`` once and count points and visibility."""
    seen_per_vehicle = dict.fromkeys(source.vehicle_ids, 0)
    seen_by = [0, 0, 0]
    objects = labelled = 0
    for index in source.indices():
        labels = source.labels(index)
        if labels is None:
            continue
        labelled += 1
        for label in labels:
            objects += 1
            seers = [vid for vid, n in label.points.items() if n >= min_points]
            seen_by[min(len(seers), 2)] += 1
            for vid in seers:
                if vid in seen_per_vehicle:
                    seen_per_vehicle[vid] += 1
    vehicles = []
    for vid in source.vehicle_ids:
        counts = np.array([len(source.read(vid, i).points) for i in source.indices(vid)] or [0])
        vehicles.append(
            VehicleSummary(
                vehicle_id=vid,
                frames=len(source.indices(vid)),
                points_median=float(np.median(counts)),
                points_min=int(counts.min()),
                points_max=int(counts.max()),
                objects_seen=seen_per_vehicle[vid],
            )
        )
    return SceneSummary(
        name=source.scene.name,
        lidar=source.scene.lidar,
        scenario=source.scene.scenario,
        frames=len(source.indices()),
        vehicles=tuple(vehicles),
        labelled_frames=labelled,
        objects=objects,
        visible_by=(seen_by[0], seen_by[1], seen_by[2]),
        min_points=min_points,
    )
