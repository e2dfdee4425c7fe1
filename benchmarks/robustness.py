"""Robustness of VFF, SFF and late fusion to GPS/IMU drift and to capture-time skew (paper §4.6).

Drift: the test scenes are re-simulated with Gaussian pose noise on every vehicle, receiver
included (the believed poses change, the points and the truth do not), and fusion aligns
neighbours with the noisy poses. The paper's own test (§4.6) moves one car's GPS reading by a
fixed 0.1 m; the "sender offset" rows do that: every neighbour's believed pose is moved by
exactly the given distance (random direction) and yaw (random sign), the receiver's is exact.
Skew: scenes are simulated at 20 Hz with moving traffic and each receiver capture is fused with its
neighbours' captures 0 / 50 / 100 / 200 ms earlier, as a late upload would arrive at the edge.
AP@0.7 (and AP@0.5 for the all-range summary) rotated BEV IoU, cooperative ground truth.
Writes benchmarks/results/robustness.{md,json} and robustness.png (``--out DIR``: into DIR instead),
with one progress line per step on stderr.
Run: ``python benchmarks/robustness.py`` (``--quick``: the ends of each sweep only, a smoke run).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from fcooper.cooperative import CooperativeDetector, FusionSettings
from fcooper.errors import ConfigError
from fcooper.lab.datasets import DataSpec, default_data_root, scene_set
from fcooper.lab.evaluate import eval_frames, overall_ap
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.lab.report import percent
from fcooper.lab.samples import GroundTruth, Sample, make_samples
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.voxel import VoxelGrid

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS  # the package's weights, wherever it is installed
SCENES = 4  # per scenario and sensor, test split (the scenes of Table 1)
FRAMES = 2  # the first captures only, to keep the sweep short
MIN_POINTS = 5
MODES = ("vff", "sff", "late")
DRIFT = (
    (0.0, 0.0),
    (0.1, 0.0),
    (0.2, 0.0),
    (0.5, 0.0),
    (1.0, 0.0),
    (0.0, 0.5),
    (0.0, 1.0),
    (0.0, 2.0),
    (0.1, 0.5),
)  # (metres, degrees)
SENDER_OFFSET = ((0.1, 0.0), (0.0, 0.5), (0.1, 0.5))  # (metres, degrees), the paper's test
WIDE_TOL = 0.25  # VFF boundary tolerance (m) tried against drift, beside the default
WIDE_TOL_ROWS = ((0.0, 0.0), (0.1, 0.0), (0.0, 0.5), (0.1, 0.5))
SKEW_HZ = 20.0
SKEW_STEPS = (0, 1, 2, 4)  # x 50 ms
# --quick (the test suite's smoke run): the ends of each sweep only
QUICK_DRIFT = ((0.0, 0.0), (0.1, 0.5))
QUICK_SENDER_OFFSET = ((0.1, 0.0),)
QUICK_SKEW_STEPS = (0, 4)
DATA = default_data_root()  # $FCOOPER_DATA, else ~/.cache/fcooper/data
OUT = Path(__file__).parent / "results" / "robustness"
# -------------------------------------------------------------------------------------------


APs = tuple[dict[str, float], dict[str, float]]  # AP@0.7, AP@0.5 keyed "<lidar>/<range>"


LOG = StepLog("robustness")


def _ap(coop: CooperativeDetector, samples: list[Sample], mode: str, setting: str) -> APs:
    frames = eval_frames(coop, samples, mode, progress=LOG.counter(f"{setting}: {mode}"))
    return overall_ap(frames), overall_ap(frames, threshold=0.5)


def _scenes(spec: DataSpec, grid: VoxelGrid, setting: str) -> list[Sample]:
    """The test samples of ``spec`` (simulating missing scenes first)."""
    stage = f"{setting}: simulate test scenes"
    base = scene_set(
        "test", spec, grid, MIN_POINTS, GroundTruth.COOPERATIVE, progress=LOG.counter(stage)
    )
    return list(base)


def _summary(setting: str, by_mode: dict[str, APs]) -> str:
    """One progress line: the setting's AP@0.7 (all ranges) per mode and sensor."""
    cells = [
        f"{m} {li} {percent(ap[0].get(f'{li}/all', math.nan))}"
        for m, ap in by_mode.items()
        for li in ("vlp16", "hdl64")
    ]
    return f"{setting} done: AP@0.7 " + ", ".join(cells)


def _crossover(results: dict[str, dict[str, APs]], single: APs, lidar: str) -> str:
    """The drift settings at which every mode still beats the single vehicle (AP@0.7, all)."""
    floor = single[0].get(f"{lidar}/all", math.nan)
    keep = [
        k.removeprefix("drift ")
        for k, by in results.items()
        if k.startswith("drift")
        and all(ap[0].get(f"{lidar}/all", math.nan) > floor for ap in by.values())
    ]
    return ", ".join(keep) or "none"


