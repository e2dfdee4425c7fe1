"""The LiDAR's mounting: level a vehicle's cloud to the detector's convention before voxelising.

The detector learnt its streets from a LiDAR :data:`SENSOR_HEIGHT_M` (1.73 m, KITTI's and the
simulator's) above a level road. A rig mounted higher or lower, or pitched, sees the same street
moved and tilted, and the detector misses its cars or boxes the rising road (issue #26). So the
vehicle moves its cloud into the **detector frame** first: the same origin in x and y, z up
along the ground's normal, the ground :data:`SENSOR_HEIGHT_M` below the origin. Every payload
then shares one sensor convention, and the edge fuses it as any other.

A :class:`Mounting` is the sensor's height above the ground and its pitch and roll against it:
from the vehicle's calibration where it has one, else :func:`fit_ground` finds the ground plane
in the cloud itself (RANSAC over the returns below the sensor near the car, refined by least
squares). :func:`levelling` gives ``T_det_lidar (4, 4)``; :func:`level_frame` applies it to a
:class:`~fcooper.frames.Frame`: points into the detector frame, and the pose becomes the
detector frame's, ``T_world_det = T_world_lidar @ inv(T_det_lidar)``, so that alignment by
poses, labels in the world frame and evaluation stay exact.

Frames and units: points ``(N, >= 3)`` x forward, y left, z up, metres, LiDAR frame; angles in
radians; pitch positive nose down (the forward ground rises in the cloud), roll positive left
side up, with ``R_det_lidar = Ry(pitch) Rx(roll)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from fcooper.errors import ConfigError
from fcooper.frames import Frame
from fcooper.geometry import invert, matrix_to_pose, pose_to_matrix, rotation_matrix

__all__ = [
    "MOUNTING_HELP",
    "SENSOR_HEIGHT_M",
    "Mounting",
    "auto_level",
    "fit_ground",
    "level_frame",
    "leveller",
    "levelling",
    "move_frame",
]

#: The sensor height above the ground the detector was trained at (metres).
SENSOR_HEIGHT_M = 1.73

# Where the ground is looked for: returns within this horizontal range of the sensor and
# below it; a plane is ground when its normal is within _MAX_TILT of the sensor's z axis.
_GROUND_RANGE_M = 20.0
_MAX_TILT = math.radians(15.0)
_INLIER_M = 0.08
_TRIALS = 200
_SAMPLE = 8_000  # candidate returns at most (a 64-beam cloud has ~50k below the sensor)


@dataclass(frozen=True)
class Mounting:
    """The LiDAR against the ground: ``height_m`` of its optical centre above it, ``pitch``
    and ``roll`` (radians) of its axes against the ground plane. ``inliers``: for a fitted
    mounting, the share of the candidate returns on the plane (None for a calibration)."""

    height_m: float
    pitch: float = 0.0
    roll: float = 0.0
    inliers: float | None = None


def levelling(mounting: Mounting) -> npt.NDArray[np.float64]:
    """``T_det_lidar (4, 4)``: rotate by the mounting's pitch and roll about the sensor, then
    shift z so that the ground lies :data:`SENSOR_HEIGHT_M` below the origin."""
    T = np.eye(4)
    T[:3, :3] = rotation_matrix(mounting.roll, mounting.pitch, 0.0)
    T[2, 3] = mounting.height_m - SENSOR_HEIGHT_M
    return T


def fit_ground(points: npt.NDArray[np.floating], *, seed: int = 0) -> Mounting | None:
    """The ground plane of one cloud as a :class:`Mounting`, or None where no plane near the
    sensor is level enough (within 15 deg) and carries at least 10 % of the returns below the
    sensor within 20 m. Deterministic for a given ``seed``."""
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    near = (np.hypot(xyz[:, 0], xyz[:, 1]) < _GROUND_RANGE_M) & (xyz[:, 2] < -0.3)
    candidates = xyz[near]
    if len(candidates) < 50:
        return None
    rng = np.random.default_rng(seed)
    if len(candidates) > _SAMPLE:  # an even subsample, in the cloud's own order
        candidates = candidates[:: math.ceil(len(candidates) / _SAMPLE)]
    triples = candidates[rng.integers(0, len(candidates), (_TRIALS, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-9
    normals = normals[ok] / length[ok, None]
    normals *= np.sign(normals[:, 2:3] + 1e-12)  # pointing up, out of the ground
    offsets = -np.einsum("ij,ij->i", normals, triples[ok, 0])
    level = normals[:, 2] > math.cos(_MAX_TILT)
    if not level.any():
        return None
    normals, offsets = normals[level], offsets[level]
    # a plane below the sensor (offset > 0: the origin is above it), most returns on it
    distance = np.abs(candidates @ normals.T + offsets)
    counts = (distance < _INLIER_M).sum(axis=0) * (offsets > 0)
    best = int(np.argmax(counts))
    on_plane = candidates[distance[:, best] < _INLIER_M]
    if len(on_plane) < max(50, 0.1 * len(candidates)):
        return None
    normal, offset = _refine(on_plane)
    return Mounting(
        height_m=float(offset),
        pitch=float(-math.asin(np.clip(normal[0], -1.0, 1.0))),
        roll=float(math.atan2(normal[1], normal[2])),
        inliers=float(len(on_plane) / len(candidates)),
    )


def _refine(on_plane: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], float]:
    """Least-squares plane through ``on_plane (M, 3)``: unit normal (z up) and the origin's
    distance above it."""
    centre = on_plane.mean(axis=0)
    _, _, vt = np.linalg.svd(on_plane - centre, full_matrices=False)
    normal = vt[2] * np.sign(vt[2, 2])
    return normal, float(-normal @ centre)


def level_frame(frame: Frame, mounting: Mounting) -> Frame:
    """``frame`` in the detector frame: its points (intensity kept) moved by
    :func:`levelling`, its believed and true poses those of the detector frame."""
    return move_frame(frame, levelling(mounting))


def move_frame(frame: Frame, T: npt.NDArray[np.float64]) -> Frame:
    """``frame`` seen from another sensor frame ``T (4, 4)`` away (``T_new_lidar``): points
    moved by ``T``, poses by its inverse, so that nothing moves in the world. (With the inverse
    of a :func:`levelling`, a level cloud as a rig with that mounting would record it.)"""
    points = frame.points.copy()
    points[:, :3] = (points[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(points.dtype)
    back = invert(T)

    def moved(pose: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return matrix_to_pose(pose_to_matrix(pose) @ back)

    noise = frame.pose_noise
    if noise is not None:
        noise = replace(noise, true_pose=moved(noise.true_pose))
    return replace(frame, points=points, pose=moved(frame.pose), pose_noise=noise)


def auto_level(frame: Frame) -> Frame:
    """``frame`` levelled by the ground :func:`fit_ground` finds in it; as it is where none is
    found (then the detector sees the cloud as the sensor gave it)."""
    mounting = fit_ground(frame.points)
    return frame if mounting is None else level_frame(frame, mounting)


#: What a ``--mounting`` option takes (the command lines' help).
MOUNTING_HELP = (
    "The LiDAR's mounting, to level each cloud to the detector's (1.73 m above a level road): "
    "'off' (as recorded), 'auto' (the ground plane fitted in each cloud) or "
    "'HEIGHT[,PITCH,ROLL]' (metres; degrees, pitch positive nose down)."
)


def leveller(spec: str) -> Callable[[Frame], Frame] | None:
    """The frame transform of a ``--mounting`` value (:data:`MOUNTING_HELP`): None for
    ``off``, :func:`auto_level` for ``auto``, else that calibration for every frame.

    Raises: :class:`~fcooper.errors.ConfigError` for anything else."""
    text = spec.strip().lower()
    if text == "off":
        return None
    if text == "auto":
        return auto_level
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if not 1 <= len(values) <= 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"mounting must be off, auto or HEIGHT[,PITCH,ROLL], got {spec!r}")
    height, pitch, roll = [*values, 0.0, 0.0][:3]
    if not 0.2 <= height <= 10.0 or abs(pitch) > 45 or abs(roll) > 45:
        raise ConfigError(
            f"mounting: height within 0.2-10 m and pitch, roll within 45 deg, got {spec!r}"
        )
    calibration = Mounting(height, math.radians(pitch), math.radians(roll))
    return lambda frame: level_frame(frame, calibration)
