"""Plausibility: the claims no honest vehicle running the model could make are refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge_server.errors import ImplausibleError, error_code
from edge_server.plausibility import FEATURE_MARGIN, Plausibility
from fcooper.codec import BoxesPayload, SpatialPayload, VoxelPayload, WireFrame

BOUNDS = {"voxel": [1.0, 2.0, 3.0], "spatial": [1.0, 10.0, 100.0, 1000.0]}


def _frame(
    pose: tuple[float, ...] = (10.0, 5.0, 1.7, 0.0, 0.0, 0.3),
    t: float = 1.0,
    payload: object = None,
) -> WireFrame:
    if payload is None:
        feats = np.array([[1.0, 2.0, 3.0]], np.float32)
        payload = VoxelPayload(np.zeros((1, 3), np.int64), feats, (128, 128, 2))
    return WireFrame("car0", 1, t, pose, "lite:x", payload)  # type: ignore[arg-type]


def _refused(check: Plausibility, frame: WireFrame, previous: WireFrame | None = None) -> str:
    with pytest.raises(ImplausibleError) as exc:
        check.check(frame, previous)
    assert error_code(exc.value) == (400, "implausible")
    return str(exc.value)


def test_poses_out_of_the_world_tipped_over_or_out_of_coverage() -> None:
    check = Plausibility(BOUNDS, 100)
    check.check(_frame(), None)
    assert _refused(check, _frame((1e306, 0, 1.7, 0, 0, 0))).startswith("pose: ")
    assert "outside the world" in _refused(check, _frame((0, 0, 2e4, 0, 0, 0)))
    assert "tilted" in _refused(check, _frame((0, 0, 1.7, 0, math.radians(50), 0)))
    near = Plausibility(BOUNDS, 100, origin=(100.0, 0.0), coverage_m=300.0)
    near.check(_frame((350.0, 0.0, 1.7, 0, 0, 0)), None)
    assert "covers 300 m" in _refused(near, _frame((-250.0, 0.0, 1.7, 0, 0, 0)))


def test_a_pose_must_be_reachable_from_the_last_one() -> None:
    check = Plausibility(BOUNDS, 100)
    before = _frame((0.0, 0.0, 1.7, 0, 0, 0), t=10.0)
    check.check(_frame((75.0, 0.0, 1.7, 0, 0, 0), t=11.0), before)  # 75 m in 1 s: 70 + 10 slack
    assert "at most 80 m" in _refused(check, _frame((300.0, 0.0, 1.7, 0, 0, 0), t=11.0), before)
    check.check(_frame((300.0, 0.0, 1.7, 0, 0, 0), t=15.0), before)  # 5 s later: reachable


def test_features_past_the_models_range() -> None:
    check = Plausibility(BOUNDS, 100)
    fine = np.array([[FEATURE_MARGIN, 0.0, 3.0 * FEATURE_MARGIN]], np.float32)  # at the limit
    check.check(_frame(payload=VoxelPayload(np.zeros((1, 3), np.int64), fine, (8, 8, 1))), None)
    poison = np.full((4, 3), 65504.0, np.float32)
    text = _refused(
        check, _frame(payload=VoxelPayload(np.zeros((4, 3), np.int64), poison, (8, 8, 1)))
    )
    assert text.startswith("feats: 12 voxel feature values past 4x")
    negative = VoxelPayload(np.zeros((1, 3), np.int64), -fine, (8, 8, 1))
    assert "negative" in _refused(check, _frame(payload=negative))
    # A spatial map of some channels is held to those channels' bounds.
    sent = SpatialPayload(
        np.zeros((1, 2), np.int64), np.array([[3000.0, 30.0]], np.float32),
        np.array([3, 1]), (8, 8), 4,
    )  # fmt: skip
    check.check(_frame(payload=sent), None)
    swapped = SpatialPayload(sent.cells, sent.features, np.array([1, 3]), (8, 8), 4)
    assert "channel 0" in _refused(check, _frame(payload=swapped))
    # Weights that record no bounds: only the sign is checked.
    Plausibility(None, 100).check(
        _frame(payload=VoxelPayload(np.zeros((4, 3), np.int64), poison, (8, 8, 1))), None
    )


def test_late_boxes_within_car_limits() -> None:
    check = Plausibility(BOUNDS, 2)
    box = np.array([[5.0, 0.0, -0.9, 4.0, 1.8, 1.5, 0.0]], np.float32)
    check.check(_frame(payload=BoxesPayload(box, np.array([0.9], np.float32))), None)
    three = BoxesPayload(np.repeat(box, 3, axis=0), np.full(3, 0.9, np.float32))
    assert "at most 2" in _refused(check, _frame(payload=three))
    huge = box.copy()
    huge[0, 3:6] = 3e38
    assert "sizes" in _refused(check, _frame(payload=BoxesPayload(huge, np.ones(1, np.float32))))
    assert _refused(
        check, _frame(payload=BoxesPayload(box, np.full(1, 2.0, np.float32)))
    ).startswith("scores")
