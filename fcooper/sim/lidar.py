"""Spinning LiDAR models: beam elevations, azimuth step, range, noise (paper §4.1).

A :class:`LidarModel` only describes a sensor; :func:`fcooper.sim.scan.scan` fires it into a
:class:`~fcooper.sim.world.World`. Rays are expressed in the LiDAR frame (x forward, y left,
z up, docs/formats.md) and ordered azimuth-major (all beams of one firing, then the next azimuth),
the order a real spinning sensor emits its returns in.

- **VLP-16** (the paper's Tom & Jerry cars): 16 beams evenly spaced from -15 deg to +15 deg (2 deg
  apart), 0.2 deg azimuth step (1800 firings at 10 Hz), 100 m range.
- **HDL-64E** (KITTI): 64 beams from +2 deg to -24.8 deg in the sensor's two laser blocks -- the
  upper block 32 beams from +2 deg to -8.33 deg (~1/3 deg apart), the lower block 32 beams from
  -8.83 deg to -24.8 deg (~1/2 deg apart) -- each block uniform, which is how the HDL-64E manual
  describes them (the real per-laser calibration is slightly irregular). 2083 azimuths
  (~0.173 deg, KITTI's ~10 Hz spin), 120 m range.

Both are mounted 1.73 m above the ground (KITTI's HDL-64E height; a roof-mounted VLP-16 on a
sedan sits at about the same height). The return model's numbers (what a surface must send back
to be detected, range noise, intensity) are fields of :class:`LidarModel`; how they are used is
described in :mod:`fcooper.sim.scan`. Defaults: range noise sigma 2 cm (the VLP-16 datasheet's
"+-3 cm typical" accuracy) + 0.1 % of the range + a beam-footprint term at grazing incidence
(2 mrad divergence for the HDL-64E, 3 mrad for the VLP-16); a return is detected with 50 %
probability when its signal ``reflectivity * cos(incidence) ** gloss * (10 m / r) ** 2`` is
``9e-4`` (rough asphalt 0.12 seen from 1.73 m at ~50 m; black paint head-on at ~80 m, at 70 deg
incidence ~25 m), and a random 1 % of returns is lost besides.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from fcooper.errors import ConfigError

__all__ = ["HDL64", "VLP16", "LidarModel", "lidar_model"]


@dataclass(frozen=True)
class LidarModel:
    """A spinning multi-beam LiDAR.

    elevations_deg: beam elevations in degrees above the horizontal, top beam first.
    n_azimuth:      firings per revolution (azimuth step = 360 / n_azimuth degrees).
    max_range_m, min_range_m: returns outside ``[min, max]`` are dropped.
    mount_height_m: height of the optical centre above the ground when on a car.
    range_sigma_m:  Gaussian range noise at zero range and normal incidence, metres.
    range_sigma_per_m: growth of that sigma with the range (metres per metre).
    beam_divergence_rad: full beam divergence; its footprint spreads the range on a tilted
                    surface by ``divergence * r * tan(incidence) / 2`` (tan capped at 3).
    min_signal:     signal at which half the returns are detected (0: every hit is detected).
    dropout:        probability that a return is lost at random.
    attenuation_per_m: intensity falloff ``exp(-a * r)``.
    intensity_gain: the sensor's gain from signal to reported intensity.
    beam_gain_sigma: log-normal spread of the per-laser gains (:attr:`beam_gains`).
    intensity_log_sigma: log-normal spread of one return's intensity (speckle).
    intensity_sigma: Gaussian noise added to the intensity before clipping into [0, 1].
    """

    name: str
    elevations_deg: tuple[float, ...]
    n_azimuth: int
    max_range_m: float
    min_range_m: float = 1.0
    mount_height_m: float = 1.73
    range_sigma_m: float = 0.02
    range_sigma_per_m: float = 0.001
    beam_divergence_rad: float = 0.002
    min_signal: float = 9e-4
    dropout: float = 0.01
    attenuation_per_m: float = 0.004
    intensity_gain: float = 3.0
    beam_gain_sigma: float = 0.1
    intensity_log_sigma: float = 0.2
    intensity_sigma: float = 0.02

    @property
    def n_beams(self) -> int:
        """Number of lasers (rows of a range image)."""
        return len(self.elevations_deg)

    @property
    def n_rays(self) -> int:
        """Rays per revolution: ``n_beams * n_azimuth``."""
        return self.n_beams * self.n_azimuth

    @property
    def azimuth_step_deg(self) -> float:
        """Horizontal angle between two firings, degrees."""
        return 360.0 / self.n_azimuth

    @cached_property
    def directions(self) -> npt.NDArray[np.float64]:
        """Unit ray directions ``(n_rays, 3)`` in the LiDAR frame, azimuth-major.

        Ray ``a * n_beams + b`` is beam ``b`` at azimuth ``a * azimuth_step`` counter-clockwise
        from the x axis (forward). The array is read-only and shared: copy before changing it.
        """
        elevation = np.deg2rad(np.asarray(self.elevations_deg, dtype=np.float64))
        azimuth = np.arange(self.n_azimuth, dtype=np.float64) * (2.0 * np.pi / self.n_azimuth)
        az, el = np.meshgrid(azimuth, elevation, indexing="ij")  # (A, B) each
        dirs = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1
        ).reshape(-1, 3)  # (A * B, 3)
        dirs.setflags(write=False)
        return dirs

    @cached_property
    def beam_gains(self) -> npt.NDArray[np.float64]:
        """``(n_beams,)`` per-laser intensity gains, log-normal about 1 (each laser of a real
        sensor has its own calibration). Fixed per sensor model (seeded by its name), so every
        frame and seed sees the same gains. Read-only."""
        rng = np.random.default_rng(zlib.crc32(self.name.encode()))
        gains = np.exp(rng.normal(0.0, self.beam_gain_sigma, self.n_beams))
        gains.setflags(write=False)
        return gains


def _blocks(*blocks: tuple[float, float, int]) -> tuple[float, ...]:
    """Elevations of uniform laser blocks ``(top_deg, bottom_deg, count)``, top beam first."""
    return tuple(float(e) for top, bottom, n in blocks for e in np.linspace(top, bottom, n))


VLP16 = LidarModel(
    name="vlp16",
    elevations_deg=_blocks((15.0, -15.0, 16)),
    n_azimuth=1800,
    max_range_m=100.0,
    beam_divergence_rad=0.003,
)

HDL64 = LidarModel(
    name="hdl64",
    elevations_deg=_blocks((2.0, -8.33, 32), (-8.83, -24.8, 32)),
    n_azimuth=2083,
    max_range_m=120.0,
    min_range_m=0.9,
)

_MODELS = {m.name: m for m in (VLP16, HDL64)}


def lidar_model(name: str) -> LidarModel:
    """The sensor model called ``name`` (``"vlp16"`` or ``"hdl64"``)."""
    try:
        return _MODELS[name]
    except KeyError:
        raise ConfigError(f"lidar must be one of {', '.join(_MODELS)}, got {name!r}") from None
