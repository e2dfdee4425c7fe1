"""Static, unlabelled scenery: ground, kerbs and verges, buildings, walls and fences, plants,
street furniture, pedestrians and bicycles.

Each builder returns a :class:`Prop`: a world-frame mesh plus a bounding circle on the ground
plane, which :class:`~fcooper.sim.scenario.Scenario` uses to leave out props beyond sensor range
when it assembles a time step. Props are built once per scenario and never moved. All positions
are world frame (x east, y north, z up), metres; ``yaw`` is radians from +x; ``z`` is the
height of the ground the prop stands on (0 on the road, the kerb height on a sidewalk).

The drivable surface is the plane z = 0. Pedestrians, cyclists and bicycles are *unlabelled*:
the detector is car-only and KITTI's car evaluation treats them as background.

Triangle counts (the static layer costs ~0.7 us per triangle to build): bush 60-120, tree
110-360, sign 44, traffic light 44, bollard 32, bin 12-32, pedestrian 80, bicycle 224, cyclist
304, guard rail 12 per post plus 12 per rail, picket fence 2 per picket plus 12 per post.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import trimesh

from fcooper.sim.meshes import (
    ASPHALT,
    BARK,
    CLOTH,
    CONCRETE,
    FOLIAGE,
    GRASS,
    METAL,
    PLASTIC,
    RETRO,
    RUBBER,
    SKIN,
    WOOD,
    MeshPart,
    cuboid,
    cylinder,
    ellipsoid,
    hexahedron,
    merge,
    place,
    surface,
    translate,
)

__all__ = [
    "KERB_HEIGHT_M",
    "Prop",
    "bicycle",
    "bollard",
    "building",
    "bush",
    "cyclist",
    "fence",
    "ground",
    "guard_rail",
    "hedge",
    "height_field",
    "lifted",
    "pedestrian",
    "picket_fence",
    "pole",
    "sign",
    "slab",
    "traffic_light",
    "tree",
    "wall",
    "waste_bin",
]

#: Default kerb (sidewalk, island) height above the road, metres.
KERB_HEIGHT_M = 0.15

FloatArray = npt.NDArray[np.float64]
_RING = ((-1, -1), (1, -1), (1, 1), (-1, 1))  # corner signs of a rectangle, in ring order
_Y = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class Prop:
    """A static piece of scenery.

    mesh:   world-frame mesh, metres.
    centre: (2,) float64 x, y of its bounding circle, world frame.
    radius: radius of that circle in metres (the prop lies within it in x, y).
    """

    mesh: MeshPart
    centre: npt.NDArray[np.float64]
    radius: float


def _prop(mesh: MeshPart) -> Prop:
    lo, hi = mesh.bounds
    centre = (lo[:2] + hi[:2]) / 2
    return Prop(mesh, centre, float(np.hypot(*(hi[:2] - lo[:2])) / 2))


def lifted(prop: Prop, z: float) -> Prop:
    """``prop`` raised by ``z`` metres (onto a kerb or a slope; same footprint)."""
    return Prop(translate(prop.mesh, (0.0, 0.0, z)), prop.centre, prop.radius)


def _lump(rx: float, ry: float, rz: float, refl: float) -> MeshPart:
    """A coarse ellipsoid (a 20-triangle icosahedron, scaled) centred on the origin: the
    irregular lumps of bushes and crowns, where :func:`ellipsoid`'s 80 would be wasted."""
    mesh = trimesh.creation.icosphere(subdivisions=0, radius=1.0)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    v = v / np.abs(v).max(axis=0) * [rx, ry, rz]  # bounds exactly +-r
    faces = np.asarray(mesh.faces, dtype=np.int64)
    return MeshPart(v, faces, *surface(refl, len(faces)))


def _bar(p: npt.ArrayLike, q: npt.ArrayLike, width: float, refl: float) -> MeshPart:
    """A square-section bar ``width`` m thick from point ``p (3,)`` to ``q (3,)`` (12 triangles):
    tubes of bicycle frames, limbs, rails."""
    a, b = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    axis = (b - a) / np.linalg.norm(b - a)
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(axis, helper)
    u *= width / 2 / np.linalg.norm(u)
    v = np.cross(axis, u)  # |v| = |u|
    ring = np.array([-u - v, u - v, u + v, -u + v])  # (4, 3)
    return hexahedron(np.concatenate([a + ring, b + ring]), refl)


