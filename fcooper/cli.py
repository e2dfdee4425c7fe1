"""The ``fcooper`` console entry: thin typer commands that call plain functions and render.

Errors: every :class:`~fcooper.errors.FCooperError` (and OS error: unreadable input, read-only
output) becomes one readable line on stderr and exit code 1 (here, and only here); usage errors
exit 2 (click's convention); Ctrl-C exits 130. A :class:`~fcooper.errors.ConfigError` names the
Python field at fault (``pose_noise_m must be ...``); :func:`option_message` turns that into the
flag the user typed (``--pose-noise-m must be ...``).

Default paths never depend on the current directory: ``--weights`` defaults to the weights
shipped in the package (:data:`fcooper.model.weights.SHIPPED_WEIGHTS`) and ``--data-root`` to
the scene cache of :func:`fcooper.lab.datasets.default_data_root`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text

from fcooper.errors import ConfigError, FCooperError, FrameError
from fcooper.heap import retain_freed_memory
from fcooper.mounting import MOUNTING_HELP, leveller

__all__ = ["app", "main", "option_message", "version_option"]

app = typer.Typer(
    name="fcooper",
    help="F-Cooper: feature-level cooperative perception of connected vehicles' LiDAR. "
    "Simulate multi-vehicle scenes and inspect them, train the detector, evaluate single-vehicle "
    "and fused detection (none, vff, sff, raw, late), rank the channels SFF sends, and run the "
    "whole system (edge, link, fleet) as a demo.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)


def version_option(program: str) -> Any:
    """A ``--version`` option for a command line: prints ``<program> <version>`` and exits."""
    from fcooper import __version__

    def show(value: bool) -> None:
        if value:
            print(f"{program} {__version__}")
            raise typer.Exit()

    return typer.Option(
        "--version", callback=show, is_eager=True, help="Print the version and exit."
    )


@app.callback()
def _root(version: Annotated[bool, version_option("fcooper")] = False) -> None:
    """F-Cooper's command line (the commands below)."""


PRECISION_HELP = (
    "The RPN's inference precision: fp32, bf16 (half the time where the CPU has AVX-512 "
    "BF16 or on a GPU; docs/benchmarks.md), or auto (bf16 where native)."
)
ThreadsOption = Annotated[
    int | None,
    typer.Option(help="torch CPU threads (default: all cores; 1 if another job holds a core)."),
]


# Where the defaults of --weights and --data-root are, in the help (they resolve when a command
# runs, so that --help needs neither torch nor the simulator).
WEIGHTS_DEFAULT = "the weights shipped in the package, fcooper/weights/lite.pt"
DATA_ROOT_DEFAULT = "$FCOOPER_DATA, else $XDG_CACHE_HOME/fcooper/data or ~/.cache/fcooper/data"


def _weights(path: Path | None) -> Path:
    from fcooper.model.weights import SHIPPED_WEIGHTS

    return SHIPPED_WEIGHTS if path is None else path


def _data_root(path: Path | None) -> Path:
    from fcooper.lab.datasets import default_data_root

    return default_data_root() if path is None else path


def _set_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(threads)


