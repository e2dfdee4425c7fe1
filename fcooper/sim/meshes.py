"""Triangle meshes of the things a LiDAR sees: vehicles, buildings, walls, trees, poles, ground.

Every builder returns a :class:`MeshPart` in metres with, per triangle, a *reflectivity* in
[0, 1] (the diffuse LiDAR reflectance at 905 nm) and a *material* code into :data:`MATERIALS`,
which says how a LiDAR return behaves on the surface (:mod:`fcooper.sim.scan` uses both):

========= ============ ========== ========== ====== ===== =====================================
material  reflectivity transmit   porous (m) retro  gloss notes
========= ============ ========== ========== ====== ===== =====================================
diffuse   per triangle 0          0          no     0.5   what a plain float means
asphalt   0.12         0          0          no     0.5   rough: backscatters at grazing angles
wet road  0.05         0          0          no     3.0   a water film: dark and specular
concrete  0.35         0          0          no     0.5
brick     0.30         0          0          no     0.5
wood      0.25         0          0          no     0.5
bark      0.20         0          0          no     0.5
foliage   0.45         0.25       0.3        no     1.0   bright in the near IR; cos 0.5
glass     0.08         0.7        0          no     5.0   car windows: see seats, far side
rubber    0.05         0          0          no     1.0   tyres
metal     0.60         0          0          no     2.0   poles, chassis
paint     per triangle 0          0          no     2.0   clear-coated car paint
retro     0.95         0          0          yes    --    licence plates, sign faces
grass     0.40         0          0          no     0.5   lawns, verges
plastic   0.30         0          0          no     1.5   bins, bumpers
cloth     0.35         0          0          no     0.5   clothes, car seats
skin      0.45         0          0          no     1.0
========= ============ ========== ========== ====== ===== =====================================

``transmit`` is the probability that a ray passes the surface and goes on; ``porous`` the mean
free path inside a porous volume (a crown, a hedge), whose returns come from a random depth;
``retro`` a retro-reflector, whose return does not weaken with incidence; ``gloss`` the exponent
``g`` of the incidence term ``cos(incidence) ** g`` of the returned signal (1 = Lambertian, below 1
rough, above 1 specular: most of the light is mirrored away unless the beam is near normal).

A :class:`Material` *is* a float, its reflectivity, so a builder's ``refl``/``sides`` argument
takes either a material constant (``GLASS``) or a plain float, which means an opaque, rough
diffuse surface of that reflectivity; :meth:`Material.tinted` gives a material's behaviour with
another reflectivity (a car's random paint is ``PAINT.tinted(0.06)``).

Vehicles are built in their own frame (x forward, y left, z up) from a lower body with a sloped
hood, a narrower tapered cabin and wheels, then re-centred so that the mesh bounds are exactly
``[-l/2, l/2] x [-w/2, w/2] x [-h/2, h/2]``: the ground-truth box of a placed vehicle is its
pose plus these bounds, so it encloses the mesh tightly (the box convention of docs/formats.md).
Scenery meshes (buildings, trees, ...) are built directly in the world frame, solids with their
triangles wound counter-clockwise seen from outside (outward normals).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh

from fcooper.errors import SimError
from fcooper.geometry import pose_to_matrix, transform_points

__all__ = [
    "ASPHALT",
    "BARK",
    "BRICK",
    "CLOTH",
    "CONCRETE",
    "DIFFUSE",
    "FOLIAGE",
    "GLASS",
    "GRASS",
    "MATERIALS",
    "MATERIAL_TABLE",
    "METAL",
    "PAINT",
    "PLASTIC",
    "RETRO",
    "RUBBER",
    "SKIN",
    "WET_ASPHALT",
    "WOOD",
    "Material",
    "MaterialTable",
    "MeshPart",
    "cuboid",
    "cylinder",
    "ellipsoid",
    "frustum",
    "hexahedron",
    "merge",
    "place",
    "recentre",
    "surface",
    "translate",
]

FloatArray = npt.NDArray[np.float64]
CodeArray = npt.NDArray[np.uint8]


class Material(float):
    """A surface material; its float value is its diffuse reflectivity in [0, 1].

    code:     index into :data:`MATERIALS` (what a mesh stores per triangle).
    name:     short name.
    transmit: probability in [0, 1) that a ray passes the surface and goes on.
    porous_m: > 0 for a porous volume (foliage): the mean free path in metres of a ray inside it.
    retro:    a retro-reflector: the return does not weaken with the incidence angle.
    gloss:    exponent of the ``cos(incidence)`` term of the returned signal (1 = Lambertian).

    Immutable. It subclasses float so that every builder argument typed ``float`` takes one.
    """

    __slots__ = ("code", "gloss", "name", "porous_m", "retro", "transmit")
    code: int
    name: str
    transmit: float
    porous_m: float
    retro: bool
    gloss: float

    def __new__(
        cls,
        name: str,
        reflectivity: float,
        code: int,
        transmit: float = 0.0,
        porous_m: float = 0.0,
        retro: bool = False,
        gloss: float = 1.0,
    ) -> Material:
        if not (0.0 <= reflectivity <= 1.0 and 0.0 <= transmit < 1.0 and porous_m >= 0.0):
            raise SimError(f"material {name!r}: reflectivity, transmit or porous_m out of range")
        self = super().__new__(cls, reflectivity)
        fields = {"code": code, "name": name, "transmit": transmit, "porous_m": porous_m}
        for key, value in (fields | {"retro": retro, "gloss": gloss}).items():
            object.__setattr__(self, key, value)
        return self

    def _args(self, reflectivity: float) -> tuple[Any, ...]:
        """Constructor arguments of this material with ``reflectivity``."""
        return (
            self.name,
            reflectivity,
            self.code,
            self.transmit,
            self.porous_m,
            self.retro,
            self.gloss,
        )

    def __setattr__(self, key: str, value: object) -> None:
        raise AttributeError(f"Material is immutable (tried to set {key})")

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return (Material, self._args(float(self)))

    def __repr__(self) -> str:
        return f"Material({self.name!r}, {float(self):g})"

    def tinted(self, reflectivity: float) -> Material:
        """This material's behaviour (same code) with another diffuse ``reflectivity``."""
        return Material(*self._args(reflectivity))


