"""A whole simulated scene over time: static props, labelled tracks and the connected fleet.

:class:`Scenario` is built by :func:`fcooper.sim.layouts.build_scenario` and answers two
questions for any time ``t`` on the shared clock: where each connected vehicle's LiDAR is
(:meth:`Scenario.lidar_pose`) and what the world looks like (:meth:`Scenario.world_at`).

``world_at`` leaves out everything farther than ``radius`` from every connected vehicle (beyond
sensor range it cannot be hit). Static geometry -- scenery and parked vehicles -- is merged once
into a layer that lasts many time steps; only the moving vehicles are re-placed per step. Where
the static part is big (a parking lot), its Embree BVH is kept too (:mod:`fcooper.sim.world`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import numpy.typing as npt

from fcooper.errors import SimError
from fcooper.sim.scenery import Prop
from fcooper.sim.traffic import Track
from fcooper.sim.world import Layer, World

__all__ = ["DEFAULT_RADIUS_M", "LABEL_RADIUS_M", "Scenario"]

#: Objects and props this close (metres, ground plane) to some connected vehicle are put into
#: the world: 120 m HDL-64E range plus the largest prop's half size.
DEFAULT_RADIUS_M = 140.0
#: Objects whose centre is this close to some connected vehicle get a label: the detection range
#: of the ``paper`` preset ([0, 70.4] x [-40, 40] m, docs/experiments.md) reaches 81 m from the
#: sensor.
LABEL_RADIUS_M = 90.0
# The static layer covers this much more than needed, so it lasts until the fleet has moved as
# far: a few steps on a road at 15 m/s, a whole parking-lot scene.
_STATIC_SLACK_M = 50.0

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A scene: ``props`` never move; ``tracks`` are the labelled objects (connected first).

    name:      scenario name (one of :data:`fcooper.sim.config.ALL_SCENARIOS`).
    connected: ids of the connected vehicles (``car0``, ...), each also a track id.

    Not thread-safe: ``world_at`` keeps small caches.
    """

    name: str
    seed: int
    props: tuple[Prop, ...]
    tracks: tuple[Track, ...]
    connected: tuple[str, ...]
    _static_cache: dict[float, tuple[npt.NDArray[np.float64], Layer]] = field(
        default_factory=dict, init=False, repr=False
    )

    def __post_init__(self) -> None:
        ids = [t.id for t in self.tracks]
        if len(set(ids)) != len(ids):
            raise SimError(f"{self.name}: duplicate track ids")
        missing = set(self.connected) - set(ids)
        if missing:
            raise SimError(f"{self.name}: connected vehicles without a track: {sorted(missing)}")

    @cached_property
    def _by_id(self) -> dict[str, Track]:
        return {t.id: t for t in self.tracks}

    def track(self, object_id: str) -> Track:
        """The track of ``object_id`` (a connected vehicle id or an ``obj`` id)."""
        try:
            return self._by_id[object_id]
        except KeyError:
            raise SimError(f"{self.name}: no object {object_id!r}") from None

    def lidar_pose(
        self, vehicle_id: str, t: float, mount_height_m: float = 1.73
    ) -> npt.NDArray[np.float64]:
        """True ``(6,)`` pose x, y, z, roll, pitch, yaw of ``vehicle_id``'s LiDAR at ``t``.

        The sensor sits above the car's box centre, ``mount_height_m`` above the (flat) ground
        (pass ``LidarModel.mount_height_m``), looking along the heading; world frame,
        metres/radians.
        """
        track = self.track(vehicle_id)
        x, y = track.position(t)
        return np.array([x, y, mount_height_m, 0.0, 0.0, track.heading])

    def fleet_positions(self, t: float) -> npt.NDArray[np.float64]:
        """``(n_connected, 2)`` x, y of the connected vehicles at ``t``, world frame."""
        return np.array([self.track(v).position(t) for v in self.connected])

    def world_at(
        self, t: float, radius: float = DEFAULT_RADIUS_M, rays_per_step: int | None = None
    ) -> World:
        """The world at time ``t`` with everything within ``radius`` m of the fleet.

        Static geometry (scenery, parked vehicles) comes from a cached layer; the moving
        vehicles are placed for ``t``. ``rays_per_step`` (rays that will be cast into this
        world, e.g. ``sensor.n_rays * vehicles``) picks the cheaper of two set-ups: one layer
        rebuilt per step, or the static layer's BVH kept and every ray cast twice (see
        :func:`_keep_static_bvh`). ``None`` means one layer.
        """
        fleet = self.fleet_positions(t)
        static = self._static_layer(fleet, radius)
        moving = [
            track.at(t)
            for track in self.tracks
            if not track.is_static and _near(fleet, track, t, radius)
        ]
        if rays_per_step is not None and _keep_static_bvh(len(static.mesh.faces), rays_per_step):
            return World(t, (static, Layer.build([], moving, first_index=len(static.objects))))
        return World(t, (static.extend(moving),))

    def labelled(self, world: World, radius: float = LABEL_RADIUS_M) -> list[int]:
        """Indices into ``world.ids`` of the objects within ``radius`` m of the fleet, in track
        order (connected vehicles first)."""
        fleet = self.fleet_positions(world.t)
        near = [i for i, box in enumerate(world.boxes) if _distance(fleet, box[:2]) <= radius]
        return sorted(near, key=lambda i: self._order[world.ids[i]])

    @cached_property
    def _order(self) -> dict[str, int]:
        return {t.id: k for k, t in enumerate(self.tracks)}

    def _static_layer(self, fleet: npt.NDArray[np.float64], radius: float) -> Layer:
        """Scenery and parked vehicles within ``radius`` + slack of where the fleet was when the
        layer was built; rebuilt once some vehicle has moved more than the slack since."""
        cached = self._static_cache.get(radius)
        if cached is not None:
            anchor, layer = cached
            if np.linalg.norm(fleet - anchor, axis=1).max() <= _STATIC_SLACK_M:
                return layer
        reach = radius + _STATIC_SLACK_M
        props = [p.mesh for p in self.props if _distance(fleet, p.centre) <= reach + p.radius]
        parked = [
            track.at(0.0)
            for track in self.tracks
            if track.is_static and _near(fleet, track, 0.0, reach)
        ]
        layer = Layer.build(props, parked)
        self._static_cache.clear()  # one radius at a time is the normal use
        self._static_cache[radius] = (fleet.copy(), layer)
        log.debug("%s: static layer of %d triangles", self.name, len(layer.mesh.faces))
        return layer


def _keep_static_bvh(static_triangles: int, rays_per_step: int) -> bool:
    """Whether a separate static BVH pays off.

    A second layer saves rebuilding the static part each step and costs one more cast of every
    ray. Measured (CPU time, embreex 4.4, one Xeon core): building a world costs ~0.7 us per
    triangle, mostly embreex's copy into Embree; a cast costs ~0.12 us per ray whatever the
    BVH size. So a VLP-16 fleet keeps a parking lot's BVH, an HDL-64E fleet rebuilds it.
    """
    return static_triangles * 0.7e-6 > rays_per_step * 0.12e-6


def _near(fleet: npt.NDArray[np.float64], track: Track, t: float, radius: float) -> bool:
    """Whether ``track`` at ``t`` comes within ``radius`` m (plus its half length) of the fleet."""
    return _distance(fleet, track.position(t)) <= radius + float(track.shape.size[0]) / 2


def _distance(fleet: npt.NDArray[np.float64], xy: npt.ArrayLike) -> float:
    """Ground distance from ``xy (2,)`` to the nearest of ``fleet (n, 2)``, metres."""
    return float(np.min(np.linalg.norm(fleet - np.asarray(xy, dtype=np.float64), axis=1)))
