"""The corridor: a long city street with dozens of connected cars, the load scenario of area
fusion (issue #24: one edge perceiving a road section where every connected car uploads its
features once a second). Not one of the paper's scenarios: no dataset of the splits holds it
(:mod:`fcooper.sim.splits`).

Right-hand traffic, 3.5 m lanes, world x east. **corridor**: a straight east-west street, 2-3
lanes each way around a 0.5-3 m median (a concrete barrier, a double guard rail or a kerbed
strip, as on the multi-lane road). Outside the outer lanes, a 2.3-2.6 m parking lane on each
side holds a row of parallel-parked vehicles (88 % cars, 12 % vans, labelled like the parking
lot's), facing the traffic of their side, 0.15-0.3 m off the kerb, 0.3-3 m bumper to bumper,
broken only by a 3-5 m driveway every 20-80 m: about 15 parked vehicles per 100 m and side.
Then a 0.10-0.18 m kerb and a 2.5-5 m sidewalk with street lights, signs, bins, bollards,
bicycles and pedestrians (an item every ~6 m, as on the multi-lane road). Behind the sidewalk,
stretches of 40-150 m are either a terrace (45 %: building fronts 0-0.5 m behind the sidewalk,
6-20 m tall, 0-4 m apart, on a paved yard) or front gardens (a hedge, wall, board fence or mesh
fence along the sidewalk, open at the driveways, then a 4-12 m verge rising or falling with
bushes, shrubbery belts and trees, houses 6-15 m tall 1-4 m behind it).

The fleet (2-200 connected cars; meant for 10-100) is spread evenly along a section of
``max(300 m, m * 6-10 m)`` centred on x = 0, ``m`` being the most connected cars one lane
holds: car0 at the west end, car{n-1} at the east end, the others jittered by up to 40 % of
their spacing; cars are dealt to the lanes round robin, alternating direction (car0 east,
car1 west, ...), so the cars of one lane are at least 6 m apart centre to centre. Flow 8-14 m/s
per direction (each lane +-1 m/s); other traffic (82 % cars, 12 % vans, 6 % trucks) fills every
lane within 90 m of the fleet, 8-35 m apart, as on the multi-lane road. Parked rows, props and
buildings reach 140-190 m past the fleet's whole path, so every car's sensor range is filled.

**residential** (issue #26: the parked rows a detector must not take for a wall, nor a wall for
a row): the same street sides on a narrower street, one 3.0-3.5 m lane each way with no
median, parked rows whose bumper gaps are often tight (half of them 0.2-1 m, the rest 0.3-3 m)
along both kerbs, then the corridor's sidewalk, terraces and front gardens (hedges, walls,
fences right behind the parked cars). Traffic 6-11 m/s (city mix); the connected cars drive in
either direction 10-25 m apart, as on the multi-lane road. A training scenario beside the
paper's three (:mod:`fcooper.lab.datasets`); the corridor stays out of training, so it can
validate a detector trained with this one on streets it never saw (other lane counts, other
seeds, other mounting heights).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from fcooper.sim.config import SimConfig
from fcooper.sim.roads import LANE_W, two_way_lanes
from fcooper.sim.scenario import DEFAULT_RADIUS_M, Scenario
from fcooper.sim.scenery import Prop, fence, ground, hedge, lifted, picket_fence, wall
from fcooper.sim.streets import (
    CITY_MIX,
    PARKED_MIX,
    Bank,
    Fleet,
    Line,
    Member,
    divider,
    frontage,
    id_source,
    lane_traffic,
    pieces,
    sidewalk,
    street_clutter,
    verge,
)
from fcooper.sim.traffic import Lane, Track
from fcooper.sim.vehicles import sample_vehicle

__all__ = ["MIN_LENGTH_M", "corridor", "residential"]

#: The fleet's section is at least this long (metres along x).
MIN_LENGTH_M = 300.0
# Centre to centre of two connected cars in one lane: the longest connected car (5.5 m) + 0.5 m.
_MIN_SPACING_M = 6.0

Interval = tuple[float, float]


def corridor(config: SimConfig, rng: np.random.Generator) -> Scenario:
    """The corridor (see the module docstring)."""
    n_lanes, median, lanes = two_way_lanes(rng, (8.0, 14.0))  # city speeds
    fleet = Fleet(_members(config, rng, lanes, n_lanes), config.duration_s)
    ids = id_source()
    tracks = lane_traffic(lanes, fleet, rng, CITY_MIX, ids)

    x0, x1, _, _ = fleet.extent(DEFAULT_RADIUS_M)
    gx0, gx1 = x0 - 50.0, x1 + 50.0
    props = divider(rng, Line((gx0, 0.0), 0.0, gx1 - gx0, 1.0), median)
    kerbs = []
    for side in (-1.0, 1.0):  # south, then north
        line = Line((gx0, 0.0), 0.0, gx1 - gx0, side)
        kerb = median / 2 + n_lanes * LANE_W + float(rng.uniform(2.3, 2.6))  # kerb face
        driveways = _driveways(rng, line.length)
        tracks += _parked(rng, line, kerb, (x0 - gx0, x1 - gx0), driveways, ids)
        props += _roadside(rng, line, kerb, driveways)
        kerbs.append(kerb)
    props.append(ground(gx0, gx1, -kerbs[0], kerbs[1]))
    return Scenario("corridor", config.seed, tuple(props), tuple(tracks), config.vehicle_ids)


def residential(config: SimConfig, rng: np.random.Generator) -> Scenario:
    """The residential street (see the module docstring)."""
    lane_w, (east_v, west_v) = float(rng.uniform(3.0, 3.5)), rng.uniform(6.0, 11.0, size=2)
    lanes = [Lane((0.0, -lane_w / 2), 0.0, float(east_v)),
             Lane((0.0, lane_w / 2), np.pi, float(west_v))]  # fmt: skip
    x = np.cumsum(rng.uniform(10.0, 25.0, size=config.vehicles))
    members = []
    for vid, xk in zip(config.vehicle_ids, x - x.mean(), strict=True):
        lane = lanes[int(rng.integers(2))]
        members.append(Member(vid, Fleet.car(rng), lane, float(xk * np.cos(lane.heading))))
    fleet = Fleet(tuple(members), config.duration_s)
    ids = id_source()
    tracks = lane_traffic(lanes, fleet, rng, CITY_MIX, ids)
    x0, x1, _, _ = fleet.extent(DEFAULT_RADIUS_M)
    gx0, gx1 = x0 - 50.0, x1 + 50.0
    props: list[Prop] = []
    kerbs = []
    for side in (-1.0, 1.0):
        line = Line((gx0, 0.0), 0.0, gx1 - gx0, side)
        kerb = lane_w + float(rng.uniform(2.1, 2.5))
        driveways = _driveways(rng, line.length)
        tracks += _parked(rng, line, kerb, (0.0, line.length), driveways, ids, tight=0.5)
        props += _roadside(rng, line, kerb, driveways)
        kerbs.append(kerb)
    props.append(ground(gx0, gx1, -kerbs[0], kerbs[1]))
    return Scenario("residential", config.seed, tuple(props), tuple(tracks), config.vehicle_ids)


def _members(
    config: SimConfig, rng: np.random.Generator, lanes: list[Lane], n_lanes: int
) -> tuple[Member, ...]:
    """The connected cars, evenly along the section, dealt to the lanes (module docstring).

    Cars ``i`` and ``i + 2 n_lanes`` share a lane, ``2 n_lanes`` steps apart; the section is at
    least ``m * 6 m`` long, so that is more than 6 m, and the jitter keeps them 6 m apart.
    """
    n = config.vehicles
    per_lane = -(-n // len(lanes))
    length = max(MIN_LENGTH_M, per_lane * float(rng.uniform(6.0, 10.0)))
    step = length / (n - 1)
    jitter = min(0.4 * step, (len(lanes) * step - _MIN_SPACING_M) / 2)
    x = -length / 2 + step * np.arange(n)
    x[1:-1] += rng.uniform(-jitter, jitter, size=n - 2)  # the ends stay: the fleet spans length
    east, west = rng.permutation(n_lanes), rng.permutation(n_lanes)
    members = []
    for i, vid in enumerate(config.vehicle_ids):
        k = i // 2 % n_lanes
        lane = lanes[int(east[k])] if i % 2 == 0 else lanes[n_lanes + int(west[k])]
        s = (float(x[i]) - lane.origin[0]) * float(np.cos(lane.heading))
        members.append(Member(vid, Fleet.car(rng), lane, s))
    return tuple(members)


def _driveways(rng: np.random.Generator, length: float) -> list[Interval]:
    """``(s0, s1)`` of the driveways along a side: 3-5 m wide, 20-80 m apart."""
    out, s = [], float(rng.uniform(5.0, 60.0))
    while s < length:
        width = float(rng.uniform(3.0, 5.0))
        out.append((s, s + width))
        s += width + float(rng.uniform(20.0, 80.0))
    return out


def _parked(
    rng: np.random.Generator,
    line: Line,
    kerb: float,
    span: Interval,
    driveways: list[Interval],
    ids: Iterator[str],
    tight: float = 0.0,
) -> list[Track]:
    """The parallel-parked row along the kerb ``kerb`` m from ``line``, over ``span`` (metres
    along it): bumper gaps 0.3-3 m (a share ``tight`` of them 0.2-1 m instead), none in front
    of a driveway; facing the side's traffic."""
    heading = 0.0 if line.side < 0 else np.pi
    classes, probs = list(PARKED_MIX), np.array(list(PARKED_MIX.values()))
    tracks: list[Track] = []
    s = span[0] + float(rng.uniform(0.0, 3.0))
    while True:
        shape = sample_vehicle(str(rng.choice(classes, p=probs)), rng)
        length, width = float(shape.size[0]), float(shape.size[1])
        if s + length > span[1]:
            return tracks
        blocked = [b for a, b in driveways if s < b and s + length > a]
        if blocked:
            s = blocked[0] + float(rng.uniform(0.5, 1.5))  # the next car parks past it
            continue
        x, y = line.point(s + length / 2, kerb - float(rng.uniform(0.15, 0.3)) - width / 2)
        yaw = heading + np.deg2rad(float(np.clip(rng.normal(0.0, 0.8), -2.0, 2.0)))
        tracks.append(Track(next(ids), shape, (x, y), float(yaw)))
        gap = (0.2, 1.0) if tight and rng.random() < tight else (0.3, 3.0)
        s += length + float(rng.uniform(*gap))