@app.command()
def simulate(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Directory to write (layout: docs/formats.md).")
    ],
    scenario: Annotated[
        str,
        typer.Option(
            help="multi-lane | intersection | parking-lot (paper §4.2) | corridor (300+ m of "
            "street with kerbside parking for 10-100 connected cars: area fusion's load; "
            "never trained on) | residential (a narrow street, parked rows in front of walls "
            "and hedges; trained on)."
        ),
    ] = "multi-lane",
    vehicles: Annotated[
        int, typer.Option(help="Connected vehicles, 2-5; on the corridor 2-200 (meant for 10-100).")
    ] = 3,
    frames: Annotated[int, typer.Option(help="Captures per vehicle (at --rate-hz).")] = 10,
    lidar: Annotated[
        str, typer.Option(help="vlp16 (16 beams, paper) | hdl64 (64 beams, KITTI).")
    ] = "vlp16",
    seed: Annotated[
        int, typer.Option(help="Scene seed; see README for the train/val/test seeds.")
    ] = 0,
    rate_hz: Annotated[float, typer.Option(help="Capture rate on the shared clock.")] = 1.0,
    pose_noise_m: Annotated[float, typer.Option(help="GPS error std. dev. (m).")] = 0.0,
    pose_noise_deg: Annotated[float, typer.Option(help="IMU error std. dev. (deg).")] = 0.0,
    mount_height_m: Annotated[
        float | None,
        typer.Option(help="LiDAR height above the ground (m); default: 1.73, KITTI's."),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option(help="Replace OUT if it holds an earlier scene.")
    ] = False,
) -> None:
    """Ray-cast a multi-vehicle LiDAR scene and write frames, poses and ground truth."""
    from fcooper.sim import SimConfig
    from fcooper.sim import simulate as run_simulation

    config = SimConfig(
        scenario=scenario,
        vehicles=vehicles,
        frames=frames,
        lidar=lidar,
        seed=seed,
        rate_hz=rate_hz,
        pose_noise_m=pose_noise_m,
        pose_noise_deg=pose_noise_deg,
        mount_height_m=mount_height_m,
    )
    with _progress() as progress:
        task = progress.add_task(f"simulate {scenario} {lidar} seed {seed}", total=frames)

        def _advance(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        summary = run_simulation(config, out, progress=_advance, overwrite=overwrite)
    console.print(
        f"wrote {out}: {summary.frames} captures x {summary.vehicles} vehicles, "
        f"{summary.points:,} points in {summary.seconds:.1f} s"
    )


@app.command()
def inspect(
    directory: Annotated[
        Path, typer.Argument(help="A frame directory: own layout, KITTI, OPV2V/V2XSet, DAIR-V2X.")
    ],
    frame: Annotated[
        int | None, typer.Option(help="Frame index to draw (default: the first).")
    ] = None,
    png: Annotated[
        Path | None,
        typer.Option(help="Where to write the BEV picture (default DIR/bev_<frame>.png)."),
    ] = None,
    min_points: Annotated[
        int | None, typer.Option(help="Hits for an object to count as seen.")
    ] = None,
    extent: Annotated[
        float,
        typer.Option(
            help="Half-width of the picture around the vehicles (m); with over 10 vehicles, "
            "the margin around the fleet (at most 30 m across the road), in panels along x."
        ),
    ] = 70.0,
) -> None:
    """Summarise a frame directory and draw a bird's-eye view of one capture."""
    from fcooper.frames import open_frames
    from fcooper.lab.bev import plot_bev
    from fcooper.lab.inspection import DEFAULT_MIN_POINTS, summarize, visibility_text

    threshold = DEFAULT_MIN_POINTS if min_points is None else min_points
    source = open_frames(directory)
    summary = summarize(source, threshold)

    table = Table(title=f"{summary.name}  ({summary.lidar}, {summary.scenario or 'recorded'})")
    columns = (
        "vehicle",
        "frames",
        "points/frame (median)",
        "min",
        "max",
        "distinct objects seen",
        "seen/frame (mean)",
    )
    for col in columns:
        table.add_column(col, justify="left" if col == "vehicle" else "right")
    for v in summary.vehicles:
        table.add_row(
            v.vehicle_id,
            str(v.frames),
            f"{v.points_median:,.0f}",
            f"{v.points_min:,}",
            f"{v.points_max:,}",
            str(v.objects_seen),
            f"{v.seen_per_frame:.1f}",
        )
    console.print(table)
    console.print(visibility_text(summary))

    indices = source.indices()
    if not indices:
        raise FCooperError(f"{directory}: no frames to draw")
    index = indices[0] if frame is None else frame
    if index not in indices:
        raise FCooperError(f"{directory}: no frame {index} (frames {indices[0]}..{indices[-1]})")
    target = png if png is not None else directory / f"bev_{index:06d}.png"
    plot_bev(
        source.frames_at(index),
        source.labels(index),
        target,
        min_points=threshold,
        title=f"{summary.name} — frame {index}",
        extent_m=extent,
    )
    console.print(f"BEV picture: {target}")


@app.command()
def train(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Run directory (data, logs, checkpoint).")
    ],
    preset: Annotated[
        str, typer.Option(help="Model preset: lite (CPU) | paper (GPU) | tiny.")
    ] = "lite",
    scenes: Annotated[
        int,
        typer.Option(help="Train scenes per scenario and sensor (0: none, with --frames DIR)."),
    ] = 40,
    frames: Annotated[
        list[str] | None,
        typer.Option(
            help="Captures per simulated scene (default 4), or a labelled dataset to train on "
            "as well: a frame directory in our layout, KITTI, OPV2V or DAIR-V2X (repeatable; "
            "the last --val-share of each one's labelled captures validate).",
            show_default=False,
        ),
    ] = None,
    val_share: Annotated[
        float, typer.Option(help="Share of each --frames DIR's captures held out to validate.")
    ] = 0.1,
    vehicles: Annotated[int, typer.Option(help="Connected vehicles per scene (2-5).")] = 3,
    scenarios: Annotated[
        str,
        typer.Option(
            help="Simulated scenarios to train on, comma-separated: the paper's multi-lane, "
            "intersection, parking-lot and the residential street (parked rows)."
        ),
    ] = "multi-lane,intersection,parking-lot",
    steps: Annotated[int, typer.Option(help="Optimiser steps.")] = 6000,
    batch_size: Annotated[int, typer.Option(help="Receiver samples per step.")] = 4,
    lr: Annotated[float, typer.Option(help="Peak learning rate (one-cycle schedule).")] = 2e-3,
    seed: Annotated[int, typer.Option(help="Seed of initialisation, order and augmentation.")] = 0,
    val_every: Annotated[int, typer.Option(help="Validation AP every N steps.")] = 500,
    checkpoint_every: Annotated[int, typer.Option(help="Checkpoint every N steps.")] = 250,
    weights_out: Annotated[
        Path | None, typer.Option(help="Final weights file (default OUT/PRESET.pt).")
    ] = None,
    data: Annotated[
        list[Path] | None, typer.Option(help="Extra frame directories to train on.")
    ] = None,
    resume: Annotated[bool, typer.Option(help="Continue from OUT/checkpoint.pt.")] = False,
    fusion: Annotated[
        str, typer.Option(help="Modes a sample may draw (fused training): none,vff,sff,raw.")
    ] = "none",
    init_weights: Annotated[
        Path | None,
        typer.Option(
            help="Start from these weights (fine-tuning). New VFE inputs and wider conv "
            "kernels start at 0 around the old weights, a switch to normalised inputs rescales "
            "the first layer; other tensors that no longer fit start fresh. All are listed in "
            "the manifest."
        ),
    ] = None,
    pose_noise_m: Annotated[
        float, typer.Option(help="Fused samples: largest GPS error sigma added to poses (m).")
    ] = 0.0,
    pose_noise_deg: Annotated[
        float, typer.Option(help="Fused samples: largest IMU error sigma per angle (degrees).")
    ] = 0.0,
    intensity_aug: Annotated[
        float,
        typer.Option(
            help="Probability that each vehicle's intensity is varied in training (constant, "
            "noise, affine, zeros): against the simulator's reflectance shortcut."
        ),
    ] = 0.0,
    height_aug: Annotated[
        float,
        typer.Option(
            help="Largest shift of the receiver's LiDAR height in training (m, uniform either "
            "way): for rigs mounted higher or lower than the simulator's 1.73 m."
        ),
    ] = 0.0,
    hard_negatives: Annotated[
        int,
        typer.Option(
            help="Online hard-negative mining: each sample's K highest-loss background anchors "
            "(overlapping no box: clutter taken for cars) are averaged into the loss too; 0 = "
            "paper eq. 3 alone."
        ),
    ] = 0,
    data_root: Annotated[
        Path | None, typer.Option(help="Cache of simulated scenes (default OUT/data).")
    ] = None,
    threads: ThreadsOption = None,
) -> None:
    """Train the detector on simulated scenes (simulated first, from the train seeds)."""

    from fcooper.lab.train import TrainConfig, manifest_val_ap
    from fcooper.lab.train import train as run_training

    _set_threads(threads)
    # --frames N: captures per scene; --frames DIR: a dataset (a value that is no integer).
    counts = [int(v) for v in frames or () if v.strip().isdigit()]
    config = TrainConfig(
        out=out,
        preset=preset,
        scenes=scenes,
        frames=counts[-1] if counts else 4,
        frames_dirs=tuple(Path(v) for v in frames or () if not v.strip().isdigit()),
        val_share=val_share,
        vehicles=vehicles,
        scenarios=tuple(v.strip() for v in scenarios.split(",") if v.strip()),
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        val_every=val_every,
        checkpoint_every=checkpoint_every,
        weights_out=weights_out,
        data=tuple(data or ()),
        command=_command_line(),
        fusion_modes=tuple(m.strip() for m in fusion.split(",")),
        init_weights=init_weights,
        pose_noise_m=pose_noise_m,
        pose_noise_deg=pose_noise_deg,
        intensity_aug=intensity_aug,
        height_aug=height_aug,
        hard_negatives=hard_negatives,
        data_root=data_root,
    )
    with _progress() as progress:
        data_task = progress.add_task("simulate train scenes", total=None)
        task = progress.add_task(f"train {preset}", total=steps)

        def _on_data(done: int, total: int) -> None:
            progress.update(data_task, completed=done, total=total)

        def _on_step(step: int, total: int, row: dict[str, float]) -> None:
            text = f"train {preset} loss {row['loss']:.3f}"
            if "val_ap" in row:
                text += f" val AP {row['val_ap']:.3f}"
            progress.update(task, completed=step, total=total, description=text)

        result = run_training(config, progress=_on_step, resume=resume, data_progress=_on_data)
    ap = manifest_val_ap(result.manifest)
    console.print(
        f"weights: {result.weights}  (sha256 {result.manifest['sha256'][:16]}, "
        f"val AP@0.7 at the last step {'-' if ap is None else f'{ap:.3f}'})"
    )


