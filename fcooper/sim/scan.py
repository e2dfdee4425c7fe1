"""Fire a LiDAR into a world: vectorised Embree casts, see-through surfaces, the return model.

**Tracing.** All rays go to Embree in one call per layer. A ray that hits a see-through surface
(a material with ``transmit`` > 0, e.g. car glass 0.7) passes it with that probability and is
cast again from 1 mm beyond the hit, so it may reach a car's seats or leave through the far
window; up to :data:`MAX_PASSES` casts per ray, each pass one vectorised call for the rays still
travelling. A porous volume (foliage: crowns, hedges) is a closed mesh: a ray entering it (if it
does not go through a gap, ``transmit`` 0.25) draws a free path ``s ~ Exp(porous_m = 0.3 m)``
and returns from ``entry + s`` when that comes before the next surface; otherwise it leaves the
volume and goes on. Crowns and hedges thus give scattered, volumetric clouds like real
vegetation, not a shell.

**Return model**, per returned surface at range ``r`` (metres) with reflectivity ``rho``,
material gloss ``g`` and incidence cosine ``c`` (1 for a retro-reflector, 0.5 inside foliage,
whose leaves face every way); numbers are the :class:`~fcooper.sim.lidar.LidarModel` defaults:

- signal ``S = rho * c ** g * (10 m / r) ** 2``; the return is detected with probability
  ``S^2 / (S^2 + S0^2)``, ``S0 = min_signal = 9e-4``: rough asphalt (0.12, g 0.5) seen from
  1.73 m thins out around 50 m, black paint (0.06, g 2) head-on at ~80 m but at 70 deg
  incidence at ~25 m, a window's non-transmitted share (0.08, g 5) only near normal, wet road
  (0.05, g 3) is nearly invisible beyond a few metres; then a random ``dropout`` (1 %) is lost;
- measured range ``r + N(0, sigma)``, ``sigma = 2 cm + 0.1 % r + div * r * min(tan, 3) / 2``
  (``div`` the beam divergence, 2 mrad on the HDL-64E: a grazing beam's footprint spreads the
  range), along the exact ray direction; returns outside ``[min_range, max_range]`` give no
  point, nor do rays that miss or are still travelling after the last pass;
- intensity ``1 - exp(-gain * gain_laser * rho * c ** (g / 2) * exp(-a r) * LN(0, 0.2))``
  ``+ N(0, 0.02)`` clipped into [0, 1]: ``gain`` 3, per-laser gains log-normal (sigma 0.1), the
  CARLA-style ``exp(-0.004 r)`` falloff, a compressive response (bright surfaces saturate near
  1 as a real sensor's do, retro-reflective plates at ~0.95), log-normal speckle.

Every random draw is made for all rays, hit or not, up front and in a fixed order (per ray:
dropout, detection, range noise, two intensity draws, the free path; per ray and pass: the
transmission draw), so the stream a seed produces does not depend on the scene (two runs that
differ only in pose noise give bit-identical points).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fcooper.geometry import pose_to_matrix
from fcooper.sim.lidar import LidarModel
from fcooper.sim.meshes import MATERIAL_TABLE
from fcooper.sim.world import SCENERY, World

__all__ = ["MAX_PASSES", "Scan", "scan"]

MAX_PASSES = 4  # casts per ray: e.g. window, far window, a crown behind the car, its far side
_STEP_M = 1e-3  # a re-cast starts this far beyond the surface it passed
_LEAF_COS = 0.5  # mean |cos| of randomly oriented leaves
_REF_RANGE_M = 10.0  # range at which the signal is reflectivity * cos ** gloss
_MAX_TAN = 3.0  # footprint term cap (incidence ~72 deg)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Scan:
    """One LiDAR frame.

    points:       (N, 4) float32 x, y, z, intensity -- metres, LiDAR frame (x forward, y left,
                  z up); intensity in [0, 1].
    object_index: (N,) int32 index into ``World.ids`` of the object each point lies on, ``-1``
                  for scenery (ground, buildings, ...).
    hits:         returns per object id, only objects with at least one return.
    """

    points: npt.NDArray[np.float32]
    object_index: npt.NDArray[np.int32]
    hits: dict[str, int]


@dataclass(frozen=True)
class _Draws:
    """The frame's random numbers, drawn for all ``R`` rays before any ray is cast."""

    drop: FloatArray  # (R,) uniform: random dropout
    detect: FloatArray  # (R,) uniform: signal-dependent detection
    range_z: FloatArray  # (R,) standard normal: range noise
    gain_z: FloatArray  # (R,) standard normal: intensity speckle (log-normal)
    intensity_z: FloatArray  # (R,) standard normal: additive intensity noise
    free_path: FloatArray  # (R,) Exp(1): depth into a porous volume, in mean free paths
    transmit: FloatArray  # (R, MAX_PASSES) uniform: passing see-through surfaces

    @classmethod
    def make(cls, rng: np.random.Generator, n: int) -> _Draws:
        return cls(
            drop=rng.random(n),
            detect=rng.random(n),
            range_z=rng.standard_normal(n),
            gain_z=rng.standard_normal(n),
            intensity_z=rng.standard_normal(n),
            free_path=rng.standard_exponential(n),
            transmit=rng.random((n, MAX_PASSES)),
        )


