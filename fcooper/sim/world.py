"""A scene frozen at one instant: triangle layers, which object owns each triangle, the boxes.

A :class:`World` is what :func:`fcooper.sim.scan.scan` fires rays into. It is made of static
scenery meshes (unlabelled: ground, buildings, trees, ...) and labelled :class:`WorldObject` s
(vehicles with a ground-truth box), grouped into :class:`Layer` s, each with its own Embree BVH.
A layer's ``face_object`` maps every triangle to the index of the object it belongs to (``-1``
for scenery), so a ray's triangle tells which object it hit, and its mesh gives the triangle's
reflectivity, material (:data:`fcooper.sim.meshes.MATERIALS`) and outward normal.

Why layers: handing triangles to Embree costs ~0.7 us each (embreex's copy loop), so a
50k-triangle parking lot costs ~35 ms of CPU to rebuild. A scenario can keep one *static*
layer (scenery and parked vehicles) with its BVH for many time steps and build only a small
*moving* layer per step; a ray's hit is then the nearer of its hits in the two layers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from fcooper.errors import SimError
from fcooper.sim.meshes import MeshPart, merge, place
from fcooper.sim.raycast import Hits, RayCaster
from fcooper.sim.vehicles import VehicleShape

__all__ = ["SCENERY", "Layer", "World", "WorldHits", "WorldObject", "place_vehicle"]

SCENERY = -1  # object index of unlabelled triangles


@dataclass(frozen=True)
class WorldObject:
    """A labelled object placed in the world.

    id:   label id, stable across a scene's frames (a connected vehicle's is its vehicle id).
    cls:  ``"car"``, ``"van"`` or ``"truck"``.
    box:  (7,) float64 x, y, z, l, w, h, yaw -- metres/radians, world frame, box centre; it
          encloses ``mesh`` tightly.
    mesh: world-frame mesh.
    """

    id: str
    cls: str
    box: npt.NDArray[np.float64]
    mesh: MeshPart


def place_vehicle(
    object_id: str, shape: VehicleShape, x: float, y: float, yaw: float, ground_z: float = 0.0
) -> WorldObject:
    """``shape`` standing on the ground at ``(x, y)`` (box centre), heading ``yaw`` radians."""
    z = ground_z + float(shape.size[2]) / 2
    box = np.array([x, y, z, *shape.size, yaw], dtype=np.float64)
    return WorldObject(id=object_id, cls=shape.cls, box=box, mesh=place(shape.mesh, x, y, z, yaw))


@dataclass(frozen=True, eq=False)
class Layer:
    """A world-frame triangle soup with its Embree BVH (built on first use).

    mesh:        scenery first, then the objects.
    face_object: (F,) int32 object index (into the world's ``ids``) per triangle, -1 = scenery.
    objects:     the objects in this layer, in index order from ``first_index``.
    """

    mesh: MeshPart
    face_object: npt.NDArray[np.int32]
    objects: tuple[WorldObject, ...]
    first_index: int

    @classmethod
    def build(
        cls, scenery: Sequence[MeshPart], objects: Sequence[WorldObject], first_index: int = 0
    ) -> Layer:
        """Merge scenery and objects; object ``k`` gets index ``first_index + k``."""
        static = merge(list(scenery))
        face_object = np.concatenate(
            [np.full(len(static.faces), SCENERY, dtype=np.int32)]
            + [np.full(len(o.mesh.faces), first_index + k, np.int32) for k, o in enumerate(objects)]
        )
        mesh = merge([static, *(o.mesh for o in objects)])
        return cls(mesh, face_object, tuple(objects), first_index)

    def extend(self, objects: Sequence[WorldObject]) -> Layer:
        """A new layer: this one plus ``objects`` (indices follow on; no BVH is shared)."""
        first = self.first_index + len(self.objects)
        more = Layer.build([], objects, first_index=first)
        return Layer(
            merge([self.mesh, more.mesh]),
            np.concatenate([self.face_object, more.face_object]),
            self.objects + more.objects,
            self.first_index,
        )

    @cached_property
    def face_normals(self) -> npt.NDArray[np.float64]:
        """(F, 3) unit normals, world frame, pointing out of the solid for outward-wound
        triangles (counter-clockwise seen from outside); zeros for degenerate triangles."""
        v = self.mesh.vertices[self.mesh.faces]  # (F, 3 corners, 3)
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)

    @cached_property
    def caster(self) -> RayCaster:
        """The Embree BVH of :attr:`mesh`."""
        return RayCaster(self.mesh.vertices, self.mesh.faces)


@dataclass(frozen=True)
class WorldHits:
    """First hits of ``R`` rays in a world (see :class:`~fcooper.sim.raycast.Hits`).

    distance: (R,) metres, ``inf`` for a miss.   object_index: (R,) int32, -1 scenery or miss.
    reflectivity: (R,) float64 of the surface hit (0 for a miss).
    material: (R,) uint8 material code of the surface hit (0 for a miss).
    normal: (R, 3) unit outward normal of the triangle hit (see :attr:`Layer.face_normals`),
            world frame, zeros for a miss.
    """

    distance: npt.NDArray[np.float64]
    object_index: npt.NDArray[np.int32]
    reflectivity: npt.NDArray[np.float64]
    material: npt.NDArray[np.uint8]
    normal: npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class World:
    """Everything a LiDAR can hit at time ``t``.

    layers:       non-empty layers; their objects, concatenated, are ``ids`` in order.
    ids, classes: per object, label id and class.
    boxes:        (M, 7) float64 x, y, z, l, w, h, yaw -- world frame, box centres.
    """

    t: float
    layers: tuple[Layer, ...]

    @classmethod
    def assemble(
        cls, t: float, scenery: Sequence[MeshPart], objects: Sequence[WorldObject]
    ) -> World:
        """One-layer world of scenery meshes and objects (object order is kept)."""
        return cls(t, (Layer.build(scenery, objects),))

    def __post_init__(self) -> None:
        expected = 0
        for layer in self.layers:
            if layer.first_index != expected:
                raise SimError(f"layer object indices must follow on: {layer.first_index}")
            expected += len(layer.objects)
        if len(set(self.ids)) != len(self.ids):
            raise SimError(f"object ids must be unique at t={self.t}: {sorted(self.ids)}")

    @cached_property
    def objects(self) -> tuple[WorldObject, ...]:
        """All labelled objects, index order."""
        return tuple(o for layer in self.layers for o in layer.objects)

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(o.id for o in self.objects)

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(o.cls for o in self.objects)

    @cached_property
    def boxes(self) -> npt.NDArray[np.float64]:
        return np.array([o.box for o in self.objects], dtype=np.float64).reshape(-1, 7)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {oid: i for i, oid in enumerate(self.ids)}

    def index(self, object_id: str) -> int:
        """Position of ``object_id`` in :attr:`ids` (SimError if it is not in this world)."""
        try:
            return self._index[object_id]
        except KeyError:
            raise SimError(f"no object {object_id!r} in the world at t={self.t}") from None

    def cast(self, origins: npt.ArrayLike, directions: npt.ArrayLike) -> WorldHits:
        """Nearest hit of each ray over all layers (one Embree call per layer, all rays)."""
        best: WorldHits | None = None
        for layer in self.layers:
            if len(layer.mesh.faces) == 0:
                continue
            hits = _resolve(layer, layer.caster.cast(origins, directions))
            best = hits if best is None else _nearer(best, hits)
        if best is None:
            raise SimError(f"the world at t={self.t} has no triangles")
        return best


def _resolve(layer: Layer, hits: Hits) -> WorldHits:
    """Turn a layer's triangle hits into object indices, reflectivities, materials, normals."""
    hit = hits.face >= 0
    face = np.where(hit, hits.face, 0)
    obj = np.where(hit, layer.face_object[face], SCENERY).astype(np.int32)
    refl = np.where(hit, layer.mesh.reflectivity[face], 0.0).astype(np.float64)
    material = np.where(hit, layer.mesh.material[face], 0).astype(np.uint8)
    normal = np.where(hit[:, None], layer.face_normals[face], 0.0)
    return WorldHits(hits.distance, obj, refl, material, normal)


def _nearer(a: WorldHits, b: WorldHits) -> WorldHits:
    take_b = b.distance < a.distance
    return WorldHits(
        np.where(take_b, b.distance, a.distance),
        np.where(take_b, b.object_index, a.object_index),
        np.where(take_b, b.reflectivity, a.reflectivity),
        np.where(take_b, b.material, a.material),
        np.where(take_b[:, None], b.normal, a.normal),
    )
