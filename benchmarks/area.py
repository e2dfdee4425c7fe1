"""Area fusion against per-receiver fusion: accuracy on the test split and compute per slot.

Accuracy: every receiver sample of the fixed test split (three scenarios x VLP-16 and HDL-64E)
is answered three ways with the shipped weights: per receiver (``fuse_and_detect``, as Table 1),
by an area pass whose frame is the world's (``fuse_area``, one crop over the slot's data), and
by an area pass turned ``TURN_DEG`` against the world (the roads then run at that angle, or
90 minus it, to the area's axes). AP@0.7, rotated BEV IoU, cooperative ground truth, near
(< 20 m) / far, each receiver in its own frame and range, for ``none, vff, sff, raw, late``.

Compute per slot: for each capture of the same scenes, the seconds of one area pass over all
its vehicles' uploads against the sum of one per-receiver fusion per vehicle (one torch
thread, medians over the captures). Many vehicles on one road: ``benchmarks/corridor.py``.

Writes benchmarks/results/area.{md,json} (``--out DIR``: into DIR instead), one progress line
per step on stderr. Run: ``python benchmarks/area.py``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import torch

from fcooper.area import Area, fuse_area
from fcooper.cooperative import CooperativeDetector
from fcooper.edge import fuse_and_detect
from fcooper.frames import Frame
from fcooper.lab.datasets import DataSpec, default_data_root, scene_set
from fcooper.lab.inspection import DEFAULT_MIN_POINTS
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    cell,
    host_line,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.lab.report import EvalReport, run_evaluation
from fcooper.lab.samples import GroundTruth
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
SPLIT = "test"
SCENES = 2  # per scenario and sensor
FRAMES = 5
MODES = "none,vff,sff,raw,late"
TURN_DEG = 40.0
TIMED_KINDS = ("voxel", "spatial")
DATA = default_data_root()
OUT = Path(__file__).parent / "results" / "area"
# -------------------------------------------------------------------------------------------


def _ap_rows(report: EvalReport) -> dict[tuple[str, str, str], float]:
    """(mode, lidar, range) -> AP@0.7 BEV, cooperative truth, over every scenario."""
    return {
        (mode, r.lidar, r.range): r.ap
        for mode, mode_rows in report.rows.items()
        for r in mode_rows
        if r.truth == "cooperative" and r.iou == "bev" and r.threshold == 0.7
        if r.scenario == "all"
    }


def _accuracy(
    args: argparse.Namespace, log: StepLog
) -> tuple[list[dict[str, object]], dict[str, object]]:
    every = ("voxel", "spatial", "points", "boxes")  # the area path for every kind
    variants = {
        "per receiver": None,
        "area": Area(kinds=every),
        f"area {TURN_DEG:g} deg": Area(yaw=math.radians(TURN_DEG), kinds=every),
    }
    tables = {}
    meta: dict[str, object] = {}
    for name, area in variants.items():
        log(f"evaluate {name}")
        report = run_evaluation(
            weights=args.weights,
            split=SPLIT,
            fusions=args.modes.split(","),
            scenes=args.scenes,
            frames=args.frames,
            data_root=args.data,
            progress=log,
            area=area,
        )
        tables[name] = _ap_rows(report)
        meta = {"samples": report.meta["samples"], "weights": report.meta["weights"]}
    rows = []
    for key in sorted(tables["per receiver"]):
        row: dict[str, object] = {"mode": key[0], "lidar": key[1], "range": key[2]}
        row.update({name: table.get(key, math.nan) for name, table in tables.items()})
        rows.append(row)
    return rows, meta


def _compute(args: argparse.Namespace, log: StepLog) -> list[dict[str, object]]:
    """Seconds per capture: one area pass against one per-receiver fusion per vehicle."""
    loaded = load_detector(args.weights)
    det = loaded.detector
    spec = DataSpec(args.data, args.scenes, args.frames)
    samples = scene_set(SPLIT, spec, det.config.grid, DEFAULT_MIN_POINTS, GroundTruth.OWN)
    captures: dict[tuple[str, float], list[Frame]] = {}
    for sample in samples:
        captures.setdefault(
            (sample.scene, sample.receiver.t), [sample.receiver, *sample.neighbours]
        )
    coop = CooperativeDetector(det, dtype="u8", model_id=loaded.model_id)
    rows = []
    for kind in TIMED_KINDS:
        area_s, receiver_s, vehicles = [], [], []
        for k, frames in enumerate(captures.values()):
            uploads = [coop.upload(f, kind) for f in frames]
            start = time.perf_counter()
            fuse_area(det, uploads, model=loaded.model_id)
            area_s.append(time.perf_counter() - start)
            start = time.perf_counter()
            for u in uploads:
                fuse_and_detect(det, u, [o for o in uploads if o is not u], model=loaded.model_id)
            receiver_s.append(time.perf_counter() - start)
            vehicles.append(len(uploads))
            log(f"time {kind}", k + 1, len(captures))
        area_ms, receiver_ms = 1e3 * statistics.median(area_s), 1e3 * statistics.median(receiver_s)
        rows.append(
            {
                "kind": kind,
                "captures": len(area_s),
                "vehicles": statistics.median(vehicles),
                "area_ms": area_ms,
                "per_receiver_ms": receiver_ms,
                "ratio": receiver_ms / area_ms,
            }
        )
    return rows


def main() -> None:
    args = benchmark_options(
        __doc__,
        OUT,
        weights=WEIGHTS,
        scenes=SCENES,
        frames=FRAMES,
        modes=MODES,
        data=DATA,
    )
    torch.set_num_threads(1)
    log = StepLog("area")
    accuracy, meta = _accuracy(args, log)
    compute = _compute(args, log)
    info = machine_info()
    names = [k for k in accuracy[0] if k not in ("mode", "lidar", "range")]
    lines = [
        "# Area fusion against per-receiver fusion",
        "",
        f"{host_line(info)}. Weights `{meta['weights']}`; the simulated test split, "
        f"{meta['samples']} receiver samples per mode.",
        "",
        "## Accuracy",
        "",
        "AP@0.7 (%), rotated BEV IoU, cooperative ground truth, every receiver in its own frame "
        "and range; `area` is one pass over the slot's data in the world's axes (the roads of "
        f"the test scenes run along them), the turned one {TURN_DEG:g} degrees off them; both "
        "take every payload kind through the area path (the edge's default fuses VFF and late "
        "as an area and answers SFF and raw per receiver). `none` is one vehicle alone, which "
        "the area pass answers in its own frame: equal by construction. Budget: within 1 "
        "point of per receiver.",
        "",
        "| mode | sensor | range | " + " | ".join(names) + " | area - per receiver |",
        "|---|---|---|" + "---:|" * (len(names) + 1),
    ]
    for r in accuracy:
        if r["range"] == "all":
            continue
        worst = max(
            (abs(float(r[n]) - float(r["per receiver"])) for n in names[1:]), default=math.nan
        )
        values = " | ".join(cell(100 * float(r[n]), ".1f") for n in names)
        lines.append(
            f"| {r['mode']} | {r['lidar']} | {r['range']} | {values} | {cell(100 * worst, '.1f')} |"
        )
    lines += [
        "",
        "## Compute per slot (one torch thread)",
        "",
        "| payload | captures | vehicles | area pass ms | per-receiver fusions ms | ratio |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for c in compute:
        lines.append(
            f"| {c['kind']} | {c['captures']} | {c['vehicles']:g} | {c['area_ms']:.0f} | "
            f"{c['per_receiver_ms']:.0f} | {c['ratio']:.2f} |"
        )
    write_results(
        args.out,
        {
            "machine": info,
            "command": " ".join(["python", *sys.argv]),
            "accuracy": accuracy,
            "compute": compute,
            **meta,
        },
        lines,
    )


if __name__ == "__main__":
    run_benchmark(main)
