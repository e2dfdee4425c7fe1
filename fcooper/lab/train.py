"""Training loop of the detector on simulated scenes and recorded datasets (``fcooper train``).

Data: frame directories (docs/formats.md). By default ``train`` simulates them itself from the
train seeds of :mod:`fcooper.sim.splits` into ``OUT/data`` (once; an existing complete scene is
reused), so a run needs nothing but this repository. ``frames_dirs`` adds a user's recorded
dataset in any layout :func:`fcooper.frames.open_frames` reads (ours, KITTI, OPV2V, DAIR-V2X):
its labelled captures are split per directory by :func:`fcooper.lab.datasets.split_captures`
(the last ``val_share`` of them, in index order, validate; the rest train), and with
``scenes=0`` nothing is simulated at all. Each sample is one receiver at one capture
(:mod:`fcooper.lab.samples`), with its neighbours attached so that fused training can reuse the
loop.

Outputs in ``OUT``: ``checkpoint.pt`` (model + optimiser + step, for ``--resume``), ``log.jsonl``
and ``log.csv`` (loss terms, learning rate, validation AP), and the final weights ``PRESET.pt``
with its manifest (:mod:`fcooper.model.weights`).

The weights written are those after the last step, and the manifest's metric is theirs: the
validation AP at the last step, under :data:`VAL_AP_KEY` (``last_val_ap_bev_0.7_own``). Older
manifests recorded the same number as ``val_ap_bev_0.7_own``; :func:`manifest_val_ap` reads
either.

A run is: :func:`_setup` (model, data, optimiser, resume), then per step
:func:`_optimisation_step`, :func:`_validate` every ``val_every`` steps and at the end,
:func:`_checkpoint` every ``checkpoint_every`` steps and at the end, and :func:`_save_final`.
"""

from __future__ import annotations

import csv
import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fcooper.errors import ConfigError
from fcooper.frames import FrameSource, open_frames
from fcooper.geometry import bev_iou
from fcooper.lab.datasets import DataSpec, SceneSet, scene_set, split_captures
from fcooper.lab.evaluate import quick_ap
from fcooper.lab.fused_inputs import make_train_input
from fcooper.lab.samples import GroundTruth
from fcooper.model import Detector, assign_targets, detection_loss, get_preset
from fcooper.model.refine import refinement_loss
from fcooper.model.weights import init_from, save_weights

__all__ = [
    "OLD_VAL_AP_KEY",
    "TRAIN_MODES",
    "VAL_AP_KEY",
    "TrainConfig",
    "TrainResult",
    "manifest_val_ap",
    "train",
]

# Modes that change the features the RPN sees; late fusion reuses the single-vehicle model.
TRAIN_MODES = ("none", "vff", "sff", "raw")

log = logging.getLogger(__name__)

Progress = Callable[[int, int, dict[str, float]], None]

#: The manifest's metric (under ``metrics``): validation AP@0.7 (BEV, own ground truth) of the
#: weights written, i.e. at the last step.
VAL_AP_KEY = "last_val_ap_bev_0.7_own"
#: Its name in manifests written before :data:`VAL_AP_KEY` (the same quantity).
OLD_VAL_AP_KEY = "val_ap_bev_0.7_own"


def manifest_val_ap(manifest: dict[str, Any]) -> float | None:
    """The validation AP a weights manifest records for its weights (:data:`VAL_AP_KEY`, or
    :data:`OLD_VAL_AP_KEY` in older manifests); ``None`` when it records none."""
    metrics = manifest.get("metrics") or {}
    value = metrics.get(VAL_AP_KEY, metrics.get(OLD_VAL_AP_KEY))
    return None if value is None else float(value)


