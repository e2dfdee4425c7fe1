"""The evaluation protocol's error breakdown, on hand-made boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcooper.lab.evaluate import EvalFrame, localisation_errors


def _frame(det: list[list[float]], gt: list[list[float]], lidar: str = "vlp16") -> EvalFrame:
    boxes = np.array(det, dtype=np.float64).reshape(-1, 7)
    truth = (np.array(gt, dtype=np.float64).reshape(-1, 7), np.zeros((0, 7)))
    return EvalFrame("multi-lane", lidar, boxes, np.linspace(0.9, 0.5, len(boxes)), {"gt": truth})


def test_errors_are_measured_in_the_cars_own_axes() -> None:
    heading = math.pi / 2  # the car points along +y: "along" is y, "across" is -x
    car = [10.0, 5.0, -1.0, 4.0, 1.8, 1.5, heading]
    # 0.3 m ahead, 0.1 m to the car's left (-x), 0.2 m too long, turned by 180 deg + 2 deg
    det = [9.9, 5.3, -1.0, 4.2, 1.8, 1.5, heading + math.pi + math.radians(2)]
    e = localisation_errors([_frame([det], [car])], "gt")["vlp16"]
    assert e["pairs"] == 1
    assert e["along_m"] == pytest.approx(0.3)
    assert e["across_m"] == pytest.approx(0.1)
    assert e["length_m"] == pytest.approx(0.2)
    assert e["width_m"] == pytest.approx(0.0)
    assert e["yaw_deg"] == pytest.approx(2.0)  # a box turned by 180 deg is the same box


def test_which_error_keeps_a_box_below_iou_07() -> None:
    car = [0.0, 10.0, -1.0, 4.0, 1.6, 1.5, 0.0]
    shifted = [0.0, 10.4, -1.0, 4.0, 1.6, 1.5, 0.0]  # 0.4 m across a 1.6 m car: IoU 0.6
    good = [20.0, 0.1, -1.0, 4.0, 1.6, 1.5, 0.0]
    frames = [
        _frame([shifted], [car]),
        _frame([good, [50, 50, 0, 4, 1.6, 1.5, 0]], [good], "vlp16"),
    ]
    e = localisation_errors(frames, "gt")["vlp16"]
    assert e["pairs"] == 2  # the detection far from any car is not a pair
    assert e["iou70"] == 0.5
    assert e["iou70_exact_centre"] == 1.0
    assert e["iou70_exact_size"] == 0.5 and e["iou70_exact_yaw"] == 0.5


def test_no_match_no_entry() -> None:
    far = _frame([[30.0, 30.0, -1.0, 4.0, 1.6, 1.5, 0.0]], [[0.0, 0.0, -1.0, 4.0, 1.6, 1.5, 0.0]])
    assert localisation_errors([far, _frame([], [])], "gt") == {}
