"""Receiver-frame samples: one vehicle's cloud, its neighbours and the ground truth it is judged by.

Ground truth follows docs/evaluation.md. For a receiver, a labelled **car** whose centre lies inside
the detector's BEV range is a ground-truth box when at least ``min_points`` LiDAR returns hit it

- from the receiver itself (``GroundTruth.OWN``: what a single vehicle can be asked to find), or
- from any connected vehicle (``GroundTruth.COOPERATIVE``: what fusion can be rewarded for).

Every other labelled object in range — vans, trucks, cars below the threshold — is an *ignore*
box: detecting it is neither a true nor a false positive. The receiver's own car is never part
of its ground truth but is an ignore box too: a neighbour's points (raw), features (VFF, SFF) or
boxes (late) on it let a fused detector find it, and that is neither rewarded nor punished.
Boxes are moved into the receiver's LiDAR frame with its **true** pose.

Where a layout labels only part of the scene (KITTI's and DAIR-V2X's camera view), the sample
carries that :class:`~fcooper.frames.CameraView` (world frame), so that evaluation judges
detections only where ground truth exists (:func:`fcooper.lab.evaluate.excluded_detections`).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from fcooper.frames import CameraView, Frame, Label
from fcooper.geometry import invert, pose_to_matrix, transform_boxes
from fcooper.voxel import VoxelGrid

__all__ = ["GroundTruth", "Sample", "make_samples", "receiver_truth"]

TARGET_CLASS = "car"


class GroundTruth(enum.Enum):
    """Which vehicles' hits make a car part of a receiver's ground truth."""

    OWN = "own"
    COOPERATIVE = "cooperative"


@dataclass(frozen=True)
class Sample:
    """One receiver at one capture.

    points:       (N, 4) float32 receiver cloud — LiDAR frame.
    gt_boxes:     (G, 7) float64 ground-truth cars — receiver LiDAR frame (true pose).
    ignore_boxes: (I, 7) float64 objects that neither reward nor punish a detection.
    neighbours:   the other connected vehicles' frames at the same capture (for fusion).
    """

    receiver: Frame
    gt_boxes: npt.NDArray[np.float64]
    ignore_boxes: npt.NDArray[np.float64]
    neighbours: tuple[Frame, ...]
    scene: str
    scenario: str
    lidar: str
    labels: tuple[Label, ...] = ()  # the capture's world-frame labels (to re-derive truths)
    view: CameraView | None = None  # where the labels are complete (world frame); None: all

    @property
    def points(self) -> npt.NDArray[np.float32]:
        return self.receiver.points


def receiver_truth(
    receiver: Frame,
    labels: Sequence[Label],
    grid: VoxelGrid,
    min_points: int,
    rule: GroundTruth,
    connected: Sequence[str] = (),
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Ground-truth and ignore boxes ``(G, 7)``, ``(I, 7)`` of ``receiver`` in its LiDAR frame.

    connected: vehicle ids whose hits count under the cooperative rule (the receiver included
        implicitly); an empty sequence means every vehicle in the labels.
    """
    if not labels:
        return np.zeros((0, 7)), np.zeros((0, 7))
    world = np.stack([label.box for label in labels])
    local = transform_boxes(world, invert(pose_to_matrix(receiver.true_pose)))
    in_range = grid.in_bev_range(torch.from_numpy(local)).numpy()
    allowed = set(connected) | {receiver.vehicle_id}

    def hits(label: Label) -> int:
        if rule is GroundTruth.OWN:
            return label.points.get(receiver.vehicle_id, 0)
        return sum(n for vid, n in label.points.items() if not connected or vid in allowed)

    ego = np.array([label.id == receiver.vehicle_id for label in labels])
    is_car = np.array([label.cls == TARGET_CLASS and hits(label) >= min_points for label in labels])
    is_gt = is_car & ~ego
    return local[in_range & is_gt], local[in_range & ~is_gt]


def make_samples(
    frames: Mapping[str, Frame],
    labels: Sequence[Label],
    grid: VoxelGrid,
    min_points: int,
    rule: GroundTruth,
    *,
    scene: str,
    scenario: str,
    lidar: str,
    receivers: Sequence[str] | None = None,
    view: CameraView | None = None,
) -> list[Sample]:
    """One :class:`Sample` per receiver (default: every vehicle of the capture, sorted), each
    with the capture's other vehicles as neighbours; ``view``: where the labels are complete."""
    out = []
    for vid in sorted(frames) if receivers is None else receivers:
        gt, ignore = receiver_truth(frames[vid], labels, grid, min_points, rule, tuple(frames))
        neighbours = tuple(frames[o] for o in sorted(frames) if o != vid)
        out.append(
            Sample(frames[vid], gt, ignore, neighbours, scene, scenario, lidar, tuple(labels), view)
        )
    return out
