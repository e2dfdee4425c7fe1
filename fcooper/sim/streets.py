"""Layout helpers shared by the scenarios: building frontages, sidewalks, verges and their
clutter, medians, lane traffic and its spans, ids.

All positions are world frame (x east, y north), metres; headings are radians from +x. A
roadside is laid out along a :class:`Line` (a road's centre line, one side of it): offsets
``d`` are metres from that line, the road edge (kerb face) first, then the raised sidewalk,
then a verge (:class:`Bank`) sloping towards the buildings. Everything stays beyond the kerb,
so no prop reaches into a lane.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fcooper.sim.scenario import LABEL_RADIUS_M
from fcooper.sim.scenery import (
    KERB_HEIGHT_M,
    Prop,
    bicycle,
    bollard,
    building,
    bush,
    guard_rail,
    height_field,
    lifted,
    pedestrian,
    picket_fence,
    pole,
    sign,
    slab,
    tree,
    wall,
    waste_bin,
)
from fcooper.sim.traffic import Lane, Track, fill_lane
from fcooper.sim.vehicles import VehicleShape, sample_vehicle

__all__ = [
    "CITY_MIX",
    "PARKED_MIX",
    "Bank",
    "Fleet",
    "Line",
    "Member",
    "divider",
    "frontage",
    "id_source",
    "lane_span",
    "lane_traffic",
    "pieces",
    "rails",
    "sidewalk",
    "street_clutter",
    "verge",
]

#: Vehicle classes of city-street traffic and their shares.
CITY_MIX = {"car": 0.82, "van": 0.12, "truck": 0.06}
#: Classes of parked vehicles (lots and kerbside rows) and their shares.
PARKED_MIX = {"car": 0.88, "van": 0.12}

#: Connected cars stay lower than this so the 1.73 m roof LiDAR clears their own roof.
_CONNECTED_MAX_HEIGHT_M = 1.55


def id_source(prefix: str = "obj") -> Iterator[str]:
    """Label ids of non-connected objects: ``obj0000``, ``obj0001``, ..."""
    return (f"{prefix}{k:04d}" for k in itertools.count())


@dataclass(frozen=True)
class Member:
    """A connected vehicle's plan: its id, shape, lane and lane coordinate at t = 0."""

    id: str
    shape: VehicleShape
    lane: Lane
    s0: float

    def position(self, t: float) -> np.ndarray:
        """``(2,)`` approximate x, y at ``t`` (ignores a stop line: used for extents only)."""
        return np.array(self.lane.point(self.s0 + self.lane.speed * t))


@dataclass(frozen=True)
class Fleet:
    """The connected vehicles of a scenario and the time span they are simulated over."""

    members: tuple[Member, ...]
    duration_s: float

    @staticmethod
    def car(rng: np.random.Generator) -> VehicleShape:
        """A connected car: class ``car``, low enough for its roof LiDAR."""
        return sample_vehicle("car", rng, max_height=_CONNECTED_MAX_HEIGHT_M)

    def positions(self) -> np.ndarray:
        """``(2 * n, 2)`` x, y of every member at t = 0 and at the last capture."""
        return np.array([m.position(t) for m in self.members for t in (0.0, self.duration_s)])

    def extent(self, margin: float) -> tuple[float, float, float, float]:
        """``(x0, x1, y0, y1)`` covering every member over the whole run, grown by ``margin``."""
        p = self.positions()
        lo, hi = p.min(axis=0) - margin, p.max(axis=0) + margin
        return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])

    def fixed_in(self, lane: Lane) -> list[tuple[str, VehicleShape, float]]:
        """The members driving in ``lane``, as :func:`~fcooper.sim.traffic.fill_lane` wants."""
        return [(m.id, m.shape, m.s0) for m in self.members if m.lane is lane]


