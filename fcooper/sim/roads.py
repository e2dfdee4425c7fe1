"""The two road scenarios of the paper (§4.2): a multi-lane road and a road intersection.

Right-hand traffic, 3.5 m lanes. Traffic is generated for every lane within 90 m (along the lane)
of the fleet at every capture, so a receiver's detection range is always populated.

**multi-lane**: a straight east-west road, 2-3 lanes each way around a 0.5-3 m median (half the
time with a 0.9 m concrete barrier, which hides the opposite lanes' lower halves). Flow 10-20 m/s
(each lane +-1 m/s around its direction's speed); 75 % cars, 12 % vans, 13 % trucks. The
connected cars drive east in different lanes (round robin when there are more cars than lanes),
10-25 m apart, so each one's neighbours see past the trucks that hide the others' blind spots.
The median is a concrete barrier, a double guard rail or a kerbed strip. Each side has a 1-2.5 m
hard shoulder (a guard rail on a quarter of them), a 0.10-0.18 m kerb and a 2-4.5 m sidewalk
with street lights, signs, bins, bollards, parked bicycles and pedestrians (an item every ~6 m),
then a 5-20 m grass verge rising up to 1.5 m or falling up to 1 m (bushes, trees, sometimes a
fence), then buildings.

**intersection**: an east-west and a north-south road crossing at the origin, 1-2 lanes each way,
corner blocks raised 0.10-0.18 m above the road, their buildings 3-6 m behind the kerbs (hiding
the cross streets); on each corner a traffic light, often a cyclist and pedestrians waiting to
cross, and street furniture along the sidewalks as on the multi-lane road. One road has green (flow
6-12 m/s straight through), the other red: its approaching vehicles queue at the stop line and
its exit lanes are empty. Connected cars come from different arms (green, red, opposite green,
opposite red, ...), 20-40 m out, at 4-7 m/s; those on red arms join their queue. Over the
default 10 s the fleet stays within about 80 m; much longer runs drive it apart.
"""

from __future__ import annotations

import numpy as np

from fcooper.sim.config import SimConfig
from fcooper.sim.scenario import DEFAULT_RADIUS_M, Scenario
from fcooper.sim.scenery import (
    Prop,
    bollard,
    cyclist,
    ground,
    pedestrian,
    sign,
    slab,
    traffic_light,
)
from fcooper.sim.streets import (
    CITY_MIX,
    Bank,
    Fleet,
    Line,
    Member,
    divider,
    frontage,
    lane_traffic,
    rails,
    sidewalk,
    street_clutter,
    verge,
)
from fcooper.sim.traffic import Lane

__all__ = ["intersection", "multi_lane", "two_way_lanes"]

LANE_W = 3.5
_ROAD_MIX = {"car": 0.75, "van": 0.12, "truck": 0.13}


def _right_of(heading: float, offset: float) -> tuple[float, float]:
    """The point ``offset`` m to the right of the origin, facing ``heading``."""
    return (offset * float(np.sin(heading)), -offset * float(np.cos(heading)))


def two_way_lanes(
    rng: np.random.Generator, speeds: tuple[float, float]
) -> tuple[int, float, list[Lane]]:
    """A straight east-west road, right-hand traffic: 2-3 lanes each way either side of a
    0.5-3 m median, each direction at a speed drawn from ``speeds`` (m/s), each lane within
    1 m/s of it. Returns the lanes per direction, the median's width and the lanes (eastbound
    first, from the median out)."""
    n_lanes, median = int(rng.integers(2, 4)), float(rng.uniform(0.5, 3.0))
    east_v, west_v = rng.uniform(*speeds, size=2)
    lanes = [
        Lane((0.0, sign * (median / 2 + (k + 0.5) * LANE_W)), heading, v + rng.uniform(-1, 1))
        for sign, heading, v in ((-1.0, 0.0, east_v), (1.0, np.pi, west_v))
        for k in range(n_lanes)
    ]
    return n_lanes, median, lanes


def multi_lane(config: SimConfig, rng: np.random.Generator) -> Scenario:
    """The multi-lane road (see the module docstring)."""
    n_lanes, median, lanes = two_way_lanes(rng, (10.0, 20.0))
    order = rng.permutation(n_lanes)
    offsets = np.cumsum(rng.uniform(10.0, 25.0, size=config.vehicles))
    members = tuple(
        Member(vid, Fleet.car(rng), lanes[int(order[i % n_lanes])], float(offsets[i]))
        for i, vid in enumerate(config.vehicle_ids)
    )
    fleet = Fleet(members, config.duration_s)
    tracks = lane_traffic(lanes, fleet, rng, _ROAD_MIX)

    x0, x1, _, _ = fleet.extent(DEFAULT_RADIUS_M)
    x0, x1 = x0 - 50.0, x1 + 50.0
    edge = median / 2 + n_lanes * LANE_W + float(rng.uniform(1.0, 2.5))  # kerb face
    props: list[Prop] = [ground(x0, x1, -edge, edge)]
    props += divider(rng, Line((x0, 0.0), 0.0, x1 - x0, 1.0), median)
    for side in (-1.0, 1.0):
        props += _roadside(rng, Line((x0, 0.0), 0.0, x1 - x0, side), edge)
    return Scenario("multi-lane", config.seed, tuple(props), tuple(tracks), config.vehicle_ids)


