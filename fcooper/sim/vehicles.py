"""Car-, van- and truck-shaped meshes with sampled sizes and paint (the labelled objects).

Shapes are built standing on z = 0 in the vehicle frame (x forward, y left), then re-centred
on their bounds (:func:`fcooper.sim.meshes.recentre`), so ``VehicleShape.size`` is both the
mesh extent and the ground-truth box size ``(l, w, h)``.

Sizes (metres). A car is drawn from a mixture of body types, uniform within each:

============ ====== ========= ========= =========
car type     weight length    width     height
============ ====== ========= ========= =========
small        0.22   3.3-4.0   1.5-1.75  1.35-1.6
compact/mid  0.42   4.0-4.8   1.7-1.9   1.3-1.55
large        0.10   4.7-5.5   1.8-2.0   1.35-1.55
SUV          0.26   4.3-5.2   1.8-2.1   1.6-2.0
============ ====== ========= ========= =========

so cars span l 3.3-5.5, w 1.5-2.1, h 1.3-2.0; van l 4.5-5.6, w 1.85-2.1, h 1.85-2.5; truck (box
truck) l 8-12, w 2.4-2.6, h 3.0-3.6. ``max_height`` drops the types that cannot fit under it
and caps the others.

Materials (:mod:`fcooper.sim.meshes`): clear-coated paint drawn from a colour mix (white 30 %,
reflectivity 0.65-0.85; silver/grey 30 %, 0.3-0.6; black 22 %, 0.03-0.10; colours 18 %,
0.15-0.5), rubber tyres, retro-reflective licence plates front and back (cars, vans). A car's
cabin sides are see-through GLASS under a painted roof; inside are a dashboard, two front seat
backs with headrests and a rear bench (dark cloth), so a ray through a window hits the seats or
leaves through the far window, as a real LiDAR shows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fcooper.errors import SimError
from fcooper.sim.meshes import (
    CLOTH,
    GLASS,
    METAL,
    PAINT,
    RETRO,
    RUBBER,
    Material,
    MeshPart,
    cuboid,
    cylinder,
    frustum,
    merge,
    recentre,
    translate,
)

__all__ = ["VEHICLE_CLASSES", "VehicleShape", "sample_vehicle"]

VEHICLE_CLASSES: tuple[str, ...] = ("car", "van", "truck")

Range = tuple[float, float]


@dataclass(frozen=True)
class _BodyType:
    """One mode of a class's size distribution: relative weight and (min, max) ranges, metres."""

    weight: float
    length: Range
    width: Range
    height: Range


_BODY_TYPES: dict[str, tuple[_BodyType, ...]] = {
    "car": (
        _BodyType(0.22, (3.3, 4.0), (1.5, 1.75), (1.35, 1.6)),  # small
        _BodyType(0.42, (4.0, 4.8), (1.7, 1.9), (1.3, 1.55)),  # compact / mid-size
        _BodyType(0.10, (4.7, 5.5), (1.8, 2.0), (1.35, 1.55)),  # large saloon / estate
        _BodyType(0.26, (4.3, 5.2), (1.8, 2.1), (1.6, 2.0)),  # SUV
    ),
    "van": (_BodyType(1.0, (4.5, 5.6), (1.85, 2.1), (1.85, 2.5)),),
    "truck": (_BodyType(1.0, (8.0, 12.0), (2.4, 2.6), (3.0, 3.6)),),
}

# Paint colours: (weight, reflectivity range at 905 nm).
_PAINTS: tuple[tuple[float, Range], ...] = (
    (0.30, (0.65, 0.85)),  # white
    (0.30, (0.30, 0.60)),  # silver / grey
    (0.22, (0.03, 0.10)),  # black
    (0.18, (0.15, 0.50)),  # colours
)
_UPHOLSTERY = CLOTH.tinted(0.15)  # dark seats and dashboard
_PLATE_HALF_W, _PLATE_H = 0.26, 0.11  # EU licence plate 520 x 110 mm


@dataclass(frozen=True)
class VehicleShape:
    """A vehicle mesh in its own frame, centred on its box.

    cls:  ``"car"``, ``"van"`` or ``"truck"``.
    size: (3,) float64 ``l, w, h`` in metres, exactly the mesh's extents.
    mesh: the mesh, vertices within ``+-size / 2``.
    """

    cls: str
    size: npt.NDArray[np.float64]
    mesh: MeshPart