@app.command()
def evaluate(
    weights: Annotated[
        Path | None,
        typer.Option(
            help=f"Weights file (.pt with its .json manifest); default: {WEIGHTS_DEFAULT}.",
            show_default=False,
        ),
    ] = None,
    split: Annotated[str, typer.Option(help="val | test (fixed seeds, see README).")] = "test",
    fusion: Annotated[
        str, typer.Option(help="Comma-separated: none, vff, sff, raw, late.")
    ] = "none",
    scenes: Annotated[int, typer.Option(help="Scenes per scenario and sensor.")] = 4,
    frames: Annotated[
        list[str] | None,
        typer.Option(
            help="Captures per scene of the split (default 5), or a labelled frame directory "
            "to evaluate instead of a split: ours, KITTI (velodyne/ + label_2/ + calib/), "
            "OPV2V or DAIR-V2X; repeat for several directories.",
            show_default=False,
        ),
    ] = None,
    data_root: Annotated[
        Path | None,
        typer.Option(
            help=f"Where simulated evaluation scenes are cached; default: {DATA_ROOT_DEFAULT}.",
            show_default=False,
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Write OUT.md and OUT.json with every AP.")
    ] = None,
    min_points: Annotated[
        int | None, typer.Option(help="Hits for a car to be ground truth.")
    ] = None,
    mounting: Annotated[str, typer.Option(help=MOUNTING_HELP + " Frame directories only.")] = "off",
    precision: Annotated[str, typer.Option(help=PRECISION_HELP)] = "fp32",
    threads: ThreadsOption = None,
) -> None:
    """AP@0.7 / @0.5 (BEV and 3D), near/far, per scenario and sensor (docs/evaluation.md), and
    false positives per frame at score >= 0.5; on a simulated split or on frame directories."""
    leveller(mounting)  # a bad value is answered before torch loads
    if precision not in ("auto", "fp32", "bf16"):
        raise ConfigError(f"--precision must be auto, fp32 or bf16, got {precision!r}")
    # --frames N: captures per scene; --frames DIR: a directory (a value that is no integer).
    counts = [int(v) for v in frames or () if v.strip().isdigit()]
    directories = [Path(v) for v in frames or () if not v.strip().isdigit()]
    for directory in directories:  # before torch loads: a mistyped path is answered at once
        if not directory.is_dir():
            raise FrameError(directory, "no such directory")
    from fcooper.lab.report import run_evaluation, run_frames_evaluation

    _set_threads(threads)
    fusions = tuple(m.strip() for m in fusion.split(","))
    name = "frames" if directories else split
    with _progress() as progress:
        task = progress.add_task(f"evaluate {name}", total=None)

        def _advance(stage: str, done: int, total: int) -> None:
            progress.update(task, completed=done, total=total, description=f"{name}: {stage}")

        if directories:
            report = run_frames_evaluation(
                weights=_weights(weights),
                directories=directories,
                fusions=fusions,
                min_points=min_points,
                progress=_advance,
                command=_command_line(),
                mounting=mounting,
                precision=precision,
            )
        else:
            report = run_evaluation(
                weights=_weights(weights),
                split=split,
                fusions=fusions,
                scenes=scenes,
                frames=counts[-1] if counts else 5,
                data_root=_data_root(data_root),
                min_points=min_points,
                progress=_advance,
                command=_command_line(),
                precision=precision,
            )
    console.print(report.markdown)
    if out is not None:
        for path in report.write(out):
            console.print(f"wrote {path}")


def _val_samples(
    weights: Path | None, data_root: Path | None, scenes: int, frames: int
) -> tuple[Path, Any, Any]:
    """The weights file (default: shipped), its loaded detector and the val split's samples
    (own truth): what the manifest commands measure on."""
    from fcooper.lab.datasets import DataSpec, scene_set
    from fcooper.lab.inspection import DEFAULT_MIN_POINTS
    from fcooper.lab.samples import GroundTruth
    from fcooper.model.weights import load_detector

    path = _weights(weights)
    loaded = load_detector(path)
    samples = scene_set(
        "val",
        DataSpec(_data_root(data_root), scenes, frames),
        loaded.detector.config.grid,
        DEFAULT_MIN_POINTS,
        GroundTruth.OWN,
    )
    return path, loaded, samples


@app.command("rank-channels")
def rank_channels_command(
    weights: Annotated[
        Path | None,
        typer.Option(
            help=f"Weights file; its manifest gets the ranking; default: {WEIGHTS_DEFAULT}.",
            show_default=False,
        ),
    ] = None,
    scenes: Annotated[int, typer.Option(help="Validation scenes per scenario and sensor.")] = 1,
    frames: Annotated[int, typer.Option(help="Captures per scene.")] = 4,
    data_root: Annotated[
        Path | None,
        typer.Option(
            help=f"Where simulated scenes are cached; default: {DATA_ROOT_DEFAULT}.",
            show_default=False,
        ),
    ] = None,
    threads: ThreadsOption = None,
) -> None:
    """Rank the spatial channels by their effect on the detection loss (val split)."""
    from fcooper.lab.channels import rank_channels
    from fcooper.model.weights import update_manifest

    _set_threads(threads)
    weights, loaded, samples = _val_samples(weights, data_root, scenes, frames)
    with _progress() as progress:
        task = progress.add_task("rank channels", total=loaded.detector.config.spatial_channels)
        order, increase = rank_channels(
            loaded.detector, samples, lambda d, t: progress.update(task, completed=d, total=t)
        )
    update_manifest(
        weights,
        {
            "channel_ranking": order,
            "channel_loss_increase": [round(x, 6) for x in increase],
            "channel_ranking_command": _command_line(),
        },
    )
    console.print(
        f"most important channels: {order[:16]} ... (written to the manifest of {weights})"
    )


@app.command("feature-bounds")
def feature_bounds_command(
    weights: Annotated[
        Path | None,
        typer.Option(
            help=f"Weights file; its manifest gets the bounds; default: {WEIGHTS_DEFAULT}.",
            show_default=False,
        ),
    ] = None,
    scenes: Annotated[int, typer.Option(help="Validation scenes per scenario and sensor.")] = 1,
    frames: Annotated[int, typer.Option(help="Captures per scene.")] = 4,
    data_root: Annotated[
        Path | None,
        typer.Option(
            help=f"Where simulated scenes are cached; default: {DATA_ROOT_DEFAULT}.",
            show_default=False,
        ),
    ] = None,
    threads: ThreadsOption = None,
) -> None:
    """Record every feature channel's largest value on the val split in the manifest (the
    edge refuses frames far outside them: docs/edge.md, plausibility)."""
    from fcooper.lab.channels import feature_bounds
    from fcooper.model.weights import update_manifest

    _set_threads(threads)
    weights, loaded, samples = _val_samples(weights, data_root, scenes, frames)
    with _progress() as progress:
        task = progress.add_task("feature bounds", total=len(samples))
        bounds = feature_bounds(
            loaded.detector, samples, lambda d, t: progress.update(task, completed=d, total=t)
        )
    rounded = {k: [float(f"{v:.4g}") for v in values] for k, values in bounds.items()}
    record = {**rounded, "samples": len(samples), "command": _command_line()}
    update_manifest(weights, {"feature_bounds": record})
    console.print(
        f"largest voxel feature {max(rounded['voxel']):g}, spatial {max(rounded['spatial']):g} "
        f"over {len(samples)} samples (written to the manifest of {weights})"
    )


@app.command()
def demo(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Where the scene, report, logs and picture go.")
    ] = Path("fcooper-demo"),
    frames: Annotated[int, typer.Option(help="Captures per vehicle (1 Hz).")] = 5,
    mode: Annotated[str, typer.Option(help="vff | sff | raw | late.")] = "vff",
    link: Annotated[
        str, typer.Option(help="netem preset between the fleet and the edge (ideal: none).")
    ] = "dsrc-6",
) -> None:
    """The whole system on this machine: edge, DSRC link and a 3-car fleet as processes."""
    from fcooper.lab.demo import DemoConfig, run_demo

    config = DemoConfig(out=out, frames=frames, mode=mode, link=link)
    try:
        result = run_demo(config, say=lambda line: err_console.print(Text(line), highlight=False))
    except KeyboardInterrupt:  # typer would exit 130 without a word
        err_console.print("interrupted: every process the demo started is stopped")
        raise typer.Exit(130) from None
    for renderable in _demo_tables(result.report, f"{link} ({result.link_via})"):
        console.print(renderable)
    console.print(
        f"link via {result.link_via}; BEV picture: {result.bev_path}; report: "
        f"{result.report_path}; {result.seconds:.0f} s in all",
        highlight=False,
    )


