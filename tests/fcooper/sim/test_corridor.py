"""The corridor: a long two-way street with parked rows and a fleet spread along it; the paper's
scenarios untouched by its arrival."""

from __future__ import annotations

import numpy as np
import pytest

from fcooper.errors import ConfigError
from fcooper.geometry import bev_iou
from fcooper.sim import (
    ALL_SCENARIOS,
    SCENARIOS,
    VEHICLE_CLASSES,
    Scenario,
    SimConfig,
    build_scenario,
    simulate_frames,
)
from fcooper.sim.corridor import MIN_LENGTH_M

CONFIG = SimConfig(scenario="corridor", vehicles=6, frames=1, lidar="vlp16", seed=3)


@pytest.fixture(scope="module")
def corridor() -> Scenario:
    return build_scenario(CONFIG)


def _no_overlaps(scenario: Scenario, t: float) -> None:
    boxes = np.array([track.at(t).box for track in scenario.tracks])
    iou = bev_iou(boxes, boxes)
    np.fill_diagonal(iou, 0.0)
    assert iou.max() == 0.0


def test_fleet_spans_the_street_both_ways(corridor: Scenario) -> None:
    fleet = corridor.fleet_positions(0.0)
    assert np.ptp(fleet[:, 0]) >= MIN_LENGTH_M
    assert len(np.unique(fleet[:, 1].round(3))) >= 4  # 6 cars over all of the 4-6 lanes
    tracks = [corridor.track(v) for v in corridor.connected]
    east = [t for t in tracks if np.isclose(t.heading, 0.0)]
    west = [t for t in tracks if np.isclose(t.heading, np.pi)]
    assert len(east) == len(west) == 3
    # Right-hand traffic: eastbound on the south half.
    assert all(t.start[1] < 0 for t in east) and all(t.start[1] > 0 for t in west)
    assert all(7.0 <= t.speed <= 15.0 and t.shape.cls == "car" for t in tracks)
    _no_overlaps(corridor, 0.0)


def test_parked_rows_on_both_kerbs(corridor: Scenario) -> None:
    parked = [t for t in corridor.tracks if t.is_static]
    assert {t.shape.cls for t in parked} == {"car", "van"}
    outer_lane = max(abs(corridor.track(v).start[1]) for v in corridor.connected)
    for side, heading in ((-1.0, 0.0), (1.0, np.pi)):
        row = sorted((t for t in parked if np.sign(t.start[1]) == side), key=lambda t: t.start[0])
        x = np.array([t.start[0] for t in row])
        half = np.array([t.shape.size[0] / 2 for t in row])
        gaps = (x[1:] - half[1:]) - (x[:-1] + half[:-1])
        assert len(row) / np.ptp(x) * 100 >= 12  # vehicles per 100 m of kerb
        assert gaps.min() >= 0.3
        usual = gaps <= 3.0
        assert usual.mean() > 0.8 and gaps[~usual].min() >= 3.0  # the rest: driveways
        y = np.abs([t.start[1] for t in row])
        assert np.ptp(y) < 0.5 and y.min() > outer_lane + 2.5  # along the kerb, off the lanes
        assert all(abs(t.heading - heading) < np.deg2rad(2.1) for t in row)


def test_one_frame_scans_and_labels_the_street(corridor: Scenario) -> None:
    _, frames, labels = next(simulate_frames(CONFIG, corridor))
    assert sorted(frames) == sorted(CONFIG.vehicle_ids)
    assert all(len(f.points) > 10_000 for f in frames.values())
    ids = {label.id for label in labels}
    assert set(CONFIG.vehicle_ids) <= ids and {label.cls for label in labels} <= set(
        VEHICLE_CLASSES
    )
    parked = {t.id for t in corridor.tracks if t.is_static}
    seen = [label for label in labels if label.id in parked and label.points]
    assert len(seen) >= 30  # parked cars count in the ground truth


def test_same_config_same_scene(corridor: Scenario) -> None:
    again = build_scenario(CONFIG)
    assert [(t.id, t.start, t.heading, t.speed) for t in again.tracks] == [
        (t.id, t.start, t.heading, t.speed) for t in corridor.tracks
    ]
    assert len(again.props) == len(corridor.props)
    assert all(
        np.array_equal(a.mesh.vertices, b.mesh.vertices)
        for a, b in zip(again.props, corridor.props, strict=True)
    )


def test_vehicle_limits() -> None:
    assert SimConfig(scenario="corridor", vehicles=200).vehicles == 200
    with pytest.raises(ConfigError, match=r"vehicles must be an integer in 2\.\.200 on the corr"):
        SimConfig(scenario="corridor", vehicles=201)
    with pytest.raises(ConfigError, match=r"vehicles must be an integer in 2\.\.200"):
        SimConfig(scenario="corridor", vehicles=1)
    with pytest.raises(ConfigError, match=r"vehicles must be an integer in 2\.\.5, got 6$"):
        SimConfig(scenario="multi-lane", vehicles=6)


def test_paper_scenarios_keep_their_layout_streams() -> None:
    """The splits are built from the paper's three scenarios, each seeded by its index."""
    assert SCENARIOS == ("multi-lane", "intersection", "parking-lot")
    assert (*SCENARIOS, "corridor", "residential") == ALL_SCENARIOS
    # Fingerprint of multi-lane seed 0 taken before the corridor was added.
    scenario = build_scenario(SimConfig(scenario="multi-lane", seed=0, vehicles=3, frames=1))
    assert len(scenario.props) == 674
    assert sum(len(p.mesh.faces) for p in scenario.props) == 70192
    vertex_sum = sum(float(p.mesh.vertices.sum()) for p in scenario.props)
    assert vertex_sum == pytest.approx(1415107.923, abs=1e-3)
    assert len(scenario.tracks) == 51
    starts = np.array([t.start for t in scenario.tracks]).sum(axis=0)
    assert starts == pytest.approx([889.403717, -29.186167], abs=1e-5)
    assert sum(t.speed for t in scenario.tracks) == pytest.approx(553.315199, abs=1e-5)
    assert "".join(t.shape.cls[0] for t in scenario.tracks) == (
        "cccccvvcvcccccvccvvccccccttcvtvcccvctcccccvvvcccccc"
    )


@pytest.mark.slow
@pytest.mark.parametrize("vehicles", [100, 200])
def test_big_fleets_fit(vehicles: int) -> None:
    """Connected cars of one lane stay 6 m apart centre to centre, nothing overlaps, both ways
    over the whole section, at the start and the end of a run."""
    config = SimConfig(scenario="corridor", vehicles=vehicles, frames=10, seed=20_001)
    scenario = build_scenario(config)
    fleet = scenario.fleet_positions(0.0)
    assert np.ptp(fleet[:, 0]) >= MIN_LENGTH_M
    lane_y = fleet[:, 1].round(3)  # westbound: y drifts by sin(pi) * x
    for y in np.unique(lane_y):
        x = np.sort(fleet[lane_y == y, 0])
        assert np.diff(x).min() >= 6.0
    for t in (0.0, config.duration_s):
        _no_overlaps(scenario, t)
