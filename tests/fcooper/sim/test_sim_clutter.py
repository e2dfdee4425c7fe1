"""Street clutter and ground that is not flat (issue #16): props' sizes, kerbs, fences that rays
pass through, and scenes whose props stay clear of every labelled vehicle at every capture."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest

from fcooper.sim import SCENARIOS, Scenario, SimConfig, World, build_scenario
from fcooper.sim.meshes import CLOTH, GRASS, RETRO, MeshPart, cuboid, merge, place
from fcooper.sim.raycast import RayCaster
from fcooper.sim.scenery import (
    Prop,
    bicycle,
    bollard,
    bush,
    cyclist,
    ground,
    guard_rail,
    pedestrian,
    picket_fence,
    sign,
    slab,
    traffic_light,
    tree,
    wall,
    waste_bin,
)

Builder = Callable[[np.random.Generator], Prop]

# name -> (builder at the origin, (min, max) extents x, y, z in metres, max triangles)
_BUILDERS: dict[str, tuple[Builder, tuple[tuple[float, float], ...], int]] = {
    "bush": (lambda r: bush(0, 0, r), ((0.3, 3.0), (0.3, 3.0), (0.5, 2.0)), 120),
    "tree": (lambda r: tree(0, 0, r, min_clearance=0.5), ((1.0, 8.0),) * 2 + ((3.0, 13.0),), 360),
    "sign": (lambda r: sign(0, 0, 0, r), ((0.05, 0.1), (0.6, 0.9), (2.3, 3.0)), 60),
    "light": (lambda r: traffic_light(0, 0, 0), ((0.3, 0.5), (0.3, 0.4), (3.5, 3.7)), 60),
    "bollard": (lambda r: bollard(0, 0), ((0.2, 0.2), (0.2, 0.2), (0.8, 1.1)), 40),
    "bin": (lambda r: waste_bin(0, 0, 0, r), ((0.55, 0.75), (0.55, 0.75), (0.85, 1.1)), 40),
    "pedestrian": (lambda r: pedestrian(0, 0, 0, r), ((0.15, 0.5), (0.4, 0.7), (1.5, 1.9)), 100),
    "bicycle": (lambda r: bicycle(0, 0, 0, r), ((1.6, 1.85), (0.55, 0.65), (1.0, 1.1)), 300),
    "cyclist": (lambda r: cyclist(0, 0, 0, r), ((1.6, 1.85), (0.55, 0.7), (1.55, 1.85)), 320),
}


@pytest.mark.parametrize("name", sorted(_BUILDERS))
def test_props_have_the_stated_sizes(name: str) -> None:
    build, ranges, max_faces = _BUILDERS[name]
    rng = np.random.default_rng(3)
    for _ in range(20):
        prop = build(rng)
        lo, hi = prop.mesh.bounds
        for axis, (a, b) in enumerate(ranges):
            assert a - 1e-6 <= hi[axis] - lo[axis] <= b + 1e-6, (name, axis, hi - lo)
        assert -0.05 <= lo[2] <= 0.01  # stands on the ground
        assert len(prop.mesh.faces) <= max_faces
        assert np.linalg.norm(prop.centre) <= prop.radius  # the origin's prop covers it


def _cast(scenery: list[MeshPart], origins: npt.ArrayLike, dirs: npt.ArrayLike) -> np.ndarray:
    """Hit distances (inf: miss) of rays into a world of ``scenery`` alone."""
    o = np.atleast_2d(np.asarray(origins, dtype=np.float64))
    d = np.broadcast_to(np.asarray(dirs, dtype=np.float64), o.shape)
    return World.assemble(0.0, scenery, []).cast(o, d).distance


def test_guard_rail_and_fence_let_rays_through() -> None:
    """Rays at 0.3 m pass under a guard rail's beam between its posts and reach the wall
    behind; at 0.6 m the beam stops them. A picket fence stops only a few of many rays."""
    backdrop = wall((0.0, 5.0), (20.0, 5.0), 3.0).mesh
    rail = guard_rail((0.0, 0.0), (20.0, 0.0), spacing=4.0).mesh
    between = [[6.0, -5.0, 0.3], [6.0, -5.0, 0.6]]  # posts at 0, 4, 8, ...: x = 6 is between
    low, beam = _cast([rail, backdrop], between, [0.0, 1.0, 0.0])
    assert low == pytest.approx(10.0 - 0.125, abs=0.01)  # the wall's near face
    assert beam == pytest.approx(5.0 - 0.3, abs=0.01)  # the beam, on the road side (y < 0)
    post = _cast([rail, backdrop], [[8.0, -5.0, 0.3]], [0.0, 1.0, 0.0])[0]
    assert post == pytest.approx(5.0 - 0.075, abs=0.01)

    fence = picket_fence((0.0, 0.0), (20.0, 0.0), height=1.2, pitch=0.25).mesh
    xs = np.linspace(3.0, 17.0, 400)
    origins = np.c_[xs, np.full(400, -5.0), np.full(400, 0.6)]
    dist = _cast([fence, backdrop], origins, [0.0, 1.0, 0.0])
    through = np.isclose(dist, 10.0 - 0.125, atol=0.01)
    assert 0.7 < through.mean() < 0.95  # 4 cm pickets every 25 cm, 8 cm posts every 2.5 m
    assert np.all(through | (dist < 5.1))  # the rest stop at the fence


def test_kerb_height() -> None:
    kerb = slab(0.0, 5.0, 0.0, 20.0, 4.0, height=0.14).mesh  # y 3-7 m
    flat = ground(-50.0, 50.0, -50.0, 50.0).mesh
    down = _cast([flat, kerb], [[0.0, 0.0, 5.0], [0.0, 5.0, 5.0]], [0.0, 0.0, -1.0])
    assert down == pytest.approx([5.0, 5.0 - 0.14])
    face = _cast([flat, kerb], [[0.0, 0.0, 0.07], [0.0, 0.0, 0.2]], [0.0, 1.0, 0.0])
    assert face[0] == pytest.approx(3.0) and np.isinf(face[1])  # a vertical face 0.14 m high


@pytest.fixture(scope="module", params=SCENARIOS)
def scene(request: pytest.FixtureRequest) -> Scenario:
    return build_scenario(SimConfig(scenario=request.param, vehicles=3, frames=10, seed=5))


def _clutter_near(scenario: Scenario, radius: float) -> list[Prop]:
    """Small props (bounding radius under 4 m: no buildings, walls, sidewalk or verge pieces)
    within ``radius`` m of car0 at t = 0."""
    car = scenario.fleet_positions(0.0)[0]
    return [p for p in scenario.props if p.radius < 4.0 and np.linalg.norm(p.centre - car) < radius]


def test_scenes_have_clutter_and_kerbs(scene: Scenario) -> None:
    near = _clutter_near(scene, 30.0)
    assert len(near) >= 15, len(near)  # tens of clutter objects within 30 m, as in KITTI
    materials = set(np.unique(np.concatenate([p.mesh.material for p in scene.props])).tolist())
    assert {CLOTH.code, RETRO.code} <= materials  # people, signs
    if scene.name != "intersection":  # its corner blocks are paved up to the buildings
        assert GRASS.code in materials  # verges, islands
    # Ground that is not flat: raised kerbs 0.10-0.18 m and verges up to 1.5 m.
    tops = np.array([p.mesh.bounds[1, 2] for p in scene.props if len(p.mesh.faces) == 12])
    kerbs = tops[(tops > 0.05) & (tops < 0.3)]
    assert len(kerbs) > 0 and kerbs.min() >= 0.1 - 1e-9 and kerbs.max() <= 0.18 + 1e-9


def _solid(box: np.ndarray) -> MeshPart:
    """The box ``(7,)`` x, y, z, l, w, h, yaw shrunk by 2 cm on every side, as a mesh."""
    half = box[3:6] / 2 - 0.02
    return place(cuboid(-half, half, 0.5), box[0], box[1], box[2], box[6])


def _meet(prop: MeshPart, box: np.ndarray) -> bool:
    """Whether ``prop`` meets the solid of ``box`` (shrunk by 2 cm).

    Two closed triangle meshes meet iff an edge of one crosses a face of the other, or one lies
    inside the other: so cast the prop's edges against the box, the box's edges against the
    prop, and test the prop's vertices for being inside the box.
    """
    solid = _solid(box)
    tri = prop.vertices[prop.faces]  # (F, 3, 3)
    a, b = tri.reshape(-1, 3), tri[:, [1, 2, 0]].reshape(-1, 3)
    corners = solid.vertices
    ring = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4)]
    pairs = [*ring, (0, 4), (1, 5), (2, 6), (3, 7)]
    for (p, q), mesh in (((a, b), solid), ((corners[[i for i, _ in pairs]],
                                             corners[[j for _, j in pairs]]), prop)):  # fmt: skip
        d = np.linalg.norm(q - p, axis=1)
        ok = d > 1e-9
        hit = RayCaster(mesh.vertices, mesh.faces).cast(p[ok], (q - p)[ok] / d[ok, None])
        if np.any(hit.distance <= d[ok]):
            return True
    c, s = np.cos(box[6]), np.sin(box[6])
    rel = prop.vertices - box[:3]
    local = np.c_[c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]]
    return bool(np.any(np.all(np.abs(local) < box[3:6] / 2 - 0.02, axis=1)))


def test_no_prop_touches_a_vehicle(scene: Scenario) -> None:
    """At every capture, no prop meets a labelled vehicle's box (shrunk by 2 cm): props whose
    bounds overlap the bounds a vehicle sweeps over the run are checked triangle by triangle."""
    times = np.arange(10.0)
    swept = []  # per track: (boxes at every capture, lo (3,), hi (3,)) of the shrunk boxes
    for track in scene.tracks:
        boxes = [track.at(float(t)).box for t in times]
        corners = np.concatenate([_solid(b).vertices for b in boxes])
        swept.append((boxes, corners.min(axis=0), corners.max(axis=0)))
    first = swept[0][0][0]  # the check sees a bollard inside a car, a rail through it
    assert _meet(bollard(first[0], first[1]).mesh, first)
    assert _meet(
        guard_rail((first[0] - 20, first[1] - 20), (first[0] + 20, first[1] + 20)).mesh, first
    )
    checked = 0
    for prop in scene.props:
        lo, hi = prop.mesh.bounds
        for boxes, blo, bhi in swept:
            if np.all(lo < bhi) and np.all(blo < hi):
                checked += 1
                assert not any(_meet(prop.mesh, box) for box in boxes), (prop.centre, boxes[0])
    assert checked < len(scene.props)  # the bounds test leaves most props out


def test_same_seed_same_scene() -> None:
    def layout(seed: int) -> np.ndarray:
        scenario = build_scenario(SimConfig(scenario="intersection", vehicles=2, seed=seed))
        return merge([p.mesh for p in scenario.props]).vertices

    first, again, other = layout(7), layout(7), layout(8)
    assert np.array_equal(first, again)
    assert first.shape != other.shape or not np.array_equal(first, other)