def _quad(corners: npt.ArrayLike, refl: float) -> MeshPart:
    """A flat quadrilateral, ``corners (4, 3)`` in order (two triangles, seen from both sides)."""
    v = np.asarray(corners, dtype=np.float64).reshape(4, 3)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    return MeshPart(v, faces, *surface(refl, 2))


def _frame(start: tuple[float, float], end: tuple[float, float]) -> tuple[float, float]:
    """Length (m) and yaw (rad) of the ground segment ``start`` -> ``end``."""
    (xa, ya), (xb, yb) = start, end
    return float(np.hypot(xb - xa, yb - ya)), float(np.arctan2(yb - ya, xb - xa))


# --- ground ---------------------------------------------------------------------------------


def ground(x0: float, x1: float, y0: float, y1: float) -> Prop:
    """The ground: one flat asphalt rectangle at z = 0 (two triangles, world frame)."""
    corners = [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]]
    return _prop(_quad(corners, ASPHALT))


def height_field(grid: npt.ArrayLike, refl: float = GRASS) -> Prop:
    """Tessellated ground through ``grid (R, C, 3)`` world points (a verge, an embankment):
    each cell between neighbouring rows and columns is two triangles, ``2 (R-1) (C-1)``."""
    g = np.asarray(grid, dtype=np.float64)
    rows, cols = g.shape[:2]
    k = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = k[:-1, :-1], k[:-1, 1:], k[1:, 1:], k[1:, :-1]
    faces = np.concatenate(
        [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    )
    v = g.reshape(-1, 3)[faces]
    down = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])[:, 2] < 0
    faces[down] = faces[down][:, ::-1]  # normals up, whichever way the grid runs
    return _prop(MeshPart(g.reshape(-1, 3), faces, *surface(refl, len(faces))))


def slab(
    x: float,
    y: float,
    yaw: float,
    length: float,
    width: float,
    height: float = KERB_HEIGHT_M,
    top: float = CONCRETE,
) -> Prop:
    """A raised slab on the road (a sidewalk, a kerbed island, a median): ``length`` along
    ``yaw`` by ``width``, centred on ``(x, y)``, from z = 0 to ``height`` (0.10-0.18 m for a
    kerb). Its vertical sides are concrete kerb faces; ``top`` is the surface (GRASS for an
    island). 12 triangles."""
    box = hexahedron(
        [[sx * length / 2, sy * width / 2, z] for z in (0.0, height) for sx, sy in _RING],
        CONCRETE,
        top,
    )
    return _prop(place(box, x, y, 0.0, yaw))


# --- buildings, walls, fences ---------------------------------------------------------------


def building(x: float, y: float, yaw: float, length: float, depth: float, height: float) -> Prop:
    """A block building centred on ``(x, y)``, ``length`` along ``yaw``, with a flat roof."""
    body = cuboid((-length / 2, -depth / 2, 0.0), (length / 2, depth / 2, height), CONCRETE)
    return _prop(place(body, x, y, 0.0, yaw))


def wall(
    start: tuple[float, float],
    end: tuple[float, float],
    height: float,
    thickness: float = 0.25,
    refl: float = CONCRETE,
) -> Prop:
    """A straight wall (or, thin and ``refl=WOOD``, a fence) from ``start`` to ``end`` (x, y)."""
    length, yaw = _frame(start, end)
    panel = cuboid((-length / 2, -thickness / 2, 0.0), (length / 2, thickness / 2, height), refl)
    return _prop(place(panel, (start[0] + end[0]) / 2, (start[1] + end[1]) / 2, 0.0, yaw))


def fence(start: tuple[float, float], end: tuple[float, float], height: float = 1.5) -> Prop:
    """A solid wooden board fence (5 cm thick)."""
    return wall(start, end, height, thickness=0.05, refl=WOOD)


