"""Detector stage timings: the vehicle part and the edge part (budgets: docs/benchmarks.md).

Vehicle part: voxelize + VFE (VFF payload), + middle layers (SFF payload), on a simulated
HDL-64E frame (~110-120k points). Edge part: RPN + decoding + NMS on one spatial map. Medians
over REPEATS runs (paper: a tenth) after WARMUP, inference mode, batch 1, for each torch thread
count. Writes benchmarks/results/detector_speed.{md,json} (``--out DIR``: into DIR instead).
Run: ``python benchmarks/detector_speed.py``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from fcooper.lab.machine import (
    benchmark_options,
    host_line,
    machine_info,
    median_ms,
    run_benchmark,
    write_results,
)
from fcooper.model import Detector, get_preset
from fcooper.sim import SimConfig, simulate_frames

# --- configuration -------------------------------------------------------------------------
PRESETS = "lite,paper"
REPEATS = 30  # the paper preset (meant for a GPU) runs a tenth as often
WARMUP = 3
THREADS = (1, 2)
SCENE = SimConfig(scenario="multi-lane", vehicles=2, frames=1, lidar="hdl64", seed=20_000)
OUT = Path(__file__).parent / "results" / "detector_speed"
# -------------------------------------------------------------------------------------------


def _time_stages(det: Detector, points: torch.Tensor, repeats: int) -> dict[str, float]:
    """Median milliseconds of each stage on ``points``, the stage inputs computed once."""
    with torch.inference_mode():
        for _ in range(WARMUP if repeats > WARMUP else 1):
            det.detect(det.spatial_features([det.voxel_features(det.voxelize(points))]))
        voxels = det.voxelize(points)
        table = det.voxel_features(voxels)
        spatial = det.spatial_features([table])
        row = {
            "points": len(points),
            "voxels": len(voxels),
            "voxelize_ms": median_ms(lambda: det.voxelize(points), repeats, warmup=0),
            "vfe_ms": median_ms(lambda: det.voxel_features(voxels), repeats, warmup=0),
            "middle_ms": median_ms(lambda: det.spatial_features([table]), repeats, warmup=0),
            "rpn_nms_ms": median_ms(lambda: det.detect(spatial), repeats, warmup=0),
        }
    row["vehicle_vff_ms"] = row["voxelize_ms"] + row["vfe_ms"]
    row["vehicle_sff_ms"] = row["vehicle_vff_ms"] + row["middle_ms"]
    return row


def main() -> None:
    args = benchmark_options(__doc__, OUT, presets=PRESETS, repeats=REPEATS)
    _, frames, _ = next(iter(simulate_frames(SCENE)))
    points = torch.from_numpy(frames["car0"].points)
    rows: list[dict[str, float | str]] = []
    for preset in args.presets.split(","):
        repeats = args.repeats if preset != "paper" else max(1, args.repeats // 10)
        det = Detector(get_preset(preset)).eval()
        for threads in THREADS:
            torch.set_num_threads(threads)
            row: dict[str, float | str] = {"preset": preset, "threads": threads}
            row.update(_time_stages(det, points, repeats))
            rows.append(row)
            print(json.dumps(row), file=sys.stderr)
    info = machine_info()
    lines = [
        "# Detector stage timings (median ms, inference, batch 1)",
        "",
        f"{host_line(info)}. Frame: "
        f"simulated HDL-64E, {rows[0]['points']:,} points. Budgets "
        "(docs/benchmarks.md#budgets): vehicle <= 60 ms, edge RPN part of <= 50 ms.",
        "",
        "| preset | threads | voxels | voxelize | VFE | middle | vehicle VFF | vehicle SFF "
        "| RPN+NMS |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['preset']} | {r['threads']} | {r['voxels']:,} | {r['voxelize_ms']:.1f} | "
            f"{r['vfe_ms']:.1f} | {r['middle_ms']:.1f} | {r['vehicle_vff_ms']:.1f} | "
            f"{r['vehicle_sff_ms']:.1f} | {r['rpn_nms_ms']:.1f} |"
        )
    write_results(args.out, {"machine": info, "rows": rows}, lines)


if __name__ == "__main__":
    run_benchmark(main)