def _demo_tables(report: dict[str, Any], link: str) -> list[Any]:
    """Per vehicle alone vs fused, and the stage timing, from the client's JSON report."""
    summary, acc = report["summary"], report.get("accuracy") or {}
    found = acc.get("found", {})
    cars = Table(title=f"{report['options']['mode']} over {link}: each car alone vs fused")
    for col in ("vehicle", "frames", "boxes alone", "boxes fused", "cars found alone", "fused",
                "of", "bytes/frame"):  # fmt: skip
        cars.add_column(col, justify="left" if col == "vehicle" else "right")
    for vid, v in summary["per_vehicle"].items():
        f = found.get(vid, {})
        cars.add_row(
            vid,
            f"{v['answered']}/{v['frames']}",
            "-" if v["alone_mean"] is None else f"{v['alone_mean']:.1f}",
            "-" if v["fused_mean"] is None else f"{v['fused_mean']:.1f}",
            str(f.get("alone", "-")),
            str(f.get("fused", "-")),
            str(f.get("gt", "-")),
            "-" if v["wire_bytes_median"] is None else f"{v['wire_bytes_median']:,.0f}",
        )
    stages = Table(title="where the milliseconds go (per frame)")
    for col in ("stage", "median ms", "p95 ms"):
        stages.add_column(col, justify="left" if col == "stage" else "right")
    shown = {
        "extract": "extract (vehicle: voxelize + VFE)",
        "encode": "encode + sign",
        "uplink": "uplink (queue + airtime)",
        "network": "link (round trip - edge's own time)",
        "server.receive": "edge: receive the upload (the radio)",
        "server.decode": "edge: decode",
        "server.slot_wait": "edge: wait for the slot's neighbours",
        "server.queue": "edge: queue behind other fusions",
        "server.fuse": "edge: fuse (maxout)",
        "server.middle": "edge: middle layers",
        "server.rpn": "edge: RPN",
        "server.nms": "edge: NMS + voting",
        "server.refine": "edge: box refinement",
        "server.total": "edge: total (receive included)",
        "downlink": "downlink",
        "total": "total (capture to fused boxes)",
    }
    for key, label in shown.items():
        s = summary["stages_ms"].get(key)
        if s is not None:
            stages.add_row(label, f"{s['median']:.1f}", f"{s['p95']:.1f}")
    lines: list[Any] = [cars, stages]
    if acc:
        ap = acc["ap"]
        lines.append(
            Text(
                "AP@0.7 (BEV, cooperative ground truth, all/near/far): alone "
                + " / ".join(_ap(ap.get("alone", {}), r) for r in ("all", "near", "far"))
                + ", fused "
                + " / ".join(_ap(ap.get("fused", {}), r) for r in ("all", "near", "far"))
            )
        )
    return lines


