"""Table 1 of the paper on our simulated test split, and its Fig. 10 (per-frame AP gain CDF).

Runs ``none, vff, sff, raw, late`` with the shipped weights on the fixed test split, three
scenarios x VLP-16 and HDL-64E, AP@0.7 rotated BEV IoU against the cooperative ground truth
(docs/evaluation.md), near (< 20 m) and far; prints the paper's own numbers beside ours. Writes
benchmarks/results/table1.{md,json} and table1_cdf.png (``--out DIR``: into DIR instead), with one
progress line per step on stderr. Run: ``python benchmarks/table1.py``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from fcooper.lab.datasets import default_data_root
from fcooper.lab.evaluate import frame_ap
from fcooper.lab.machine import StepLog, benchmark_options, cell, run_benchmark, write_results
from fcooper.lab.report import percent, run_evaluation, visibility
from fcooper.model.weights import SHIPPED_WEIGHTS

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS  # the package's weights, wherever it is installed
SPLIT = "test"
SCENES = 4  # per scenario and sensor
FRAMES = 5
MODES = ("none", "vff", "sff", "raw", "late")
TRUTH = "cooperative"
DATA = default_data_root()  # $FCOOPER_DATA, else ~/.cache/fcooper/data
OUT = Path(__file__).parent / "results" / "table1"
# Paper Table 1 (AP %, near / far): baseline, VFF, SFF, Cooper (raw). Their scenes, not ours.
PAPER = {
    "multi-lane (KITTI)": ((63.22, 22.37), (77.46, 58.27), (50.00, 57.14), (77.46, 71.42)),
    "intersection (T&J)": ((78.37, 19.60), (80.21, 72.37), (73.68, 53.33), (80.21, 72.37)),
    "parking lot 1 (T&J)": ((58.33, 33.33), (66.67, 62.54), (66.67, 33.33), (66.67, 70.58)),
    "parking lot 2 (T&J)": ((66.67, 18.85), (72.25, 46.42), (72.25, 25.00), (75.50, 50.00)),
}
# -------------------------------------------------------------------------------------------


def main() -> None:
    args = benchmark_options(__doc__, OUT, weights=WEIGHTS, scenes=SCENES, frames=FRAMES, data=DATA)
    report = run_evaluation(
        weights=args.weights,
        split=SPLIT,
        fusions=MODES,
        scenes=args.scenes,
        frames=args.frames,
        data_root=args.data,
        progress=StepLog("table1"),
        command=" ".join(["python", "benchmarks/table1.py", *sys.argv[1:]]),
    )
    index = {
        (m, r.scenario, r.lidar, r.range): r
        for m, rows in report.rows.items()
        for r in rows
        if r.truth == TRUTH and r.iou == "bev" and r.threshold == 0.7
    }
    groups = sorted({(k[1], k[2]) for k in index}, key=lambda g: (g[0] == "all", g))
    meta = report.meta
    seen = visibility(report.rows["none"])
    lines = [
        "# Table 1 on the simulated test split",
        "",
        f"AP@0.7 (%), rotated BEV IoU, cooperative ground truth (cars with ≥ {meta['min_points']} "
        f"hits from any connected vehicle), near < 20 m / far. {meta['samples']} receiver "
        f"samples per mode; weights `{meta['weights']}` (sha256 `{meta['sha256'][:16]}`). "
        f"Machine: {meta['machine']['cpu']}, {meta['machine']['cores']} cores.",
        "",
        "The last two columns say how much the scenes hide: cooperative ground-truth cars over all "
        "receiver samples, and the share of them the receiver sees itself.",
        "",
        "| scenario | sensor | "
        + " | ".join(f"{m} near | {m} far" for m in MODES)
        + " | GT cars | seen by receiver |",
        "|---|---|" + "---:|" * (2 * len(MODES) + 2),
    ]
    for scenario, lidar in groups:
        cells = []
        for m in MODES:
            for rng in ("near", "far"):
                row = index.get((m, scenario, lidar, rng))
                cells.append(percent(row.ap) if row else "-")
        cars, share = seen.get((scenario, lidar), (0, math.nan))
        cells += [str(cars), cell(share, ".0%")]
        lines.append(f"| {scenario} | {lidar} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "The paper's Table 1 (AP %, their recorded scenes, VoxelNet trained on KITTI):",
        "",
        "| scenario | baseline near | far | VFF near | far | SFF near | far | Cooper near | far |",
        "|---|" + "---:|" * 8,
    ]
    for name, values in PAPER.items():
        lines.append(f"| {name} | " + " | ".join(f"{a:.1f} | {b:.1f}" for a, b in values) + " |")

    # Fig. 10: CDF of the per-frame AP improvement of each fusion mode over the single vehicle.
    base = np.array([frame_ap(f, TRUTH) for f in report.frames["none"]])
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    gains = {}
    for m in MODES[1:]:
        ap = np.array([frame_ap(f, TRUTH) for f in report.frames[m]])
        ok = ~np.isnan(ap) & ~np.isnan(base)
        gain = np.sort(100 * (ap[ok] - base[ok]))
        gains[m] = {"median": float(np.median(gain)), "share_improved": float((gain > 0).mean())}
        ax.step(gain, np.arange(1, len(gain) + 1) / len(gain), where="post", label=m)
    ax.set_xlabel("per-frame AP@0.7 gain over single vehicle (points)")
    ax.set_ylabel("CDF over receiver frames")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Fig. 10 analogue: per-frame AP improvement")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out.with_name(f"{args.out.name}_cdf.png"), bbox_inches="tight")
    lines += [
        "",
        f"Per-frame AP@0.7 gain over the single vehicle (`{args.out.name}_cdf.png`):",
        "",
        "| mode | median gain (points) | frames improved |",
        "|---|---:|---:|",
    ]
    lines += [f"| {m} | {g['median']:.1f} | {g['share_improved']:.0%} |" for m, g in gains.items()]
    payload = {
        "meta": meta,
        "ap": {f"{k[0]}/{k[1]}/{k[2]}/{k[3]}": v.ap for k, v in index.items()},
        "per_frame_gain": gains,
        "visibility": {
            f"{k[0]}/{k[1]}": {"gt_cars": c, "seen_by_receiver": v} for k, (c, v) in seen.items()
        },
    }
    write_results(args.out, payload, lines)


if __name__ == "__main__":
    run_benchmark(main)
