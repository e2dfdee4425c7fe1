"""Recall by what a car is: bumper gaps, parked or moving, found or not at IoU 0.5 and 0.7."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fcooper.frames import Frame, Label, open_frames
from fcooper.lab.recall import CarRecord, car_records, parked_ids, recall_table
from fcooper.lab.samples import Sample
from fcooper.sim import SimConfig, simulate


def _car(x: float, y: float, length: float = 4.0) -> np.ndarray:
    return np.array([x, y, -0.9, length, 1.8, 1.5, 0.0])


def _sample(cars: np.ndarray, others: list[Label]) -> Sample:
    frame = Frame("car0", 0, 0.0, np.zeros((0, 4), np.float32), np.zeros(6))
    labels = tuple(Label(f"c{k}", box, "car") for k, box in enumerate(cars)) + tuple(others)
    return Sample(frame, cars, np.zeros((0, 7)), (), "s", "residential", "vlp16", labels)


def test_gaps_and_matches() -> None:
    # A row along x: bumper gaps 0.5 m and 2.0 m; a lone car across the street.
    cars = np.array([_car(10.0, 4.0), _car(14.5, 4.0), _car(20.5, 4.0), _car(12.0, -4.0)])
    van = Label("v", np.array([26.0, 4.0, -0.5, 5.0, 2.0, 2.2, np.pi]), "van")  # 1.0 m behind
    sample = _sample(cars, [van])
    dets = np.array([cars[0], cars[1] + [1.0, 0, 0, 0, 0, 0, 0], cars[2], cars[3]])
    scores = np.array([0.9, 0.8, 0.3, 0.7])  # the third under the operating point
    records = car_records(sample, dets, scores, parked={"c0", "c1", "c2"}, min_score=0.5)
    assert [r.gap_m for r in records[:3]] == pytest.approx([0.5, 0.5, 1.0])
    assert math.isinf(records[3].gap_m)
    assert [r.parked for r in records] == [True, True, True, False]
    assert [r.found[0.5] for r in records] == [True, True, False, True]
    assert [r.found[0.7] for r in records] == [True, False, False, True]  # 1 m off: IoU 0.6
    assert records[0].range_m == pytest.approx(math.hypot(10.0, 4.0))


def test_table_bins() -> None:
    def rec(gap: float, parked: bool | None, found: bool, rng: float = 15.0) -> CarRecord:
        return CarRecord("s", "vlp16", rng, 1.6, gap, parked, {0.5: found, 0.7: found})

    rows = recall_table([rec(0.5, True, False), rec(0.8, True, True), rec(math.inf, False, True),
                         rec(2.5, None, True, 35.0)])  # fmt: skip
    table = {(r.grouping, r.bin): (r.cars, r.recall[0.5]) for r in rows}
    assert table[("all", "all")] == (4, 0.75)
    assert table[("parked", "parked")] == (2, 0.5)
    assert table[("parked", "unknown")] == (1, 1.0)
    assert table[("bumper gap", "< 1 m")] == (2, 0.5)
    assert table[("bumper gap", "none in its row")] == (1, 1.0)
    assert table[("range", ">= 32 m")] == (1, 1.0)
    ranges = [r.bin for r in rows if r.grouping == "range"]
    assert ranges == ["10-20 m", ">= 32 m"]  # reading order


def test_parked_from_the_scene(tmp_path: Path) -> None:
    simulate(SimConfig("residential", 2, 2, "vlp16", 7), tmp_path / "s")
    source = open_frames(tmp_path / "s")
    parked = parked_ids(source)
    assert parked is not None and len(parked) >= 10
    assert "car0" not in parked and "car1" not in parked  # the fleet drives