def _posts(length: float, spacing: float) -> npt.NDArray[np.float64]:
    """Post positions along a ``length`` m run, both ends included, at most ``spacing`` apart."""
    return np.linspace(0.0, length, max(2, int(np.ceil(length / spacing)) + 1))


def guard_rail(
    start: tuple[float, float], end: tuple[float, float], spacing: float = 3.0, z: float = 0.0
) -> Prop:
    """A W-beam guard rail: 0.1 x 0.15 m steel posts every ``spacing`` m (2-4), 0.75 m tall,
    and one 0.31 m deep rail from 0.45 to 0.76 m on the side to the *right* of ``start`` ->
    ``end``, i.e. facing the traffic that drives that way. Open below 0.45 m and between posts,
    so rays pass under the rail."""
    length, yaw = _frame(start, end)
    parts = [
        cuboid((s - 0.05, -0.075, 0.0), (s + 0.05, 0.075, 0.75), METAL)
        for s in _posts(length, spacing)
    ]
    parts.append(cuboid((0.0, -0.3, 0.45), (length, -0.22, 0.76), METAL))  # on 0.15 m blockouts
    return _prop(place(merge(parts), start[0], start[1], z, yaw))


def picket_fence(
    start: tuple[float, float],
    end: tuple[float, float],
    height: float = 1.2,
    pitch: float = 0.25,
    z: float = 0.0,
    refl: float = METAL,
) -> Prop:
    """A fence of separate bars: 8 cm posts every 2.5 m, a top and a bottom rail, and 4 cm
    pickets every ``pitch`` m (0.12-0.4; a wire-mesh or railing fence to a LiDAR), so most rays
    pass between them. ``height`` 0.8-2 m."""
    length, yaw = _frame(start, end)
    parts = [
        cuboid((s - 0.04, -0.04, 0.0), (s + 0.04, 0.04, height), refl) for s in _posts(length, 2.5)
    ]
    for zr in (0.1, height - 0.1):
        parts.append(cuboid((0.0, -0.02, zr - 0.03), (length, 0.02, zr + 0.03), refl))
    for s in np.arange(pitch / 2, length, pitch):
        parts.append(_quad([[s - 0.02, 0, 0.05], [s + 0.02, 0, 0.05], [s + 0.02, 0, height],
                            [s - 0.02, 0, height]], refl))  # fmt: skip
    return _prop(place(merge(parts), start[0], start[1], z, yaw))


def hedge(x: float, y: float, yaw: float, length: float, height: float = 1.0) -> Prop:
    """A trimmed hedge or planter: a low, slightly tapered green block, 1.2 m wide."""
    ring = np.array(_RING, dtype=np.float64) * [length / 2, 0.6]
    top = ring * [1.0, 0.8]
    corners = np.concatenate(
        [np.c_[ring, np.zeros(4)], np.c_[top, np.full(4, height)]], axis=0
    )  # (8, 3)
    return _prop(place(hexahedron(corners, FOLIAGE), x, y, 0.0, yaw))


# --- plants ---------------------------------------------------------------------------------


