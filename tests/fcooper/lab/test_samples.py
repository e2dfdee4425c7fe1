"""Receiver ground truth (docs/evaluation.md): own vs cooperative rule, ignore boxes, frames."""

from __future__ import annotations

import math

import numpy as np

from fcooper.frames import Frame, Label, PoseNoise
from fcooper.lab.samples import GroundTruth, make_samples, receiver_truth
from fcooper.voxel import VoxelGrid

GRID = VoxelGrid((-30.0, -30.0, -3.0), (30.0, 30.0, 1.0), (0.5, 0.5, 2.0))
EMPTY = np.zeros((0, 4), dtype=np.float32)


def _frame(vid: str, pose: list[float], noise: PoseNoise | None = None) -> Frame:
    return Frame(vid, 0, 0.0, EMPTY, np.array(pose, dtype=np.float64), noise)


def _label(id: str, x: float, y: float, hits: dict[str, int], cls: str = "car") -> Label:
    return Label(id, np.array([x, y, 0.8, 4.0, 1.8, 1.5, 0.0]), cls, hits)


LABELS = [
    _label("car0", 10, 5, {"car1": 40}),  # the receiver itself: never ground truth, ignored
    _label("a", 20, 5, {"car0": 12, "car1": 3}),  # seen by the receiver
    _label("b", 30, 15, {"car1": 50}),  # seen only by the neighbour
    _label("c", 25, 8, {"car0": 2, "car1": 2}),  # too few hits for anyone
    _label("v", 15, 0, {"car0": 80}, cls="van"),  # not a car: ignored
    _label("far", 90, 5, {"car0": 30}),  # outside the grid
]
RECEIVER = _frame("car0", [10, 5, 1.7, 0, 0, math.pi / 2])  # facing north


def test_own_rule() -> None:
    gt, ignore = receiver_truth(RECEIVER, LABELS, GRID, 5, GroundTruth.OWN)
    # Car "a" is 10 m east of a north-facing receiver: on its right, y = -10.
    np.testing.assert_allclose(gt[:, :3], [[0.0, -10.0, -0.9]], atol=1e-9)
    np.testing.assert_allclose(gt[0, 6], -math.pi / 2)
    assert len(ignore) == 4  # the receiver, b (not seen by car0), c (too few), van
    np.testing.assert_allclose(ignore[0, :2], [0.0, 0.0], atol=1e-9)  # at its own origin


def test_cooperative_rule() -> None:
    gt, ignore = receiver_truth(RECEIVER, LABELS, GRID, 5, GroundTruth.COOPERATIVE)
    assert len(gt) == 2  # a and b, not the receiver's own car
    assert len(ignore) == 3  # the receiver, c and the van
    # Only connected vehicles count: without car1 in the fleet, b is not ground truth.
    gt_alone, _ = receiver_truth(RECEIVER, LABELS, GRID, 5, GroundTruth.COOPERATIVE, ("car0",))
    assert len(gt_alone) == 1


def test_truth_uses_true_pose_not_believed_pose() -> None:
    noisy = _frame(
        "car0",
        [12, 4, 1.7, 0, 0, math.pi / 2 + 0.1],
        PoseNoise(1.0, 2.0, np.array([10, 5, 1.7, 0, 0, math.pi / 2])),
    )
    a, _ = receiver_truth(noisy, LABELS, GRID, 5, GroundTruth.OWN)
    b, _ = receiver_truth(RECEIVER, LABELS, GRID, 5, GroundTruth.OWN)
    np.testing.assert_allclose(a, b)


def test_make_samples_one_per_vehicle() -> None:
    frames = {"car0": RECEIVER, "car1": _frame("car1", [30, 20, 1.7, 0, 0, 0])}
    samples = make_samples(
        frames, LABELS, GRID, 5, GroundTruth.OWN, scene="s", scenario="x", lidar="vlp16"
    )
    assert [s.receiver.vehicle_id for s in samples] == ["car0", "car1"]
    assert [n.vehicle_id for n in samples[0].neighbours] == ["car1"]
    # car1 sees car0 (40 hits) and b; car0's label is ground truth for car1.
    assert len(samples[1].gt_boxes) == 2