# The material table (see module docstring); a material's code is its position here.
MATERIALS: tuple[Material, ...] = (
    DIFFUSE := Material("diffuse", 0.3, 0, gloss=0.5),
    ASPHALT := Material("asphalt", 0.12, 1, gloss=0.5),
    WET_ASPHALT := Material("wet road", 0.05, 2, gloss=3.0),
    CONCRETE := Material("concrete", 0.35, 3, gloss=0.5),
    BRICK := Material("brick", 0.3, 4, gloss=0.5),
    WOOD := Material("wood", 0.25, 5, gloss=0.5),
    BARK := Material("bark", 0.2, 6, gloss=0.5),
    FOLIAGE := Material("foliage", 0.45, 7, transmit=0.25, porous_m=0.3, gloss=1.0),
    GLASS := Material("glass", 0.08, 8, transmit=0.7, gloss=5.0),
    RUBBER := Material("rubber", 0.05, 9, gloss=1.0),
    METAL := Material("metal", 0.6, 10, gloss=2.0),
    PAINT := Material("paint", 0.5, 11, gloss=2.0),
    RETRO := Material("retro", 0.95, 12, retro=True, gloss=0.0),
    GRASS := Material("grass", 0.4, 13, gloss=0.5),
    PLASTIC := Material("plastic", 0.3, 14, gloss=1.5),
    CLOTH := Material("cloth", 0.35, 15, gloss=0.5),
    SKIN := Material("skin", 0.45, 16, gloss=1.0),
)
if [m.code for m in MATERIALS] != list(range(len(MATERIALS))):  # pragma: no cover
    raise SimError("material codes must be their positions in MATERIALS")


@dataclass(frozen=True)
class MaterialTable:
    """:data:`MATERIALS`' return behaviour as arrays indexed by material code, for vectorised
    look-ups: ``transmit``, ``porous_m`` and ``gloss`` (M,) float64, ``retro`` (M,) bool."""

    transmit: FloatArray
    porous_m: FloatArray
    retro: npt.NDArray[np.bool_]
    gloss: FloatArray

    @classmethod
    def of(cls, materials: Sequence[Material]) -> MaterialTable:
        return cls(
            transmit=np.array([m.transmit for m in materials]),
            porous_m=np.array([m.porous_m for m in materials]),
            retro=np.array([m.retro for m in materials]),
            gloss=np.array([m.gloss for m in materials]),
        )


MATERIAL_TABLE = MaterialTable.of(MATERIALS)

# Box topology over 8 corners: bottom ring (0-3) then top ring (4-7), same order; wound so
# the normals point out of the solid when the rings run counter-clockwise seen from above.
_HEXA_FACES = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7]]
    + [[i, (i + 1) % 4, (i + 1) % 4 + 4] for i in range(4)]
    + [[i, (i + 1) % 4 + 4, i + 4] for i in range(4)],
    dtype=np.int64,
)  # (12, 3); rows 0-1 are the bottom face, rows 2-3 the top face


def _code(refl: float) -> int:
    """Material code of a builder's ``refl`` argument: its own, or DIFFUSE for a plain float."""
    return refl.code if isinstance(refl, Material) else DIFFUSE.code


def surface(refl: float, n: int) -> tuple[npt.NDArray[np.float32], CodeArray]:
    """Per-triangle ``reflectivity`` and ``material`` arrays ``(n,)`` of ``n`` triangles of one
    material (or plain reflectivity), for a hand-made part: ``MeshPart(v, f, *surface(GLASS, 2))``.
    """
    return np.full(n, refl, dtype=np.float32), np.full(n, _code(refl), dtype=np.uint8)