def _ap(values: dict[str, float | None], key: str) -> str:
    value = values.get(key)
    return "-" if value is None else f"{value:.1f}"


def _command_line() -> str:
    return " ".join(["fcooper", *sys.argv[1:]])


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,  # the summary printed afterwards says what happened
    )


# Library fields whose flag is not simply the field in flag form.
_FIELD_ALIASES = {"fusion_modes": "fusion", "fusion modes": "fusion"}


def _flags(argv: Sequence[str]) -> dict[str, str]:
    """Field name -> flag (``pose_noise_m`` -> ``--pose-noise-m``) of the command in ``argv``
    (all commands' when none is named)."""
    group = typer.main.get_command(app)
    commands = getattr(group, "commands", {})
    name = next((a for a in argv if not a.startswith("-")), None)
    chosen = [commands[name]] if name in commands else list(commands.values())
    flags = {
        p.name: max(p.opts, key=len)
        for c in chosen
        for p in c.params
        if getattr(p, "param_type_name", "") == "option" and p.name
    }
    flags.update({alias: flags[f] for alias, f in _FIELD_ALIASES.items() if f in flags})
    return flags


def option_message(message: str, argv: Sequence[str]) -> str:
    """``message`` with the field it starts with, as the library names it (``pose_noise_m must
    be ...``), replaced by the command's flag (``--pose-noise-m must be ...``); unchanged when
    it starts with no option of the command in ``argv`` (``sys.argv[1:]``)."""
    for field, flag in sorted(_flags(argv).items(), key=lambda kv: -len(kv[0])):
        if message.startswith(field) and message[len(field) : len(field) + 1] in ("", " ", ":"):
            return flag + message[len(field) :]
    return message


def main() -> None:
    """Console entry: run the app, turning our errors into one line and exit code 1."""
    retain_freed_memory()  # the detector's maps stay paged in between passes (fcooper.heap)
    try:
        app()
    # OSError: unreadable input, read-only output, full disk — named in one line, no traceback.
    except (FCooperError, OSError) as exc:
        text = str(exc)
        if isinstance(exc, ConfigError):
            text = option_message(text, sys.argv[1:])
        # Text, not markup: a message may hold brackets ("vehicles[3].extent must be > 0").
        err_console.print(
            Text.assemble(("error:", "bold red"), " ", text), highlight=False, soft_wrap=True
        )
        sys.exit(1)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)
