"""``fcooper evaluate``: run the protocol on a simulated split (:func:`run_evaluation`) or on
labelled frame directories in any readable layout (:func:`run_frames_evaluation`: ours, KITTI,
OPV2V, DAIR-V2X) and render it as markdown + JSON."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from fcooper.area import Area
from fcooper.cooperative import FUSION_MODES, CooperativeDetector
from fcooper.errors import ConfigError
from fcooper.frames import FrameSource, open_frames
from fcooper.lab.datasets import DataSpec, SceneSet, scene_set
from fcooper.lab.evaluate import (
    APRow,
    EvalFrame,
    OperatingPoint,
    compute_ap_table,
    detect_sample,
    excluded_detections,
    localisation_errors,
    operating_points,
)
from fcooper.lab.inspection import DEFAULT_MIN_POINTS
from fcooper.lab.machine import cell, machine_info
from fcooper.lab.samples import GroundTruth
from fcooper.model.weights import display_path, load_detector
from fcooper.mounting import leveller

__all__ = [
    "EvalProgress",
    "EvalReport",
    "percent",
    "run_evaluation",
    "run_frames_evaluation",
    "visibility",
]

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
    # mode -> lidar -> detections at score >= 0.5 against the cooperative truth
    operating: dict[str, dict[str, OperatingPoint]] = field(default_factory=dict)

    @property
    def markdown(self) -> str:
        title = self.meta.get("title") or f"{self.meta['split']} split"
        lines = [f"# Evaluation — {title}", ""]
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
            "connected vehicle (docs/evaluation.md). Share seen = own ground truth / coop ground "
            "truth.",
            "",
        ]
        if self.meta.get("evaluated_region"):
            lines += [f"Evaluated region: {self.meta['evaluated_region']}", ""]
        lines += _operating_table(self.operating)
        lines += [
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
            "operating_points": {
                mode: {lidar: _operating_json(p) for lidar, p in by_lidar.items()}
                for mode, by_lidar in self.operating.items()
            },
        }
        js.write_text(json.dumps(payload, indent=1) + "\n")
        return [md, js]


def _row_json(row: APRow) -> dict[str, Any]:
    d = asdict(row)
    d["ap"] = None if math.isnan(row.ap) else round(row.ap, 4)
    return d


def _operating_json(p: OperatingPoint) -> dict[str, Any]:
    return {
        "min_score": p.min_score,
        "frames": p.frames,
        "false_positives": p.false_positives,
        "fp_per_frame": None if math.isnan(p.fp_per_frame) else round(p.fp_per_frame, 3),
        "num_gt": p.num_gt,
        "recall": {str(k): None if math.isnan(v) else round(v, 4) for k, v in p.recall.items()},
    }


def _operating_table(operating: dict[str, dict[str, OperatingPoint]]) -> list[str]:
    if not operating:
        return []
    lines = [
        "## False positives per frame at score ≥ 0.5",
        "",
        "Detections at score ≥ 0.5 matching no cooperative ground-truth car at BEV IoU 0.5, "
        "ignore boxes and detections outside the evaluated region left out, per receiver "
        "sample; recall: share of the ground-truth cars found at score ≥ 0.5.",
        "",
        "| fusion | sensor | samples | FP / frame | FP | cars | recall @0.5 | recall @0.7 |",
        "|---|---|" + "---:|" * 6,
    ]
    for mode, by_lidar in operating.items():
        for lidar, p in by_lidar.items():
            r5, r7 = p.recall[0.5], p.recall[0.7]
            lines.append(
                f"| {mode} | {lidar} | {p.frames} | {p.fp_per_frame:.2f} | {p.false_positives} "
                f"| {p.num_gt} | {percent(r5)} | {percent(r7)} |"
            )
    lines.append("")
    return lines


def percent(ap: float) -> str:
    """An AP in [0, 1] as the tables print it: percent with one decimal, ``-`` for NaN."""
    return cell(100 * ap, ".1f")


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
        cells.append(cell(share, ".0%"))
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
    area: Area | None = None,
    precision: str = "fp32",
) -> EvalReport:
    """Load weights, simulate the split if needed, detect every receiver sample, compute APs.

    ``progress`` (see :data:`EvalProgress`) hears of every scene and every sample; ``area``:
    each receiver answered by an area pass (:class:`fcooper.cooperative.CooperativeDetector`)."""
    _check_fusions(fusions)
    if split not in ("val", "test"):
        raise ConfigError(f"split must be val or test, got {split!r}")
    loaded = load_detector(weights, precision=precision)
    grid = loaded.detector.config.grid
    threshold = DEFAULT_MIN_POINTS if min_points is None else min_points
    spec = DataSpec(data_root, scenes, frames)
    on_scene = None if progress is None else partial(progress, f"simulate {split} scenes")
    own = scene_set(split, spec, grid, threshold, GroundTruth.OWN, progress=on_scene)
    coop = scene_set(split, spec, grid, threshold, GroundTruth.COOPERATIVE)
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
    if area is not None:
        meta["area"] = asdict(area)
    coop_detector = CooperativeDetector(loaded.detector, area=area)
    return _evaluate(coop_detector, own, coop, fusions, meta, progress)


def _check_fusions(fusions: Sequence[str]) -> None:
    for mode in fusions:
        if mode not in FUSION_MODES:
            raise ConfigError(
                f"fusion mode {mode!r} is not available yet; choose from {FUSION_MODES}"
            )


def _evaluate(
    model: CooperativeDetector,
    own: SceneSet,
    coop: SceneSet,
    fusions: Sequence[str],
    meta: dict[str, Any],
    progress: EvalProgress | None,
) -> EvalReport:
    """Detect every receiver sample of ``own`` (``coop``: the same samples under the
    cooperative rule) under each mode and compute the protocol's tables."""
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
                    excluded_detections(a, boxes),
                )
            )
            if progress is not None:
                progress(stage, k + 1, len(own))
        rows[mode] = compute_ap_table(eval_frames, TRUTHS)
        frames_by_mode[mode] = eval_frames
    localisation = {
        mode: localisation_errors(f, GroundTruth.COOPERATIVE.value)
        for mode, f in frames_by_mode.items()
    }
    operating = {
        mode: operating_points(f, GroundTruth.COOPERATIVE.value)
        for mode, f in frames_by_mode.items()
    }
    return EvalReport(rows, meta, frames_by_mode, localisation, operating)


