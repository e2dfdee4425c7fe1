"""The labelled view of a dataset: where its ground truth is complete (KITTI, DAIR-V2X).

KITTI labels objects only inside the front camera's image, and DAIR-V2X's vehicle side only
inside its camera's view, so a detection elsewhere is not known to be false. A
:class:`CameraView` says which world-frame points that camera sees, and which image regions
(KITTI's ``DontCare`` boxes) hold objects nobody labelled. Evaluation
(:mod:`fcooper.lab.evaluate`) judges a detection that matches no car only where the view sees
its centre and where its image box lies less than half inside a ``DontCare`` box — the rule of
KITTI's own devkit (a detection overlapping a DontCare region by more than half of its own
2D area is ignored).

Frames: ``T_cam_world`` takes world-frame points (docs/formats.md) to the camera frame (x right,
y down, z forward, metres: KITTI's rectified camera); ``P`` (3 x 4) takes camera-frame points
to pixels (u right, v down).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fcooper.geometry import box_corners

__all__ = ["DONT_CARE_COVER", "CameraView"]

Array = npt.NDArray[np.float64]

#: Share of a detection's image box inside one DontCare box from which it is ignored (KITTI
#: devkit: ``boxoverlap(det, dontcare, -1) > 0.5``, the intersection over the detection's area).
DONT_CARE_COVER = 0.5


def _empty_boxes() -> Array:
    return np.zeros((0, 4))


@dataclass(frozen=True)
class CameraView:
    """One camera's image as the region where a capture's labels are complete.

    T_cam_world: (4, 4) float64 world frame -> camera frame (x right, y down, z forward).
    P:           (3, 4) float64 camera frame -> homogeneous pixels.
    width, height: image size in pixels.
    dont_care:   (K, 4) float64 ``x1, y1, x2, y2`` pixel boxes with unlabelled objects.
    """

    T_cam_world: Array
    P: Array
    width: float
    height: float
    dont_care: Array = field(default_factory=_empty_boxes)

    def project(self, points: npt.ArrayLike) -> tuple[Array, Array]:
        """Pixels ``(N, 2)`` (u, v) and depth ``(N,)`` (metres along the optical axis) of world
        points ``(N, >=3)``; pixels of points behind the camera are meaningless (depth <= 0)."""
        p = np.asarray(points, dtype=np.float64)
        p = p.reshape(-1, p.shape[-1])[:, :3]
        cam = p @ self.T_cam_world[:3, :3].T + self.T_cam_world[:3, 3]
        pix = cam @ self.P[:, :3].T + self.P[:, 3]
        depth = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = pix[:, :2] / np.where(np.abs(pix[:, 2:3]) > 1e-9, pix[:, 2:3], np.nan)
        return uv, depth

    def sees(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """``(N,)`` whether each world point ``(N, >=3)`` lies in front of the camera and
        projects inside the image."""
        uv, depth = self.project(points)
        with np.errstate(invalid="ignore"):
            return (
                (depth > 0)
                & (uv[:, 0] >= 0)
                & (uv[:, 0] < self.width)
                & (uv[:, 1] >= 0)
                & (uv[:, 1] < self.height)
            )

    def image_boxes(self, boxes: npt.ArrayLike) -> Array:
        """``(N, 4)`` x1, y1, x2, y2: the image rectangle of each world box ``(N, 7)``, clipped
        to the image (the hull of its 8 projected corners; corners behind the camera are left
        out, a box entirely behind it gets an empty rectangle)."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
        if not len(b):
            return np.zeros((0, 4))
        corners = box_corners(b)  # (N, 8, 3)
        uv, depth = self.project(corners.reshape(-1, 3))
        uv = uv.reshape(-1, 8, 2)
        front = (depth > 0.1).reshape(-1, 8)
        u = np.where(front, uv[..., 0], np.nan)
        v = np.where(front, uv[..., 1], np.nan)
        out = np.zeros((len(b), 4))
        has = front.any(axis=1)
        with np.errstate(invalid="ignore"):
            out[has] = np.stack(
                [
                    np.nanmin(u[has], axis=1),
                    np.nanmin(v[has], axis=1),
                    np.nanmax(u[has], axis=1),
                    np.nanmax(v[has], axis=1),
                ],
                axis=1,
            )
        out[:, [0, 2]] = np.clip(out[:, [0, 2]], 0.0, self.width)
        out[:, [1, 3]] = np.clip(out[:, [1, 3]], 0.0, self.height)
        return out

    def in_dont_care(self, boxes: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """``(N,)`` whether each world box ``(N, 7)`` lies, in the image, at least
        :data:`DONT_CARE_COVER` of its own area inside one DontCare box."""
        rects = self.image_boxes(boxes)
        if not len(rects) or not len(self.dont_care):
            return np.zeros(len(rects), dtype=bool)
        dc = self.dont_care
        iw = np.minimum(rects[:, None, 2], dc[None, :, 2]) - np.maximum(
            rects[:, None, 0], dc[None, :, 0]
        )
        ih = np.minimum(rects[:, None, 3], dc[None, :, 3]) - np.maximum(
            rects[:, None, 1], dc[None, :, 1]
        )
        inter = np.clip(iw, 0.0, None) * np.clip(ih, 0.0, None)  # (N, K)
        area = (rects[:, 2] - rects[:, 0]) * (rects[:, 3] - rects[:, 1])
        cover = inter.max(axis=1) / np.maximum(area, 1e-9)
        return (area > 0) & (cover >= DONT_CARE_COVER)

    def excludes(self, boxes: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """``(N,)`` the world boxes ``(N, 7)`` evaluation cannot judge: centre outside the
        view, or in a DontCare region (module docstring)."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
        return ~self.sees(b[:, :3]) | self.in_dont_care(b)
