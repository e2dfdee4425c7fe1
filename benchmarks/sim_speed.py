"""Simulator speed: seconds per vehicle frame (world build + ray cast), per sensor and scenario.

One core (the simulator is single-threaded Python + Embree). Median over the frames of a
FRAMES-capture scene with VEHICLES vehicles; the world is built once per capture and scanned
by every vehicle, so per-vehicle time = step time / vehicles. Writes
benchmarks/results/sim_speed.{md,json} (``--out DIR``: into DIR instead).
Run: ``python benchmarks/sim_speed.py``.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.sim import LIDARS, SCENARIOS, SimConfig, simulate_frames

# --- configuration -------------------------------------------------------------------------
FRAMES = 6
VEHICLES = 3
SEED = 20_000  # a test-split scene
OUT = Path(__file__).parent / "results" / "sim_speed"
# -------------------------------------------------------------------------------------------


def main() -> None:
    args = benchmark_options(__doc__, OUT, frames=FRAMES, vehicles=VEHICLES)
    log = StepLog("sim_speed")
    rows = []
    for lidar in LIDARS:
        for scenario in SCENARIOS:
            config = SimConfig(
                scenario=scenario,
                vehicles=args.vehicles,
                frames=args.frames,
                lidar=lidar,
                seed=SEED,
            )
            steps = []
            points = []
            start = time.perf_counter()
            for _, frames, _ in simulate_frames(config):
                now = time.perf_counter()
                steps.append(now - start)
                start = now
                points.append(sum(len(f.points) for f in frames.values()) / len(frames))
            per_vehicle = statistics.median(steps[1:] or steps) / args.vehicles
            rows.append(
                {
                    "lidar": lidar,
                    "scenario": scenario,
                    "vehicle_frame_s": per_vehicle,
                    "points_per_frame": statistics.median(points),
                }
            )
            log(f"{lidar} {scenario}: {per_vehicle:.3f} s per vehicle frame")
    info = machine_info()
    lines = [
        "# Simulator speed (median seconds per vehicle frame: world build + ray cast)",
        "",
        f"Machine: {info['cpu']}, {info['cores']} cores (simulator uses one). Scene: "
        f"{args.vehicles} vehicles, {args.frames} captures, seed {SEED}. Target: a 64-beam frame "
        "well under 1 s.",
        "",
        "| sensor | scenario | s / vehicle frame | points / frame |",
        "|---|---|---:|---:|",
    ]
    lines += [
        f"| {r['lidar']} | {r['scenario']} | {r['vehicle_frame_s']:.3f} "
        f"| {r['points_per_frame']:,.0f} |"
        for r in rows
    ]
    write_results(args.out, {"machine": info, "rows": rows}, lines)


if __name__ == "__main__":
    run_benchmark(main)
