"""A connected vehicle's own footprint: no detection of itself from its own points.

A vehicle's LiDAR cloud is cropped of the car that carries it (real pipelines do it, and so does
our simulator), which leaves a car-sized hole around the sensor bordered by the nearest ground
returns. A detector sees "car" in that hole: on real KITTI frames the shipped weights put a box
within about 1.5 m of the sensor in 11 of 14 frames, at scores up to 1.0. It is no false car for
the vehicle's own evaluation (its own car is an ignore box, docs/evaluation.md), but it is
nonsense in an answer: the vehicle is told that a car sits where it is.

Geometry settles it without learning: no other car can overlap the receiver's own body, so a
detection whose bird's-eye footprint lies largely inside the receiver's is the receiver itself.
:class:`Footprint` is that body in the sensor's (LiDAR) frame, x forward, y left, metres; the
edge drops such detections from every receiver's answer (:class:`fcooper.edge.FusionSettings`
``own_footprint``). A roadside unit carries no car: ``own_footprint=None``.

The default, :data:`DEFAULT_FOOTPRINT`, is a 5.0 x 2.0 m car centred under the sensor: a roof
LiDAR sits near the middle of the car (our simulator puts it above the box centre; KITTI's is
within about a metre of it), and a box is the vehicle's own when at least :data:`OWN_SHARE` of
its area lies in the footprint. A real neighbour's box can reach into the footprint only by its
localisation error (a car parked 0.3 m beside the receiver is 0 % inside it), so the rule costs
no true detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from fcooper.errors import ConfigError
from fcooper.geometry import bev_overlap
from fcooper.model import Detections

__all__ = ["DEFAULT_FOOTPRINT", "OWN_SHARE", "Footprint", "drop_own", "on_footprint"]

#: Share of a detection's BEV area inside the footprint that makes it the vehicle itself.
OWN_SHARE = 0.15


@dataclass(frozen=True)
class Footprint:
    """A vehicle's body in its LiDAR frame (BEV): ``length`` along x, ``width`` along y, its
    centre ``ahead`` metres in front of the sensor (negative: behind). Metres."""

    length: float = 5.0
    width: float = 2.0
    ahead: float = 0.0

    def __post_init__(self) -> None:
        values = (self.length, self.width, self.ahead)
        if not all(np.isfinite(values)) or self.length <= 0 or self.width <= 0:
            raise ConfigError(f"a footprint needs a finite length and width > 0, got {self}")

    def box(self) -> npt.NDArray[np.float64]:
        """``(7,)`` the footprint as a box of the LiDAR frame (z and height unused)."""
        return np.array([self.ahead, 0.0, 0.0, self.length, self.width, 1.0, 0.0])


DEFAULT_FOOTPRINT = Footprint()


def on_footprint(boxes: npt.ArrayLike, footprint: Footprint) -> npt.NDArray[np.bool_]:
    """``(N,)`` which of ``boxes (N, 7)`` (LiDAR frame) are the vehicle itself: at least
    :data:`OWN_SHARE` of their BEV area inside ``footprint``."""
    share = bev_overlap(boxes, footprint.box()[None])
    return share[:, 0] >= OWN_SHARE


def drop_own(detections: Detections, footprint: Footprint | None) -> Detections:
    """``detections`` without the boxes :func:`on_footprint` calls the vehicle's own (all of
    them with ``footprint=None``, a roadside unit)."""
    if footprint is None or len(detections) == 0:
        return detections
    own = on_footprint(detections.boxes.detach().cpu().double().numpy(), footprint)
    if not own.any():
        return detections
    keep = torch.from_numpy(~own).to(detections.scores.device)
    return Detections(detections.boxes[keep], detections.scores[keep])
