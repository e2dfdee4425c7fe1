"""The receiver's own footprint: a box on it is the vehicle itself; a neighbour beside it is not."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fcooper.edge import FusionSettings
from fcooper.errors import ConfigError
from fcooper.footprint import DEFAULT_FOOTPRINT, Footprint, drop_own, on_footprint
from fcooper.geometry import bev_overlap
from fcooper.model import Detections

CAR = (4.2, 1.8, 1.5)


def _box(x: float, y: float, yaw: float = 0.0) -> list[float]:
    return [x, y, -0.9, *CAR, yaw]


def test_boxes_on_the_footprint_are_the_vehicle() -> None:
    boxes = np.array([
        _box(0.7, -0.5, 0.15),  # the hole around the sensor, as on real KITTI frames
        _box(0.1, 1.49, 0.3),  # a quarter of it over the footprint's side
        _box(0.0, 1.0 + 0.3 + 0.9),  # parked 0.3 m beside the car: a real neighbour
        _box(5.0 + 0.5, 0.0),  # 0.5 m ahead of its front bumper (the footprint is 5 m long)
        _box(-12.0, 3.5),
    ])  # fmt: skip
    assert on_footprint(boxes, DEFAULT_FOOTPRINT).tolist() == [True, True, False, False, False]
    behind = Footprint(4.5, 1.9, ahead=-1.0)  # a sensor over the front seats
    assert on_footprint(np.array([_box(-1.0, 0.0), _box(3.5, 0.0)]), behind).tolist() == [
        True,
        False,
    ]


def test_drop_own_keeps_the_rest_in_order() -> None:
    boxes = torch.tensor([_box(-20.0, 0.0), _box(0.5, 0.2), _box(8.0, -3.5)])
    dets = drop_own(Detections(boxes, torch.tensor([0.9, 0.99, 0.6])), DEFAULT_FOOTPRINT)
    assert dets.scores.tolist() == pytest.approx([0.9, 0.6])
    assert dets.boxes[:, 0].tolist() == [-20.0, 8.0]
    same = Detections(boxes, torch.ones(3))
    assert drop_own(same, None) is same  # a roadside unit: no car of its own
    assert FusionSettings().own_footprint == DEFAULT_FOOTPRINT
    assert FusionSettings(own_footprint=None).own_footprint is None


def test_overlap_is_the_share_of_the_first_box() -> None:
    a = np.array([[0.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0], [10.0, 0.0, 0.0, 2.0, 2.0, 1.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0, 2.0, 4.0, 1.0, 0.0]])
    assert bev_overlap(a, b)[:, 0] == pytest.approx([0.5, 0.0])
    assert bev_overlap(b, a)[0] == pytest.approx([0.25, 0.0])


def test_a_footprint_needs_a_size() -> None:
    with pytest.raises(ConfigError, match="finite length and width"):
        Footprint(0.0, 2.0)
    with pytest.raises(ConfigError, match="finite length and width"):
        Footprint(4.0, 2.0, ahead=float("nan"))