@dataclass(frozen=True)
class TrainConfig:
    """A training run. ``scenes`` train scenes per (scenario, sensor) from the train seeds."""

    out: Path
    preset: str = "lite"
    scenes: int = 40
    frames: int = 4
    vehicles: int = 3
    val_scenes: int = 1
    steps: int = 6000
    batch_size: int = 4
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    min_points: int = 5
    checkpoint_every: int = 250
    val_every: int = 500
    lidars: tuple[str, ...] = ("vlp16", "hdl64")
    scenarios: tuple[str, ...] = ("multi-lane", "intersection", "parking-lot")
    data: tuple[Path, ...] = field(default=())  # extra frame directories to train on
    weights_out: Path | None = None  # where to write the final weights (default OUT/PRESET.pt)
    # Fused training (paper's "same model"): each sample draws one of these modes.
    fusion_modes: tuple[str, ...] = ("none",)
    init_weights: Path | None = None  # start from these weights (fine-tuning)
    # Largest sigma of the believed-pose perturbation of fused samples (GPS m, IMU degrees).
    pose_noise_m: float = 0.0
    pose_noise_deg: float = 0.0
    data_root: Path | None = None  # where simulated scenes are cached (default OUT/data)
    command: str = ""  # the command line, recorded in the manifest
    # Recorded datasets (any readable layout), split into train/val by val_share.
    frames_dirs: tuple[Path, ...] = field(default=())
    val_share: float = 0.1
    # Probability that each vehicle cloud of a sample has its intensity varied (fused_inputs).
    intensity_aug: float = 0.0
    # Largest shift of the receiver's sensor height in training (metres; fused_inputs).
    height_aug: float = 0.0
    # Online hard-negative mining: each sample's this many highest-loss background anchors
    # are averaged into the loss as well (fcooper.model.loss; 0 = paper eq. 3 alone).
    hard_negatives: int = 0

    def __post_init__(self) -> None:
        for name in ("frames", "steps", "batch_size", "checkpoint_every", "val_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.scenes < (0 if self.frames_dirs else 1):
            least = "0 (with frame directories)" if self.frames_dirs else "1"
            raise ConfigError(f"scenes must be >= {least}, got {self.scenes}")
        if not 0.0 <= self.intensity_aug <= 1.0:
            raise ConfigError(f"intensity_aug must be in [0, 1], got {self.intensity_aug}")
        if not 0.0 <= self.height_aug <= 1.0:
            raise ConfigError(f"height_aug must be in [0, 1] m, got {self.height_aug}")
        if self.hard_negatives < 0:
            raise ConfigError(f"hard_negatives must be >= 0, got {self.hard_negatives}")
        if not 0.0 <= self.val_share < 1.0:
            raise ConfigError(f"val_share must be in [0, 1), got {self.val_share}")
        get_preset(self.preset)  # raises ConfigError for an unknown preset
        unknown = sorted(set(self.fusion_modes) - set(TRAIN_MODES))
        if not self.fusion_modes or unknown:
            raise ConfigError(
                f"fusion modes must be among {', '.join(TRAIN_MODES)}, got "
                f"{', '.join(unknown) or 'none'}"
            )
        for name in ("pose_noise_m", "pose_noise_deg"):
            if not getattr(self, name) >= 0:  # NaN fails too
                raise ConfigError(
                    f"{name} must be >= 0 (a pose noise sigma), got {getattr(self, name)}"
                )


@dataclass(frozen=True)
class TrainResult:
    weights: Path
    manifest: dict[str, Any]


def _targets(detector: Detector, gt: torch.Tensor, ignore: torch.Tensor) -> Any:
    """Anchor labels; anchors mostly covering an ignore box become 'ignored', not negatives."""
    cfg = detector.config
    targets = assign_targets(detector.anchors.cpu(), gt, cfg)
    if len(ignore):
        overlap = torch.from_numpy(
            bev_iou(detector.anchors.cpu().numpy(), ignore.numpy()).max(axis=1)
        )
        labels = targets.labels.clone()
        labels[(overlap > 0.3) & (labels == 0)] = -1
        targets = replace(targets, labels=labels, clear=targets.clear & (overlap == 0))
    return targets


class _Logger:
    """Appends one row per logged step to ``log.jsonl`` and ``log.csv``."""

    FIELDS = (
        "step",
        "epoch",
        "loss",
        "negatives",
        "positives",
        "regression",
        "refine",
        "hard",
        "lr",
        "seconds",
        "val_ap",
    )

    def __init__(self, out: Path) -> None:
        self.jsonl = out / "log.jsonl"
        self.csv = out / "log.csv"
        self.fields: tuple[str, ...] = self.FIELDS
        if self.csv.exists():  # a resumed run keeps the columns it started with
            with self.csv.open(newline="") as f:
                self.fields = tuple(next(csv.reader(f), self.FIELDS))
        else:
            with self.csv.open("w", newline="") as f:
                csv.writer(f).writerow(self.FIELDS)

    def write(self, row: dict[str, float]) -> None:
        with self.jsonl.open("a") as f:
            f.write(json.dumps(row) + "\n")
        with self.csv.open("a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.fields])


def _checkpoint(
    path: Path, detector: Detector, opt: torch.optim.Optimizer, sched: Any, step: int, total: int
) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(
        {
            "model": detector.state_dict(),
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "step": step,
            "steps": total,
            "preset": detector.config.name,
        },
        tmp,
    )
    tmp.replace(path)


def _batches(n: int, batch: int, seed: int, epoch: int) -> list[list[int]]:
    order = np.random.default_rng([seed, epoch]).permutation(n)
    return [order[i : i + batch].tolist() for i in range(0, n - batch + 1, batch)]


@dataclass
class _Run:
    """One training run between its steps: model, data, optimiser, where it is."""

    config: TrainConfig
    detector: Detector
    train_set: SceneSet
    val_set: SceneSet
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    logger: _Logger
    init_record: dict[str, Any] | None
    step: int = 0
    start: float = field(default_factory=time.perf_counter)
    val_ap: float = float("nan")  # of the latest validation
    val_step: int = -1  # step of the latest validation

    @property
    def ckpt(self) -> Path:
        return self.config.out / "checkpoint.pt"


def _start_from(config: TrainConfig, detector: Detector) -> dict[str, Any] | None:
    """Load ``config.init_weights`` into ``detector`` (fine-tuning); the manifest's record."""
    if config.init_weights is None:
        return None
    start_from = init_from(detector, config.init_weights)
    if start_from.fresh:
        log.info("not in %s, trained from scratch: %s", config.init_weights, start_from.fresh)
    return {
        "file": str(config.init_weights),
        "sha256": start_from.sha256,
        "fresh_tensors": start_from.fresh,
        "grown_tensors": start_from.grown,
        # The recipe of the weights this run starts from (and of theirs, nested), so the chain
        # is reproducible.
        **{
            k: start_from.manifest[k]
            for k in ("command", "train_seeds", "metrics", "train_seconds", "init_weights")
            if k in start_from.manifest
        },
    }


def _datasets(
    config: TrainConfig, detector: Detector, data_progress: Callable[[int, int], None] | None
) -> tuple[SceneSet, SceneSet]:
    """The train and val samples, simulating missing scenes into the data root first."""
    grid = detector.config.grid
    spec = DataSpec(
        config.data_root or config.out / "data",
        config.scenes,
        config.frames,
        config.vehicles,
        config.scenarios,
        config.lidars,
    )
    train_sources: list[FrameSource] = []
    val_sources: list[FrameSource] = []
    if config.scenes:
        train_sources = scene_set(
            "train", spec, grid, config.min_points, GroundTruth.OWN, config.data, data_progress
        ).sources
        val_spec = replace(spec, scenes=config.val_scenes)
        val_sources = scene_set("val", val_spec, grid, config.min_points, GroundTruth.OWN).sources
    train_captures: list[list[int] | None] = [None] * len(train_sources)
    val_captures: list[list[int] | None] = [None] * len(val_sources)
    for directory in config.frames_dirs:
        source = open_frames(directory)
        train_ix, val_ix = split_captures(source, config.val_share)
        if not train_ix:
            raise ConfigError(f"frames_dirs: {directory} has no labelled capture to train on")
        log.info("%s: %d train, %d val captures", directory, len(train_ix), len(val_ix))
        train_sources.append(source)
        train_captures.append(train_ix)
        if val_ix:
            val_sources.append(source)
            val_captures.append(val_ix)
    # Recorded captures are labelled ones already (split_captures); simulated scenes all are.
    rule = GroundTruth.OWN
    train_set = SceneSet(train_sources, grid, config.min_points, rule, captures=train_captures)
    val_set = SceneSet(val_sources, grid, config.min_points, rule, captures=val_captures)
    log.info("train samples %d, val samples %d", len(train_set), len(val_set))
    return train_set, val_set


def _resume(run: _Run) -> None:
    """Continue ``run`` from its checkpoint: model, optimiser, schedule and step."""
    config = run.config
    state = torch.load(run.ckpt, map_location="cpu", weights_only=True)
    if state.get("preset") != config.preset or state.get("steps") != config.steps:
        raise ConfigError(
            f"{run.ckpt}: made for preset {state.get('preset')!r} with --steps "
            f"{state.get('steps')}; resume with the same preset and steps"
        )
    run.detector.load_state_dict(state["model"])
    run.opt.load_state_dict(state["optimizer"])
    run.sched.load_state_dict(state["scheduler"])
    run.step = int(state["step"])
    log.info("resumed from %s at step %d", run.ckpt, run.step)


def _setup(
    config: TrainConfig, resume: bool, data_progress: Callable[[int, int], None] | None
) -> _Run:
    """Model (seeded, maybe from init weights), data, optimiser and one-cycle schedule; the
    checkpoint's state on ``resume``."""
    config.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    detector = Detector(get_preset(config.preset))
    init_record = _start_from(config, detector)
    train_set, val_set = _datasets(config, detector, data_progress)
    opt = torch.optim.AdamW(detector.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    # 10 % warm-up, at least two steps, at most half the run. OneCycleLR divides by the warm-up
    # phase's length, pct_start * steps - 1, which must not be 0 (it would be for 2 steps).
    warm_up = min(0.5, max(0.1, 2.0 / config.steps))
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt,
        max_lr=config.lr,
        total_steps=config.steps,
        pct_start=0.75 if warm_up * config.steps == 1.0 else warm_up,
    )
    run = _Run(config, detector, train_set, val_set, opt, sched, _Logger(config.out), init_record)
    if resume and run.ckpt.exists():
        _resume(run)
    run.start = time.perf_counter()
    return run


def _optimisation_step(run: _Run, batch: list[int], epoch: int) -> dict[str, float]:
    """One AdamW step on the samples ``batch`` (seeded by the step: the fusion mode, pose noise
    and augmentation of each sample); returns the step's log row."""
    config, detector = run.config, run.detector
    detector.train()
    rng = np.random.default_rng([config.seed, run.step])
    gen = torch.Generator().manual_seed(config.seed * 1_000_003 + run.step)
    pose_noise = (config.pose_noise_m, config.pose_noise_deg)
    maps, targets = [], []
    for i in batch:
        mode = config.fusion_modes[int(rng.integers(len(config.fusion_modes)))]
        item = make_train_input(
            detector,
            run.train_set[i],
            mode,
            rng,
            gen,
            config.min_points,
            pose_noise,
            config.intensity_aug,
            config.height_aug,
        )
        maps.append(item.spatial)
        targets.append(_targets(detector, item.gt, item.ignore))
    scores, deltas, refine_maps = detector.rpn_maps(torch.stack(maps))
    loss = detection_loss(scores, deltas, targets, detector.config, config.hard_negatives)
    total, refine = loss.total, torch.zeros(())
    if detector.refiner is not None:
        refine = refinement_loss(
            detector.refiner, refine_maps, deltas, targets, detector.anchors, detector.config, gen
        )
        total = total + detector.config.refine_weight * refine
    run.opt.zero_grad(set_to_none=True)
    total.backward()
    torch.nn.utils.clip_grad_norm_(detector.parameters(), 10.0)
    run.opt.step()
    run.sched.step()
    run.step += 1
    return {
        "step": run.step,
        "epoch": epoch,
        "loss": total.item(),
        "negatives": loss.negatives.item(),
        "positives": loss.positives.item(),
        "regression": loss.regression.item(),
        "refine": refine.item(),
        "hard": loss.hard.item(),
        "lr": float(run.sched.get_last_lr()[0]),
        "seconds": time.perf_counter() - run.start,
    }


def _validate(run: _Run) -> float:
    """Validation AP@0.7 (BEV, own truth) of the model as it is now; remembered in ``run``."""
    run.val_ap, run.val_step = quick_ap(run.detector, run.val_set), run.step
    return run.val_ap


def _save_final(run: _Run) -> TrainResult:
    """Write the weights as they are after the last step, and a manifest whose metric is theirs
    (validating first if this process never reached the last step's validation)."""
    config = run.config
    if run.val_step != run.step:  # e.g. resumed from the final checkpoint
        _validate(run)
    weights = config.weights_out or config.out / f"{config.preset}.pt"
    manifest = {
        "command": config.command,
        "train": {
            k: (str(v) if isinstance(v, Path) else v)
            for k, v in asdict(config).items()
            if k
            not in (
                "out",
                "weights_out",
                "data",
                "command",
                "init_weights",
                "data_root",
                "frames_dirs",
            )
        },
        "train_seeds": run.train_set.describe(),
        "val_seeds": run.val_set.describe(),
        "metrics": {VAL_AP_KEY: run.val_ap},
        "init_weights": run.init_record,
        "train_seconds": round(time.perf_counter() - run.start, 1),
        "torch": torch.__version__,
    }
    written = save_weights(run.detector.eval(), weights, manifest)
    return TrainResult(weights, written)


def train(
    config: TrainConfig,
    progress: Progress | None = None,
    resume: bool = False,
    data_progress: Callable[[int, int], None] | None = None,
) -> TrainResult:
    """Run (or resume) training; returns the final weights and manifest."""
    run = _setup(config, resume, data_progress)
    if len(run.train_set) < config.batch_size:  # no full batch: the loop would never step
        raise ConfigError(
            f"batch_size must be at most the {len(run.train_set)} train samples, got "
            f"{config.batch_size}"
        )
    per_epoch = max(len(run.train_set) // config.batch_size, 1)
    while run.step < config.steps:
        epoch = run.step // per_epoch
        batches = _batches(len(run.train_set), config.batch_size, config.seed, epoch)
        for batch in batches[run.step % per_epoch :]:
            row = _optimisation_step(run, batch, epoch)
            last = run.step == config.steps
            if run.step % config.val_every == 0 or last:
                row["val_ap"] = _validate(run)
            if run.step % 10 == 0 or "val_ap" in row:
                run.logger.write(row)
            if run.step % config.checkpoint_every == 0 or last:
                _checkpoint(run.ckpt, run.detector, run.opt, run.sched, run.step, config.steps)
            if progress is not None:
                progress(run.step, config.steps, row)
            if last:
                break
    return _save_final(run)