def _offset_senders(samples: list[Sample], metres: float, degrees: float) -> list[Sample]:
    """``samples`` with every neighbour's believed pose moved by exactly ``metres`` in a random
    horizontal direction and turned by ``degrees`` with a random sign (seeded)."""
    rng = np.random.default_rng(0)
    out = []
    for s in samples:
        moved = []
        for frame in s.neighbours:
            heading = rng.uniform(0.0, 2.0 * np.pi)
            pose = frame.pose.copy()
            pose[:2] += metres * np.array([np.cos(heading), np.sin(heading)])
            pose[5] += np.radians(degrees) * rng.choice([-1.0, 1.0])
            moved.append(replace(frame, pose=pose))
        out.append(replace(s, neighbours=tuple(moved)))
    return out


def _skewed(spec: DataSpec, steps: int, first: int, grid: VoxelGrid, setting: str) -> list[Sample]:
    """Receiver captures from index ``first`` on, each with its neighbours' captures ``steps``
    earlier (at SKEW_HZ)."""
    stage = f"{setting}: simulate test scenes"
    base = scene_set(
        "test", spec, grid, MIN_POINTS, GroundTruth.COOPERATIVE, progress=LOG.counter(stage)
    )
    out = []
    for source in base.sources:
        for k in source.indices()[first:]:
            now, before = source.frames_at(k), source.frames_at(k - steps)
            scene = source.scene
            for s in make_samples(
                now,
                source.labels(k) or [],
                grid,
                MIN_POINTS,
                GroundTruth.COOPERATIVE,
                scene=scene.name,
                scenario=scene.scenario or "",
                lidar=scene.lidar,
            ):
                earlier = tuple(before[n.vehicle_id] for n in s.neighbours)
                out.append(replace(s, neighbours=earlier))
    return out