def _roadside(
    rng: np.random.Generator, line: Line, kerb: float, driveways: list[Interval]
) -> list[Prop]:
    """One side beyond its kerb ``kerb`` m from the centre line: the sidewalk and its clutter,
    then terrace and garden stretches (module docstring)."""
    kerb_h = float(rng.uniform(0.10, 0.18))
    back = kerb + float(rng.uniform(2.5, 5.0))
    props = sidewalk(line, kerb, back, kerb_h) + street_clutter(rng, line, kerb, back, kerb_h)
    s = 0.0
    while s < line.length:
        end = min(s + float(rng.uniform(40.0, 150.0)), line.length)
        stretch = Line(line.point(s, 0.0), line.heading, end - s, line.side)
        if rng.random() < 0.45:
            props += _terrace(rng, stretch, back, kerb_h)
        else:
            local = [(a - s, b - s) for a, b in driveways if b > s and a < end]
            props += _gardens(rng, stretch, kerb, back, kerb_h, local)
        s = end
    return props


def _terrace(rng: np.random.Generator, line: Line, back: float, kerb_h: float) -> list[Prop]:
    """Building fronts 0-0.5 m behind the sidewalk's back edge ``back`` m from ``line``, on a
    yard paved at the sidewalk's height (seen through the 0-4 m gaps)."""
    props = sidewalk(line, back, back + 25.0, kerb_h)
    setback = line.side * (back + float(rng.uniform(0.0, 0.5)))
    props += frontage(
        rng, line.start, line.heading, line.length, setback, (6.0, 20.0), (0.0, 4.0), within=True
    )
    return props


