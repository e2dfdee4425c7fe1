"""LiDAR hits per labelled object, for layouts whose labels do not carry them (KITTI, OPV2V,
DAIR-V2X): the ground-truth rule of docs/evaluation.md needs ``Label.points``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from fcooper.frames.records import Frame, Label
from fcooper.geometry import invert, points_in_boxes, pose_to_matrix, transform_boxes


def count_hits(points: npt.ArrayLike, boxes: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """``(M,)`` how many of ``points (N, >=3)`` lie inside each of ``boxes (M, 7)`` (same frame).

    Each box only tests the points within its half-diagonal of its centre in BEV, so a
    120k-point cloud and tens of boxes stay cheap.
    """
    p = np.asarray(points, dtype=np.float64)
    p = p.reshape(-1, p.shape[-1]) if p.size else np.zeros((0, 3))
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    out = np.zeros(len(b), dtype=np.int64)
    for k, box in enumerate(b):
        radius = 0.5 * float(np.hypot(box[3], box[4]))
        near = np.abs(p[:, 0] - box[0]) <= radius
        near &= np.abs(p[:, 1] - box[1]) <= radius
        if near.any():
            out[k] = int(points_in_boxes(p[near], box[None])[0].sum())
    return out


def with_hits(labels: Sequence[Label], frames: Mapping[str, Frame]) -> list[Label]:
    """``labels`` (world frame) with ``points`` counted in every frame's cloud (moved into its
    LiDAR frame with its true pose); labels that already carry counts keep them."""
    if not labels or not frames:
        return list(labels)
    world = np.stack([label.box for label in labels])
    counts: dict[str, npt.NDArray[np.int64]] = {}
    for vid, frame in frames.items():
        local = transform_boxes(world, invert(pose_to_matrix(frame.true_pose)))
        counts[vid] = count_hits(frame.points, local)
    out = []
    for k, label in enumerate(labels):
        if label.points:
            out.append(label)
            continue
        hits = {vid: int(n[k]) for vid, n in counts.items() if n[k] > 0}
        out.append(Label(label.id, label.box, label.cls, hits))
    return out