def _roadside(rng: np.random.Generator, line: Line, edge: float) -> list[Prop]:
    """One side of the multi-lane road beyond its kerb ``edge`` m from the centre line: a
    2-4.5 m sidewalk 0.10-0.18 m high with street lights, furniture and people, a 5-20 m verge
    with bushes, trees and sometimes a fence, then buildings 3-15 m behind the sidewalk. A
    guard rail on the hard shoulder on a quarter of the sides."""
    kerb_h = float(rng.uniform(0.10, 0.18))
    back = edge + float(rng.uniform(2.0, 4.5))
    bank = Bank.sample(rng, line, back, kerb_h, float(rng.uniform(5.0, 20.0)))
    props = sidewalk(line, edge, back, kerb_h) + bank.props(200.0)
    props += street_clutter(rng, line, edge, back, kerb_h)
    props += verge(rng, bank, edge)
    if rng.random() < 0.25:
        props += rails(line, edge - 0.2, float(rng.uniform(2.0, 4.0)))
    setback = back + float(rng.uniform(3.0, 15.0))
    props += frontage(rng, line.start, 0.0, line.length, line.side * setback, bank=bank)
    return props


def intersection(config: SimConfig, rng: np.random.Generator) -> Scenario:
    """The road intersection (see the module docstring)."""
    n_lanes = int(rng.integers(1, 3))
    half = n_lanes * LANE_W  # road half width
    stop_s = -(half + 3.0)  # stop line: kerb of the cross road plus a 3 m crosswalk
    green_ns = bool(rng.random() < 0.5)
    # Approach arms 0-3 head east, north, west, south; lane k is (k + 0.5) lanes right of the
    # centre line. A lane runs through the intersection, so a green lane is also the exit.
    headings = (0.0, np.pi / 2, np.pi, -np.pi / 2)
    red = [(arm % 2 == 1) != green_ns for arm in range(4)]
    green_arms, red_arms = [a for a in range(4) if not red[a]], [a for a in range(4) if red[a]]
    visit = [green_arms[0], red_arms[0], green_arms[1], red_arms[1], green_arms[0]]
    seats = [(visit[i], (i // 4) % n_lanes) for i in range(config.vehicles)]
    arms = [
        [
            Lane(
                _right_of(h, (k + 0.5) * LANE_W),
                h,
                float(rng.uniform(4.0, 7.0) if (arm, k) in seats else rng.uniform(6.0, 12.0)),
                stop_s if red[arm] else None,
            )
            for k in range(n_lanes)
        ]
        for arm, h in enumerate(headings)
    ]
    members: list[Member] = []
    for vid, (arm, k) in zip(config.vehicle_ids, seats, strict=True):
        ahead = [m.s0 for m in members if m.lane is arms[arm][k]]
        s0 = min(ahead) - rng.uniform(10.0, 20.0) if ahead else -rng.uniform(20.0, 40.0)
        members.append(Member(vid, Fleet.car(rng), arms[arm][k], float(s0)))
    fleet = Fleet(tuple(members), config.duration_s)
    lanes = [lane for arm_lanes in arms for lane in arm_lanes]
    tracks = lane_traffic(lanes, fleet, rng, CITY_MIX)

    x0, x1, y0, y1 = fleet.extent(DEFAULT_RADIUS_M)
    reach = max(abs(x0), abs(x1), abs(y0), abs(y1))
    far = reach + 50.0
    props: list[Prop] = [ground(-far, far, -far, far)]
    kerb = half + 0.3
    kerb_h = float(rng.uniform(0.10, 0.18))
    for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):  # a raised corner block per quadrant
        props.append(slab(sx * (kerb + far) / 2, sy * (kerb + far) / 2, 0.0, far - kerb,
                          far - kerb, kerb_h))  # fmt: skip
        props += _corner(rng, sx, sy, kerb, kerb_h)
    for heading in headings:  # each arm, both sides
        start = (float(np.cos(heading)) * kerb, float(np.sin(heading)) * kerb)
        for side in (-1.0, 1.0):
            depth = kerb + float(rng.uniform(3.0, 6.0))  # the buildings' faces
            props += frontage(rng, start, heading, reach, side * depth, (8.0, 25.0), (2.0, 8.0))
            line = Line((0.0, 0.0), heading, reach + kerb, side)
            props += street_clutter(rng, line, kerb, depth - 0.2, kerb_h, (kerb + 6.5, line.length))
    return Scenario("intersection", config.seed, tuple(props), tuple(tracks), config.vehicle_ids)


def _corner(rng: np.random.Generator, sx: int, sy: int, kerb: float, z: float) -> list[Prop]:
    """What stands on the corner of quadrant ``(sx, sy)`` (signs of x and y), in the 3 m
    square inside its kerbs: a traffic light, a cyclist waiting to cross the east-west road
    (60 %), 0-3 pedestrians waiting along the other kerb, a sign or bollard."""
    props = [traffic_light(sx * (kerb + 0.4), sy * (kerb + 0.4), float(np.arctan2(-sy, -sx)), z)]
    if rng.random() < 0.6:
        x, y = sx * (kerb + 0.9), sy * (kerb + float(rng.uniform(1.5, 1.8)))
        props.append(cyclist(x, y, float(np.arctan2(-sy, 0.0)), rng, z))
    for _ in range(int(rng.integers(0, 4))):
        x, y = (
            sx * (kerb + float(rng.uniform(1.6, 2.8))),
            sy * (kerb + float(rng.uniform(0.5, 1.0))),
        )
        props.append(pedestrian(x, y, float(np.arctan2(-sy, 0.0) + rng.normal(0.0, 0.4)), rng, z))
    x, y = sx * (kerb + float(rng.uniform(2.2, 2.8))), sy * (kerb + float(rng.uniform(2.2, 2.8)))
    props.append(sign(x, y, float(rng.uniform(-np.pi, np.pi)), rng, z) if rng.random() < 0.5
                 else bollard(x, y, z))  # fmt: skip
    return props
