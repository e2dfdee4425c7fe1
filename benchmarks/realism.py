"""How close our simulated streets are to real ones: the same scene statistics on simulated test
scenes and on the real KITTI frames (issue #16, item 4).

No detector is involved: these are properties of the clouds that a detector must cope with.
Every frame is cut to the same region, the front sector a KITTI camera labels (|azimuth| <= 40
deg) inside the ``lite`` grid's +-32 m square, in the LiDAR frame (x forward, y left, z up),
with the ground taken at the mount height below the sensor (1.73 m for both our sensors and
KITTI's). Simulated: the test scenes (SCENES per scenario and sensor, FRAMES captures, every
connected car a receiver). Real: the KITTI HDL-64E frames of ``--real`` (the KITTI training
frames you have, outside the repository; CC BY-NC-SA — read, never copied; skipped with a line
saying so where absent).

Per frame, medians over frames:

- points in the region;
- car band: the share of those points 0.3-2.0 m above the ground, where a car's returns are;
- clutter cells: 0.5 m BEV cells with >= 3 car-band points and none in a labelled object's box
  (grown by 0.3 m) — the non-car structure a detector must call "not a car" — and clutter
  blobs, their 8-connected groups, with the blobs' median area;
- ground: the lowest point of each 0.5 m cell within 25 m that has a point below -1.2 m (about
  0.5 m above the ground) — the share of those more than 0.1 m off the nominal ground plane
  (slopes, kerbs, sidewalks), and their spread (standard deviation, m);
- median intensity.

Writes benchmarks/results/realism.{md,json}. Run: ``python benchmarks/realism.py``.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fcooper.geometry import points_in_boxes
from fcooper.lab.datasets import DataSpec, default_data_root, labelled_samples, scene_set
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.lab.samples import GroundTruth, Sample
from fcooper.model import get_preset

# --- configuration -------------------------------------------------------------------------
SCENES = 4  # per scenario and sensor, test split
FRAMES = 2
HALF_FOV_DEG = 40.0  # KITTI's camera labels about +-40 deg around +x
HALF_SIZE_M = 32.0  # the lite grid
MOUNT_M = 1.73  # sensor above the ground (ours and KITTI's)
BAND_M = (0.3, 2.0)  # car band, above the ground
CELL_M = 0.5
CLUTTER_MIN_POINTS = 3
BOX_MARGIN_M = 0.3
GROUND_RANGE_M = 25.0
GROUND_BELOW_M = -1.2  # a cell's lowest point below this (sensor frame) counts as ground
OFF_PLANE_M = 0.1
REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "kitti" / "training"
DATA = default_data_root()
OUT = Path(__file__).parent / "results" / "realism"
# -------------------------------------------------------------------------------------------

Points = npt.NDArray[np.float32]
LOG = StepLog("realism")


def _region(points: Points) -> Points:
    x, y = points[:, 0], points[:, 1]
    azimuth = np.degrees(np.arctan2(y, x))
    keep = (np.abs(azimuth) <= HALF_FOV_DEG) & (np.abs(x) < HALF_SIZE_M) & (np.abs(y) < HALF_SIZE_M)
    return points[keep]


def _cells(points: Points) -> npt.NDArray[np.int64]:
    """``(N, 2)`` BEV cell indices of ``points`` (LiDAR frame)."""
    return np.floor(points[:, :2] / CELL_M).astype(np.int64)


def _blobs(cells: set[tuple[int, int]]) -> list[int]:
    """Sizes (cells) of the 8-connected groups of ``cells``."""
    sizes, seen = [], set()
    for start in cells:
        if start in seen:
            continue
        seen.add(start)
        stack, size = [start], 0
        while stack:
            i, j = stack.pop()
            size += 1
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    n = (i + di, j + dj)
                    if n in cells and n not in seen:
                        seen.add(n)
                        stack.append(n)
        sizes.append(size)
    return sizes


def frame_stats(sample: Sample) -> dict[str, float]:
    """The statistics of one receiver frame (see the module docstring)."""
    points = _region(sample.receiver.points)
    height = points[:, 2] + MOUNT_M
    band = points[(height >= BAND_M[0]) & (height <= BAND_M[1])]
    boxes = np.concatenate([sample.gt_boxes, sample.ignore_boxes]).reshape(-1, 7).copy()
    boxes[:, 3:6] += 2 * BOX_MARGIN_M
    in_box = points_in_boxes(band, boxes).any(axis=0) if len(boxes) else np.zeros(len(band), bool)
    cell_of = _cells(band)
    keys, counts = np.unique(cell_of[~in_box], axis=0, return_counts=True)
    owned = {(int(i), int(j)) for i, j in cell_of[in_box]}
    dense = keys[counts >= CLUTTER_MIN_POINTS]
    clutter = {(int(i), int(j)) for i, j in dense} - owned
    blobs = _blobs(clutter)

    near = points[np.hypot(points[:, 0], points[:, 1]) <= GROUND_RANGE_M]
    cell_near = _cells(near)
    order = np.lexsort((near[:, 2], cell_near[:, 1], cell_near[:, 0]))
    first = np.ones(len(order), bool)
    first[1:] = np.any(np.diff(cell_near[order], axis=0) != 0, axis=1)
    lowest = near[order][first, 2]
    ground = lowest[lowest < GROUND_BELOW_M] + MOUNT_M  # height of each ground cell's lowest point
    return {
        "points": float(len(points)),
        "band_share": float(len(band) / max(len(points), 1)),
        "clutter_cells": float(len(clutter)),
        "clutter_blobs": float(len(blobs)),
        "blob_area_m2": float(statistics.median(blobs) * CELL_M**2) if blobs else 0.0,
        "ground_off_plane": float(np.mean(np.abs(ground) > OFF_PLANE_M)) if len(ground) else 0.0,
        "ground_sigma_m": float(np.std(ground)) if len(ground) else 0.0,
        "intensity": float(np.median(points[:, 3])) if len(points) else 0.0,
    }


COLUMNS = {
    "points": ("points", "{:.0f}", 1.0),
    "band_share": ("car band %", "{:.1f}", 100.0),
    "clutter_cells": ("clutter cells", "{:.0f}", 1.0),
    "clutter_blobs": ("clutter blobs", "{:.0f}", 1.0),
    "blob_area_m2": ("blob m²", "{:.2f}", 1.0),
    "ground_off_plane": ("ground off plane %", "{:.1f}", 100.0),
    "ground_sigma_m": ("ground sd m", "{:.3f}", 1.0),
    "intensity": ("intensity", "{:.2f}", 1.0),
}


def summarise(data: str, group: str, samples: Sequence[Sample]) -> dict[str, Any]:
    """Medians over ``samples`` of :func:`frame_stats`, as one table row."""
    stats = [frame_stats(s) for s in samples]
    row: dict[str, Any] = {"data": data, "group": group, "frames": len(stats)}
    for key in COLUMNS:
        row[key] = statistics.median(s[key] for s in stats) if stats else float("nan")
    return row


def main() -> None:
    args = benchmark_options(__doc__, OUT, scenes=SCENES, frames=FRAMES, data=DATA, real=REAL)
    grid = get_preset("lite").grid
    simulated = list(
        scene_set("test", DataSpec(args.data, args.scenes, args.frames), grid, 5,
                  GroundTruth.COOPERATIVE, progress=LOG.counter("simulate test scenes"))
    )  # fmt: skip
    rows = []
    for scenario in sorted({s.scenario for s in simulated}):
        for lidar in sorted({s.lidar for s in simulated}):
            group = [s for s in simulated if s.scenario == scenario and s.lidar == lidar]
            rows.append(summarise("simulated", f"{scenario} / {lidar}", group))
        LOG(f"simulated {scenario}")
    hdl = [s for s in simulated if s.lidar == "hdl64"]
    rows.append(summarise("simulated", "all / hdl64", hdl))
    where = "/".join(Path(args.real).parts[-3:])
    if Path(args.real).is_dir():
        real = labelled_samples(args.real, grid, 5)
        rows.append(summarise("real KITTI", "hdl64", real))
        real_note = f"Real: {len(real)} KITTI frames from `{where}`."
    else:
        real_note = f"Real: no frames at `{where}` (absent here), so no real row."
    lines = [
        "# Simulated streets against real ones: scene statistics, no detector",
        "",
        f"Machine: {machine_info()['cpu']}. Simulated: test split, {args.scenes} scene(s) per "
        f"scenario and sensor, {args.frames} capture(s), every connected car a receiver. "
        f"{real_note} Region: |azimuth| <= {HALF_FOV_DEG:g} deg inside +-{HALF_SIZE_M:g} m; "
        f"medians over frames. Car band {BAND_M[0]}-{BAND_M[1]} m above the ground; clutter "
        f"cell = {CELL_M} m cell with >= {CLUTTER_MIN_POINTS} car-band points outside every "
        f"labelled box (+{BOX_MARGIN_M} m); ground = lowest point per cell within "
        f"{GROUND_RANGE_M:g} m, off plane by > {OFF_PLANE_M} m.",
        "",
        "| data | scenario / sensor | frames | "
        + " | ".join(c[0] for c in COLUMNS.values())
        + " |",
        "|---|---|---:|" + "---:|" * len(COLUMNS),
    ]
    for r in rows:
        cells = [fmt.format(r[k] * scale) for k, (_, fmt, scale) in COLUMNS.items()]
        lines.append(f"| {r['data']} | {r['group']} | {r['frames']} | " + " | ".join(cells) + " |")
    write_results(args.out, {"machine": machine_info(), "rows": rows}, lines)


if __name__ == "__main__":
    run_benchmark(main)