def _wheels(axles_x: list[float], W: float, radius: float, width: float) -> list[MeshPart]:
    """Wheels (axis y) at the given x positions, flush inside the body sides."""
    tyre = cylinder(radius, width, RUBBER, sections=8)  # an octagon is round enough at 0.2 deg
    # Axis z -> axis y: swap y and z (which mirrors, so flip the winding to keep normals
    # outward), then centre the tyre's width on y = 0.
    on_side = MeshPart(
        tyre.vertices[:, [0, 2, 1]] - [0.0, width / 2, 0.0],
        tyre.faces[:, ::-1],
        tyre.reflectivity,
        tyre.material,
    )
    y = W / 2 - width / 2 - 0.02
    return [translate(on_side, (x, s * y, radius)) for x in axles_x for s in (-1.0, 1.0)]


def _plate(face_x_low: float, face_x_high: float, z: float, outward: float) -> MeshPart:
    """A licence plate centred at height ``z`` on a sloped end face of the body.

    ``face_x_low``/``face_x_high``: x of the face at the plate's bottom and top edges;
    ``outward`` +1 for the front, -1 for the rear. The plate stands 1 cm proud of the face.
    """
    inner = min(face_x_low, face_x_high, key=lambda x: outward * x) - 0.01 * outward
    outer = max(face_x_low, face_x_high, key=lambda x: outward * x) + 0.01 * outward
    x0, x1 = sorted((inner, outer))
    return cuboid(
        (x0, -_PLATE_HALF_W, z - _PLATE_H / 2), (x1, _PLATE_HALF_W, z + _PLATE_H / 2), RETRO
    )


def _end_plates(
    L: float, clearance: float, belt: float, nose: float, tail: float
) -> list[MeshPart]:
    """Front and rear plates on a body whose ends slope in by ``nose`` and ``tail`` metres
    from ``z = clearance`` (at ``x = +-L/2``) to ``z = belt``."""
    z = clearance + 0.18
    lo, hi = (z + np.array([-0.5, 0.5]) * _PLATE_H - clearance) / (belt - clearance)
    front = _plate(L / 2 - nose * lo, L / 2 - nose * hi, z, 1.0)
    rear = _plate(-L / 2 + tail * lo, -L / 2 + tail * hi, z, -1.0)
    return [front, rear]


def _interior(L: float, W: float, H: float, belt: float) -> list[MeshPart]:
    """Dashboard, front seat backs with headrests and a rear bench, inside the car's cabin."""
    up = H - belt  # cabin height above the belt line
    seat_top, head_top, low = belt + 0.5 * up, belt + 0.82 * up, belt - 0.35
    xf, xr, depth = -0.12 * L, -0.33 * L, 0.12  # front and rear seat backs, thickness

    def box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> MeshPart:
        return cuboid((x0, y0, z0), (x1, y1, z1), _UPHOLSTERY)

    parts = [
        box(0.04 * L, 0.11 * L, -W / 2 + 0.15, W / 2 - 0.15, belt - 0.1, belt + 0.1 * up),
        box(xr, xr + depth, -W / 2 + 0.25, W / 2 - 0.25, low, belt + 0.45 * up),
    ]
    for y in (-0.22 * W, 0.22 * W):
        parts.append(box(xf, xf + depth, y - 0.25, y + 0.25, low, seat_top))
        parts.append(box(xf + 0.02, xf + 0.1, y - 0.13, y + 0.13, seat_top + 0.03, head_top))
    return parts


def _car(L: float, W: float, H: float, paint: Material) -> MeshPart:
    """Small car to SUV: body sloping down to the nose, tapered glass cabin with a painted roof
    and a floor, seats inside; taller cars get a boxier cabin (SUV, estate)."""
    boxy = float(np.clip((H - 1.5) / 0.35, 0.0, 1.0))
    clearance, belt = 0.16 + 0.04 * boxy, (0.58 - 0.03 * boxy) * H
    nose, tail = 0.25, 0.1
    body = frustum(
        (-L / 2, L / 2, -W / 2, W / 2),
        (-L / 2 + tail, L / 2 - nose, -W / 2, W / 2),
        clearance,
        belt,
        paint,
    )
    rear0, front0, rear1, front1, inset = (1 - boxy) * np.array(
        [-0.40, 0.16, -0.30, -0.02, 0.22]
    ) + boxy * np.array([-0.45, 0.14, -0.43, 0.0, 0.18])  # sedan .. SUV cabin
    cabin = frustum(
        (rear0 * L, front0 * L, -W / 2 + 0.06, W / 2 - 0.06),
        (rear1 * L, front1 * L, -W / 2 + inset, W / 2 - inset),
        belt,
        H,
        GLASS,
        roof=paint,
        floor=_UPHOLSTERY,
    )
    radius = 0.2 * min(H, 1.6) + 0.02 + 0.04 * boxy
    wheels = _wheels([L / 2 - 0.8, -L / 2 + 0.8], W, radius, 0.22)
    plates = _end_plates(L, clearance, belt, nose, tail)
    return merge([body, cabin, *_interior(L, W, H, belt), *plates, *wheels])


