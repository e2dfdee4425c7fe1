"""The residential street: parked rows with tight gaps in front of walls and hedges, a fleet in
both lanes; its seeds in the splits kept apart from the paper's scenarios'."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fcooper.errors import ConfigError
from fcooper.geometry import bev_iou
from fcooper.lab.datasets import DataSpec
from fcooper.sim import Scenario, SimConfig, build_scenario, simulate_frames, split_seeds

CONFIG = SimConfig(scenario="residential", vehicles=4, frames=2, lidar="vlp16", seed=7)


@pytest.fixture(scope="module")
def street() -> Scenario:
    return build_scenario(CONFIG)


def test_parked_rows_are_tight_on_both_kerbs(street: Scenario) -> None:
    parked = [t for t in street.tracks if t.is_static]
    lanes = {round(abs(street.track(v).start[1]), 3) for v in street.connected}
    assert len(lanes) == 1  # one lane each way, mirrored about the centre line
    for side in (-1.0, 1.0):
        row = sorted((t for t in parked if np.sign(t.start[1]) == side), key=lambda t: t.start[0])
        x = np.array([t.start[0] for t in row])
        half = np.array([t.shape.size[0] / 2 for t in row])
        gaps = (x[1:] - half[1:]) - (x[:-1] + half[:-1])
        assert len(row) >= 10 and gaps.min() >= 0.2
        assert 0.3 < (gaps < 1.0).mean() < 0.8  # half of them tight, the rest up to 3 m
        y = np.abs([t.start[1] for t in row])
        assert np.ptp(y) < 0.5 and y.min() > max(lanes) + 1.5  # along the kerb, off the lane
    boxes = np.array([t.at(0.0).box for t in street.tracks])
    iou = bev_iou(boxes, boxes)
    np.fill_diagonal(iou, 0.0)
    assert iou.max() == 0.0


def test_the_fleet_sees_the_rows(street: Scenario) -> None:
    fleet = street.fleet_positions(0.0)
    assert np.ptp(fleet[:, 0]) < 4 * 25.0  # within reach of each other
    _, frames, labels = next(simulate_frames(CONFIG, street))
    parked = {t.id for t in street.tracks if t.is_static}
    seen = [lb for lb in labels if lb.id in parked and sum(lb.points.values()) >= 5]
    assert len(seen) >= 15
    assert all(len(f.points) > 5_000 for f in frames.values())


def test_mount_height_moves_the_sensor() -> None:
    config = SimConfig(scenario="residential", vehicles=2, frames=1, seed=7, mount_height_m=2.0)
    _, frames, _ = next(simulate_frames(config))
    assert all(f.pose[2] == pytest.approx(2.0) for f in frames.values())
    with pytest.raises(ConfigError, match="mount_height_m must be a finite number > 0"):
        SimConfig(mount_height_m=0.0)


def test_split_seeds_from_the_end_keep_the_paper_scenes() -> None:
    spec = DataSpec(Path("/data"), 2, scenarios=("multi-lane", "residential"), lidars=("vlp16",))
    paper, extra = spec.configs("train")[:2], spec.configs("train")[2:]
    assert [c.seed for c in paper] == [0, 6]  # as without the residential street
    assert [c.seed for c in extra] == [9999, 9997]  # from the end, vlp16 and hdl64 interleaved
    assert spec.directory("train", SimConfig(mount_height_m=1.9)).name.endswith("-mount1.9m")
    assert len(split_seeds("val")) // 8 == 12
    with pytest.raises(ConfigError, match="scenes must be at most 12"):
        DataSpec(Path("/data"), 13, scenarios=("residential",)).configs("val")
    assert len(DataSpec(Path("/data"), 16).configs("val")) == 16 * 6  # paper scenes alone: 16
