"""The campus parking lot of the paper (§4.2, its main and hardest scenario).

Aisles run east-west, 7 m wide, with a row of 2.6 m x 5.5 m perpendicular stalls on each side
(single rows along the south and north edges, back-to-back double rows between aisles); 2-3
aisles. 70-95 % of stalls are taken (88 % cars, 12 % vans), nose- or tail-in, jittered by a
few centimetres and degrees; every 12th stall is a kerbed, grass-topped island with a tree
(crown at least 2.7 m up) or a light pole and a bush or two. The lot is flat at z = 0.
Each aisle is one-way with a speed of 0.3-3 m/s; a few non-connected cars drive in it 20-60 m
apart, staying inside the lot for the whole run. The connected cars drive in different aisles
(round robin), 10-25 m apart along x, all in the same direction at 0.5-2 m/s. On the long
sides, a kerb and a 3-5 m raised walk carry a hedge, a board fence or a mesh fence along the
lot, then street furniture, parked bicycles and people; behind it a sloping verge with plants
and the campus buildings.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from fcooper.sim.config import SimConfig
from fcooper.sim.scenario import DEFAULT_RADIUS_M, Scenario
from fcooper.sim.scenery import (
    GRASS,
    Prop,
    bush,
    fence,
    ground,
    hedge,
    lifted,
    picket_fence,
    pole,
    slab,
    tree,
)
from fcooper.sim.streets import (
    PARKED_MIX,
    Bank,
    Fleet,
    Line,
    Member,
    frontage,
    id_source,
    pieces,
    sidewalk,
    street_clutter,
    verge,
)
from fcooper.sim.traffic import Lane, Track, fill_lane
from fcooper.sim.vehicles import sample_vehicle

__all__ = ["parking_lot"]

STALL_W, STALL_D, AISLE_W = 2.6, 5.5, 7.0
_ISLAND_EVERY = 12  # stalls between planted islands
_LOT_MARGIN_M = 70.0  # lot extends this far past the fleet's whole path, east and west
_KERB_GAP_M = 0.3  # from the stalls' ends to the kerb of the lot's long sides


def _rows(n_aisles: int) -> tuple[list[float], list[tuple[float, float]]]:
    """Aisle centre lines (y) and stall rows ``(y_aisle_edge, direction into the stall)``."""
    aisles, rows, y = [], [(STALL_D, -1.0)], STALL_D
    for k in range(n_aisles):
        aisles.append(y + AISLE_W / 2)
        y += AISLE_W
        rows.append((y, 1.0))
        if k < n_aisles - 1:  # a double row: one row per aisle, back to back
            y += 2 * STALL_D
            rows.append((y, -1.0))
    return aisles, rows


def _parked(
    rng: np.random.Generator,
    rows: list[tuple[float, float]],
    x0: float,
    x1: float,
    ids: Iterator[str],
) -> tuple[list[Track], list[Prop]]:
    """Parked vehicles and the islands' trees and poles between ``x0`` and ``x1``."""
    occupancy = rng.uniform(0.7, 0.95)
    tracks: list[Track] = []
    props: list[Prop] = []
    classes = list(PARKED_MIX)
    probs = np.array(list(PARKED_MIX.values()))
    for edge, into in rows:
        for k in range(int((x1 - x0) // STALL_W)):
            x = x0 + (k + 0.5) * STALL_W
            if k % _ISLAND_EVERY == _ISLAND_EVERY - 1:
                props += _island(rng, x, edge + into * STALL_D / 2)
                continue
            if rng.random() > occupancy:
                continue
            shape = sample_vehicle(str(rng.choice(classes, p=probs)), rng)
            length = float(shape.size[0])
            inset = min(0.3, (STALL_D - length) / 2)  # bumper this far into the stall
            y = edge + into * (inset + length / 2)
            yaw = into * np.pi / 2 + (np.pi if rng.random() < 0.5 else 0.0)
            yaw += np.deg2rad(rng.normal(0.0, 2.0))
            pos = (x + rng.uniform(-0.12, 0.12), float(y))
            tracks.append(Track(next(ids), shape, pos, float(yaw)))
    return tracks, props


def parking_lot(config: SimConfig, rng: np.random.Generator) -> Scenario:
    """The campus parking lot (see the module docstring)."""
    n_aisles = int(rng.integers(2, 4))
    aisle_y, rows = _rows(n_aisles)
    # Aisles with connected cars all run the same way at similar speeds, so the fleet stays
    # together (10 s at 3 m/s against each other would put them 60 m further apart).
    fleet_heading = float(rng.choice([0.0, np.pi]))
    used = {i % n_aisles for i in range(config.vehicles)}
    aisles = [
        Lane((0.0, y), fleet_heading, float(rng.uniform(0.5, 2.0)))
        if k in used
        else Lane((0.0, y), float(rng.choice([0.0, np.pi])), float(rng.uniform(0.3, 3.0)))
        for k, y in enumerate(aisle_y)
    ]
    start_x = np.cumsum(rng.uniform(10.0, 25.0, size=config.vehicles))
    start_x -= start_x.mean()
    members = tuple(
        Member(vid, Fleet.car(rng), aisles[i % n_aisles], _lane_s(aisles[i % n_aisles], x))
        for i, (vid, x) in enumerate(zip(config.vehicle_ids, start_x, strict=True))
    )
    fleet = Fleet(members, config.duration_s)
    x0, x1, _, _ = fleet.extent(_LOT_MARGIN_M)

    ids = id_source()
    moving: list[Track] = []
    for lane in aisles:
        travel = lane.speed * config.duration_s
        a, b = sorted((_lane_s(lane, x0 + 5.0), _lane_s(lane, x1 - 5.0)))
        fixed = fleet.fixed_in(lane)
        moving += fill_lane(lane, (a, b - travel), rng, ids, {"car": 1.0}, (20.0, 60.0), fixed)
    parked, props = _parked(rng, rows, x0, x1, ids)
    connected = [t for t in moving if t.id in config.vehicle_ids]
    connected.sort(key=lambda t: config.vehicle_ids.index(t.id))
    others = [t for t in moving if t.id not in config.vehicle_ids] + parked

    top = rows[-1][0] + STALL_D
    gx0, gx1, _, _ = fleet.extent(DEFAULT_RADIUS_M)
    gx0, gx1 = gx0 - 50.0, gx1 + 50.0
    props.append(ground(gx0, gx1, -_KERB_GAP_M, top + _KERB_GAP_M))
    for centre, side in ((0.0, -1.0), (top, 1.0)):
        props += _boundary(rng, Line((gx0, centre), 0.0, gx1 - gx0, side), x0 - gx0, x1 - gx0)
    tracks = tuple(connected + others)
    return Scenario("parking-lot", config.seed, tuple(props), tracks, config.vehicle_ids)


def _lane_s(lane: Lane, x: float) -> float:
    """Lane coordinate of the point of an east-west aisle at ``x``."""
    return (x - lane.origin[0]) * float(np.cos(lane.heading))


def _island(rng: np.random.Generator, x: float, y: float) -> list[Prop]:
    """A planted island in the stall centred on ``(x, y)``: a grass-topped kerbed slab 0.15 m
    inside the stall's lines, a tree (60 %; crown at least 2.7 m up, clear of vans) or a light
    pole, and 0-2 small bushes at its ends."""
    kerb_h = float(rng.uniform(0.10, 0.18))
    w, d = STALL_W - 0.3, STALL_D - 0.3
    props = [slab(x, y, np.pi / 2, d, w, kerb_h, top=GRASS)]
    if rng.random() < 0.6:
        props.append(tree(x, y, rng, kerb_h, max_crown=3.2, min_clearance=2.7))
    else:
        props.append(pole(x, y, 8.0, z=kerb_h))
    for end in rng.permutation([-1.0, 1.0])[: int(rng.integers(0, 3))]:
        props.append(bush(x, y + end * (d / 2 - 0.7), rng, kerb_h, max_width=min(w, 1.2) - 0.1))
    return props


def _boundary(rng: np.random.Generator, line: Line, lot0: float, lot1: float) -> list[Prop]:
    """One long side of the lot, beyond the kerb ``_KERB_GAP_M`` from the stalls' ends (the
    ``line``): a 3-5 m raised sidewalk with a hedge, a board fence or a mesh fence on posts
    along the lot (from ``lot0`` to ``lot1`` along the line), furniture, parked bicycles and
    people on the walk behind it, then a sloping verge with plants and buildings 3-12 m back."""
    kerb_h = float(rng.uniform(0.10, 0.18))
    near, back = _KERB_GAP_M, _KERB_GAP_M + float(rng.uniform(3.0, 5.0))
    bank = Bank.sample(rng, line, back, kerb_h, float(rng.uniform(5.0, 20.0)))
    props = sidewalk(line, near, back, kerb_h) + bank.props(150.0)
    (xa, ya), (xb, yb) = line.along(lot0, lot1, near + 0.7)
    draw = rng.random()
    if draw < 0.35:
        props.append(lifted(hedge((xa + xb) / 2, (ya + yb) / 2, 0.0, lot1 - lot0), kerb_h))
    elif draw < 0.65:
        board = fence((xa, ya), (xb, yb), float(rng.uniform(1.2, 2.0)))
        props.append(lifted(board, kerb_h))
    else:
        height, pitch = float(rng.uniform(1.2, 2.2)), float(rng.uniform(0.12, 0.3))
        for a, b in pieces(lot0, lot1):
            p, q = line.along(a, b, near + 0.7)
            props.append(picket_fence(p, q, height, pitch, kerb_h))
    props += street_clutter(rng, line, near + 1.4, back, kerb_h, lights=False)
    props += verge(rng, bank, back, fence_p=0.2)
    setback = line.side * (back + float(rng.uniform(3.0, 12.0)))
    props += frontage(rng, line.start, 0.0, line.length, setback, (6.0, 18.0), (4.0, 20.0), bank)
    return props
