"""Sets of receiver samples drawn from simulated (or recorded) frame directories.

A :class:`DataSpec` names which scenes a split holds: for every (scenario, sensor) pair, its
first ``scenes`` seeds in the split's range (:func:`fcooper.sim.split_seeds`). The range is dealt
out round-robin over *all* known pairs (``SCENARIOS x LIDARS``), so scene ``j`` of a pair always
has the same seed, whatever ``scenes`` is and whichever pairs a run selects; the extra training
scenarios (the residential street) are dealt the same way from the range's end. :func:`scene_set`
simulates missing scenes into
``root/sim<version>/<split>/<scenario>-<lidar>-s<seed>-v<vehicles>-f<frames>[-noise...][-<rate>hz][-mount<h>m]``
(``version`` is :data:`fcooper.sim.SIM_VERSION`: scenes of an older simulator are never read;
delete their ``sim<n>`` folders to reclaim the space)
(written under a temporary name and renamed when complete, so an interrupted run never leaves
a half scene behind) and indexes every (capture, receiver) pair. Samples are read from disk on
demand.

Where the cache lives when no option names it: :func:`default_data_root` — ``$FCOOPER_DATA``
if set, else ``$XDG_CACHE_HOME/fcooper/data``, else ``~/.cache/fcooper/data``; never a path
relative to the current directory, so the commands and benchmark scripts run from anywhere and
share one cache.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from pathlib import Path

from fcooper.errors import ConfigError
from fcooper.frames import FrameSource, open_frames
from fcooper.lab.samples import GroundTruth, Sample, make_samples
from fcooper.mounting import leveller
from fcooper.sim import (
    LIDARS,
    SCENARIOS,
    SIM_VERSION,
    TRAIN_EXTRA_SCENARIOS,
    SimConfig,
    simulate,
    split_seeds,
)
from fcooper.voxel import VoxelGrid

__all__ = [
    "DATA_ENV",
    "DataSpec",
    "SceneSet",
    "default_data_root",
    "labelled_samples",
    "scene_set",
    "split_captures",
]

log = logging.getLogger(__name__)

#: Environment variable naming the simulated-scene cache (see :func:`default_data_root`).
DATA_ENV = "FCOOPER_DATA"


def default_data_root() -> Path:
    """The simulated-scene cache used when no ``--data-root`` / ``--data`` is given:
    ``$FCOOPER_DATA`` if set (and not empty), else ``$XDG_CACHE_HOME/fcooper/data``, else
    ``~/.cache/fcooper/data``. Resolved when called, never relative to the current directory
    (a relative ``$FCOOPER_DATA`` is made absolute against it once, here)."""
    explicit = os.environ.get(DATA_ENV)
    if explicit:
        return Path(explicit).expanduser().absolute()
    cache = os.environ.get("XDG_CACHE_HOME")
    base = Path(cache) if cache and Path(cache).is_absolute() else Path.home() / ".cache"
    return base / "fcooper" / "data"


@dataclass(frozen=True)
class DataSpec:
    """Which simulated scenes make a split (see the module docstring)."""

    root: Path
    scenes: int
    frames: int = 4
    vehicles: int = 3
    scenarios: tuple[str, ...] = ("multi-lane", "intersection", "parking-lot")
    lidars: tuple[str, ...] = ("vlp16", "hdl64")
    pose_noise_m: float = 0.0  # GPS error sigma written into the believed poses
    pose_noise_deg: float = 0.0  # IMU error sigma
    rate_hz: float = 1.0

    def directory(self, split: str, config: SimConfig) -> Path:
        """Where the scene of ``config`` is cached (under this simulator's generation)."""
        name = (
            f"{config.scenario}-{config.lidar}-s{config.seed}-v{config.vehicles}-f{config.frames}"
        )
        if config.pose_noise_m or config.pose_noise_deg:
            name += f"-noise{config.pose_noise_m:g}m{config.pose_noise_deg:g}deg"
        if config.rate_hz != 1.0:
            name += f"-{config.rate_hz:g}hz"
        if config.mount_height_m is not None:
            name += f"-mount{config.mount_height_m:g}m"
        return self.root / f"sim{SIM_VERSION}" / split / name

    def configs(self, split: str) -> list[SimConfig]:
        """The simulator configurations of ``split``, in a fixed order.

        The paper's scenarios take the split's seeds from its start, interleaved scenario by
        sensor; the extra training scenarios (:data:`TRAIN_EXTRA_SCENARIOS`) take theirs from
        its end, interleaved the same way, so adding one changes no earlier scene and no two
        scenes share a seed (and so their noise draws)."""
        seeds = split_seeds(split)
        pairs = [(s, li) for s in SCENARIOS for li in LIDARS]
        extra = [(s, li) for s in TRAIN_EXTRA_SCENARIOS for li in LIDARS]
        wanted = {s for s in self.scenarios if s in TRAIN_EXTRA_SCENARIOS}
        share = len(pairs) + (len(extra) if wanted else 0)
        if self.scenes * share > len(seeds):
            most = len(seeds) // share
            raise ConfigError(
                f"scenes must be at most {most} (the {split} split holds {most} scenes per "
                f"scenario and sensor), got {self.scenes}"
            )
        out = []
        for scenario, lidar in ((s, li) for s in self.scenarios for li in self.lidars):
            if (scenario, lidar) in pairs:
                k, n = pairs.index((scenario, lidar)), len(pairs)
                pick = [seeds[j * n + k] for j in range(self.scenes)]
            elif (scenario, lidar) in extra:
                k, n = extra.index((scenario, lidar)), len(extra)
                pick = [seeds[-1 - (j * n + k)] for j in range(self.scenes)]
            else:
                raise ConfigError(f"unknown scenario or sensor: {scenario!r}, {lidar!r}")
            for seed in pick:
                out.append(
                    SimConfig(
                        scenario=scenario,
                        vehicles=self.vehicles,
                        frames=self.frames,
                        lidar=lidar,
                        seed=seed,
                        rate_hz=self.rate_hz,
                        pose_noise_m=self.pose_noise_m,
                        pose_noise_deg=self.pose_noise_deg,
                    )
                )
        return out


class SceneSet(Sequence[Sample]):
    """Indexable receiver samples over several frame directories."""

    def __init__(
        self,
        sources: Sequence[FrameSource],
        grid: VoxelGrid,
        min_points: int,
        rule: GroundTruth,
        labelled_only: bool = False,
        captures: Sequence[Collection[int] | None] | None = None,
    ) -> None:
        """``labelled_only``: index only the captures that have ground truth (evaluation and
        training on recorded data, where unlabelled frames are common); otherwise a capture
        without labels has none (every detection would be false). ``captures``: per source,
        the capture indices to use (``None``: all), e.g. a train/val split of one directory."""
        self.sources = list(sources)
        self.grid, self.min_points, self.rule = grid, min_points, rule
        chosen: list[set[int] | None] = (
            [None if c is None else set(c) for c in captures]
            if captures is not None
            else [None] * len(self.sources)
        )
        self._index = [
            (s, i, vid)
            for s, source in enumerate(self.sources)
            for i in source.indices()
            if (chosen[s] is None or i in chosen[s])  # type: ignore[operator]
            and (not labelled_only or source.has_labels(i))
            for vid in source.vehicle_ids
            if i in source.indices(vid)
        ]

    def __len__(self) -> int:
        return len(self._index)

    def __getitem__(self, k: int) -> Sample:  # type: ignore[override]
        s, index, vid = self._index[k]
        source = self.sources[s]
        scene = source.scene
        (sample,) = make_samples(
            source.frames_at(index),
            source.labels(index) or [],
            self.grid,
            self.min_points,
            self.rule,
            scene=scene.name,
            scenario=scene.scenario or "recorded",
            lidar=scene.lidar,
            receivers=[vid],
            view=source.view(index),
        )
        return sample

    def describe(self) -> list[str]:
        """Scene names (``<scenario>-s<seed>`` for simulated ones) in order, for manifests."""
        return [f"{s.scene.name}/{s.scene.lidar}" for s in self.sources]


def scene_set(
    split: str,
    spec: DataSpec,
    grid: VoxelGrid,
    min_points: int,
    rule: GroundTruth,
    extra: Sequence[Path] = (),
    progress: Callable[[int, int], None] | None = None,
) -> SceneSet:
    """Simulate what is missing of ``split`` under ``spec.root`` and index its samples."""
    configs = spec.configs(split)
    dirs = []
    for n, config in enumerate(configs):
        target = spec.directory(split, config)
        if not (target / "scene.json").exists():
            tmp = target.with_name(f".{target.name}.tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            log.info("simulating %s", target)
            simulate(config, tmp)
            tmp.replace(target)
        dirs.append(target)
        if progress is not None:
            progress(n + 1, len(configs))
    sources = [open_frames(d) for d in [*dirs, *extra]]
    return SceneSet(sources, grid, min_points, rule)


def split_captures(source: FrameSource, val_share: float) -> tuple[list[int], list[int]]:
    """``(train, val)`` labelled capture indices of a recorded directory: the last
    ``ceil(val_share * n)`` labelled captures (in index order, so neighbouring captures of a
    drive stay on one side) are validation, the rest training; a directory with a single
    labelled capture trains and validates on it."""
    labelled = [i for i in source.indices() if source.has_labels(i)]
    if len(labelled) < 2 or val_share <= 0:
        return labelled, labelled if len(labelled) < 2 else []
    n_val = min(len(labelled) - 1, max(1, math.ceil(val_share * len(labelled))))
    return labelled[:-n_val], labelled[-n_val:]


def labelled_samples(
    path: Path, grid: VoxelGrid, min_points: int, mounting: str = "off"
) -> list[Sample]:
    """Every labelled receiver sample of the recorded frame directory ``path`` (any layout
    :func:`fcooper.frames.open_frames` reads, e.g. KITTI), cooperative ground truth; each cloud
    levelled by ``mounting`` first (:func:`fcooper.mounting.leveller`)."""
    source = open_frames(path)
    source.frame_transform = leveller(mounting)
    return list(SceneSet([source], grid, min_points, GroundTruth.COOPERATIVE, True))