def lane_span(lane: Lane, fleet: Fleet, reach: float) -> tuple[float, float]:
    """Lane coordinates at t = 0 of traffic that comes within ``reach`` m of the fleet.

    A lane vehicle at ``s0`` is at ``s0 + v t`` later; it matters if that is within ``reach``
    (along the lane) of some member's projection at some capture time. Positions are linear in
    t, so checking the first and the last capture is enough.
    """
    u = np.array([np.cos(lane.heading), np.sin(lane.heading)])
    lo, hi = np.inf, -np.inf
    for m in fleet.members:
        for t in (0.0, fleet.duration_s):
            s = float((m.position(t) - np.array(lane.origin)) @ u) - lane.speed * t
            lo, hi = min(lo, s - reach), max(hi, s + reach)
    return lo, hi


def lane_traffic(
    lanes: list[Lane],
    fleet: Fleet,
    rng: np.random.Generator,
    mix: dict[str, float],
    ids: Iterator[str] | None = None,
) -> list[Track]:
    """Connected tracks (fleet order) followed by the generated traffic of every lane: ``mix``
    (class -> probability), 8-35 m bumper to bumper, over the stretch of each lane that comes
    within :data:`~fcooper.sim.scenario.LABEL_RADIUS_M` of the fleet. ``ids`` names the
    generated vehicles (default: a fresh :func:`id_source`; pass one to share it with other
    labelled objects)."""
    ids = id_source() if ids is None else ids
    tracks: list[Track] = []
    for lane in lanes:
        span = lane_span(lane, fleet, LABEL_RADIUS_M)
        tracks += fill_lane(lane, span, rng, ids, mix, (8.0, 35.0), fleet.fixed_in(lane))
    order = {m.id: k for k, m in enumerate(fleet.members)}
    return sorted(tracks, key=lambda t: (order.get(t.id, len(order)), t.id))


def _along(start: Sequence[float], heading: float, s: float, offset: float) -> tuple[float, float]:
    """The point ``s`` m along ``heading`` from ``start`` and ``offset`` m to its left."""
    c, n = np.cos(heading), np.sin(heading)
    return (float(start[0] + s * c - offset * n), float(start[1] + s * n + offset * c))


def frontage(
    rng: np.random.Generator,
    start: Sequence[float],
    heading: float,
    length: float,
    setback: float,
    height: tuple[float, float] = (5.0, 20.0),
    gap: tuple[float, float] = (3.0, 15.0),
    bank: Bank | None = None,
    within: bool = False,
) -> list[Prop]:
    """A row of buildings along a line, their near faces ``setback`` m to its left.

    The line runs ``length`` m from ``start`` along ``heading``; pass a negative ``setback``
    for the right-hand side. Buildings are 10-40 m long, 10-22 m deep, ``height`` m tall.
    With ``bank`` (a verge along the same line), each stands on the verge's flat ground,
    its base 0.1 m below the lowest point there. With ``within``, the row ends at the line's
    end (the last building is cut short, or left out under 3 m): one stretch of a street whose
    next stretch has other buildings.
    """
    props, s = [], float(rng.uniform(0.0, gap[1]))
    while s < length:
        size = float(rng.uniform(10.0, 40.0))
        if within:
            if length - s < 3.0:
                break
            size = min(size, length - s)
        depth = float(rng.uniform(10.0, 22.0))
        offset = setback + np.sign(setback) * depth / 2
        x, y = _along(start, heading, s + size / 2, float(offset))
        block = building(x, y, heading, size, depth, float(rng.uniform(*height)))
        props.append(block if bank is None else lifted(block, bank.floor(s, s + size) - 0.1))
        s += size + float(rng.uniform(*gap))
    return props


# --- roadsides: kerbs, sidewalks, verges and their clutter ----------------------------------

_PIECE_M = 40.0  # see pieces()
_CELL_M = 4.0  # along-road tessellation of verges


def pieces(start: float, end: float) -> list[tuple[float, float]]:
    """``(s0, s1)`` pieces of at most 40 m covering ``[start, end]`` (metres along a line):
    long props (sidewalks, verges, rails, fences) are cut so that the scenario's range cut-off
    leaves out the far ones."""
    n = max(1, int(np.ceil((end - start) / _PIECE_M)))
    edges = np.linspace(start, end, n + 1)
    return [(float(a), float(b)) for a, b in itertools.pairwise(edges)]


