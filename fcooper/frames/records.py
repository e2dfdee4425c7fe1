"""In-memory records of one frame directory (docs/formats.md, "Frame directories").

Frames and units are those of docs/formats.md: points in the LiDAR frame (x forward, y left, z up),
poses ``(x, y, z, roll, pitch, yaw)`` in metres/radians giving ``T_world_lidar`` with
R = Rz(yaw) Ry(pitch) Rx(roll), boxes ``(x, y, z, l, w, h, yaw)`` centred, world frame in labels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = ["Frame", "Label", "PoseNoise", "SceneInfo"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SceneInfo:
    """``scene.json``: what the whole directory holds.

    ``lidar`` is a sensor name (``vlp16``, ``hdl64`` for simulated scenes; free text for
    imported data). ``scenario`` and ``seed`` are set for simulated scenes.
    """

    name: str
    lidar: str
    rate_hz: float = 1.0
    origin: tuple[float, float, float] | None = None  # lat, lon, alt of the world origin
    scenario: str | None = None
    seed: int | None = None


@dataclass(frozen=True)
class PoseNoise:
    """GPS/IMU error applied to a frame's pose.

    ``Frame.pose`` is what the vehicle *believes*; ``true_pose`` is the ground truth the noise
    was added to (kept for evaluation). ``sigma_m`` / ``sigma_deg`` are the standard deviations
    used (translation per axis in metres, rotation per axis in degrees).
    """

    sigma_m: float
    sigma_deg: float
    true_pose: FloatArray  # (6,) x, y, z, roll, pitch, yaw — metres/radians, world frame


@dataclass(frozen=True)
class Frame:
    """One LiDAR capture of one vehicle.

    points: (N, 4) float32 x, y, z, intensity — metres, LiDAR frame; intensity in [0, 1].
    pose:   (6,) float64 x, y, z, roll, pitch, yaw of ``T_world_lidar`` as the vehicle believes.
    t:      capture time in seconds on the scene's shared clock.
    """

    vehicle_id: str
    index: int
    t: float
    points: npt.NDArray[np.float32]
    pose: FloatArray
    pose_noise: PoseNoise | None = None

    @property
    def true_pose(self) -> FloatArray:
        """The pose without GPS/IMU noise (the believed pose when no noise was applied)."""
        return self.pose if self.pose_noise is None else self.pose_noise.true_pose


@dataclass(frozen=True)
class Label:
    """One ground-truth object of a frame, world frame.

    box:    (7,) float64 x, y, z, l, w, h, yaw — metres/radians, world frame, box centre.
    points: LiDAR hits on this object per vehicle id (vehicles with 0 hits may be omitted).
    ``id`` is stable across the frames of a scene; a connected vehicle's label id is its
    vehicle id.
    """

    id: str
    box: FloatArray
    cls: str
    points: dict[str, int] = field(default_factory=dict)
