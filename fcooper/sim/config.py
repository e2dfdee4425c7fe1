"""What to simulate: the scenario, the fleet, the sensor, the clock and the pose error.

:class:`SimConfig` is the one frozen description of a simulated scene; ``fcooper simulate``
builds it from its options and everything below (layouts, scans, writing) reads it. Invalid
values raise :class:`~fcooper.errors.ConfigError` naming the field and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcooper.errors import ConfigError

__all__ = [
    "ALL_SCENARIOS",
    "EXTRA_SCENARIOS",
    "LIDARS",
    "MAX_CORRIDOR_VEHICLES",
    "MAX_VEHICLES",
    "MIN_VEHICLES",
    "SCENARIOS",
    "SIM_VERSION",
    "TRAIN_EXTRA_SCENARIOS",
    "SimConfig",
]

#: The paper's three test scenarios (§4.2), in the order their layouts are documented: the
#: scenarios of the train/val/test splits (:mod:`fcooper.lab.datasets`).
SCENARIOS: tuple[str, ...] = ("multi-lane", "intersection", "parking-lot")
#: Scenarios beyond the paper's: the corridor, a long street with dozens of connected cars
#: (:mod:`fcooper.sim.corridor`), is the load scenario of area fusion and, in no training set, a
#: validation family; the residential street (parked rows in front of walls and hedges) is a
#: training scenario (:data:`TRAIN_EXTRA_SCENARIOS`).
EXTRA_SCENARIOS: tuple[str, ...] = ("corridor", "residential")
#: Extra scenarios :class:`~fcooper.lab.datasets.DataSpec` may train and validate on.
TRAIN_EXTRA_SCENARIOS: tuple[str, ...] = ("residential",)
#: Every scenario :class:`SimConfig` accepts. Appending keeps the index of each scenario (its
#: layout stream, :mod:`fcooper.sim.scenarios`) and so every scene written before.
ALL_SCENARIOS: tuple[str, ...] = SCENARIOS + EXTRA_SCENARIOS
#: Sensor models: the paper's cars carry a Velodyne VLP-16, KITTI's an HDL-64E (§4.1).
LIDARS: tuple[str, ...] = ("vlp16", "hdl64")
MIN_VEHICLES = 2
MAX_VEHICLES = 5  # the paper's scenarios
#: The corridor's limit; it is meant for 10-100 connected cars.
MAX_CORRIDOR_VEHICLES = 200
#: The simulator's generation: raised whenever the scene a configuration produces changes (new
#: props, materials, return model, ...). Caches of simulated scenes key on it, so a newer
#: simulator never trains or evaluates on scenes an older one wrote.
#: 1: flat streets of issue #2; 2: street clutter, kerbs and verges, materials (issue #16);
#: 3: shrubbery belts on the verges.
SIM_VERSION = 3


def _check_int(name: str, value: object, low: int, high: int | None, where: str = "") -> None:
    allowed = f"an integer in {low}..{high}" if high is not None else f"an integer >= {low}"
    allowed += where
    if not isinstance(value, int) or isinstance(value, bool):
        raise ConfigError(f"{name} must be {allowed}, got {value!r}")
    if value < low or (high is not None and value > high):
        raise ConfigError(f"{name} must be {allowed}, got {value}")


def _check_float(name: str, value: object, *, positive: bool) -> None:
    allowed = "a finite number > 0" if positive else "a finite number >= 0"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be {allowed}, got {value!r}")
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise ConfigError(f"{name} must be {allowed}, got {value}")


@dataclass(frozen=True)
class SimConfig:
    """One simulated scene.

    scenario:       one of :data:`ALL_SCENARIOS`.
    vehicles:       connected vehicles, ``car0`` .. ``car{n-1}``: 2..5, on the corridor 2..200
                    (meant for 10-100).
    frames:         captures per vehicle; capture ``k`` is at ``t = k / rate_hz`` seconds.
    lidar:          one of :data:`LIDARS`.
    seed:           layout and noise seed (>= 0); see :mod:`fcooper.sim.splits` for the splits.
    rate_hz:        capture rate in Hz (the paper shares features once a second).
    pose_noise_m:   GPS error, standard deviation per axis in metres (0 = exact poses).
    pose_noise_deg: IMU error, standard deviation per angle in degrees (0 = exact poses).
    mount_height_m: the LiDAR's optical centre above the ground; None: the sensor model's
                    (1.73 m, KITTI's). Other heights validate a detector on mountings it was
                    not trained on.
    """

    scenario: str = "multi-lane"
    vehicles: int = 3
    frames: int = 10
    lidar: str = "vlp16"
    seed: int = 0
    rate_hz: float = 1.0
    pose_noise_m: float = 0.0
    pose_noise_deg: float = 0.0
    mount_height_m: float | None = None

    def __post_init__(self) -> None:
        if self.scenario not in ALL_SCENARIOS:
            raise ConfigError(
                f"scenario must be one of {', '.join(ALL_SCENARIOS)}, got {self.scenario!r}"
            )
        if self.lidar not in LIDARS:
            raise ConfigError(f"lidar must be one of {', '.join(LIDARS)}, got {self.lidar!r}")
        corridor = self.scenario == "corridor"
        most, where = (
            (MAX_CORRIDOR_VEHICLES, " on the corridor") if corridor else (MAX_VEHICLES, "")
        )
        _check_int("vehicles", self.vehicles, MIN_VEHICLES, most, where)
        _check_int("frames", self.frames, 1, None)
        _check_int("seed", self.seed, 0, None)
        _check_float("rate_hz", self.rate_hz, positive=True)
        _check_float("pose_noise_m", self.pose_noise_m, positive=False)
        _check_float("pose_noise_deg", self.pose_noise_deg, positive=False)
        if self.mount_height_m is not None:
            _check_float("mount_height_m", self.mount_height_m, positive=True)

    @property
    def duration_s(self) -> float:
        """Time of the last capture in seconds (captures run from t = 0)."""
        return (self.frames - 1) / self.rate_hz

    @property
    def scene_name(self) -> str:
        """The ``scene.json`` name, e.g. ``multi-lane-s42``."""
        return f"{self.scenario}-s{self.seed}"

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        """Connected vehicle ids, ``("car0", "car1", ...)``; each is also its label id."""
        return tuple(f"car{i}" for i in range(self.vehicles))