@dataclass(frozen=True)
class MeshPart:
    """A triangle soup with a material per triangle.

    vertices:     (V, 3) float64 metres, the part's frame (object frame or world frame).
    faces:        (F, 3) int64 vertex indices.
    reflectivity: (F,) float32 in [0, 1].
    material:     (F,) uint8 codes into :data:`MATERIALS`; left out, every triangle is DIFFUSE.
    """

    vertices: FloatArray
    faces: npt.NDArray[np.int64]
    reflectivity: npt.NDArray[np.float32]
    material: CodeArray = field(default_factory=lambda: np.zeros(0, np.uint8))

    def __post_init__(self) -> None:
        n = len(self.faces)
        if len(self.material) == 0 and n:
            object.__setattr__(self, "material", np.full(n, DIFFUSE.code, dtype=np.uint8))
        if len(self.reflectivity) != n or len(self.material) != n:
            raise SimError(
                f"mesh part with {n} faces has {len(self.reflectivity)} reflectivities and "
                f"{len(self.material)} materials"
            )

    @property
    def bounds(self) -> FloatArray:
        """``(2, 3)`` min and max corner of the vertices."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


def merge(parts: Sequence[MeshPart]) -> MeshPart:
    """Concatenate parts into one mesh (faces re-indexed, order kept)."""
    if not parts:
        return MeshPart(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.float32))
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return MeshPart(
        vertices=np.concatenate([p.vertices for p in parts]),
        faces=np.concatenate([p.faces + o for p, o in zip(parts, offsets, strict=True)]),
        reflectivity=np.concatenate([p.reflectivity for p in parts]),
        material=np.concatenate([p.material for p in parts]),
    )


def place(part: MeshPart, x: float, y: float, z: float, yaw: float) -> MeshPart:
    """Move an object-frame part to ``(x, y, z)`` turned by ``yaw`` (radians) about z."""
    T = pose_to_matrix(np.array([x, y, z, 0.0, 0.0, yaw]))
    moved = np.asarray(transform_points(part.vertices, T), dtype=np.float64)
    return MeshPart(moved, part.faces, part.reflectivity, part.material)


def hexahedron(
    corners: npt.ArrayLike, sides: float, top: float | None = None, bottom: float | None = None
) -> MeshPart:
    """A convex 8-corner solid: ``corners (8, 3)``, bottom ring then top ring, same order.

    ``sides`` is the material (or plain reflectivity) of the side faces, ``top`` and ``bottom``
    (default ``sides``) those of the top and bottom faces, e.g. a painted roof on a glass cabin.
    """
    refl, code = surface(sides, 12)
    for rows, face in ((slice(2, 4), top), (slice(0, 2), bottom)):
        if face is not None:
            refl[rows], code[rows] = face, _code(face)
    return MeshPart(np.asarray(corners, dtype=np.float64).reshape(8, 3), _HEXA_FACES, refl, code)


def cuboid(lo: Sequence[float], hi: Sequence[float], refl: float) -> MeshPart:
    """Axis-aligned box from corner ``lo (3,)`` to ``hi (3,)``, of material ``refl``."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    ring = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
    return hexahedron([[*c, z0] for c in ring] + [[*c, z1] for c in ring], refl)


def frustum(
    bottom: tuple[float, float, float, float],
    top: tuple[float, float, float, float],
    z0: float,
    z1: float,
    sides: float,
    roof: float | None = None,
    floor: float | None = None,
) -> MeshPart:
    """Solid between rectangle ``bottom`` at ``z0`` and ``top`` at ``z1``.

    Each rectangle is ``(x0, x1, y0, y1)`` in metres.

    ``sides`` is the material of the sides, ``roof`` and ``floor`` (default ``sides``) those of
    the top and bottom faces.
    """

    def ring(r: tuple[float, float, float, float], z: float) -> list[list[float]]:
        x0, x1, y0, y1 = r
        return [[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]

    return hexahedron(ring(bottom, z0) + ring(top, z1), sides, roof, floor)


def cylinder(radius: float, height: float, refl: float, sections: int = 12) -> MeshPart:
    """Upright cylinder, axis z, base centred on the origin (``sections`` divisible by 4 so the
    bounds reach the full radius)."""
    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    v = np.asarray(mesh.vertices, dtype=np.float64) + np.array([0.0, 0.0, height / 2])
    faces = np.asarray(mesh.faces, dtype=np.int64)
    return MeshPart(v, faces, *surface(refl, len(faces)))


def ellipsoid(rx: float, ry: float, rz: float, refl: float) -> MeshPart:
    """Ellipsoid centred on the origin (an 80-triangle icosphere, scaled)."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    v = np.asarray(mesh.vertices, dtype=np.float64) * [rx, ry, rz]
    faces = np.asarray(mesh.faces, dtype=np.int64)
    return MeshPart(v, faces, *surface(refl, len(faces)))


def translate(part: MeshPart, offset: Sequence[float]) -> MeshPart:
    """``part`` shifted by ``offset (3,)`` metres."""
    shifted = part.vertices + np.asarray(offset, dtype=np.float64)
    return MeshPart(shifted, part.faces, part.reflectivity, part.material)


def recentre(part: MeshPart) -> tuple[MeshPart, FloatArray]:
    """Shift ``part`` so its bounds are centred on the origin; returns it and its extents (3,)."""
    lo, hi = part.bounds
    return translate(part, -(lo + hi) / 2), hi - lo
