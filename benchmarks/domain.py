"""The reflectance shortcut and the real frames: the same weights on the same clouds with the
intensity column changed (the reflectance and real-LiDAR budgets of docs/benchmarks.md; issue #16).

Simulated: the test scenes of Table 1 (SCENES per scenario and sensor, FRAMES captures), each
vehicle a receiver on its own (fusion ``none``), its intensity as simulated, then replaced by a
constant (0.5; and 0.29, about real KITTI's median), by uniform random values in [0, 1], and
rescaled (x 0.2 and x 5, clipped to 1). Real: the KITTI HDL-64E frames of ``--real`` (the
KITTI training frames you have, outside the repository; licence CC BY-NC-SA — read, never
copied; skipped with a line saying so where absent) as recorded and with the same
replacements (constant 0.05 is our simulator's median). Geometry is untouched: what moves is
what the model reads from intensity alone.

Per variant: false positives per frame at score >= 0.5 (matching no ground-truth car at BEV IoU
0.5; ignore boxes and, on KITTI, detections outside the labelled camera view left out), recall
of the cars at score >= 0.5 (BEV IoU 0.5 and 0.7), AP@0.7 BEV; cooperative ground truth (on a
single car it is the cars any connected vehicle saw, as in Table 1's "none" row). Targets:
intensity replaced by a constant or random -> false positives within 25 %, recall within 2
points of the as-simulated row; real KITTI -> at most 2 false positives per frame at 0.5.
Writes benchmarks/results/domain.{md,json}. Run: ``python benchmarks/domain.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fcooper.cooperative import CooperativeDetector
from fcooper.geometry import points_in_boxes
from fcooper.lab.datasets import DataSpec, default_data_root, labelled_samples, scene_set
from fcooper.lab.evaluate import EvalFrame, eval_frames, operating_points, overall_ap
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    cell,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.lab.metrics import IOU_FUNCTIONS, match_frame
from fcooper.lab.report import percent
from fcooper.lab.samples import GroundTruth, Sample
from fcooper.model.weights import SHIPPED_WEIGHTS, display_path, load_detector

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
SCENES = 4  # per scenario and sensor, test split (the scenes of Table 1)
FRAMES = 2
MIN_POINTS = 5
MIN_SCORE = 0.5
SEED = 0  # the random intensities
REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "kitti" / "training"
DATA = default_data_root()
OUT = Path(__file__).parent / "results" / "domain"
# What lies under a false positive on the real frames: fewer points than this in its footprint
# (from its floor up to 3 m) is "nearly empty"; points reaching less than LOW_M above its floor
# are "low" (ground rising off the sensor's plane, kerbs, verges); anything else is "tall".
EMPTY_POINTS = 10
LOW_M = 0.5
# -------------------------------------------------------------------------------------------

Points = npt.NDArray[np.float32]
Change = Callable[[Points, np.random.Generator], Points]


def _constant(value: float) -> Change:
    return lambda p, _: np.column_stack([p[:, :3], np.full(len(p), value, np.float32)])


def _scaled(factor: float) -> Change:
    return lambda p, _: np.column_stack([p[:, :3], np.clip(p[:, 3] * factor, 0.0, 1.0)])


def _random(p: Points, rng: np.random.Generator) -> Points:
    return np.column_stack([p[:, :3], rng.uniform(0.0, 1.0, len(p)).astype(np.float32)])


SIMULATED: dict[str, Change | None] = {
    "as simulated": None,
    "constant 0.5": _constant(0.5),
    "constant 0.29": _constant(0.29),
    "random": _random,
    "x 0.2": _scaled(0.2),
    "x 5": _scaled(5.0),
}
RECORDED: dict[str, Change | None] = {
    "as recorded": None,
    "constant 0.05": _constant(0.05),
    "constant 0.5": _constant(0.5),
    "random": _random,
}
LOG = StepLog("domain")


def _changed(samples: list[Sample], change: Change | None) -> list[Sample]:
    """``samples`` with the receiver's intensity changed (seeded per run, in sample order)."""
    if change is None:
        return samples
    rng = np.random.default_rng(SEED)
    out = []
    for s in samples:
        points = change(s.receiver.points, rng).astype(np.float32)
        out.append(replace(s, receiver=replace(s.receiver, points=points)))
    return out