def tree(
    x: float,
    y: float,
    rng: np.random.Generator,
    z: float = 0.0,
    max_crown: float = 3.2,
    min_clearance: float = 1.8,
) -> Prop:
    """A tree at ``(x, y)`` with a lumpy crown, one of three kinds:

    - broadleaf (60 %): trunk r 0.12-0.25 m; crown 1.5-3.2 m in radius, 1.8-3.5 m in
      half-height, one ellipsoid plus 2-4 offset lumps;
    - conifer (25 %): a stack of 3-4 lumps narrowing upwards, 5-12 m tall, from 0.5 m;
    - young (15 %): thin trunk, one small crown of 2-3 lumps, 0.6-1.2 m in radius.

    The crown stays within ``max_crown`` m of the trunk and its lowest point at least
    ``min_clearance`` m above the ground (street trees are pruned over roads and stalls;
    conifers only where that is at most 0.5 m).
    """
    kind = rng.choice(3, p=[0.6, 0.25, 0.15])
    parts: list[MeshPart] = []
    if kind == 1 and min_clearance <= 0.5:
        height = rng.uniform(5.0, 12.0)
        radius = min(max_crown, height * rng.uniform(0.18, 0.28))
        parts.append(cylinder(0.15, height * 0.9, BARK, sections=8))
        n = int(rng.integers(3, 5))
        for k in range(n):  # bottom to top, narrowing
            f = (n - k) / n
            rz = height / (n + 1)
            zc = 0.5 + rz + k * (height - 0.5 - 2 * rz) / max(n - 1, 1)
            r = radius * f * rng.uniform(0.85, 1.0)
            parts.append(translate(_lump(r, r, rz * 1.1, FOLIAGE), (0.0, 0.0, zc)))
        return _prop(translate(merge(parts), (x, y, z)))
    if kind == 2:
        radius, rz, trunk_r = rng.uniform(0.6, 1.2), rng.uniform(0.8, 1.5), 0.07
        lumps = int(rng.integers(2, 4))
    else:
        radius, rz, trunk_r = rng.uniform(1.5, 3.2), rng.uniform(1.8, 3.5), rng.uniform(0.12, 0.25)
        lumps = int(rng.integers(2, 5))
    radius = min(radius, max_crown / 1.25)  # lumps reach 1.25 radii out
    base = max(min_clearance, rng.uniform(1.8, 3.0)) + 0.1  # lowest crown point
    centre = base + rz
    parts.append(cylinder(trunk_r, centre, BARK, sections=8))
    if kind != 2:
        parts.append(translate(ellipsoid(radius, radius, rz, FOLIAGE), (0.0, 0.0, centre)))
    for _ in range(lumps):
        angle = rng.uniform(0.0, 2 * np.pi)
        r = radius * rng.uniform(0.45, 0.7)
        off = (radius * 1.25 - r) * rng.uniform(0.6, 1.0)
        zc = centre + rz * rng.uniform(-0.3, 0.6)
        lump = _lump(r, r * rng.uniform(0.8, 1.2), min(r, zc - base) * rng.uniform(0.8, 1.0),
                     FOLIAGE)  # fmt: skip
        parts.append(translate(lump, (off * np.cos(angle), off * np.sin(angle), zc)))
    return _prop(translate(merge(parts), (x, y, z)))


def bush(
    x: float, y: float, rng: np.random.Generator, z: float = 0.0, max_width: float = 3.0
) -> Prop:
    """A bush: 3-6 overlapping foliage lumps, 0.5-2 m tall and 0.6-3 m across (at most
    ``max_width``), centred on ``(x, y)`` and standing on the ground at ``z``."""
    height = rng.uniform(0.5, 2.0)
    spread = min(rng.uniform(0.6, 3.0), max_width) / 2
    parts = []
    for k in range(int(rng.integers(3, 7))):
        r = spread * rng.uniform(0.45, 0.7)
        rz = height / 2 * (1.0 if k == 0 else rng.uniform(0.55, 0.9))
        angle, off = rng.uniform(0.0, 2 * np.pi), (spread - r) * rng.uniform(0.0, 1.0)
        parts.append(translate(_lump(r, r * rng.uniform(0.7, 1.0), rz, FOLIAGE),
                               (off * np.cos(angle), off * np.sin(angle), rz)))  # fmt: skip
    return _prop(translate(merge(parts), (x, y, z)))


# --- street furniture -----------------------------------------------------------------------


def pole(x: float, y: float, height: float, arm_yaw: float | None = None, z: float = 0.0) -> Prop:
    """A metal pole (street light or sign) of ``height`` m; with ``arm_yaw``, a 2 m lamp arm."""
    parts = [cylinder(0.12, height, METAL, sections=8)]
    if arm_yaw is not None:
        arm = cuboid((0.0, -0.1, height - 0.2), (2.0, 0.1, height), METAL)
        parts.append(place(arm, 0.0, 0.0, 0.0, arm_yaw))
    return _prop(translate(merge(parts), (x, y, z)))


