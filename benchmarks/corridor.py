"""Compute per capture slot on a busy road: one area pass against one fusion per receiver.

For each fleet size in ``VEHICLES`` the ``corridor`` scenario (one test-split seed, VLP-16)
is simulated for one capture; every car's VFF u8 upload goes through encode -> decode; then
the slot is fused once by :func:`fcooper.area.fuse_area` (crops over the data, the edge's
default) and once per car by :func:`fcooper.edge.fuse_and_detect` (the edge's default of the 8
nearest neighbours), one torch thread, medians of ``REPEATS`` area passes, for each RPN
precision of ``PRECISIONS`` (:meth:`fcooper.model.Detector.set_precision`). The road is the
same 300 m for every size, so what grows with N is the density, not the area: the target is
compute per slot at N = 100 within 1.5x of N = 10. The area passes of the sizes and
precisions run in turns (repeat after repeat), so that the host's drift falls on each alike.
Writes
benchmarks/results/corridor.{md,json} (``--out DIR``: into DIR instead). Run:
``python benchmarks/corridor.py``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch

from fcooper.area import AreaResult, fuse_area
from fcooper.codec import WireFrame
from fcooper.cooperative import CooperativeDetector
from fcooper.edge import FusionSettings, fuse_and_detect
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    host_line,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.sim import SimConfig, simulate_frames

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
VEHICLES = "10,30,100"
PRECISIONS = "fp32,bf16"
SEED = 20_000  # test split
REPEATS = 7
MAX_NEIGHBOURS = 8  # the edge's default for per-receiver fusion
STAGES: tuple[str, ...] = (
    "place",
    "fuse",
    "middle",
    "rpn",
    "nms",
    "refine",
    "shift",
    "dedup",
    "answer",
)
STAGES += ("per_receiver",)  # the cars answered alone (apart from every other)
OUT = Path(__file__).parent / "results" / "corridor"
# -------------------------------------------------------------------------------------------


def _uploads(det: Any, model_id: str, n: int) -> tuple[list[WireFrame], list[float]]:
    """One capture of ``n`` cars on the corridor: their VFF u8 uploads and x positions."""
    coop = CooperativeDetector(det, dtype="u8", model_id=model_id)
    _, frames, _ = next(iter(simulate_frames(SimConfig("corridor", n, 1, "vlp16", SEED))))
    return [coop.upload(f, "voxel") for f in frames.values()], [f.pose[0] for f in frames.values()]


def _rows(args: argparse.Namespace, log: StepLog) -> list[dict[str, Any]]:
    """Per RPN precision and fleet size: the area pass (``repeats`` runs taken in turns across
    the sizes and precisions, so that the host's drift over the run falls on each alike;
    medians) and one ``fuse_and_detect`` per car."""
    loaded = load_detector(args.weights)
    det, model = loaded.detector, loaded.model_id
    settings = FusionSettings(max_neighbours=MAX_NEIGHBOURS)
    sizes = [int(n) for n in args.vehicles.split(",") if n]
    precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
    slots = {n: _uploads(det, model, n) for n in sizes}
    log("uploads")
    cases = [(p, n) for p in precisions for n in sizes]
    runs: dict[tuple[str, int], list[AreaResult]] = {c: [] for c in cases}
    times: dict[tuple[str, int], list[float]] = {c: [] for c in cases}
    for p in precisions:  # warm-up
        det.set_precision(p)
        fuse_area(det, slots[sizes[0]][0], settings=settings, model=model)
    for _ in range(args.repeats):
        for p, n in cases:
            det.set_precision(p)
            start = time.perf_counter()
            runs[p, n].append(fuse_area(det, slots[n][0], settings=settings, model=model))
            times[p, n].append(time.perf_counter() - start)
    log("area passes")
    rows = []
    for p, n in cases:
        uploads, xs = slots[n]
        det.set_precision(p)
        start = time.perf_counter()
        for u in uploads:
            others = [o for o in uploads if o is not u]
            fuse_and_detect(det, u, others, settings, model=model)
        receivers = time.perf_counter() - start
        log(f"{p}, {n} vehicles: per receiver")
        result = runs[p, n][-1]
        stages = {k for r in runs[p, n] for k in r.times}
        rows.append(
            {
                "precision": p,
                "vehicles": n,
                "fleet_m": max(xs) - min(xs),
                "voxels": sum(len(u.payload.features) for u in uploads),  # type: ignore[union-attr]
                "crops": len(result.tiles),
                "boxes": len(result.boxes),
                "area_ms": 1e3 * statistics.median(times[p, n]),
                "area_runs_ms": [1e3 * t for t in times[p, n]],
                "area_stages_ms": {
                    k: 1e3 * statistics.median(r.times.get(k, 0.0) for r in runs[p, n])
                    for k in stages
                },
                "per_receiver_ms": 1e3 * receivers,
            }
        )
    return rows


def main() -> None:
    args = benchmark_options(
        __doc__, OUT, weights=WEIGHTS, vehicles=VEHICLES, precisions=PRECISIONS, repeats=REPEATS
    )
    torch.set_num_threads(1)
    log = StepLog("corridor")
    rows = _rows(args, log)
    info = machine_info()
    lines = [
        "# Compute per capture slot on a busy road (the corridor)",
        "",
        f"{host_line(info)}, one torch thread. Scenario `corridor`, seed {SEED}, VLP-16, one "
        "capture, VFF u8 uploads through the codec, shipped weights. Area: one "
        "`fuse_area` pass (crops over the data; median of "
        f"{args.repeats}, taken in turns across the sizes). Per receiver: one "
        "`fuse_and_detect` per car with its "
        f"{MAX_NEIGHBOURS} nearest neighbours (one run).",
        "",
        "| RPN | vehicles | fleet spread m | voxels uploaded | crops | boxes | area pass ms | "
        "per car ms | per-receiver fusions ms | ratio |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        n, area = r["vehicles"], r["area_ms"]
        lines.append(
            f"| {r['precision']} | {n} | {r['fleet_m']:.0f} | {r['voxels']:,} | {r['crops']} | "
            f"{r['boxes']} | "
            f"{area:.0f} | {area / n:.1f} | {r['per_receiver_ms']:.0f} | "
            f"{r['per_receiver_ms'] / area:.1f} |"
        )
    ran = {k for r in rows for k in r["area_stages_ms"]}
    stages = [s for s in STAGES if s in ran] + sorted(ran - set(STAGES))
    lines += [
        "",
        "Stages of the area pass (ms, medians of the repeats):",
        "",
        "| RPN | vehicles | " + " | ".join(stages) + " |",
        "|---|---:|" + "---:|" * len(stages),
    ]
    for r in rows:
        cells = " | ".join(f"{r['area_stages_ms'].get(s, 0.0):.0f}" for s in stages)
        lines.append(f"| {r['precision']} | {r['vehicles']} | {cells} |")
    for p in dict.fromkeys(r["precision"] for r in rows):
        mine = [r for r in rows if r["precision"] == p]
        if len(mine) > 1:
            first, last = mine[0], mine[-1]
            lines += [
                "",
                f"{p}: compute per slot at N = {last['vehicles']} is "
                f"{last['area_ms'] / first['area_ms']:.2f}x N = {first['vehicles']} on the same "
                "road (target <= 1.5x).",
            ]
    command = " ".join(["python", "benchmarks/corridor.py", *sys.argv[1:]])
    write_results(args.out, {"machine": info, "command": command, "rows": rows}, lines)


if __name__ == "__main__":
    run_benchmark(main)