@dataclass(frozen=True)
class _Returns:
    """Where each of ``R`` rays returned (``distance`` inf: no return) and from what.

    distance (R,) metres from the origin; object_index (R,) int32; reflectivity (R,);
    material (R,) uint8 code; cos (R,) incidence cosine in [0, 1].
    """

    distance: FloatArray
    object_index: npt.NDArray[np.int32]
    reflectivity: FloatArray
    material: npt.NDArray[np.uint8]
    cos: FloatArray


def _trace(world: World, origin: FloatArray, dirs: FloatArray, draws: _Draws) -> _Returns:
    """Follow every ray through see-through and porous surfaces (world frame, unit ``dirs``)."""
    n = len(dirs)
    table = MATERIAL_TABLE
    out = _Returns(
        distance=np.full(n, np.inf),
        object_index=np.full(n, SCENERY, dtype=np.int32),
        reflectivity=np.zeros(n),
        material=np.zeros(n, dtype=np.uint8),
        cos=np.zeros(n),
    )
    start = np.zeros(n)  # where the ray's next cast starts, metres from the origin
    # The porous volume a ray is inside: entry distance (inf: none), its owner and material.
    entry = np.full(n, np.inf)
    entry_obj = np.full(n, SCENERY, dtype=np.int32)
    entry_refl = np.zeros(n)
    entry_mat = np.zeros(n, dtype=np.uint8)

    def leaf_return(rays: npt.NDArray[np.int64]) -> None:
        """Rays ``rays`` return from a leaf, a free path beyond where they entered foliage."""
        out.distance[rays] = entry[rays] + draws.free_path[rays] * table.porous_m[entry_mat[rays]]
        out.object_index[rays] = entry_obj[rays]
        out.reflectivity[rays] = entry_refl[rays]
        out.material[rays] = entry_mat[rays]
        out.cos[rays] = _LEAF_COS

    active = np.arange(n)
    for k in range(MAX_PASSES):
        if len(active) == 0:
            break
        d = dirs[active]
        hits = world.cast(origin + start[active, None] * d, d)
        t = start[active] + hits.distance  # inf for a miss
        leaf_at = entry[active] + draws.free_path[active] * table.porous_m[entry_mat[active]]
        leaf = leaf_at < t  # inside foliage and a leaf comes before the next surface
        leaf_return(active[leaf])

        hit = np.isfinite(t) & ~leaf
        m = hits.material
        facing = np.einsum("ij,ij->i", hits.normal, d)  # < 0: entering the surface's solid
        porous = table.porous_m[m] > 0
        gap = draws.transmit[active, k] < table.transmit[m]
        passes = hit & ((porous & (facing >= 0)) | gap)
        enters = hit & porous & ~passes & ~np.isfinite(entry[active])
        stops = hit & ~porous & ~passes

        r = active[stops]
        out.distance[r] = t[stops]
        out.object_index[r] = hits.object_index[stops]
        out.reflectivity[r] = hits.reflectivity[stops]
        out.material[r] = m[stops]
        out.cos[r] = np.abs(facing[stops])

        e = active[enters]
        entry[e], entry_obj[e] = t[enters], hits.object_index[enters]
        entry_refl[e], entry_mat[e] = hits.reflectivity[enters], m[enters]
        entry[active[passes & porous & (facing >= 0)]] = np.inf  # left the volume
        going = passes | (hit & porous & ~passes)
        start[active[going]] = t[going] + _STEP_M
        active = active[going]
    leaf_return(active[np.isfinite(entry[active])])  # still inside foliage: a leaf stops it
    return out