def _median_intensity(samples: list[Sample]) -> float:
    return float(np.median(np.concatenate([s.receiver.points[:, 3] for s in samples])))


def _measure(
    coop: CooperativeDetector, samples: list[Sample], variants: dict[str, Change | None], name: str
) -> tuple[list[dict[str, Any]], list[EvalFrame]]:
    """The rows of every variant, and the evaluated frames of the first (unchanged) one."""
    rows: list[dict[str, Any]] = []
    first: list[EvalFrame] = []
    for variant, change in variants.items():
        frames = eval_frames(
            coop, _changed(samples, change), "none", progress=LOG.counter(f"{name}: {variant}")
        )
        first = first or frames
        ap = overall_ap(frames)
        for lidar, op in operating_points(frames, "gt", MIN_SCORE).items():
            rows.append({
                "data": name,
                "variant": variant,
                "lidar": lidar,
                "frames": op.frames,
                "fp_per_frame": op.fp_per_frame,
                "cars": op.num_gt,
                "recall_05": op.recall[0.5],
                "recall_07": op.recall[0.7],
                "ap_07": ap.get(f"{lidar}/all", math.nan),
            })  # fmt: skip
    return rows, first


def _anatomy(samples: list[Sample], frames: list[EvalFrame]) -> dict[str, dict[str, float]]:
    """Per kind (see EMPTY_POINTS, LOW_M): the false positives at score >= MIN_SCORE (as
    counted in the rows), their median range from the sensor and median score."""
    found: dict[str, list[tuple[float, float]]] = {"nearly empty": [], "low": [], "tall": []}
    for sample, f in zip(samples, frames, strict=True):
        gt, ignore = f.truths["gt"]
        keep = f.scores >= MIN_SCORE
        excluded = None if f.excluded is None else f.excluded[keep]
        boxes, scores = f.boxes[keep], f.scores[keep]
        m = match_frame(boxes, scores, gt, 0.5, IOU_FUNCTIONS["bev"], ignore, excluded)
        false = m.order[~m.tp & ~m.ignored]  # match rows are score-sorted: back to boxes
        floors = boxes[false, 2] - boxes[false, 5] / 2
        columns = boxes[false].copy()  # each footprint from 0.3 m below its floor to 3 m above
        columns[:, 2], columns[:, 5] = floors + 1.35, 3.3
        inside = points_in_boxes(sample.receiver.points, columns)
        z = sample.receiver.points[:, 2]
        picked = zip(boxes[false], scores[false], floors, inside, strict=True)
        for box, score, floor, mask in picked:
            if mask.sum() < EMPTY_POINTS:
                kind = "nearly empty"
            elif z[mask].max() - floor < LOW_M:
                kind = "low"
            else:
                kind = "tall"
            found[kind].append((float(np.hypot(box[0], box[1])), float(score)))
    return {
        kind: {
            "fp": len(v),
            "range_m": float(np.median([r for r, _ in v])) if v else math.nan,
            "score": float(np.median([s for _, s in v])) if v else math.nan,
        }
        for kind, v in found.items()
    }


def _verdicts(rows: list[dict[str, Any]]) -> list[str]:
    """The budgets (docs/benchmarks.md#budgets) against the as-simulated rows."""
    out = []
    base = {
        r["lidar"]: r for r in rows if r["data"] == "simulated" and r["variant"] == "as simulated"
    }
    for r in rows:
        if r["data"] != "simulated" or r["variant"] not in ("constant 0.5", "random"):
            continue
        b = base[r["lidar"]]
        fp_change = r["fp_per_frame"] / b["fp_per_frame"] - 1 if b["fp_per_frame"] else math.inf
        recall_drop = 100 * (b["recall_07"] - r["recall_07"])
        ok = abs(fp_change) <= 0.25 and recall_drop <= 2.0
        out.append(
            f"- {r['lidar']}, intensity {r['variant']}: false positives {100 * fp_change:+.0f} %, "
            f"recall@0.7 {-recall_drop:+.1f} points — {'met' if ok else '**missed**'}"
        )
    for r in rows:
        if r["data"] == "real KITTI" and r["variant"] == "as recorded" and r["lidar"] == "all":
            ok = r["fp_per_frame"] <= 1.0
            out.append(
                f"- real KITTI, labelled camera view: {r['fp_per_frame']:.2f} false positives per "
                f"frame at score >= {MIN_SCORE} (budget <= 1) — {'met' if ok else '**missed**'}"
            )
    return out


