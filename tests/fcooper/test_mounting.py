"""fcooper.mounting: the ground found in a cloud, and a tilted or raised cloud levelled back to
the detector's convention without moving anything in the world."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from fcooper.errors import ConfigError
from fcooper.frames import Frame, PoseNoise, open_frames
from fcooper.geometry import pose_to_matrix, transform_points
from fcooper.mounting import (
    SENSOR_HEIGHT_M,
    Mounting,
    fit_ground,
    level_frame,
    leveller,
    levelling,
)


def _street(height: float, seed: int = 0) -> npt.NDArray[np.float32]:
    """``(N, 4)``: a level road ``height`` below the sensor (returns out to 40 m, 2 cm of
    noise), a wall along it, two parked cars and some returns above the sensor; level frame."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(4.0, 1600.0, 30_000))
    a = rng.uniform(-math.pi, math.pi, r.size)
    ground = np.c_[r * np.cos(a), r * np.sin(a), rng.normal(-height, 0.02, r.size)]
    wall = np.c_[rng.uniform(-30, 30, 4000), np.full(4000, 7.0), rng.uniform(-height, 2.0, 4000)]
    cars = np.concatenate(
        [
            np.c_[rng.uniform(x, x + 4.5, 1500), rng.uniform(4.0, 5.8, 1500),
                  rng.uniform(-height, -height + 1.5, 1500)]
            for x in (3.0, 9.0)
        ]
    )  # fmt: skip
    above = np.c_[rng.uniform(-20, 20, (2000, 2)), rng.uniform(0.5, 6.0, 2000)]
    xyz = np.concatenate([ground, wall, cars, above])
    return np.c_[xyz, rng.uniform(0, 1, len(xyz))].astype(np.float32)


def _mounted(level: npt.NDArray[np.float32], mounting: Mounting) -> npt.NDArray[np.float32]:
    """What a sensor with ``mounting`` sees of the level cloud (at SENSOR_HEIGHT_M)."""
    T = np.linalg.inv(levelling(mounting))
    out = level.copy()
    out[:, :3] = transform_points(level[:, :3].astype(np.float64), T)
    return out


def test_a_level_sensor_is_found_level_at_its_height() -> None:
    for height in (1.5, 1.73, 2.1):
        found = fit_ground(_street(height))
        assert found is not None
        assert found.height_m == pytest.approx(height, abs=0.01)
        assert abs(found.pitch) < math.radians(0.2) and abs(found.roll) < math.radians(0.2)
        assert found.inliers is not None and found.inliers > 0.5


@pytest.mark.parametrize(
    ("pitch_deg", "roll_deg", "raise_m"),
    [(4.0, 0.0, 0.0), (-4.0, 2.0, 0.4), (0.0, -4.0, -0.4), (3.4, 0.0, 0.27)],
)
def test_a_tilted_or_raised_cloud_is_levelled_back(
    pitch_deg: float, roll_deg: float, raise_m: float
) -> None:
    """The mounting is recovered (0.15 deg, 1.5 cm) and levelling puts every return back
    where the level sensor at 1.73 m has it (within 3 cm out to 40 m)."""
    level = _street(SENSOR_HEIGHT_M)
    truth = Mounting(SENSOR_HEIGHT_M + raise_m, math.radians(pitch_deg), math.radians(roll_deg))
    seen = _mounted(level, truth)
    found = fit_ground(seen)
    assert found is not None
    assert found.height_m == pytest.approx(truth.height_m, abs=0.015)
    assert found.pitch == pytest.approx(truth.pitch, abs=math.radians(0.15))
    assert found.roll == pytest.approx(truth.roll, abs=math.radians(0.15))
    frame = Frame("car0", 0, 0.0, seen, np.zeros(6))
    back = level_frame(frame, found).points
    assert np.abs(back[:, :3] - level[:, :3]).max() < 0.03
    assert np.array_equal(back[:, 3], level[:, 3])  # intensity untouched