def scan(
    world: World,
    sensor: LidarModel,
    pose: npt.ArrayLike,
    rng: np.random.Generator,
    exclude: str | None = None,
) -> Scan:
    """One revolution of ``sensor`` at ``pose`` in ``world``.

    pose:    (6,) x, y, z, roll, pitch, yaw of ``T_world_lidar`` (metres/radians): the *true*
             pose of the optical centre.
    rng:     the frame's noise stream (see the module docstring for what is drawn).
    exclude: id of the object carrying the sensor. It still blocks the rays that hit it (as a
             car's roof and bonnet block its roof-mounted LiDAR), but produces no points, as a
             real pipeline crops the ego vehicle.
    """
    T = pose_to_matrix(pose)
    dirs_local = sensor.directions  # (R, 3) LiDAR frame
    dirs_world = dirs_local @ T[:3, :3].T  # (R, 3)
    draws = _Draws.make(rng, sensor.n_rays)
    ret = _trace(world, T[:3, 3], dirs_world, draws)

    table = MATERIAL_TABLE
    keep = np.isfinite(ret.distance) & (draws.drop >= sensor.dropout)
    if exclude is not None:
        keep &= ret.object_index != world.index(exclude)
    idx = np.flatnonzero(keep)
    r, rho, mat = ret.distance[idx], ret.reflectivity[idx], ret.material[idx]
    gloss = table.gloss[mat]
    c = np.where(table.retro[mat], 1.0, ret.cos[idx])

    signal = rho * c**gloss * (_REF_RANGE_M / r) ** 2
    p_detect = signal**2 / (signal**2 + sensor.min_signal**2) if sensor.min_signal > 0 else 1.0
    tan = np.sqrt(np.clip(1.0 - c**2, 0.0, None)) / np.maximum(c, 1.0 / _MAX_TAN)
    sigma = (
        sensor.range_sigma_m
        + sensor.range_sigma_per_m * r
        + 0.5 * sensor.beam_divergence_rad * r * np.minimum(tan, _MAX_TAN)
    )
    measured = r + sigma * draws.range_z[idx]
    ok = (
        (draws.detect[idx] < p_detect)
        & (measured >= sensor.min_range_m)
        & (measured <= sensor.max_range_m)
    )
    idx, r, rho, c, gloss, measured = idx[ok], r[ok], rho[ok], c[ok], gloss[ok], measured[ok]

    gain = sensor.intensity_gain * sensor.beam_gains[idx % sensor.n_beams]
    speckle = np.exp(sensor.intensity_log_sigma * draws.gain_z[idx])
    received = rho * c ** (gloss / 2) * np.exp(-sensor.attenuation_per_m * r) * speckle
    intensity = 1.0 - np.exp(-gain * received) + sensor.intensity_sigma * draws.intensity_z[idx]

    obj = ret.object_index[idx]
    points = np.empty((len(idx), 4), dtype=np.float32)
    points[:, :3] = measured[:, None] * dirs_local[idx]
    points[:, 3] = np.clip(intensity, 0.0, 1.0)
    counts = np.bincount(obj[obj >= 0], minlength=len(world.ids))
    hit_counts = {world.ids[i]: int(k) for i, k in enumerate(counts) if k > 0}
    return Scan(points=points, object_index=obj, hits=hit_counts)
