"""Materials and the return model, through real Embree ray casts: see-through glass, porous
foliage, signal-dependent ray drop, range noise, determinism, vehicle sizes."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from fcooper.sim import HDL64, LidarModel, World, WorldObject, place_vehicle, sample_vehicle, scan
from fcooper.sim.meshes import (
    CONCRETE,
    FOLIAGE,
    GLASS,
    MATERIALS,
    PAINT,
    Material,
    MeshPart,
    cuboid,
    ellipsoid,
    merge,
    translate,
)

MakeWorld = Callable[..., World]  # the make_world fixture (conftest.py)


def _fan(sensor: LidarModel, elevations_deg: tuple[float, ...], n_azimuth: int) -> LidarModel:
    return dataclasses.replace(sensor, elevations_deg=elevations_deg, n_azimuth=n_azimuth)


def _ahead(points: np.ndarray, half_width: float) -> np.ndarray:
    """Points in a slab ``|y| < half_width`` straight ahead (+x)."""
    return points[(points[:, 0] > 0) & (np.abs(points[:, 1]) < half_width)]


def _wedge(points: np.ndarray, half_angle_deg: float) -> np.ndarray:
    """Points within ``half_angle_deg`` of straight ahead (+x), in azimuth."""
    return points[np.abs(np.rad2deg(np.arctan2(points[:, 1], points[:, 0]))) < half_angle_deg]


def test_materials_are_floats_and_builders_carry_them() -> None:
    assert [m.code for m in MATERIALS] == list(range(len(MATERIALS)))
    assert isinstance(GLASS, float) and float(GLASS) == pytest.approx(0.08)
    dark = PAINT.tinted(0.05)
    assert dark.code == PAINT.code and float(dark) == 0.05 and dark.gloss == PAINT.gloss
    with pytest.raises(AttributeError):
        GLASS.transmit = 0.0
    part = merge([cuboid((0, 0, 0), (1, 1, 1), GLASS), cuboid((2, 0, 0), (3, 1, 1), 0.4)])
    assert (part.material[:12] == GLASS.code).all() and (part.material[12:] == 0).all()
    assert np.allclose(part.reflectivity, [0.08] * 12 + [0.4] * 12)
    moved = translate(part, (1.0, 2.0, 3.0))
    assert moved.material is part.material
    bare = MeshPart(part.vertices, part.faces, part.reflectivity)  # no materials: diffuse
    assert (bare.material == 0).all()


def test_window_lets_rays_through_with_its_transmit_probability(
    make_world: MakeWorld, exact_vlp16: LidarModel
) -> None:
    # A glass pane 5 m ahead, a concrete wall 10 m ahead; horizontal rays at the pane.
    pane = cuboid((5.0, -3.0, 0.0), (5.02, 3.0, 3.0), GLASS)
    wall = cuboid((10.0, -20.0, 0.0), (10.3, 20.0, 4.0), CONCRETE)
    sensor = _fan(exact_vlp16, (0.0, 1.0, 2.0, 3.0, 4.0, 5.0), 3600)
    world = make_world(scenery=[pane, wall])
    rays = 0
    beyond = 0
    for seed in range(3):
        pts = _wedge(
            scan(world, sensor, [0, 0, 1.0, 0, 0, 0], np.random.default_rng(seed)).points, 25.0
        )
        rays += len(pts)
        beyond += int((pts[:, 0] > 9.0).sum())
    # Both faces of the pane must be passed: 0.7 ** 2 = 0.49 reach the wall.
    assert rays > 1000
    assert beyond / rays == pytest.approx(GLASS.transmit**2, abs=0.05)


def test_rays_through_car_windows_reach_seats_or_the_far_side(
    make_world: MakeWorld, exact_vlp16: LidarModel
) -> None:
    rng = np.random.default_rng(4)
    car = place_vehicle("car", sample_vehicle("car", rng, max_height=1.55), 8.0, 0.0, np.pi / 2)
    wall = cuboid((14.0, -20.0, 0.0), (14.3, 20.0, 4.0), CONCRETE)
    world = make_world([car], scenery=[wall])
    # Beams at the side windows' height (65-85 % of the car's), from a sensor 1.73 m up.
    x_near = 8.0 - car.box[4] / 2  # the car's near side (it is turned 90 deg)
    z = np.linspace(0.65, 0.85, 5) * car.box[5]
    sensor = _fan(exact_vlp16, tuple(np.rad2deg(np.arctan2(z - 1.73, x_near))), 3600)
    res = scan(world, sensor, [0, 0, 1.73, 0, 0, 0], rng)
    on_car = res.object_index == 0
    inside = on_car & (res.points[:, 0] > x_near + 0.2)  # seats, far window
    behind = (res.object_index == -1) & (res.points[:, 0] > 13.0) & (np.abs(res.points[:, 1]) < 1)
    assert inside.sum() > 20  # rays entered the cabin and hit something inside
    assert behind.sum() > 20  # and some left through the far window to the wall


def test_foliage_returns_spread_in_depth_a_wall_does_not(
    make_world: MakeWorld, exact_vlp16: LidarModel
) -> None:
    crown = translate(ellipsoid(2.0, 2.0, 2.0, FOLIAGE), (10.0, 0.0, 3.0))
    wall = cuboid((-20.3, -5.0, 0.0), (-20.0, 5.0, 6.0), CONCRETE)  # behind the sensor
    world = make_world(scenery=[crown, wall])
    sensor = _fan(exact_vlp16, (5.0, 6.0, 7.0, 8.0, 9.0, 10.0), 3600)
    pts = scan(world, sensor, [0, 0, 1.7, 0, 0, 0], np.random.default_rng(0)).points
    central = _ahead(pts, 0.3)
    central = central[np.abs(central[:, 2] - (3.0 - 1.7)) < 0.4]  # through the crown's middle
    r_crown = np.linalg.norm(central[:, :3], axis=1)
    assert len(central) > 50
    assert r_crown.std() > 0.1  # volumetric, not a shell at 8 m
    assert np.percentile(r_crown, 90) - np.percentile(r_crown, 10) > 0.4  # from inside the crown
    on_wall = pts[pts[:, 0] < -15.0]
    assert len(on_wall) > 50
    assert np.std(on_wall[:, 0]) < 0.01  # a wall is a sharp surface (noise-free sensor)


def _flat_target(refl: Material | float, distance: float, yaw: float) -> MeshPart:
    """A 3 m x 3 m panel ``distance`` m ahead, turned ``yaw`` rad away from facing the sensor."""
    panel = cuboid((-0.01, -1.5, -1.5), (0.01, 1.5, 1.5), refl)
    c, s = np.cos(yaw), np.sin(yaw)
    v = panel.vertices @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return translate(
        MeshPart(v, panel.faces, panel.reflectivity, panel.material), (distance, 0.0, 3.0)
    )


def test_dark_paint_at_grazing_incidence_and_range_drops_out() -> None:
    sensor = _fan(HDL64, tuple(np.linspace(-1.5, 1.5, 24)), 7200)

    def returns(refl: float, distance: float, yaw: float) -> int:
        world = World.assemble(0.0, [_flat_target(refl, distance, yaw)], [])
        pts = scan(world, sensor, [0, 0, 3.0, 0, 0, 0], np.random.default_rng(1)).points
        return len(pts)

    white_head_on = returns(PAINT.tinted(0.8), 20.0, 0.0)
    black_grazing_far = returns(PAINT.tinted(0.05), 50.0, np.deg2rad(75))
    black_head_on = returns(PAINT.tinted(0.05), 20.0, 0.0)
    # Per ray that hits the panel: near all for white head-on, few for black at 75 deg, 50 m.
    hit_white = white_head_on / (24 * 7200 * 3.0 / (2 * np.pi * 20.0))
    assert hit_white > 0.95
    hits_black = 24 * 7200 * 3.0 * np.cos(np.deg2rad(75)) / (2 * np.pi * 50.0)
    assert black_grazing_far < 0.3 * hits_black
    assert black_head_on > 0.9 * white_head_on  # black head-on at 20 m is still seen


def test_range_noise_grows_with_range(make_world: MakeWorld) -> None:
    near = cuboid((10.0, -5.0, 0.0), (10.3, 5.0, 6.0), CONCRETE)
    far = cuboid((-60.3, -30.0, 0.0), (-60.0, 30.0, 12.0), CONCRETE)
    world = make_world(scenery=[near, far])
    sensor = _fan(HDL64, tuple(np.linspace(0.0, 4.0, 16)), 7200)
    pts = scan(world, sensor, [0, 0, 1.73, 0, 0, 0], np.random.default_rng(2)).points
    front = pts[(pts[:, 0] > 5) & (np.abs(pts[:, 1]) < 0.5)]
    back = pts[(pts[:, 0] < -5) & (np.abs(pts[:, 1]) < 3.0)]
    s_near, s_far = np.std(front[:, 0] - 10.0), np.std(back[:, 0] + 60.0)
    assert 0.015 < s_near < 0.045  # 2 cm + 1 cm
    assert 0.06 < s_far < 0.12  # 2 cm + 6 cm
    assert pts[:, 3].min() >= 0.0 and pts[:, 3].max() <= 1.0


def _street(rng: np.random.Generator, dx: float) -> World:
    parts = [cuboid((-100.0, -100.0, -0.1), (100.0, 100.0, 0.0), CONCRETE.tinted(0.12))]
    parts.append(translate(ellipsoid(2.5, 2.5, 2.0, FOLIAGE), (15.0, 8.0, 4.0)))
    cars: list[WorldObject] = [
        place_vehicle(f"c{k}", sample_vehicle("car", rng), 8.0 + 6.0 * k + dx, -4.0, 0.0)
        for k in range(4)
    ]
    return World.assemble(0.0, parts, cars)


def test_same_seed_same_points_whatever_the_scene() -> None:
    a = scan(
        _street(np.random.default_rng(0), 0.0),
        HDL64,
        [0, 0, 1.73, 0, 0, 0],
        np.random.default_rng(9),
    )
    b = scan(
        _street(np.random.default_rng(0), 0.0),
        HDL64,
        [0, 0, 1.73, 0, 0, 0],
        np.random.default_rng(9),
    )
    assert np.array_equal(a.points, b.points) and np.array_equal(a.object_index, b.object_index)
    # The random stream does not depend on the scene: the same seed, a scene with the cars moved,
    # leaves the noise of the untouched region (the ground behind the sensor) bit-identical.
    c = scan(
        _street(np.random.default_rng(0), 0.7),
        HDL64,
        [0, 0, 1.73, 0, 0, 0],
        np.random.default_rng(9),
    )
    behind_a, behind_c = (p.points[p.points[:, 0] < -2.0] for p in (a, c))
    assert np.array_equal(behind_a, behind_c)


def test_sizes_cover_small_cars_to_suvs_and_max_height_caps() -> None:
    rng = np.random.default_rng(0)
    sizes = np.array([sample_vehicle("car", rng).size for _ in range(400)])
    lo, hi = sizes.min(axis=0), sizes.max(axis=0)
    assert np.all(lo >= [3.3, 1.5, 1.3]) and np.all(hi <= [5.5, 2.1, 2.0])
    assert np.all(lo < [3.45, 1.55, 1.33]) and np.all(hi > [5.35, 2.05, 1.95])
    assert 0.15 < (sizes[:, 2] > 1.6).mean() < 0.4  # SUVs, about a quarter
    assert np.percentile(sizes[:, 0], 50) == pytest.approx(4.4, abs=0.3)
    capped = np.array([sample_vehicle("car", rng, max_height=1.55).size for _ in range(100)])
    assert capped[:, 2].max() <= 1.55 and capped[:, 0].max() > 5.0
    with pytest.raises(Exception, match="max_height"):
        sample_vehicle("car", rng, max_height=1.2)