def main() -> None:
    args = benchmark_options(
        __doc__, OUT, weights=WEIGHTS, scenes=SCENES, frames=FRAMES, data=DATA, real=REAL
    )
    loaded = load_detector(args.weights)
    coop = CooperativeDetector(loaded.detector, model_id=loaded.model_id)
    grid = loaded.detector.config.grid
    spec = DataSpec(args.data, args.scenes, args.frames)
    simulated = list(
        scene_set("test", spec, grid, MIN_POINTS, GroundTruth.COOPERATIVE,
                  progress=LOG.counter("simulate test scenes"))
    )  # fmt: skip
    rows, _ = _measure(coop, simulated, SIMULATED, "simulated")
    medians = {"simulated": _median_intensity(simulated)}
    where = "/".join(Path(args.real).parts[-3:])
    if Path(args.real).is_dir():
        real = labelled_samples(args.real, grid, MIN_POINTS)
        real_rows, real_frames = _measure(coop, real, RECORDED, "real KITTI")
        rows += real_rows
        anatomy = _anatomy(real, real_frames)
        medians["real KITTI"] = _median_intensity(real)
        real_note = f"Real: {len(real)} KITTI frames from `{where}` (labelled camera view only)."
    else:
        real_note = f"Real: no frames at `{where}` (absent here), so no real rows."
        anatomy = {}
    lines = [
        "# Reflectance and real LiDAR: the same weights, the intensity column changed",
        "",
        f"Machine: {machine_info()['cpu']}. Weights `{loaded.model_id}` "
        f"({display_path(args.weights)}). Simulated: test split, {args.scenes} scene(s) per "
        f"scenario and sensor, {args.frames} capture(s), every vehicle a receiver alone "
        f"(fusion none). {real_note} Median intensity: "
        + ", ".join(f"{k} {v:.2f}" for k, v in medians.items())
        + f". FP = detections at score >= {MIN_SCORE} matching no car at BEV IoU 0.5, per frame; "
        "recall = cars found at score >= 0.5; AP@0.7 rotated BEV, cooperative ground truth.",
        "",
        "| data | intensity | sensor | frames | FP / frame | cars | recall @0.5 | recall @0.7 | "
        "AP@0.7 |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['data']} | {r['variant']} | {r['lidar']} | {r['frames']} | "
            f"{r['fp_per_frame']:.2f} | {r['cars']} | {100 * r['recall_05']:.1f} | "
            f"{100 * r['recall_07']:.1f} | {percent(r['ap_07'])} |"
        )
    if anatomy:
        lines += [
            "",
            "## Real KITTI: what lies under the false positives (intensity as recorded)",
            "",
            f"Points of the frame in each false positive's footprint, from its floor up to 3 m: "
            f"nearly empty = fewer than {EMPTY_POINTS}; low = they reach less than {LOW_M} m "
            "above its floor (ground rising off the sensor's plane, kerbs, verges); tall = "
            "the rest (walls, vegetation, poles, objects KITTI does not label as cars).",
            "",
            "| under it | FP | median range (m) | median score |",
            "|---|---:|---:|---:|",
            *(
                f"| {kind} | {a['fp']} | {cell(a['range_m'], '.1f')} | {cell(a['score'], '.2f')} |"
                for kind, a in anatomy.items()
            ),
        ]
    lines += ["", "## Targets (docs/benchmarks.md#budgets)", "", *_verdicts(rows)]
    write_results(
        args.out, {"rows": rows, "median_intensity": medians, "fp_anatomy": anatomy}, lines
    )


if __name__ == "__main__":
    run_benchmark(main)