@dataclass(frozen=True)
class Line:
    """One side of a straight road edge: points ``s`` m along ``heading`` from ``start`` and
    ``d`` m from the line on ``side`` (+1 left, -1 right of the heading). World frame, metres.

    length: the line's extent in s, metres.
    """

    start: tuple[float, float]
    heading: float
    length: float
    side: float

    def point(self, s: float, d: float) -> tuple[float, float]:
        """World ``(x, y)`` at ``s`` along the line and ``d`` away from it on its side."""
        return _along(self.start, self.heading, s, self.side * d)

    def points(self, s: npt.ArrayLike, d: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """``(..., 2)`` world x, y of the (broadcast) arrays ``s`` and ``d``."""
        c, n = np.cos(self.heading), np.sin(self.heading)
        s, d = np.asarray(s, dtype=np.float64), self.side * np.asarray(d, dtype=np.float64)
        return np.stack([self.start[0] + s * c - d * n, self.start[1] + s * n + d * c], axis=-1)

    @property
    def outward(self) -> float:
        """Yaw (radians) pointing away from the road, across the line."""
        return self.heading + self.side * np.pi / 2

    def along(self, start: float, end: float, d: float) -> tuple[tuple[float, float], ...]:
        """The segment from ``s = start`` to ``end`` at offset ``d``, as two world points."""
        return self.point(start, d), self.point(end, d)


@dataclass(frozen=True)
class Bank:
    """The ground beyond a sidewalk: a grass verge rising or falling ``rise(s)`` m (-1 to 1.5)
    over ``width`` m (5-20) from the sidewalk's back edge ``near`` m from the line, with a
    ditch up to ``dip(s)`` m deep across it; flat at ``kerb + rise`` beyond.

    knots: (K,) s of the knots (m) that ``rise`` and ``dip`` (K,) are interpolated between.
    """

    line: Line
    near: float
    width: float
    kerb: float
    knots: npt.NDArray[np.float64]
    rise: npt.NDArray[np.float64]
    dip: npt.NDArray[np.float64]

    @classmethod
    def sample(
        cls, rng: np.random.Generator, line: Line, near: float, kerb: float, width: float
    ) -> Bank:
        """A verge whose rise changes every 30-60 m: half the time a 0.2-1.5 m embankment,
        else between 1 m down and 0.3 m up; a ditch (0.1-0.4 m) on 40 % of the knots."""
        knots = np.arange(-60.0, line.length + 120.0, float(rng.uniform(30.0, 60.0)))
        up = rng.random() < 0.5
        rise = rng.uniform(0.2, 1.5, len(knots)) if up else rng.uniform(-1.0, 0.3, len(knots))
        dip = np.where(rng.random(len(knots)) < 0.4, rng.uniform(0.1, 0.4, len(knots)), 0.0)
        return cls(line, near, width, kerb, knots, rise, dip)

    def height(self, s: npt.ArrayLike, d: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Ground height (m, world z) at ``s`` along the line, ``d`` from it (broadcast)."""
        s, d = np.asarray(s, dtype=np.float64), np.asarray(d, dtype=np.float64)
        u = np.clip((d - self.near) / self.width, 0.0, 1.0)
        rise, dip = np.interp(s, self.knots, self.rise), np.interp(s, self.knots, self.dip)
        return np.asarray(self.kerb + rise * u - dip * np.sin(np.pi * u), dtype=np.float64)

    def floor(self, s0: float, s1: float) -> float:
        """Lowest height of the flat ground beyond the verge between ``s0`` and ``s1``."""
        s = np.linspace(s0, s1, 8)
        return float(self.height(s, np.full(8, self.near + self.width)).min())

    def props(self, far: float) -> list[Prop]:
        """The verge as height-field pieces, ``near`` to ``far`` m from the line (3 rows of
        cells across the slope, one flat beyond; ``_CELL_M`` along)."""
        across = self.near + self.width * np.array([0.0, 1 / 3, 2 / 3, 1.0])
        across = np.append(across, max(far, across[-1] + 1.0))
        props = []
        for a, b in pieces(0.0, self.line.length):
            s = np.linspace(a, b, max(2, int(np.ceil((b - a) / _CELL_M)) + 1))
            ss, dd = np.meshgrid(s, across, indexing="ij")
            props.append(height_field(np.dstack([self.line.points(ss, dd), self.height(ss, dd)])))
        return props


def sidewalk(line: Line, near: float, far: float, height: float = KERB_HEIGHT_M) -> list[Prop]:
    """A raised sidewalk: slab pieces ``height`` m high from the kerb face ``near`` m from the
    line to the back edge ``far`` m from it."""
    return [
        slab(*line.point((a + b) / 2, (near + far) / 2), line.heading, b - a, far - near, height)
        for a, b in pieces(0.0, line.length)
    ]


def rails(line: Line, d: float, spacing: float, z: float = 0.0) -> list[Prop]:
    """A guard rail ``d`` m from the line (posts every ``spacing`` m), its beam facing the
    road, cut into pieces."""
    props = []
    for a, b in pieces(0.0, line.length):
        p, q = line.along(a, b, d)
        props.append(
            guard_rail(p, q, spacing, z) if line.side > 0 else guard_rail(q, p, spacing, z)
        )
    return props


def divider(rng: np.random.Generator, line: Line, width: float) -> list[Prop]:
    """What separates the two directions of a road along its centre ``line`` (``width`` m
    wide): a 0.9 m concrete barrier (35 %), a guard rail facing each way (35 %), or a kerbed
    median strip (with bushes where it is 2 m or wider)."""
    p, q = line.along(0.0, line.length, 0.0)
    draw = rng.random()
    if draw < 0.35:
        return [wall(p, q, 0.9, thickness=0.3)]
    spacing = float(rng.uniform(2.0, 4.0))
    if draw < 0.7:
        south, north = dataclasses.replace(line, side=-1.0), dataclasses.replace(line, side=1.0)
        return rails(south, 0.1, spacing) + rails(north, 0.1, spacing)
    props = sidewalk(dataclasses.replace(line, side=-1.0), -(width / 2 - 0.1), width / 2 - 0.1)
    s = float(rng.uniform(0.0, 10.0))
    while width >= 2.0 and s < line.length:
        props.append(bush(*line.point(s, 0.0), rng, KERB_HEIGHT_M, max_width=width - 0.4))
        s += float(rng.uniform(4.0, 20.0))
    return props


def street_clutter(
    rng: np.random.Generator,
    line: Line,
    near: float,
    far: float,
    z: float,
    s_range: tuple[float, float] | None = None,
    lights: bool = True,
) -> list[Prop]:
    """Street furniture and people on a sidewalk ``near`` to ``far`` m from the road line
    (the kerb face to the back edge, at least 1.5 m apart), its top at ``z``.

    Along the sidewalk, one item every 2-8 m (exponential gaps, mean 5 m): pedestrians (28 %,
    a fifth of them in twos or threes), bins (12 %), signs at the kerb facing the traffic
    (12 %), rows of 3-6 bollards (8 %), 1-4 bicycles parked against the back edge (18 %),
    planted bushes (10 %), signs at the back edge (12 %: street names, parking).
    With ``lights``, street lights every 25-45 m at the kerb, arm over the road.
    """
    s0, s1 = s_range if s_range is not None else (0.0, line.length)
    width = far - near
    props: list[Prop] = []
    if lights:
        s = s0 + float(rng.uniform(0.0, 30.0))
        while s < s1:
            x, y = line.point(s, near + 0.4)
            props.append(pole(x, y, float(rng.uniform(7, 9)), line.outward + np.pi, z))
            s += float(rng.uniform(25.0, 45.0))
    kinds = ("pedestrian", "bin", "sign", "bollards", "bicycles", "bush", "post")
    probs = (0.28, 0.12, 0.12, 0.08, 0.18, 0.10, 0.12)
    facing = line.heading + np.pi if line.side < 0 else line.heading  # towards near traffic
    s = s0 + float(rng.exponential(5.0))
    while s < s1:
        kind = kinds[int(rng.choice(len(kinds), p=probs))]
        used = 1.0  # along-road metres the item takes
        if kind == "pedestrian":
            for _ in range(1 if rng.random() < 0.8 else int(rng.integers(2, 4))):
                x, y = line.point(s + used - 1.0, float(rng.uniform(near + 0.4, far - 0.4)))
                props.append(pedestrian(x, y, float(rng.uniform(-np.pi, np.pi)), rng, z))
                used += 0.7
        elif kind == "bin":
            d = near + 0.5 if rng.random() < 0.5 else far - 0.5
            props.append(waste_bin(*line.point(s, d), line.outward, rng, z))
        elif kind == "sign":
            props.append(sign(*line.point(s, near + 0.35), facing, rng, z))
        elif kind == "post":
            props.append(sign(*line.point(s, far - 0.3), facing + np.pi / 2, rng, z))
        elif kind == "bollards":
            n = int(rng.integers(3, 7))
            props += [bollard(*line.point(s + 1.5 * k, near + 0.35), z) for k in range(n)]
            used = 1.5 * n
        elif kind == "bicycles":
            n = int(rng.integers(1, 5))
            across = width >= 2.8  # room to park them at right angles to the kerb
            for k in range(n):
                if across:
                    x, y = line.point(s + 0.8 * k, far - 0.95)
                    yaw = line.outward + (np.pi if rng.random() < 0.3 else 0.0)
                else:
                    x, y = line.point(s + 1.9 * k, far - 0.45)
                    yaw = line.heading + (np.pi if rng.random() < 0.5 else 0.0)
                props.append(bicycle(x, y, float(yaw + rng.normal(0.0, 0.1)), rng, z))
            used = (0.8 if across else 1.9) * n
        else:  # bush in a planter bed
            w = min(width - 0.6, 1.6)
            props.append(bush(*line.point(s, near + 0.3 + w / 2), rng, z, max_width=w))
            used = w
        s += used + max(1.0, float(rng.exponential(5.0)))
    return props


def verge(
    rng: np.random.Generator,
    bank: Bank,
    kerb_line: float,
    trees: bool = True,
    fence_p: float = 0.4,
) -> list[Prop]:
    """Plants on a verge: bushes 3-12 m apart; shrubbery belts, bushes shoulder to shoulder
    (0.8-1.6 m apart) over 10-40 m with 20-80 m between belts, as real verges and front gardens
    have (on KITTI's streets the detector took such belts for rows of cars); trees 8-25 m apart
    (crowns kept behind ``kerb_line``, the road edge's offset); and, with probability
    ``fence_p``, a picket or mesh fence along the verge's near edge in 20-80 m stretches."""
    line, props = bank.line, []
    hi = bank.near + max(bank.width - 1.0, 1.0)

    def plant(s: float, d: float) -> None:
        props.append(bush(*line.point(s, d), rng, float(bank.height(s, d)) - 0.1))

    s = float(rng.uniform(0.0, 8.0))
    while s < line.length:
        plant(s, float(rng.uniform(bank.near + 1.2, hi + 0.5)))
        s += float(rng.uniform(3.0, 12.0))
    s = float(rng.uniform(0.0, 60.0))
    while s < line.length:
        end = min(s + float(rng.uniform(10.0, 40.0)), line.length)
        d = float(rng.uniform(bank.near + 1.2, hi))
        while s < end:
            plant(s, d + float(rng.uniform(-0.4, 0.4)))
            s += float(rng.uniform(0.8, 1.6))
        s = end + float(rng.uniform(20.0, 80.0))
    s = float(rng.uniform(0.0, 20.0))
    while trees and s < line.length:
        d = float(rng.uniform(bank.near + 1.0, hi + 1.0))
        z = float(bank.height(s, d)) - 0.05
        props.append(tree(*line.point(s, d), rng, z, max_crown=d - kerb_line, min_clearance=0.5))
        s += float(rng.uniform(8.0, 25.0))
    if rng.random() < fence_p:
        height, pitch = float(rng.uniform(0.9, 2.0)), float(rng.uniform(0.12, 0.4))
        s = float(rng.uniform(0.0, 30.0))
        while s < line.length:
            end = min(s + float(rng.uniform(20.0, 80.0)), line.length)
            for a, b in pieces(s, end):
                p, q = line.along(a, b, bank.near + 0.1)
                props.append(picket_fence(p, q, height, pitch, bank.kerb))
            s = end + float(rng.uniform(10.0, 60.0))
    return props