def _van(L: float, W: float, H: float, paint: Material) -> MeshPart:
    """Van: low body, tall box cabin with a raked windscreen (a panel van: opaque)."""
    clearance, belt = 0.18, 0.45 * H
    nose, tail = 0.3, 0.03
    body = frustum(
        (-L / 2, L / 2, -W / 2, W / 2),
        (-L / 2 + tail, L / 2 - nose, -W / 2, W / 2),
        clearance,
        belt,
        paint,
    )
    cabin = frustum(
        (-L / 2 + tail, 0.3 * L, -W / 2 + 0.03, W / 2 - 0.03),
        (-L / 2 + tail, 0.12 * L, -W / 2 + 0.1, W / 2 - 0.1),
        belt,
        H,
        paint,
    )
    wheels = _wheels([L / 2 - 0.9, -L / 2 + 0.9], W, 0.34, 0.22)
    return merge([body, cabin, *_end_plates(L, clearance, belt, nose, tail), *wheels])


def _truck(L: float, W: float, H: float, paint: Material) -> MeshPart:
    """Box truck: cab in front, cargo box on a chassis, a front and two rear axles."""
    cab_len = 2.3
    cab = frustum(
        (L / 2 - cab_len, L / 2, -W / 2 + 0.05, W / 2 - 0.05),
        (L / 2 - cab_len, L / 2 - 0.3, -W / 2 + 0.1, W / 2 - 0.1),
        0.5,
        H - 0.35,
        paint,
    )
    cargo = cuboid((-L / 2, -W / 2, 1.05), (L / 2 - cab_len - 0.2, W / 2, H), PAINT.tinted(0.7))
    chassis = cuboid((-L / 2 + 0.3, -0.5, 0.55), (L / 2 - 0.3, 0.5, 1.05), METAL)
    axles = [L / 2 - 1.3, -L / 2 + 1.4, -L / 2 + 2.7]
    return merge([cab, cargo, chassis, *_wheels(axles, W, 0.5, 0.3)])


_BUILDERS = {"car": _car, "van": _van, "truck": _truck}


def _pick(rng: np.random.Generator, weights: list[float]) -> int:
    """Index drawn with probabilities proportional to ``weights``."""
    p = np.asarray(weights, dtype=np.float64)
    return int(rng.choice(len(p), p=p / p.sum()))


def sample_vehicle(cls: str, rng: np.random.Generator, max_height: float = np.inf) -> VehicleShape:
    """A vehicle of class ``cls`` with a body type, size and paint drawn from ``rng``.

    ``max_height`` caps the sampled height (metres), e.g. so a connected car's roof stays below
    its roof-mounted LiDAR: body types whose lowest height exceeds it are not drawn.
    """
    if cls not in _BODY_TYPES:
        raise SimError(f"unknown vehicle class {cls!r}; known: {', '.join(VEHICLE_CLASSES)}")
    types = [t for t in _BODY_TYPES[cls] if t.height[0] <= max_height]
    if not types:
        lowest = min(t.height[0] for t in _BODY_TYPES[cls])
        raise SimError(f"max_height {max_height} m is below the smallest {cls} ({lowest} m)")
    body = types[_pick(rng, [t.weight for t in types])]
    (l0, l1), (w0, w1), (h0, h1) = body.length, body.width, body.height
    L, W, H = rng.uniform(l0, l1), rng.uniform(w0, w1), rng.uniform(h0, min(h1, max_height))
    p0, p1 = _PAINTS[_pick(rng, [w for w, _ in _PAINTS])][1]
    paint = PAINT.tinted(float(rng.uniform(p0, p1)))
    mesh, size = recentre(_BUILDERS[cls](float(L), float(W), float(H), paint))
    return VehicleShape(cls=cls, size=size, mesh=mesh)
