"""The run loop: scan every connected vehicle at every capture time, label, write a directory.

:func:`simulate_frames` yields scene steps in memory (training generates scenes on the fly with
it); :func:`simulate` writes them out as the frame directory of docs/formats.md. Capture ``k`` of
every vehicle is at ``t = k / rate_hz`` on the shared scenario clock.

Random streams (numpy ``SeedSequence`` entropy; no global RNG anywhere):

- ``(seed, 0, scenario index)``: the layout (:mod:`fcooper.sim.scenarios`);
- ``(seed, 1, frame, vehicle index)``: that scan's dropout, range and intensity noise;
- ``(seed, 2, frame, vehicle index)``: that frame's GPS/IMU pose error.

The streams are independent, so adding pose noise leaves the points bit-identical.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fcooper.errors import SimError
from fcooper.frames import (
    Frame,
    Label,
    PoseNoise,
    SceneInfo,
    write_frame,
    write_labels,
    write_scene,
)
from fcooper.geometry import perturb_pose
from fcooper.sim.config import SimConfig
from fcooper.sim.lidar import lidar_model
from fcooper.sim.scan import scan
from fcooper.sim.scenario import Scenario
from fcooper.sim.scenarios import build_scenario

__all__ = ["SimSummary", "simulate", "simulate_frames"]

log = logging.getLogger(__name__)

SCAN_STREAM, POSE_STREAM = 1, 2
Step = tuple[int, dict[str, Frame], list[Label]]


@dataclass(frozen=True)
class SimSummary:
    """What :func:`simulate` wrote: steps, vehicles, points over all frames, wall time (s)."""

    out: Path
    frames: int
    vehicles: int
    points: int
    seconds: float


def _stream(config: SimConfig, stream: int, frame: int, vehicle: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([config.seed, stream, frame, vehicle]))


def _noisy_pose(
    config: SimConfig, true_pose: npt.NDArray[np.float64], frame: int, vehicle: int
) -> tuple[npt.NDArray[np.float64], PoseNoise | None]:
    """The believed pose: true pose + N(0, sigma_m) per axis and N(0, sigma_deg) per angle."""
    if config.pose_noise_m == 0 and config.pose_noise_deg == 0:
        return true_pose, None
    rng = _stream(config, POSE_STREAM, frame, vehicle)
    believed = perturb_pose(true_pose, config.pose_noise_m, np.deg2rad(config.pose_noise_deg), rng)
    noise = PoseNoise(config.pose_noise_m, config.pose_noise_deg, true_pose.copy())
    return believed, noise


def simulate_frames(config: SimConfig, scenario: Scenario | None = None) -> Iterator[Step]:
    """Scene steps ``(index, {vehicle_id: Frame}, labels)`` for ``index`` in 0..frames-1.

    ``scenario`` defaults to :func:`build_scenario(config) <build_scenario>`. Frames hold
    LiDAR-frame points generated from the true pose; ``Frame.pose`` is the believed pose.
    Labels are the objects within :data:`~fcooper.sim.scenario.LABEL_RADIUS_M` of some
    connected vehicle (connected vehicles included), world frame, with the returns each vehicle
    got from them (vehicles with 0 returns left out).
    """
    scenario = scenario if scenario is not None else build_scenario(config)
    sensor = lidar_model(config.lidar)
    height = sensor.mount_height_m if config.mount_height_m is None else config.mount_height_m
    for index in range(config.frames):
        t = index / config.rate_hz
        rays = sensor.n_rays * len(scenario.connected)
        world = scenario.world_at(t, radius=sensor.max_range_m + 20.0, rays_per_step=rays)
        frames: dict[str, Frame] = {}
        hits: dict[str, dict[str, int]] = {}
        for v, vid in enumerate(scenario.connected):
            true_pose = scenario.lidar_pose(vid, t, height)
            rng = _stream(config, SCAN_STREAM, index, v)
            result = scan(world, sensor, true_pose, rng, exclude=vid)
            pose, noise = _noisy_pose(config, true_pose, index, v)
            frames[vid] = Frame(vid, index, t, result.points, pose, noise)
            for oid, n in result.hits.items():
                hits.setdefault(oid, {})[vid] = n
        labels = [
            Label(world.ids[i], world.boxes[i].copy(), world.classes[i], hits.get(world.ids[i], {}))
            for i in scenario.labelled(world)
        ]
        yield index, frames, labels


def simulate(
    config: SimConfig,
    out: Path,
    progress: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
) -> SimSummary:
    """Simulate ``config`` into the frame directory ``out`` (created; must be empty or new).

    Writes ``scene.json`` (name ``f"{scenario}-s{seed}"``), ``<vehicle_id>/<k>.bin|.json`` and
    ``labels/<k>.json``; calls ``progress(done, total)`` after each scene step.
    Raises SimError if ``out`` is a file or a non-empty directory (no silent overwrite:
    stale vehicle folders from an earlier run would be read back as part of the fleet).
    With ``overwrite``, a directory holding an earlier scene (a ``scene.json``) is deleted
    first; any other non-empty directory is still refused.
    """
    out = Path(out)
    if overwrite and out.is_dir() and (out / "scene.json").is_file():
        shutil.rmtree(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        hint = " (or pass --overwrite to replace an earlier scene)" if not overwrite else ""
        raise SimError(f"{out}: exists and is not an empty directory; choose a new path{hint}")
    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    write_scene(
        out,
        SceneInfo(
            config.scene_name,
            config.lidar,
            config.rate_hz,
            scenario=config.scenario,
            seed=config.seed,
        ),
    )
    total_points = 0
    for index, frames, labels in simulate_frames(config):
        for frame in frames.values():
            write_frame(out, frame)
            total_points += len(frame.points)
        write_labels(out, index, labels)
        if progress is not None:
            progress(index + 1, config.frames)
    seconds = time.perf_counter() - started
    log.info(
        "simulated %s: %d steps x %d vehicles, %d points in %.1f s",
        config.scene_name,
        config.frames,
        config.vehicles,
        total_points,
        seconds,
    )
    return SimSummary(out, config.frames, config.vehicles, total_points, seconds)