def test_levelling_moves_nothing_in_the_world() -> None:
    """Points and poses move together: every return lands at the same world position, for the
    believed pose and the true one."""
    points = _mounted(_street(1.73), Mounting(2.0, math.radians(3.0), math.radians(-1.0)))
    pose = np.array([12.0, -3.0, 2.0, 0.01, 0.02, 0.7])
    true_pose = pose + np.array([0.1, -0.1, 0.0, 0.0, 0.0, 0.01])
    frame = Frame("car0", 3, 3.0, points, pose, PoseNoise(0.1, 0.5, true_pose))
    levelled = level_frame(frame, Mounting(2.0, math.radians(3.0), math.radians(-1.0)))
    assert levelled.pose_noise is not None
    for before, after in ((frame.pose, levelled.pose), (true_pose, levelled.pose_noise.true_pose)):
        world_before = transform_points(points[:, :3].astype(np.float64), pose_to_matrix(before))
        world_after = transform_points(
            levelled.points[:, :3].astype(np.float64), pose_to_matrix(after)
        )
        assert np.abs(world_before - world_after).max() < 1e-4
    assert frame.points is not levelled.points and levelled.points.dtype == np.float32


def test_no_ground_no_mounting() -> None:
    """Returns only above the sensor, or a 'ground' steeper than 15 deg: nothing is guessed."""
    rng = np.random.default_rng(1)
    above = np.c_[rng.uniform(-10, 10, (3000, 2)), rng.uniform(0.5, 3, 3000), np.zeros(3000)]
    assert fit_ground(above.astype(np.float32)) is None
    steep = _mounted(_street(1.73), Mounting(1.73, math.radians(30.0), 0.0))
    assert fit_ground(steep) is None
    assert fit_ground(np.zeros((10, 4), np.float32)) is None


@pytest.mark.parametrize(
    ("spec", "height", "pitch_deg"),
    [("off", None, None), ("auto", 2.0, 3.0), ("2.0,3.0", 2.0, 3.0), ("2.0,3,0", 2.0, 3.0)],
)
def test_the_option_off_auto_or_a_calibration(
    spec: str, height: float | None, pitch_deg: float | None
) -> None:
    """``--mounting``: off leaves frames alone; auto and the rig's calibration level a cloud
    recorded 2.0 m up and pitched 3 deg alike."""
    level = _street(SENSOR_HEIGHT_M)
    frame = Frame("car0", 0, 0.0, _mounted(level, Mounting(2.0, math.radians(3.0))), np.zeros(6))
    transform = leveller(spec)
    if height is None:
        assert transform is None
        return
    assert transform is not None
    assert np.abs(transform(frame).points[:, :3] - level[:, :3]).max() < 0.03


@pytest.mark.parametrize("spec", ["on", "1,2,3,4", "0.1", "2,60", "nan", ""])
def test_a_bad_mounting_is_refused(spec: str) -> None:
    with pytest.raises(ConfigError, match="mounting"):
        leveller(spec)


def test_a_frame_source_levels_every_frame_it_reads(tmp_path: Path) -> None:
    """FrameSource.frame_transform applies to read() and frames_at() alike."""
    from fcooper.sim import SimConfig, simulate

    simulate(SimConfig("multi-lane", 2, 1, "vlp16", 5), tmp_path)
    source = open_frames(tmp_path)
    raw = source.read("car0", 0)
    source.frame_transform = leveller("1.5")  # as if the rig sat 1.5 m up: lifted 0.23 m
    lifted = source.read("car0", 0)
    assert np.allclose(lifted.points[:, 2], raw.points[:, 2] - 0.23, atol=1e-5)
    assert lifted.pose[2] == pytest.approx(raw.pose[2] + 0.23)
    together = source.frames_at(0)
    assert set(together) == {"car0", "car1"}
    assert np.array_equal(together["car0"].points, lifted.points)