def _region_text(source: FrameSource) -> str:
    """How ``source``'s labels restrict evaluation, in words, for the report."""
    first = next((i for i in source.indices() if source.has_labels(i)), None)
    if first is None or source.view(first) is None:
        return f"{source.scene.name} ({type(source).__name__}): the detector's whole range"
    return (
        f"{source.scene.name} ({type(source).__name__}): the labelled camera's view only, "
        "DontCare regions ignored"
    )


def run_frames_evaluation(
    *,
    weights: Path,
    directories: Sequence[Path],
    fusions: Sequence[str],
    min_points: int | None = None,
    progress: EvalProgress | None = None,
    command: str = "",
    mounting: str = "off",
    precision: str = "fp32",
) -> EvalReport:
    """The protocol on labelled frame directories (any layout :func:`fcooper.frames.open_frames`
    reads): every labelled capture, every vehicle of it a receiver, the rest its neighbours.
    ``mounting`` levels every cloud first (:func:`fcooper.mounting.leveller`: ``off``,
    ``auto`` or a calibration), as a vehicle does before it voxelises.

    Groups: scenario ``recorded`` (or the scene's own) x the directory's sensor name. Where a
    layout labels only a camera's view (KITTI, DAIR-V2X), detections are judged inside it only.

    Raises: :class:`~fcooper.errors.ConfigError` when no directory has a labelled capture;
    :class:`~fcooper.errors.FrameError` for an unreadable directory or file.
    """
    _check_fusions(fusions)
    if not directories:
        raise ConfigError("frames: give at least one frame directory")
    transform = leveller(mounting)
    sources = [open_frames(d) for d in directories]
    for source in sources:
        source.frame_transform = transform
    loaded = load_detector(weights, precision=precision)
    grid = loaded.detector.config.grid
    threshold = DEFAULT_MIN_POINTS if min_points is None else min_points
    own = SceneSet(sources, grid, threshold, GroundTruth.OWN, labelled_only=True)
    coop = SceneSet(sources, grid, threshold, GroundTruth.COOPERATIVE, labelled_only=True)
    if not len(own):
        names = ", ".join(str(d) for d in directories)
        raise ConfigError(f"frames: no labelled capture in {names} (nothing to evaluate against)")
    regions = sorted({_region_text(s) for s in sources})
    meta = {
        "split": "frames",
        "title": "frame directories " + ", ".join(f"`{display_path(d)}`" for d in directories),
        "directories": [display_path(d) for d in directories],
        "weights": display_path(weights),
        "sha256": loaded.sha256,
        "preset": loaded.detector.config.name,
        "samples": len(own),
        "min_points": threshold,
        "scenes": own.describe(),
        "evaluated_region": "; ".join(regions),
        "mounting": mounting,
        "machine": machine_info(),
        "command": command,
    }
    return _evaluate(CooperativeDetector(loaded.detector), own, coop, fusions, meta, progress)
