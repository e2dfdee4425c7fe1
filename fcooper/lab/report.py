"""``fcooper evaluate``: run the protocol on a split and render it as markdown + JSON."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

from fcooper.cooperative import FUSION_MODES, CooperativeDetector
from fcooper.errors import ConfigError
from fcooper.lab.datasets import DataSpec, scene_set
from fcooper.lab.evaluate import (
    APRow,
    EvalFrame,
    compute_ap_table,
    detect_sample,
    localisation_errors,
)
from fcooper.lab.inspection import DEFAULT_MIN_POINTS
from fcooper.lab.machine import machine_info
from fcooper.lab.samples import GroundTruth
from fcooper.model.weights import display_path, load_detector

__all__ = ["EvalProgress", "EvalReport", "percent", "run_evaluation", "visibility"]

TRUTHS = (GroundTruth.OWN.value, GroundTruth.COOPERATIVE.value)

#: ``progress(stage, done, total)``: the stage is ``"simulate <split> scenes"`` (scenes ready of
#: the split's) and then ``"detect <mode> (i/n)"`` for the i-th of n fusion modes (receiver
#: samples detected of the split's).
EvalProgress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class EvalReport:
    """All AP rows of one evaluation plus the facts needed to reproduce it."""

    rows: dict[str, list[APRow]]  # fusion mode -> rows
    meta: dict[str, Any]
    frames: dict[str, list[EvalFrame]]  # fusion mode -> per-sample results (not serialised)
    localisation: dict[str, dict[str, dict[str, float]]]  # mode -> lidar -> localisation_errors

    @property
    def markdown(self) -> str:
        lines = [f"# Evaluation — {self.meta['split']} split", ""]
        lines += [
            f"Weights `{self.meta['weights']}` (sha256 `{self.meta['sha256'][:16]}`), "
            f"{self.meta['samples']} receiver samples, min_points {self.meta['min_points']}, "
            f"near < 20 m. Machine: {self.meta['machine']['cpu']}, "
            f"{self.meta['machine']['cores']} cores.",
            "",
            f"Command: `{self.meta['command']}`",
            "",
        ]
        for fusion, rows in self.rows.items():
            lines += [f"## fusion = {fusion}: AP@0.7, rotated BEV IoU (AP@0.7 3D in brackets)", ""]
            lines += _table(rows, 0.7)
            lines += ["", f"## fusion = {fusion}: AP@0.5, rotated BEV IoU (3D in brackets)", ""]
            lines += _table(rows, 0.5)
            lines.append("")
        lines += [
            "`own`: cars with ≥ min_points hits from the receiver itself; `coop`: from any "
            "connected vehicle (DESIGN.md §10). Share seen = own ground truth / coop ground truth.",
            "",
            "## Where AP@0.7 goes: localisation errors",
            "",
            "Detections matched to a cooperative ground-truth car at BEV IoU 0.5: median absolute "
            "error along / across the car's heading, of length, width (m) and yaw (deg); the "
            "share of them that also reach IoU 0.7, and that share if the centre, the size or "
            "the yaw were exact.",
            "",
            "| fusion | sensor | pairs | along | across | length | width | yaw | IoU ≥ 0.7 "
            "| exact centre | exact size | exact yaw |",
            "|---|---|" + "---:|" * 10,
        ]
        for fusion, by_lidar in self.localisation.items():
            for lidar, e in by_lidar.items():
                lines.append(
                    f"| {fusion} | {lidar} | {e['pairs']:.0f} | {e['along_m']:.2f} | "
                    f"{e['across_m']:.2f} | {e['length_m']:.2f} | {e['width_m']:.2f} | "
                    f"{e['yaw_deg']:.1f} | {e['iou70']:.0%} | {e['iou70_exact_centre']:.0%} | "
                    f"{e['iou70_exact_size']:.0%} | {e['iou70_exact_yaw']:.0%} |"
                )
        lines.append("")
        return "\n".join(lines)

    def write(self, out: Path) -> list[Path]:
        out.parent.mkdir(parents=True, exist_ok=True)
        md, js = out.with_suffix(".md"), out.with_suffix(".json")
        md.write_text(self.markdown)
        payload = {
            "meta": self.meta,
            "rows": {k: [_row_json(r) for r in v] for k, v in self.rows.items()},
            "localisation": self.localisation,
        }
        js.write_text(json.dumps(payload, indent=1) + "\n")
        return [md, js]


def _row_json(row: APRow) -> dict[str, Any]:
    d = asdict(row)
    d["ap"] = None if math.isnan(row.ap) else round(row.ap, 4)
    return d


def percent(ap: float) -> str:
    """An AP in [0, 1] as the tables print it: percent with one decimal, ``-`` for NaN."""
    return "-" if math.isnan(ap) else f"{100 * ap:.1f}"


def visibility(rows: Sequence[APRow]) -> dict[tuple[str, str], tuple[int, float]]:
    """Per (scenario, sensor), "all" included: the cooperative ground-truth cars summed over
    the receiver samples, and the share of them the receiver sees itself (own / cooperative;
    NaN without cooperative ground truth)."""
    gt = {
        (r.scenario, r.lidar, r.truth): r.num_gt
        for r in rows
        if r.range == "all" and r.iou == "bev" and r.threshold == 0.7
    }
    coop = GroundTruth.COOPERATIVE.value
    return {
        (scenario, lidar): (
            n,
            gt.get((scenario, lidar, GroundTruth.OWN.value), 0) / n if n else math.nan,
        )
        for (scenario, lidar, truth), n in gt.items()
        if truth == coop
    }


def _table(rows: Sequence[APRow], thr: float) -> list[str]:
    index = {(r.scenario, r.lidar, r.truth, r.range, r.iou): r for r in rows if r.threshold == thr}
    groups = sorted({(r.scenario, r.lidar) for r in rows}, key=lambda g: (g[0] == "all", g))
    head = (
        "| scenario | sensor | own near | own far | own all "
        "| coop near | coop far | coop all | share seen |"
    )
    out = [head, "|---|---|" + "---:|" * 7]
    seen = visibility(rows)
    for scenario, lidar in groups:
        cells = []
        for truth in TRUTHS:
            for rng in ("near", "far", "all"):
                bev = index.get((scenario, lidar, truth, rng, "bev"))
                d3 = index.get((scenario, lidar, truth, rng, "3d"))
                cells.append(f"{percent(bev.ap)} ({percent(d3.ap)})" if bev and d3 else "-")
        share = seen.get((scenario, lidar), (0, math.nan))[1]
        cells.append("-" if math.isnan(share) else f"{share:.0%}")
        out.append(f"| {scenario} | {lidar} | " + " | ".join(cells) + " |")
    return out


def run_evaluation(
    *,
    weights: Path,
    split: str,
    fusions: Sequence[str],
    scenes: int,
    frames: int,
    data_root: Path,
    min_points: int | None = None,
    progress: EvalProgress | None = None,
    command: str = "",
) -> EvalReport:
    """Load weights, simulate the split if needed, detect every receiver sample, compute APs.

    ``progress`` (see :data:`EvalProgress`) hears of every scene and every sample."""
    for mode in fusions:
        if mode not in FUSION_MODES:
            raise ConfigError(
                f"fusion mode {mode!r} is not available yet; choose from {FUSION_MODES}"
            )
    if split not in ("val", "test"):
        raise ConfigError(f"split must be val or test, got {split!r}")
    loaded = load_detector(weights)
    grid = loaded.detector.config.grid
    threshold = DEFAULT_MIN_POINTS if min_points is None else min_points
    spec = DataSpec(data_root, scenes, frames)
    on_scene = None if progress is None else partial(progress, f"simulate {split} scenes")
    own = scene_set(split, spec, grid, threshold, GroundTruth.OWN, progress=on_scene)
    coop = scene_set(split, spec, grid, threshold, GroundTruth.COOPERATIVE)
    model = CooperativeDetector(loaded.detector)
    rows: dict[str, list[APRow]] = {}
    frames_by_mode: dict[str, list[EvalFrame]] = {}
    for m, mode in enumerate(fusions):
        stage = f"detect {mode} ({m + 1}/{len(fusions)})"
        eval_frames = []
        for k in range(len(own)):
            a, b = own[k], coop[k]
            boxes, scores = detect_sample(model, a, mode)
            eval_frames.append(
                EvalFrame(
                    a.scenario,
                    a.lidar,
                    boxes,
                    scores,
                    {
                        GroundTruth.OWN.value: (a.gt_boxes, a.ignore_boxes),
                        GroundTruth.COOPERATIVE.value: (b.gt_boxes, b.ignore_boxes),
                    },
                )
            )
            if progress is not None:
                progress(stage, k + 1, len(own))
        rows[mode] = compute_ap_table(eval_frames, TRUTHS)
        frames_by_mode[mode] = eval_frames
    meta = {
        "split": split,
        "weights": display_path(weights),
        "sha256": loaded.sha256,
        "preset": loaded.detector.config.name,
        "scenes_per_pair": scenes,
        "frames": frames,
        "samples": len(own),
        "min_points": threshold,
        "scenes": own.describe(),
        "machine": machine_info(),
        "command": command,
    }
    localisation = {
        mode: localisation_errors(f, GroundTruth.COOPERATIVE.value)
        for mode, f in frames_by_mode.items()
    }
    return EvalReport(rows, meta, frames_by_mode, localisation)
