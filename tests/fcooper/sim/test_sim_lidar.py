"""Sensor geometry and the return model, checked through real Embree ray casts."""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np
import pytest

from fcooper.errors import SimError
from fcooper.geometry import invert, points_in_boxes, pose_to_matrix, transform_boxes
from fcooper.sim import (
    HDL64,
    VLP16,
    LidarModel,
    RayCaster,
    World,
    lidar_model,
    place_vehicle,
    scan,
)
from fcooper.sim.meshes import CONCRETE, cuboid
from fcooper.sim.vehicles import sample_vehicle

MakeWorld = Callable[..., World]  # the make_world fixture (conftest.py)


def _elevation_deg(points: np.ndarray) -> np.ndarray:
    return np.rad2deg(np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1])))


def test_beam_layouts() -> None:
    assert VLP16.n_beams == 16 and VLP16.n_azimuth == 1800 and VLP16.max_range_m == 100.0
    assert np.allclose(np.diff(VLP16.elevations_deg), -2.0)
    assert VLP16.elevations_deg[0] == 15.0 and VLP16.elevations_deg[-1] == -15.0
    assert HDL64.n_beams == 64 and HDL64.max_range_m == 120.0
    assert HDL64.elevations_deg[0] == 2.0 and HDL64.elevations_deg[-1] == pytest.approx(-24.8)
    assert HDL64.n_rays == 64 * 2083
    assert HDL64.azimuth_step_deg == pytest.approx(0.1728, abs=1e-3)
    dirs = VLP16.directions
    assert dirs.shape == (VLP16.n_rays, 3)
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    assert np.allclose(dirs[: VLP16.n_beams, 1], 0.0)  # first firing looks straight ahead
    assert lidar_model("hdl64") is HDL64
    with pytest.raises(Exception, match="vlp16"):
        lidar_model("hdl32")


def test_ground_ranges_per_beam(make_world: MakeWorld, exact_vlp16: LidarModel) -> None:
    # A -15 deg beam from 1.7 m hits flat ground 1.7 / tan(15 deg) = 6.34 m away.
    world = make_world()
    points = scan(world, exact_vlp16, [0, 0, 1.7, 0, 0, 0], np.random.default_rng(0)).points
    elevation = _elevation_deg(points)
    low = np.abs(elevation + 15.0) < 0.01
    assert low.sum() == VLP16.n_azimuth  # every firing of the lowest beam returns
    assert np.allclose(np.hypot(points[low, 0], points[low, 1]), 6.344, atol=2e-3)
    assert np.allclose(points[:, 2], -1.7, atol=2e-3)  # all returns are ground, 1.7 m below
    assert (elevation < 0).all()  # upward beams see nothing
    # -1 deg reaches the ground at 97.4 m (inside 100 m); nothing beyond max range.
    assert np.linalg.norm(points[:, :3], axis=1).max() <= VLP16.max_range_m
    assert (np.abs(elevation + 1.0) < 0.01).sum() == VLP16.n_azimuth


def test_points_are_in_the_lidar_frame(make_world: MakeWorld, exact_vlp16: LidarModel) -> None:
    # Sensor at (5, 3) facing north (yaw 90 deg); a wall whose near face is 10 m north of it.
    wall = cuboid((-20.0, 13.0, 0.0), (30.0, 13.3, 5.0), CONCRETE)
    world = make_world(scenery=[wall])
    pose = [5.0, 3.0, 1.7, 0.0, 0.0, np.pi / 2]
    points = scan(world, exact_vlp16, pose, np.random.default_rng(0)).points
    ahead = (np.abs(points[:, 1]) < 0.5) & (points[:, 2] > -1.0)
    assert ahead.sum() > 10
    assert np.allclose(points[ahead, 0], 10.0, atol=1e-3)
    assert points.dtype == np.float32 and points.shape[1] == 4


def test_noise_dropout_and_intensity(make_world: MakeWorld) -> None:
    wall = cuboid((10.0, -30.0, 0.0), (10.3, 30.0, 6.0), CONCRETE)
    world = make_world(scenery=[wall])
    result = scan(world, VLP16, [0, 0, 1.7, 0, 0, 0], np.random.default_rng(3))
    exact = scan(world, VLP16, [0, 0, 1.7, 0, 0, 0], np.random.default_rng(3))
    assert np.array_equal(result.points, exact.points)  # seeded, deterministic
    intensity = result.points[:, 3]
    assert intensity.min() >= 0.0 and intensity.max() <= 1.0 and intensity.std() > 0.01
    on_wall = (np.abs(result.points[:, 1]) < 0.3) & (result.points[:, 2] > -1.0)
    assert 0.005 < np.std(result.points[on_wall, 0] - 10.0) < 0.04  # ~2 cm range noise
    # Head-on concrete is brighter than grazing asphalt far away.
    ground = result.points[:, 2] < -1.6
    assert intensity[on_wall].mean() > intensity[ground].mean()
    full = VLP16.n_rays - (_elevation_deg(result.points) > 0).sum()
    assert len(result.points) < 0.995 * full  # some returns dropped


def test_own_vehicle_blocks_but_gives_no_points(
    make_world: MakeWorld, exact_hdl64: LidarModel, rng: np.random.Generator
) -> None:
    ego = place_vehicle("ego", sample_vehicle("car", rng, max_height=1.55), 0.0, 0.0, 0.3)
    world = make_world([ego])
    pose = np.array([0.0, 0.0, 1.73, 0.0, 0.0, 0.3])
    seen_by_others = scan(world, exact_hdl64, [15.0, 0.0, 1.73, 0, 0, np.pi], rng)
    assert seen_by_others.hits["ego"] > 0
    own = scan(world, exact_hdl64, pose, rng, exclude="ego")
    assert "ego" not in own.hits and (own.object_index != 0).all()
    box = transform_boxes(ego.box[None], invert(pose_to_matrix(pose)))
    assert not points_in_boxes(own.points, box).any()
    free = scan(make_world(), exact_hdl64, pose, rng)
    assert len(own.points) < len(free.points)  # the roof shadows the ground next to the car


def test_missing_embree_fails_loudly(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "embreex", None)
    with pytest.raises(SimError, match="embreex"):
        RayCaster(np.zeros((3, 3)), np.array([[0, 1, 2]]))
