"""The cars a detector misses, on scenes it trained on, on a family it never saw and on real
frames (issue #26): recall beside false positives, never one without the other.

Every vehicle is a receiver on its own (fusion ``none``: the single vehicle, the detector
itself), judged against its own ground truth (cars with >= 5 of its own hits). Sets:

- **test split**: the paper's three scenarios, test seeds (SCENES per scenario and sensor);
- **residential**: the residential street's test seeds (parked rows in front of walls and
  hedges; a scenario the recipe may train on);
- **corridor**: the corridor, never in any training set (2-3 lanes each way, parking lanes,
  other seeds: the last test seeds), with the LiDAR at 1.73 m (KITTI's) and at each of
  MOUNTS (m): the **validation family**; at each of MOUNTS also *levelled*, each cloud moved
  to the detector's convention by the ground plane fitted in it (fcooper.mounting, what
  ``vehicle-client --mounting auto`` does); and the 1.73 m corridor as rigs pitched and raised
  by TILTS (``deg:m``) would record it, as recorded and levelled;
- **real KITTI**: the 14 labelled HDL-64E frames of ``--real`` (the KITTI training frames you
  have, outside the repository; licence CC BY-NC-SA: read, never copied; skipped with a line
  saying so where absent), the labelled camera view only; and the same levelled.

Per set and weights: AP@0.7 and AP@0.5 (rotated BEV, near < 20 m and all), false positives per
frame at score >= 0.5 (matching no car at BEV IoU 0.5; ignore boxes and, on KITTI, detections
outside the labelled view left out), recall at score >= 0.5 (IoU 0.5 and 0.7), and *self
boxes*: detections at score >= 0.5 on the receiver's own footprint before the edge drops them
(fcooper.footprint; what the detector itself does), per frame. On the simulated sets, recall by
parked or moving, bumper gap, range and height (fcooper.lab.recall); on KITTI, the detections
outside the labelled view per frame.

Writes benchmarks/results/recall.{md,json}. Run: ``python benchmarks/recall.py`` (a few minutes;
``--weights A.pt,B.pt`` compares weights files on the same samples).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fcooper.cooperative import CooperativeDetector
from fcooper.edge import FusionSettings
from fcooper.footprint import DEFAULT_FOOTPRINT, on_footprint
from fcooper.frames import Frame, open_frames
from fcooper.geometry import invert
from fcooper.lab.datasets import DataSpec, SceneSet, default_data_root, labelled_samples, scene_set
from fcooper.lab.evaluate import (
    EvalFrame,
    compute_ap_table,
    detect_sample,
    excluded_detections,
    operating_points,
)
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    cell,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.lab.recall import CarRecord, car_records, parked_ids, recall_table
from fcooper.lab.samples import GroundTruth, Sample
from fcooper.model.weights import SHIPPED_WEIGHTS, display_path, load_detector
from fcooper.mounting import SENSOR_HEIGHT_M, Mounting, auto_level, levelling, move_frame
from fcooper.sim import SimConfig, simulate, split_seeds

# --- configuration -------------------------------------------------------------------------
WEIGHTS = str(SHIPPED_WEIGHTS)  # comma-separated weights files
SCENES = 2  # per scenario and sensor
FRAMES = 2
MOUNTS = "1.95"  # other LiDAR heights of the corridor family (m), comma-separated
TILTS = "4:0.4,-4:-0.4"  # rigs pitched (deg, nose down) and raised (m): the corridor re-mounted
MIN_POINTS = 5
MIN_SCORE = 0.5
REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "kitti" / "training"
DATA = default_data_root()
OUT = Path(__file__).parent / "results" / "recall"
# -------------------------------------------------------------------------------------------

LOG = StepLog("recall")
TRUTH = "gt"


def _remounted(pitch_deg: float, raise_m: float, level: bool) -> Callable[[Frame], Frame]:
    """The level cloud as a rig pitched ``pitch_deg`` and raised ``raise_m`` records it; with
    ``level``, then levelled by the ground fitted in it (what the vehicle does)."""
    rig = invert(levelling(Mounting(SENSOR_HEIGHT_M + raise_m, math.radians(pitch_deg))))

    def transform(frame: Frame) -> Frame:
        seen = move_frame(frame, rig)
        return auto_level(seen) if level else seen

    return transform


def _corridor(
    data: Path,
    scenes: int,
    frames: int,
    mount: float | None,
    grid: Any,
    transform: Callable[[Frame], Frame] | None = None,
) -> SceneSet:
    """The corridor family: scenes from the end of the test seeds, 3 connected cars, the
    LiDAR ``mount`` m above the ground (None: 1.73 m), each cloud through ``transform``
    (None: as simulated)."""
    seeds = split_seeds("test")
    sources = []
    for j in range(scenes):
        for k, lidar in enumerate(("vlp16", "hdl64")):
            seed = seeds[-1 - (2 * j + k)]
            config = SimConfig("corridor", 3, frames, lidar, seed, mount_height_m=mount)
            target = DataSpec(data, 0).directory("family", config)
            if not (target / "scene.json").exists():
                LOG(f"simulate {target.name}")
                simulate(config, target, overwrite=True)
            sources.append(open_frames(target))
            sources[-1].frame_transform = transform
    return SceneSet(sources, grid, MIN_POINTS, GroundTruth.OWN)


def _measure(
    coop: CooperativeDetector, samples: Sequence[Sample], parked: dict[str, set[str] | None]
) -> tuple[list[EvalFrame], list[CarRecord], int, int]:
    """Evaluated frames (the footprint rule applied), the car records, the self boxes at score
    >= MIN_SCORE and the detections outside the labelled view at that score."""
    frames, records, own, outside = [], [], 0, 0
    for k, sample in enumerate(samples):
        boxes, scores = detect_sample(coop, sample)
        mine = on_footprint(boxes, DEFAULT_FOOTPRINT) if len(boxes) else np.zeros(0, bool)
        own += int((mine & (scores >= MIN_SCORE)).sum())
        boxes, scores = boxes[~mine], scores[~mine]
        excluded = excluded_detections(sample, boxes)
        if excluded is not None:
            outside += int((excluded & (scores >= MIN_SCORE)).sum())
        truths = {TRUTH: (sample.gt_boxes, sample.ignore_boxes)}
        frames.append(EvalFrame(sample.scenario, sample.lidar, boxes, scores, truths, excluded))
        records += car_records(sample, boxes, scores, parked.get(sample.scene), MIN_SCORE)
        LOG.counter(f"detect {sample.scenario}")(k + 1, len(samples))
    return frames, records, own, outside


def _ap(frames: list[EvalFrame], threshold: float, rng: str) -> dict[str, float]:
    """Per sensor, AP (rotated BEV) at IoU ``threshold`` over range ``rng``."""
    rows = compute_ap_table(frames, [TRUTH])
    return {
        r.lidar: r.ap
        for r in rows
        if r.scenario == "all" and r.iou == "bev" and r.threshold == threshold and r.range == rng
    }


def _pair(aps: dict[str, float]) -> str:
    """``VLP-16 / HDL-64E`` AP in %, ``-`` for a sensor without frames."""
    return " / ".join(cell(100 * aps.get(lidar, math.nan), ".1f") for lidar in ("vlp16", "hdl64"))


def _summary(
    name: str, weights: str, frames: list[EvalFrame], records: list[CarRecord], own: int,
    outside: int,
) -> dict[str, Any]:  # fmt: skip
    op = operating_points(frames, TRUTH, MIN_SCORE)["all"]
    return {
        "set": name,
        "weights": weights,
        "frames": op.frames,
        "cars": op.num_gt,
        "ap07_near": _ap(frames, 0.7, "near"),
        "ap07_all": _ap(frames, 0.7, "all"),
        "ap05_near": _ap(frames, 0.5, "near"),
        "ap05_all": _ap(frames, 0.5, "all"),
        "fp_per_frame": op.fp_per_frame,
        "recall_05": op.recall[0.5],
        "recall_07": op.recall[0.7],
        "self_per_frame": own / op.frames if op.frames else math.nan,
        "outside_per_frame": outside / op.frames if op.frames else math.nan,
        "breakdown": [
            {
                "grouping": r.grouping,
                "bin": r.bin,
                "cars": r.cars,
                "recall_05": r.recall[0.5],
                "recall_07": r.recall[0.7],
            }
            for r in recall_table(records)
        ],
    }


def _parked(samples: SceneSet) -> dict[str, set[str] | None]:
    return {source.scene.name: parked_ids(source) for source in samples.sources}


def main() -> None:
    args = benchmark_options(
        __doc__, OUT, weights=WEIGHTS, scenes=SCENES, frames=FRAMES, mounts=MOUNTS, tilts=TILTS,
        data=DATA, real=REAL,
    )  # fmt: skip
    paths = [Path(w.strip()) for w in str(args.weights).split(",") if w.strip()]
    loaded = [load_detector(p) for p in paths]
    grid = loaded[0].detector.config.grid
    sets: dict[str, SceneSet | list[Sample]] = {}
    for name, scenarios in (
        ("test split", ("multi-lane", "intersection", "parking-lot")),
        ("residential", ("residential",)),
    ):
        spec = DataSpec(args.data, args.scenes, args.frames, scenarios=scenarios)
        sets[name] = scene_set(
            "test", spec, grid, MIN_POINTS, GroundTruth.OWN, progress=LOG.counter(f"sim {name}")
        )
    for mount in (None, *(float(m) for m in str(args.mounts).split(",") if m.strip())):
        label = f"corridor {1.73 if mount is None else mount:g} m"
        sets[label] = _corridor(args.data, args.scenes, args.frames, mount, grid)
        if mount is not None:  # the vehicle levels its cloud (fcooper.mounting, --mounting auto)
            sets[f"{label}, levelled"] = _corridor(
                args.data, args.scenes, args.frames, mount, grid, auto_level
            )
    for tilt in (t for t in str(args.tilts).split(",") if t.strip()):
        pitch, raise_m = (float(v) for v in tilt.split(":"))
        for level in (False, True):
            label = f"corridor pitched {pitch:g} deg, raised {raise_m:g} m" + (
                ", levelled" if level else ""
            )
            sets[label] = _corridor(
                args.data, args.scenes, args.frames, None, grid, _remounted(pitch, raise_m, level)
            )
    real = Path(args.real)
    if real.is_dir():
        sets["real KITTI"] = labelled_samples(real, grid, MIN_POINTS)
        sets["real KITTI, levelled"] = labelled_samples(real, grid, MIN_POINTS, "auto")
        real_note = f"Real: {len(sets['real KITTI'])} KITTI frames (labelled camera view only)."
    else:
        real_note = f"Real: no frames at `{'/'.join(real.parts[-3:])}` (absent here)."
    rows = []
    for path, weights in zip(paths, loaded, strict=True):
        coop = CooperativeDetector(
            weights.detector, FusionSettings(own_footprint=None), model_id=weights.model_id
        )
        for name, samples in sets.items():
            parked = _parked(samples) if isinstance(samples, SceneSet) else {}
            samples = list(samples)
            result = _measure(coop, samples, parked)
            rows.append(_summary(name, display_path(path), *result))
    write_results(args.out, {"rows": rows}, _markdown(rows, paths, args, real_note))


def _markdown(rows: list[dict[str, Any]], paths: list[Path], args: Any, note: str) -> list[str]:
    lines = [
        "# Recall beside false positives: trained scenes, a family never trained on, real frames",
        "",
        f"Machine: {machine_info()['cpu']}. Weights: "
        + ", ".join(f"`{display_path(p)}`" for p in paths)
        + f". Simulated: {args.scenes} scene(s) per scenario and sensor (VLP-16 and HDL-64E), "
        f"{args.frames} capture(s), every vehicle a receiver alone (fusion none), own ground "
        f"truth (>= {MIN_POINTS} hits). {note} FP = detections at score >= {MIN_SCORE} matching "
        "no car at BEV IoU 0.5, per frame; recall = cars found at score >= 0.5 (IoU 0.5 / 0.7); "
        "self = detections on the receiver's own footprint before the edge drops them, per "
        "frame; AP rotated BEV, near < 20 m, VLP-16 / HDL-64E.",
        "",
        "| set | weights | frames | cars | AP@0.7 near | AP@0.7 all | AP@0.5 near | AP@0.5 all "
        "| FP / frame | recall @0.5 | recall @0.7 | self / frame |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['set']} | {r['weights']} | {r['frames']} | {r['cars']} | "
            + " | ".join(_pair(r[k]) for k in ("ap07_near", "ap07_all", "ap05_near", "ap05_all"))
            + f" | {r['fp_per_frame']:.2f} | {cell(100 * r['recall_05'], '.1f')} | "
            f"{cell(100 * r['recall_07'], '.1f')} | {r['self_per_frame']:.2f} |"
        )
    real = [r for r in rows if r["set"].startswith("real KITTI")]
    if real:
        lines += ["", "Real KITTI, detections at score >= 0.5 outside the labelled view per "
                  "frame: " + ", ".join(f"{r['set']}, {r['weights']} {r['outside_per_frame']:.1f}"
                                        for r in real) + "."]  # fmt: skip
    lines += ["", "## Recall by what the car is (recall@0.5 in %, cars in brackets)"]
    for name in dict.fromkeys(r["set"] for r in rows):
        mine = [r for r in rows if r["set"] == name]
        lines += ["", f"### {name}", "", "| grouping | bin | " + " | ".join(
            r["weights"] for r in mine) + " |", "|---|---|" + "---:|" * len(mine)]  # fmt: skip
        cells: dict[tuple[str, str], list[str]] = {}
        for k, r in enumerate(mine):
            for b in r["breakdown"]:
                row = cells.setdefault((b["grouping"], b["bin"]), ["-"] * len(mine))
                row[k] = f"{100 * b['recall_05']:.0f} ({b['cars']})"
        lines += [f"| {g} | {b} | " + " | ".join(c) + " |" for (g, b), c in cells.items()]
    return lines


if __name__ == "__main__":
    run_benchmark(main)