def _gardens(
    rng: np.random.Generator,
    line: Line,
    kerb: float,
    back: float,
    kerb_h: float,
    driveways: list[Interval],
) -> list[Prop]:
    """Front gardens behind the sidewalk's back edge ``back`` m from ``line``: the boundary, a
    4-12 m verge with plants (no fence: the boundary is one), houses 1-4 m behind it."""
    bank = Bank.sample(rng, line, back, kerb_h, float(rng.uniform(4.0, 12.0)))
    props = bank.props(back + 40.0) + _boundary(rng, line, back, kerb_h, driveways)
    props += verge(rng, bank, kerb, fence_p=0.0)
    setback = line.side * (back + bank.width + float(rng.uniform(1.0, 4.0)))
    props += frontage(
        rng,
        line.start,
        line.heading,
        line.length,
        setback,
        (6.0, 15.0),
        (3.0, 12.0),
        bank,
        within=True,
    )
    return props


def _boundary(
    rng: np.random.Generator, line: Line, back: float, z: float, driveways: list[Interval]
) -> list[Prop]:
    """Along the sidewalk's back edge ``back`` m from ``line``, its top at ``z``, open at the
    ``driveways``: a hedge 0.8-1.8 m (30 %), a wall 0.6-2 m (25 %), a board fence 1.2-2 m
    (20 %) or a mesh fence 0.9-1.8 m (25 %); cut into pieces."""
    kind = int(rng.choice(4, p=[0.3, 0.25, 0.2, 0.25]))
    height = float(rng.uniform(*((0.8, 1.8), (0.6, 2.0), (1.2, 2.0), (0.9, 1.8))[kind]))
    pitch = float(rng.uniform(0.12, 0.3))
    starts = [0.0] + [b for _, b in driveways]
    ends = [a for a, _ in driveways] + [line.length]
    runs = [(a, b) for a, b in zip(starts, ends, strict=True) if b - a > 0.5]
    props: list[Prop] = []
    for p0, p1 in [piece for a, b in runs for piece in pieces(a, b)]:
        if kind == 0:
            (xa, ya), (xb, yb) = line.along(p0, p1, back + 0.7)
            props.append(lifted(hedge((xa + xb) / 2, (ya + yb) / 2, 0.0, p1 - p0, height), z))
            continue
        p, q = line.along(p0, p1, back + 0.15)
        if kind == 1:
            props.append(lifted(wall(p, q, height), z))
        elif kind == 2:
            props.append(lifted(fence(p, q, height), z))
        else:
            props.append(picket_fence(p, q, height, pitch, z))
    return props
