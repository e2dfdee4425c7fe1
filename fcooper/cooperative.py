"""Cooperative detection for one receiver: the detector's stages with fusion cut in between.

This is what the edge runs per receiver (and what evaluation runs offline), paper Fig. 3:

- ``none``: the receiver's own cloud only;
- ``vff``: every vehicle's voxel features, fused in the receiver grid, then middle + RPN;
- ``sff``: every vehicle's spatial map, fused in the receiver grid, then RPN;
- ``raw``: all clouds moved into the receiver frame, then the whole detector (Cooper);
- ``late``: every vehicle's own detections moved into the receiver frame, those inside its
  detection range merged by NMS and box voting (the preset's ``vote_iou``).

Neighbours are aligned with the poses the vehicles *believe* (``Frame.pose``), as an edge
would; those farther than ``comm_range`` or captured more than ``max_skew`` apart are skipped
(DESIGN.md §6), and so, with a pose gate set, is every neighbour when the receiver's or its own
reported pose accuracy (``Frame.pose_noise`` sigmas) is worse than the gate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from fcooper.errors import ConfigError
from fcooper.frames import Frame
from fcooper.fusion import late_boxes, raw_points, sff, vff
from fcooper.geometry import pose_to_matrix, relative_transform
from fcooper.model import Detections, Detector

__all__ = ["FUSION_MODES", "CooperativeDetector", "FusionSettings"]

FUSION_MODES = ("none", "vff", "sff", "raw", "late")


@dataclass(frozen=True)
class FusionSettings:
    """Knobs of the fusion step.

    tol:        VFF boundary tolerance in metres (paper §3.1 cases b-d).
    channels:   SFF channels sent (None = all), as indices into the spatial map.
    comm_range: neighbours farther than this (metres, believed poses) are not fused.
    max_skew:   neighbours captured more than this many seconds apart are not fused.
    pose_gate:  (metres, degrees) or None: a neighbour is not fused when its reported pose
                sigma or the receiver's exceeds either; beyond 0.2-0.5 m or 0.5-1 degree
                (by sensor), fusion is worse than the single vehicle (robustness.md).
    """

    tol: float = 0.1
    channels: tuple[int, ...] | None = None
    comm_range: float = 100.0
    max_skew: float = 0.05
    pose_gate: tuple[float, float] | None = None


class CooperativeDetector:
    """A :class:`Detector` plus the fusion modes, for one receiver and its neighbours."""

    def __init__(self, detector: Detector, settings: FusionSettings | None = None) -> None:
        self.detector = detector.eval()
        self.settings = settings or FusionSettings()

    def neighbours(self, receiver: Frame, others: Sequence[Frame]) -> list[Frame]:
        """The frames of ``others`` that may be fused into ``receiver``'s."""
        s = self.settings
        if not self._pose_trusted(receiver):
            return []
        out = []
        for frame in others:
            if frame.vehicle_id == receiver.vehicle_id or not self._pose_trusted(frame):
                continue
            distance = float(np.hypot(*(frame.pose[:2] - receiver.pose[:2])))
            if distance <= s.comm_range and abs(frame.t - receiver.t) <= s.max_skew:
                out.append(frame)
        return out

    def _pose_trusted(self, frame: Frame) -> bool:
        gate, noise = self.settings.pose_gate, frame.pose_noise
        if gate is None or noise is None:
            return True
        return noise.sigma_m <= gate[0] and noise.sigma_deg <= gate[1]

    @torch.no_grad()
    def detect(self, receiver: Frame, others: Sequence[Frame], mode: str) -> Detections:
        """Detections in the receiver's LiDAR frame for fusion ``mode``."""
        if mode not in FUSION_MODES:
            raise ConfigError(
                f"unknown fusion mode {mode!r}; choose one of {', '.join(FUSION_MODES)}"
            )
        det = self.detector
        peers = [] if mode == "none" else self.neighbours(receiver, others)
        T_world_r = pose_to_matrix(receiver.pose)
        links = [(f, relative_transform(T_world_r, pose_to_matrix(f.pose))) for f in peers]
        if mode == "raw":
            cloud = raw_points(receiver.points, [(f.points, T) for f, T in links])
            return det([torch.from_numpy(cloud)])[0]
        if mode == "late":
            own = det([torch.from_numpy(receiver.points)])[0]
            theirs = [(det([torch.from_numpy(f.points)])[0], T) for f, T in links]
            return late_boxes(own, theirs, det.config.grid, det.config.nms_iou, det.config.vote_iou)
        tables = [
            det.voxel_features(det.voxelize(torch.from_numpy(f.points))) for f in [receiver, *peers]
        ]
        if mode == "vff":
            fused = vff(
                tables[0],
                list(zip(tables[1:], [T for _, T in links], strict=True)),
                det.config.grid,
                self.settings.tol,
            )
            return det.detect(det.spatial_features([fused.table]))[0]
        maps = det.spatial_features(tables)  # (1 + K, S, H, W): mode == "none" or "sff"
        channels = self.settings.channels
        index = None if channels is None else torch.tensor(channels, dtype=torch.long)
        sent = [
            (m if index is None else m[index], T) for m, (_, T) in zip(maps[1:], links, strict=True)
        ]
        fused_map = sff(maps[0], sent, det.config.grid, index)
        return det.detect(fused_map[None])[0]
