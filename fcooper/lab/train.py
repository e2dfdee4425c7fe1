"""Training loop of the detector on simulated scenes (``fcooper train``).

Data: frame directories (DESIGN.md §4). By default ``train`` simulates them itself from the
train seeds of :mod:`fcooper.sim.splits` into ``OUT/data`` (once; an existing complete scene is
reused), so a run needs nothing but this repository. Each sample is one receiver at one capture
(:mod:`fcooper.lab.samples`), with its neighbours attached so that fused training can reuse the
loop.

Outputs in ``OUT``: ``checkpoint.pt`` (model + optimiser + step, for ``--resume``), ``log.jsonl``
and ``log.csv`` (loss terms, learning rate, validation AP), and the final weights ``PRESET.pt``
with its manifest (:mod:`fcooper.model.weights`).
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
from fcooper.geometry import bev_iou
from fcooper.lab.datasets import DataSpec, scene_set
from fcooper.lab.evaluate import quick_ap
from fcooper.lab.fused_inputs import make_train_input
from fcooper.lab.samples import GroundTruth
from fcooper.model import Detector, assign_targets, detection_loss, get_preset
from fcooper.model.refine import refinement_loss
from fcooper.model.weights import init_from, save_weights

__all__ = ["TRAIN_MODES", "TrainConfig", "TrainResult", "train"]

# Modes that change the features the RPN sees; late fusion reuses the single-vehicle model.
TRAIN_MODES = ("none", "vff", "sff", "raw")

log = logging.getLogger(__name__)

Progress = Callable[[int, int, dict[str, float]], None]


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

    def __post_init__(self) -> None:
        for name in ("scenes", "frames", "steps", "batch_size", "checkpoint_every", "val_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        get_preset(self.preset)  # raises ConfigError for an unknown preset
        unknown = set(self.fusion_modes) - set(TRAIN_MODES)
        if not self.fusion_modes or unknown:
            raise ConfigError(f"fusion modes must be among {', '.join(TRAIN_MODES)}, got {unknown}")
        if self.pose_noise_m < 0 or self.pose_noise_deg < 0:
            raise ConfigError("pose noise sigmas must be >= 0")


@dataclass(frozen=True)
class TrainResult:
    weights: Path
    manifest: dict[str, Any]


def _targets(detector: Detector, gt: torch.Tensor, ignore: torch.Tensor) -> Any:
    """Anchor labels; anchors mostly covering an ignore box become 'ignored', not negatives."""
    cfg = detector.config
    targets = assign_targets(detector.anchors.cpu(), gt, cfg)
    if len(ignore):
        near_ignored = bev_iou(detector.anchors.cpu().numpy(), ignore.numpy()).max(axis=1) > 0.3
        labels = targets.labels.clone()
        labels[torch.from_numpy(near_ignored) & (labels == 0)] = -1
        targets = type(targets)(labels, targets.deltas)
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


def train(
    config: TrainConfig,
    progress: Progress | None = None,
    resume: bool = False,
    data_progress: Callable[[int, int], None] | None = None,
) -> TrainResult:
    """Run (or resume) training; returns the final weights and manifest."""
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    detector = Detector(get_preset(config.preset))
    init_record: dict[str, Any] | None = None
    if config.init_weights is not None:
        start_from = init_from(detector, config.init_weights)
        if start_from.fresh:
            log.info("not in %s, trained from scratch: %s", config.init_weights, start_from.fresh)
        init_record = {
            "file": str(config.init_weights),
            "sha256": start_from.sha256,
            "fresh_tensors": start_from.fresh,
            "grown_tensors": start_from.grown,
            "rescaled_tensors": start_from.rescaled,
            # The recipe of the weights this run starts from (and of theirs, nested), so the
            # chain is reproducible.
            **{
                k: start_from.manifest[k]
                for k in ("command", "train_seeds", "metrics", "train_seconds", "init_weights")
                if k in start_from.manifest
            },
        }
    grid = detector.config.grid
    spec = DataSpec(
        config.data_root or out / "data",
        config.scenes,
        config.frames,
        config.vehicles,
        config.scenarios,
        config.lidars,
    )
    val_spec = replace(spec, scenes=config.val_scenes)
    train_set = scene_set(
        "train", spec, grid, config.min_points, GroundTruth.OWN, config.data, data_progress
    )
    val_set = scene_set("val", val_spec, grid, config.min_points, GroundTruth.OWN)
    log.info("train samples %d, val samples %d", len(train_set), len(val_set))

    opt = torch.optim.AdamW(detector.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    # 10 % warm-up, but at least two steps: OneCycleLR divides by the warm-up length.
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt,
        max_lr=config.lr,
        total_steps=config.steps,
        pct_start=min(0.5, max(0.1, 2.0 / config.steps)),
    )
    step = 0
    ckpt = out / "checkpoint.pt"
    if resume and ckpt.exists():
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        if state.get("preset") != config.preset or state.get("steps") != config.steps:
            raise ConfigError(
                f"{ckpt}: made for preset {state.get('preset')!r} with --steps "
                f"{state.get('steps')}; resume with the same preset and steps"
            )
        detector.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step = int(state["step"])
        log.info("resumed from %s at step %d", ckpt, step)
    logger = _Logger(out)
    pose_noise = (config.pose_noise_m, config.pose_noise_deg)
    start = time.perf_counter()
    per_epoch = max(len(train_set) // config.batch_size, 1)
    best_ap = float("nan")
    while step < config.steps:
        epoch = step // per_epoch
        batches = _batches(len(train_set), config.batch_size, config.seed, epoch)
        for batch in batches[step % per_epoch :]:
            detector.train()
            rng = np.random.default_rng([config.seed, step])
            gen = torch.Generator().manual_seed(config.seed * 1_000_003 + step)
            maps, targets = [], []
            for i in batch:
                mode = config.fusion_modes[int(rng.integers(len(config.fusion_modes)))]
                item = make_train_input(
                    detector, train_set[i], mode, rng, gen, config.min_points, pose_noise
                )
                maps.append(item.spatial)
                targets.append(_targets(detector, item.gt, item.ignore))
            scores, deltas, refine_maps = detector.rpn_maps(torch.stack(maps))
            loss = detection_loss(scores, deltas, targets, detector.config)
            total, refine = loss.total, torch.zeros(())
            if detector.refiner is not None:
                refine = refinement_loss(
                    detector.refiner,
                    refine_maps,
                    deltas,
                    targets,
                    detector.anchors,
                    detector.config,
                    gen,
                )
                total = total + detector.config.refine_weight * refine
            opt.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(detector.parameters(), 10.0)
            opt.step()
            sched.step()
            step += 1
            row: dict[str, float] = {
                "step": step,
                "epoch": epoch,
                "loss": total.item(),
                "negatives": loss.negatives.item(),
                "positives": loss.positives.item(),
                "regression": loss.regression.item(),
                "refine": refine.item(),
                "lr": float(sched.get_last_lr()[0]),
                "seconds": time.perf_counter() - start,
            }
            if step % config.val_every == 0 or step == config.steps:
                row["val_ap"] = best_ap = quick_ap(detector, val_set)
            if step % 10 == 0 or "val_ap" in row:
                logger.write(row)
            if step % config.checkpoint_every == 0 or step == config.steps:
                _checkpoint(ckpt, detector, opt, sched, step, config.steps)
            if progress is not None:
                progress(step, config.steps, row)
            if step >= config.steps:
                break

    weights = config.weights_out or out / f"{config.preset}.pt"
    manifest = {
        "command": config.command,
        "train": {
            k: (str(v) if isinstance(v, Path) else v)
            for k, v in asdict(config).items()
            if k not in ("out", "weights_out", "data", "command", "init_weights", "data_root")
        },
        "train_seeds": train_set.describe(),
        "val_seeds": val_set.describe(),
        "metrics": {"val_ap_bev_0.7_own": best_ap},
        "init_weights": init_record,
        "train_seconds": round(time.perf_counter() - start, 1),
        "torch": torch.__version__,
    }
    written = save_weights(detector.eval(), weights, manifest)
    return TrainResult(weights, written)