def main() -> None:
    args = benchmark_options(
        __doc__,
        OUT,
        weights=WEIGHTS,
        scenes=SCENES,
        frames=FRAMES,
        data=DATA,
        modes=",".join(MODES),
        quick=False,
    )
    drift = QUICK_DRIFT if args.quick else DRIFT
    sender_offset = QUICK_SENDER_OFFSET if args.quick else SENDER_OFFSET
    skew_steps = QUICK_SKEW_STEPS if args.quick else SKEW_STEPS
    modes = tuple(args.modes.split(","))
    if "vff" not in modes or not set(modes) <= set(MODES):
        raise ConfigError(f"--modes must include vff and be among {', '.join(MODES)}")
    loaded = load_detector(args.weights)
    grid = loaded.detector.config.grid
    results: dict[str, dict[str, APs]] = {}
    wide: dict[str, APs] = {}  # VFF with WIDE_TOL, by drift setting
    coop = CooperativeDetector(loaded.detector)
    wide_coop = CooperativeDetector(loaded.detector, FusionSettings(tol=WIDE_TOL))
    single: APs = ({}, {})
    exact: list[Sample] = []  # the drift-free samples
    for metres, degrees in drift:
        spec = DataSpec(
            args.data, args.scenes, args.frames, pose_noise_m=metres, pose_noise_deg=degrees
        )
        key = f"drift {metres:g} m {degrees:g} deg"
        samples = _scenes(spec, grid, key)
        results[key] = {m: _ap(coop, samples, m, key) for m in modes}
        if (metres, degrees) == (0.0, 0.0):
            single = _ap(coop, samples, "none", key)  # the floor fusion must stay above
            exact = samples
        if (metres, degrees) in WIDE_TOL_ROWS:
            wide[key] = _ap(wide_coop, samples, "vff", f"{key}, wide tolerance")
        LOG(_summary(key, results[key]))
    for metres, degrees in sender_offset:
        moved = _offset_senders(exact, metres, degrees)
        key = f"sender offset {metres:g} m {degrees:g} deg"
        results[key] = {m: _ap(coop, moved, m, key) for m in modes}
        LOG(_summary(key, results[key]))
    skew_spec = DataSpec(args.data, args.scenes, args.frames + max(skew_steps), rate_hz=SKEW_HZ)
    lenient = CooperativeDetector(loaded.detector, FusionSettings(max_skew=1.0))
    for steps in skew_steps:
        key = f"skew {1000 * steps / SKEW_HZ:g} ms"
        samples = _skewed(skew_spec, steps, max(skew_steps), grid, key)
        results[key] = {m: _ap(lenient, samples, m, key) for m in modes}
        LOG(_summary(key, results[key]))

    info = machine_info()
    cols = [
        f"{m} {li} {r}" for m in modes for li in ("vlp16", "hdl64") for r in ("near", "far", "all")
    ]
    lines = [
        "# Robustness: GPS/IMU drift and capture-time skew",
        "",
        f"AP@0.7 (%), rotated BEV IoU, cooperative truth, test split ({args.scenes} scenes per "
        f"scenario and sensor). Weights sha256 `{loaded.sha256[:16]}`. Machine: {info['cpu']}.",
        "",
        "`drift`: Gaussian GPS (per axis) / IMU (per angle) error with this sigma on every "
        "vehicle, the receiver included, so the error between two cars is about 1.4x sigma. "
        "`sender offset`: the paper's §4.6 test, every neighbour's believed position moved by "
        "exactly this distance (and yaw by this angle), the receiver's exact. `skew`: the "
        "neighbours' captures this much older than the receiver's, traffic moving.",
        "",
        "| setting | " + " | ".join(cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for setting, by_mode in results.items():
        cells = []
        for m in modes:
            for li in ("vlp16", "hdl64"):
                for r in ("near", "far", "all"):
                    ap = by_mode[m][0].get(f"{li}/{r}", math.nan)
                    cells.append(percent(ap))
        lines.append(f"| {setting} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "The single vehicle on the same (drift-free) samples, all ranges: VLP-16 "
        f"{percent(single[0].get('vlp16/all', math.nan))}, HDL-64E "
        f"{percent(single[0].get('hdl64/all', math.nan))} (drift does not touch it). "
        f"VFF, SFF and late fusion all stay above it at: VLP-16 "
        f"{_crossover(results, single, 'vlp16')}; "
        f"HDL-64E {_crossover(results, single, 'hdl64')}. Beyond that an edge should not fuse: "
        "`FusionSettings(pose_gate=(metres, degrees))` skips neighbours whose reported pose "
        "sigma is worse.",
        "",
        "The same at AP@0.5 (a box may be off by more before it misses), all ranges; single "
        f"vehicle VLP-16 {percent(single[1].get('vlp16/all', math.nan))}, HDL-64E "
        f"{percent(single[1].get('hdl64/all', math.nan))}:",
        "",
        "| setting | " + " | ".join(f"{m} {li}" for m in modes for li in ("vlp16", "hdl64")) + " |",
        "|---|" + "---:|" * (2 * len(modes)),
    ]
    for setting, by_mode in results.items():
        cells = [
            percent(by_mode[m][1].get(f"{li}/all", math.nan))
            for m in modes
            for li in ("vlp16", "hdl64")
        ]
        lines.append(f"| {setting} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"VFF with the default boundary tolerance ({FusionSettings().tol:g} m) and a wider one "
        f"({WIDE_TOL:g} m), all ranges:",
        "",
        "| setting | VLP-16 default | VLP-16 wide | HDL-64E default | HDL-64E wide |",
        "|---|---:|---:|---:|---:|",
    ]
    for key, wide_ap in wide.items():
        cells = [
            percent(by[0].get(f"{li}/all", math.nan))
            for li in ("vlp16", "hdl64")
            for by in (results[key]["vff"], wide_ap)
        ]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    write_results(
        args.out,
        {
            "machine": info,
            "weights_sha256": loaded.sha256,
            "ap": {k: {m: ap[0] for m, ap in by.items()} for k, by in results.items()},
            "ap50": {k: {m: ap[1] for m, ap in by.items()} for k, by in results.items()},
            "single_vehicle": single[0],
            "single_vehicle_ap50": single[1],
            "vff_wide_tol": {"tol_m": WIDE_TOL, "ap": {k: ap[0] for k, ap in wide.items()}},
        },
        lines,
    )

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
    drift_keys = [k for k in results if k.startswith("drift") and k.endswith(" 0 deg")]
    skew_keys = [k for k in results if k.startswith("skew")]
    panels = (
        (axes[0], drift_keys, [d[0] for d in drift if d[1] == 0.0], "GPS drift sigma (m)"),
        (axes[1], skew_keys, [1000 * s / SKEW_HZ for s in skew_steps], "capture skew (ms)"),
    )
    for ax, keys, xs, label in panels:
        for m in modes:
            for li in ("vlp16", "hdl64"):
                ax.plot(
                    xs,
                    [100 * results[k][m][0].get(f"{li}/all", math.nan) for k in keys],
                    marker="o",
                    label=f"{m} {li}",
                )
        if ax is axes[0]:  # the drift sweep shares its samples with the single vehicle
            for k, li in enumerate(("vlp16", "hdl64")):
                ax.axhline(
                    100 * single[0].get(f"{li}/all", math.nan),
                    color=f"C{k}",
                    linestyle=":",
                    label=f"single vehicle {li}",
                )
        ax.set_xlabel(label)
        ax.set_ylabel("AP@0.7 (%)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.savefig(args.out.with_suffix(".png"), bbox_inches="tight")


if __name__ == "__main__":
    run_benchmark(main)
