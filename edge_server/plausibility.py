"""What an enrolled vehicle may claim: plausibility checks on a verified, decoded frame.

A signature proves who sent a frame, not that what it says is true: an enrolled car, or one
whose key was stolen, can still lie (the paper's §6 names phantom and misbehaviour attacks).
A frame whose claims no honest vehicle running this model could make is refused with 400
``implausible`` naming the field, counted as ``fcooper_rejections{reason="implausible"}``;
it is never stored, so it is never fused into anyone's answer, and its seq is not spent (the
vehicle may send an honest one).

- **pose**: within the world (``|x|, |y|`` <= :data:`MAX_XY_M`, ``|z|`` <= :data:`MAX_Z_M`),
  a sensor not tipped over (``|roll|, |pitch|`` <= :data:`MAX_TILT_DEG`), and within
  ``coverage_m`` of the edge's area origin where the edge is told its coverage;
- **reachable**: no farther from the vehicle's last stored frame than it could have driven,
  :data:`MAX_SPEED_MPS` over the time between them plus :data:`POSE_SLACK_M` of GPS error;
- **features**: within :data:`FEATURE_MARGIN` times the largest value each channel takes on
  held-out scenes (the weights' manifest, ``feature_bounds``: real KITTI frames reach 1.5x);
  weights without bounds (older files, test weights) skip this check, and the edge's log
  says so at start;
- **late boxes**: at most the detector's ``max_detections`` (what one detector can report; it
  bounds late fusion's NMS, quadratic in boxes), sizes within :data:`BOX_SIZE_M`, scores in
  [0, 1].
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from edge_server.errors import ImplausibleError
from fcooper.codec import BoxesPayload, SpatialPayload, VoxelPayload, WireFrame

__all__ = [
    "BOX_SIZE_M",
    "FEATURE_MARGIN",
    "MAX_SPEED_MPS",
    "MAX_TILT_DEG",
    "MAX_XY_M",
    "MAX_Z_M",
    "POSE_SLACK_M",
    "Plausibility",
]

log = logging.getLogger(__name__)

MAX_XY_M = 1e7  # a local world frame spans a city, not the solar system
MAX_Z_M = 1e4
MAX_TILT_DEG = 45.0
MAX_SPEED_MPS = 70.0  # 252 km/h
POSE_SLACK_M = 10.0
FEATURE_MARGIN = 4.0
BOX_SIZE_M = (0.1, 30.0)  # a road user's length, width and height


class Plausibility:
    """The checks of the module docstring for one model and edge.

    bounds:     ``{"voxel": (C,), "spatial": (S,)}`` largest values per channel (the
                manifest's ``feature_bounds``), or None.
    max_boxes:  the detector's ``max_detections``.
    origin, coverage_m: the edge's area origin (world x, y) and how far from it frames may be
                (None: anywhere in the world).
    """

    def __init__(
        self,
        bounds: dict[str, Sequence[float]] | None,
        max_boxes: int,
        origin: tuple[float, float] = (0.0, 0.0),
        coverage_m: float | None = None,
    ) -> None:
        self.limits: dict[str, npt.NDArray[np.float32]] = {
            kind: FEATURE_MARGIN * np.asarray(bounds[kind], dtype=np.float32)
            for kind in ("voxel", "spatial")
            if bounds is not None and kind in bounds
        }
        self.max_boxes = max_boxes
        self.origin = origin
        self.coverage_m = coverage_m

    @classmethod
    def of_manifest(
        cls,
        manifest: dict[str, Any],
        max_boxes: int,
        origin: tuple[float, float] = (0.0, 0.0),
        coverage_m: float | None = None,
    ) -> Plausibility:
        bounds = manifest.get("feature_bounds")
        if not isinstance(bounds, dict):
            log.info(
                "the weights' manifest has no feature_bounds: feature values are not checked "
                "for plausibility (fcooper feature-bounds --weights W records them)"
            )
            bounds = None
        return cls(bounds, max_boxes, origin, coverage_m)

    def check(self, frame: WireFrame, previous: WireFrame | None) -> None:
        """:class:`ImplausibleError` naming the field for the first claim that fails;
        ``previous``: the vehicle's last stored frame (None: none)."""
        self._pose(frame, previous)
        payload = frame.payload
        if isinstance(payload, VoxelPayload | SpatialPayload):
            self._features(payload)
        elif isinstance(payload, BoxesPayload):
            self._boxes(payload)

    def _pose(self, frame: WireFrame, previous: WireFrame | None) -> None:
        x, y, z, roll, pitch, _ = frame.pose
        if max(abs(x), abs(y)) > MAX_XY_M or abs(z) > MAX_Z_M:
            raise ImplausibleError(
                f"position ({x:g}, {y:g}, {z:g}) m is outside the world "
                f"(|x|, |y| <= {MAX_XY_M:g} m, |z| <= {MAX_Z_M:g} m)",
                "pose",
            )
        if max(abs(roll), abs(pitch)) > math.radians(MAX_TILT_DEG):
            raise ImplausibleError(
                f"roll {math.degrees(roll):.0f} deg, pitch {math.degrees(pitch):.0f} deg: a "
                f"LiDAR tilted past {MAX_TILT_DEG:g} deg",
                "pose",
            )
        if self.coverage_m is not None:
            away = math.hypot(x - self.origin[0], y - self.origin[1])
            if away > self.coverage_m:
                raise ImplausibleError(
                    f"{away:.0f} m from the edge's area, which covers {self.coverage_m:g} m",
                    "pose",
                )
        if previous is not None:
            moved = math.hypot(x - previous.pose[0], y - previous.pose[1])
            dt = max(0.0, frame.t - previous.t)
            reach = MAX_SPEED_MPS * dt + POSE_SLACK_M
            if moved > reach:
                raise ImplausibleError(
                    f"{moved:.0f} m from its frame of {dt:.2f} s before: at most {reach:.0f} m "
                    f"at {MAX_SPEED_MPS:g} m/s",
                    "pose",
                )

    def _features(self, payload: VoxelPayload | SpatialPayload) -> None:
        kind = payload.kind
        limit = self.limits.get(kind)
        values = payload.features
        if len(values) and values.min() < 0:
            raise ImplausibleError("negative features (the model's are post-ReLU)", "feats")
        if limit is None or not len(values):
            return
        if isinstance(payload, SpatialPayload):
            limit = limit[payload.channels]
        over: npt.NDArray[np.bool_] = values > limit
        if over.any():
            channel, largest = int(np.argmax(over.any(axis=0))), float(values.max())
            raise ImplausibleError(
                f"{int(over.sum())} {kind} feature values past {FEATURE_MARGIN:g}x the model's "
                f"largest on held-out scenes (channel {channel}; largest sent {largest:g})",
                "feats",
            )

    def _boxes(self, payload: BoxesPayload) -> None:
        boxes, scores = payload.boxes, payload.scores
        if len(boxes) > self.max_boxes:
            raise ImplausibleError(
                f"{len(boxes)} boxes, at most {self.max_boxes} (the detector's)", "boxes"
            )
        lo, hi = BOX_SIZE_M
        sizes = boxes[:, 3:6]
        if len(boxes) and not ((sizes >= lo) & (sizes <= hi)).all():
            raise ImplausibleError(f"box sizes must lie in {lo}..{hi} m (l, w, h)", "boxes")
        if len(scores) and not ((scores >= 0) & (scores <= 1)).all():
            raise ImplausibleError("scores must lie in 0..1", "scores")