def sign(x: float, y: float, yaw: float, rng: np.random.Generator, z: float = 0.0) -> Prop:
    """A traffic sign: a 6 cm steel post and a 0.6-0.9 m retro-reflective plate facing ``yaw``
    (towards the traffic it is for), its centre 2-2.5 m above the ground."""
    size, centre = rng.uniform(0.6, 0.9), rng.uniform(2.0, 2.5)
    post = cylinder(0.03, centre + size / 2, METAL, sections=8)
    plate = cuboid((0.03, -size / 2, centre - size / 2), (0.05, size / 2, centre + size / 2), RETRO)
    return _prop(place(merge([post, plate]), x, y, z, yaw))


def traffic_light(x: float, y: float, yaw: float, z: float = 0.0) -> Prop:
    """A traffic light: a 3.5 m pole (r 0.08 m) with a 0.35 x 0.3 x 1.0 m head on top, its
    lenses facing ``yaw``."""
    post = cylinder(0.08, 3.5, METAL, sections=8)
    head = cuboid((0.08, -0.175, 2.6), (0.38, 0.175, 3.6), METAL)
    return _prop(place(merge([post, head]), x, y, z, yaw))


def bollard(x: float, y: float, z: float = 0.0, height: float = 0.9) -> Prop:
    """A steel bollard, r 0.1 m, ``height`` m (0.8-1.1)."""
    return _prop(translate(cylinder(0.1, height, METAL, sections=8), (x, y, z)))


def waste_bin(x: float, y: float, yaw: float, rng: np.random.Generator, z: float = 0.0) -> Prop:
    """A wheelie bin (60 %; 0.58 x 0.74 m, 1.07 m, plastic, slightly tapered) or a round steel
    litter bin (r 0.3 m, 0.9 m tall)."""
    if rng.random() < 0.6:
        body = hexahedron(
            [[sx * 0.25, sy * 0.32, 0.0] for sx, sy in _RING]
            + [[sx * 0.29, sy * 0.37, 1.07] for sx, sy in _RING],
            PLASTIC,
        )
        return _prop(place(body, x, y, z, yaw))
    return _prop(translate(cylinder(0.3, 0.9, METAL, sections=8), (x, y, z)))


# --- people and bicycles --------------------------------------------------------------------


def pedestrian(x: float, y: float, yaw: float, rng: np.random.Generator, z: float = 0.0) -> Prop:
    """A standing person facing ``yaw``, 1.5-1.9 m tall: two legs, a torso, two arms hanging
    slightly forward and a head (80 triangles, about 0.5 x 0.35 m across)."""
    h = rng.uniform(1.5, 1.9)
    hip, shoulder = 0.53 * h, 0.82 * h
    half = 0.1 * h  # half shoulder width
    parts = [
        _bar((0.0, side * 0.09, 0.0), (0.0, side * 0.09, hip), 0.13, CLOTH) for side in (-1.0, 1.0)
    ]
    parts.append(hexahedron(
        [[sx * 0.1, sy * 0.15, hip - 0.05] for sx, sy in _RING]
        + [[sx * 0.12, sy * half, shoulder] for sx, sy in _RING],
        CLOTH,
    ))  # fmt: skip
    swing = rng.uniform(0.0, 0.15)
    for side in (-1.0, 1.0):
        top, hand = (0.0, side * (half + 0.04), shoulder), (swing, side * (half + 0.06), hip)
        parts.append(_bar(top, hand, 0.08, CLOTH))
    head_r = 0.11 * h / 1.7
    parts.append(translate(_lump(0.09, 0.08, head_r, SKIN), (0.0, 0.0, h - head_r)))
    return _prop(place(merge(parts), x, y, z, yaw))


def _wheel(cx: float, radius: float, tube: float = 0.04, segments: int = 8) -> MeshPart:
    """A bicycle tyre: an open ring of square section ``tube`` m in the x-z plane, centred on
    ``(cx, 0, radius)`` and touching z = 0 (``8 * segments`` triangles)."""
    theta = np.arange(segments) * 2 * np.pi / segments
    radial = np.stack([np.cos(theta), np.zeros(segments), np.sin(theta)], axis=-1)  # (S, 3)
    corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]  # (radial, y) signs of the section
    v = np.array([cx, 0.0, radius]) + np.concatenate(
        [radial * (radius + a * tube / 2) + [0.0, b * tube / 2, 0.0] for a, b in corners]
    )  # (4 S, 3): corner c of segment k is row c * S + k
    k, c = np.meshgrid(np.arange(segments), np.arange(4), indexing="ij")
    a, b = c * segments + k, c * segments + (k + 1) % segments
    a2, b2 = (c + 1) % 4 * segments + k, (c + 1) % 4 * segments + (k + 1) % segments
    faces = np.concatenate([np.stack([a, b2, b], -1), np.stack([a, a2, b2], -1)]).reshape(-1, 3)
    return MeshPart(v, faces.astype(np.int64), *surface(RUBBER, len(faces)))


def _bicycle_parts(length: float) -> list[MeshPart]:
    """A bicycle in its own frame: x forward, wheels (r 0.34 m, octagonal rings) touching z = 0,
    centred on x = 0; ``length`` 1.6-1.8 m overall, handlebar 1.0 m up."""
    r = 0.34
    rear, front = -(length / 2 - r), length / 2 - r
    parts = [_wheel(cx, r) for cx in (rear, front)]
    crank = (rear + 0.45, 0.0, 0.3)
    seat = (rear + 0.28, 0.0, 0.85)
    head = (front - 0.18, 0.0, 0.8)
    for p, q in (
        ((rear, 0.0, r), crank),  # chain stay
        ((rear, 0.0, r), seat),  # seat stay
        (crank, seat),  # seat tube
        (crank, head),  # down tube
        (seat, head),  # top tube
        ((front, 0.0, r), (head[0] - 0.05, 0.0, 1.0)),  # fork and stem
    ):
        parts.append(_bar(p, q, 0.035, METAL))
    parts.append(_bar((head[0] - 0.05, -0.3, 1.0), (head[0] - 0.05, 0.3, 1.0), 0.03, METAL))
    parts.append(cuboid((seat[0] - 0.14, -0.07, 0.86), (seat[0] + 0.1, 0.07, 0.92), PLASTIC))
    return parts


def bicycle(x: float, y: float, yaw: float, rng: np.random.Generator, z: float = 0.0) -> Prop:
    """A parked bicycle centred on ``(x, y)``, pointing along ``yaw``: 1.6-1.8 m long, 1.0 m
    tall at the handlebar, 0.6 m wide there; two thin wheel rings and a tube frame (224
    triangles), so most rays pass through it."""
    return _prop(place(merge(_bicycle_parts(rng.uniform(1.6, 1.8))), x, y, z, yaw))


def cyclist(x: float, y: float, yaw: float, rng: np.random.Generator, z: float = 0.0) -> Prop:
    """A cyclist waiting on a bicycle (at a light): astride the frame in front of the saddle,
    left foot on the ground, hands on the bar; 1.6-1.8 m tall overall, about 1.7 m long."""
    length = rng.uniform(1.6, 1.8)
    r = 0.34
    rear = -(length / 2 - r)
    head_x = length / 2 - r - 0.23
    h = rng.uniform(1.6, 1.8)  # top of the head
    hip = np.array([rear + 0.4, 0.0, 0.9])
    shoulder = np.array([hip[0] + 0.25, 0.0, h - 0.3])
    parts = _bicycle_parts(length)
    parts.append(_bar(hip + _Y * 0.1, (hip[0] + 0.1, 0.3, 0.0), 0.13, CLOTH))  # foot down
    parts.append(_bar(hip - _Y * 0.1, (hip[0] + 0.3, -0.12, 0.3), 0.13, CLOTH))  # on pedal
    torso = _bar(hip, shoulder, 0.3, CLOTH)
    parts.append(torso)
    for side in (-1.0, 1.0):
        parts.append(_bar(shoulder + _Y * side * 0.17, (head_x, side * 0.25, 1.0), 0.08, CLOTH))
    parts.append(translate(_lump(0.1, 0.09, 0.12, SKIN), shoulder + np.array([0.05, 0.0, 0.18])))
    return _prop(place(merge(parts), x, y, z, yaw))
