"""Poses, rigid transforms, boxes and rotated IoU (docs/formats.md).

Conventions, defined here once for the whole project:

- A *pose* is ``(x, y, z, roll, pitch, yaw)`` in metres/radians. It gives ``T_world_lidar``, a
  4x4 float64 matrix with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` and translation ``(x, y, z)``.
- Sender to receiver: ``T_r_s = inv(T_world_r) @ T_world_s`` maps sender-frame points into the
  receiver frame (:func:`relative_transform`).
- A *box* is ``(x, y, z, l, w, h, yaw)``: the centre of the box (not its bottom), length along
  the heading, width, height, and the heading about z from the frame's x axis.

Everything is NumPy and vectorised; functions accept stacked inputs (leading ``...`` or ``N``
dimensions) and never mutate their arguments.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "bev_corners",
    "bev_iou",
    "bev_iou_paired",
    "bev_iou_pairs",
    "bev_near_pairs",
    "bev_overlap",
    "box_corners",
    "invert",
    "iou_3d",
    "matrix_to_pose",
    "perturb_pose",
    "points_in_boxes",
    "pose_to_matrix",
    "relative_transform",
    "rotation_matrix",
    "transform_boxes",
    "transform_points",
    "wrap_angle",
]

Array = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike

# Tolerances for the polygon clipping in bev_iou: a vertex on an edge counts as inside.
_EPS = 1e-9


def wrap_angle(angle: ArrayLike) -> Array:
    """Wrap angles (radians) into ``[-pi, pi)``."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def rotation_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> Array:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)``; angles in radians, any broadcastable shape ``S``.

    Returns: ``(*S, 3, 3)`` float64.
    """
    r, p, y = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((*r.shape, 3, 3), dtype=np.float64)
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def perturb_pose(
    pose: ArrayLike, sigma_m: float, sigma_rad: float, rng: np.random.Generator
) -> Array:
    """GPS/IMU error model: ``pose (6,)`` + N(0, sigma_m) on x, y, z and N(0, sigma_rad) on
    roll, pitch, yaw (one draw of 6 standard normals from ``rng``)."""
    sigma = np.repeat([sigma_m, sigma_rad], 3)
    return np.asarray(pose, dtype=np.float64) + rng.normal(0.0, 1.0, 6) * sigma


def pose_to_matrix(pose: ArrayLike) -> Array:
    """Pose ``(..., 6)`` x, y, z, roll, pitch, yaw (metres, radians) -> ``T_world_lidar``
    ``(..., 4, 4)``."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape[-1:] != (6,):
        raise ValueError(
            f"pose must have 6 values (x, y, z, roll, pitch, yaw), got shape {p.shape}"
        )
    T = np.zeros((*p.shape[:-1], 4, 4), dtype=np.float64)
    T[..., :3, :3] = rotation_matrix(p[..., 3], p[..., 4], p[..., 5])
    T[..., :3, 3] = p[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T: ArrayLike) -> Array:
    """Inverse of :func:`pose_to_matrix`: ``(..., 4, 4)`` -> ``(..., 6)``.

    Pitch is returned in ``[-pi/2, pi/2]``; at exactly +-90 deg pitch (gimbal lock) roll is set to
    0 and the whole rotation about z goes into yaw.
    """
    M = np.asarray(T, dtype=np.float64)
    R = M[..., :3, :3]
    sp = np.clip(-R[..., 2, 0], -1.0, 1.0)
    pitch = np.arcsin(sp)
    locked = np.abs(sp) > 1.0 - 1e-12
    roll = np.where(locked, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(
        locked,
        np.arctan2(-R[..., 0, 1], R[..., 1, 1]),
        np.arctan2(R[..., 1, 0], R[..., 0, 0]),
    )
    return np.concatenate([M[..., :3, 3], np.stack([roll, pitch, yaw], axis=-1)], axis=-1)


def invert(T: ArrayLike) -> Array:
    """Inverse of a rigid transform ``(..., 4, 4)``, using ``R^T`` rather than a general inverse."""
    M = np.asarray(T, dtype=np.float64)
    R_t = np.swapaxes(M[..., :3, :3], -1, -2)
    out = np.zeros_like(M)
    out[..., :3, :3] = R_t
    out[..., :3, 3] = -(R_t @ M[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def relative_transform(T_world_r: ArrayLike, T_world_s: ArrayLike) -> Array:
    """``T_r_s = inv(T_world_r) @ T_world_s``: maps sender-frame coordinates into the receiver's."""
    return invert(T_world_r) @ np.asarray(T_world_s, dtype=np.float64)


def transform_points(points: npt.NDArray[np.floating], T: ArrayLike) -> npt.NDArray[np.floating]:
    """Apply ``T (4, 4)`` to ``points (N, >=3)``; columns after xyz (intensity, ...) are kept.

    The result has the input's dtype (float32 clouds stay float32; the product is computed in
    float64).
    """
    M = np.asarray(T, dtype=np.float64)
    xyz = points[:, :3].astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    out = points.copy()
    out[:, :3] = xyz
    return out


def transform_boxes(boxes: ArrayLike, T: ArrayLike) -> Array:
    """Move ``boxes (N, 7)`` by ``T (4, 4)``: centres transformed, yaw turned by T's yaw.

    Boxes stay upright: the roll and pitch of ``T`` tilt the centre's position but not the box
    (ground vehicles on near-level ground; the same simplification as KITTI-style labels).
    Returned yaw is wrapped into ``[-pi, pi)``.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    M = np.asarray(T, dtype=np.float64)
    out = b.copy()
    out[:, :3] = b[:, :3] @ M[:3, :3].T + M[:3, 3]
    out[:, 6] = wrap_angle(b[:, 6] + np.arctan2(M[1, 0], M[0, 0]))
    return out


def bev_corners(boxes: ArrayLike) -> Array:
    """BEV corners ``(N, 4, 2)`` of ``boxes (N, 7)``, counter-clockwise from front-left.

    Order: front-left, rear-left, rear-right, front-right (front = +l/2 along the heading).
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    sx = np.array([0.5, -0.5, -0.5, 0.5])
    sy = np.array([0.5, 0.5, -0.5, -0.5])
    lx = b[:, 3:4] * sx  # (N, 4) local x
    ly = b[:, 4:5] * sy  # (N, 4) local y
    c, s = np.cos(b[:, 6:7]), np.sin(b[:, 6:7])
    return np.stack([b[:, 0:1] + c * lx - s * ly, b[:, 1:2] + s * lx + c * ly], axis=-1)


def box_corners(boxes: ArrayLike) -> Array:
    """3D corners ``(N, 8, 3)`` of ``boxes (N, 7)``: the 4 bottom corners then the 4 top ones,
    each in :func:`bev_corners` order."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    xy = bev_corners(b)  # (N, 4, 2)
    z0 = (b[:, 2] - b[:, 5] / 2)[:, None, None]
    z1 = (b[:, 2] + b[:, 5] / 2)[:, None, None]
    bottom = np.concatenate([xy, np.broadcast_to(z0, (len(b), 4, 1))], axis=-1)
    top = np.concatenate([xy, np.broadcast_to(z1, (len(b), 4, 1))], axis=-1)
    return np.concatenate([bottom, top], axis=1)


def _cross(a: Array, b: Array) -> Array:
    """z of the 2D cross product over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _inside(points: Array, poly: Array) -> Array:
    """Whether ``points (..., P, 2)`` lie inside (or on) the CCW quads ``poly (..., 4, 2)``.

    Returns ``(..., P)`` bool.
    """
    start = poly[..., None, :, :]  # (..., 1, 4, 2)
    edge = np.roll(poly, -1, axis=-2)[..., None, :, :] - start
    rel = points[..., :, None, :] - start  # (..., P, 4, 2)
    scale = np.linalg.norm(edge, axis=-1) + _EPS
    return np.all(_cross(edge, rel) / scale >= -1e-7, axis=-1)


def _intersection_area(pa: Array, pb: Array) -> Array:
    """Area of the intersection of CCW convex quads ``pa (N, 4, 2)`` and ``pb (N, 4, 2)``, pairwise.

    The intersection polygon's vertices are: corners of one quad inside the other, and the
    crossings of their edges. They are sorted by angle about their centroid and the shoelace
    formula gives the area. Invalid candidates are replaced by the first valid vertex after
    sorting, which adds zero-area slivers, so every pair is handled with fixed-size arrays.
    """
    n = pa.shape[0]
    # Edge crossings: segment i of a with segment j of b, 4 x 4 candidates.
    a0 = pa[:, :, None, :]
    ar = (np.roll(pa, -1, axis=1) - pa)[:, :, None, :]
    b0 = pb[:, None, :, :]
    bs = (np.roll(pb, -1, axis=1) - pb)[:, None, :, :]
    denom = _cross(ar, bs)  # (N, 4, 4)
    qp = b0 - a0
    safe = np.where(np.abs(denom) < _EPS, 1.0, denom)
    t = _cross(qp, bs) / safe
    u = _cross(qp, ar) / safe
    cross_ok = (
        (np.abs(denom) >= _EPS) & (t >= -1e-9) & (t <= 1 + 1e-9) & (u >= -1e-9) & (u <= 1 + 1e-9)
    )
    cross_pts = (a0 + t[..., None] * ar).reshape(n, 16, 2)

    cand = np.concatenate([pa, pb, cross_pts], axis=1)  # (N, 24, 2)
    valid = np.concatenate([_inside(pa, pb), _inside(pb, pa), cross_ok.reshape(n, 16)], axis=1)
    count = valid.sum(axis=1)
    centre = np.where(valid[..., None], cand, 0.0).sum(axis=1) / np.maximum(count, 1)[:, None]
    rel = cand - centre[:, None, :]
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=1)
    pts = np.take_along_axis(cand, order[..., None], axis=1)
    ok = np.take_along_axis(valid, order, axis=1)
    pts = np.where(ok[..., None], pts, pts[:, :1, :])
    area = 0.5 * _cross(pts, np.roll(pts, -1, axis=1)).sum(axis=1)
    return np.where(count >= 3, np.abs(area), 0.0)


def bev_near_pairs(boxes: ArrayLike) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Index pairs ``(i, j)``, ``i < j``, of ``boxes (N, 7)`` whose circumscribed BEV circles
    overlap: the only pairs that can intersect. A sweep along x (each box against those
    within its radius plus the largest one), so the work follows the pairs, not ``N^2``."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    n = len(b)
    if n < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    radius = 0.5 * np.hypot(b[:, 3], b[:, 4])
    by_x = np.argsort(b[:, 0], kind="stable")
    x = b[by_x, 0]
    # in x order, box p meets at most the boxes p + 1 .. end[p] - 1
    end = np.searchsorted(x, x + radius[by_x] + radius.max(), side="right")
    count = np.maximum(end - np.arange(n) - 1, 0)
    first = np.repeat(np.arange(n), count)
    step = np.arange(len(first)) - np.repeat(np.cumsum(count) - count, count)
    p, q = by_x[first], by_x[first + 1 + step]
    near = np.hypot(b[p, 0] - b[q, 0], b[p, 1] - b[q, 1]) < radius[p] + radius[q]
    p, q = p[near], q[near]
    return np.minimum(p, q), np.maximum(p, q)


def bev_iou_pairs(boxes: ArrayLike, i: ArrayLike, j: ArrayLike) -> Array:
    """Rotated BEV IoU ``(P,)`` of ``boxes[i]`` with ``boxes[j]`` for index pairs ``i < j``
    (:func:`bev_near_pairs`): the numbers :func:`bev_iou` ``(boxes)`` has at ``[i, j]``."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    i, j = np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
    if len(i) == 0:
        return np.zeros(0, dtype=np.float64)
    corners = bev_corners(b)
    inter = _intersection_area(corners[i], corners[j])
    area = b[:, 3] * b[:, 4]
    union = area[i] + area[j] - inter
    return np.where(union > 0, inter / np.maximum(union, _EPS), 0.0)


def _pairwise_bev_intersection(a: Array, b: Array | None = None) -> Array:
    """BEV intersection areas ``(N, M)`` of boxes ``a (N, 7)`` and ``b (M, 7)``; ``b`` None:
    ``(N, N)`` of ``a`` with itself, each pair clipped once (the matrix is symmetric, and a
    box's intersection with itself is its area)."""
    own = b is None
    b = a if b is None else b
    n, m = len(a), len(b)
    if n == 0 or m == 0:
        return np.zeros((n, m), dtype=np.float64)
    inter = np.zeros((n, m), dtype=np.float64)
    # Only pairs whose circumscribed circles overlap can intersect; skip the rest (most pairs
    # in a scene), which keeps memory and time proportional to real overlaps.
    if own:
        ia, ib = bev_near_pairs(a)
    else:
        radius_a = 0.5 * np.hypot(a[:, 3], a[:, 4])
        radius_b = 0.5 * np.hypot(b[:, 3], b[:, 4])
        dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
        ia, ib = np.nonzero(dist < radius_a[:, None] + radius_b[None, :])
    if len(ia):
        ca = bev_corners(a)
        inter[ia, ib] = _intersection_area(ca[ia], (ca if own else bev_corners(b))[ib])
    if own:
        inter[ib, ia] = inter[ia, ib]
        inter[np.diag_indices(n)] = a[:, 3] * a[:, 4]
    return inter


def bev_iou(boxes_a: ArrayLike, boxes_b: ArrayLike | None = None) -> Array:
    """Rotated bird's-eye-view IoU ``(N, M)`` of ``boxes_a (N, 7)`` and ``boxes_b (M, 7)``;
    without ``boxes_b``, ``(N, N)`` of ``boxes_a`` with one another (half the work of
    passing them twice: each pair is clipped once, the diagonal is 1 for a box of area).

    Both box sets must be in the same frame; z and h are ignored.
    """
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = a if boxes_b is None else np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    inter = _pairwise_bev_intersection(a, None if boxes_b is None else b)
    union = (a[:, 3] * a[:, 4])[:, None] + (b[:, 3] * b[:, 4])[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, _EPS), 0.0)


def bev_overlap(boxes_a: ArrayLike, boxes_b: ArrayLike) -> Array:
    """Share ``(N, M)`` of each of ``boxes_a (N, 7)``'s BEV area that ``boxes_b (M, 7)``
    covers, in [0, 1] (0 for a box of no area); same frame, z and h ignored."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    area = (a[:, 3] * a[:, 4])[:, None]
    inter = _pairwise_bev_intersection(a, b)
    return np.where(area > 0, inter / np.maximum(area, _EPS), 0.0)


def bev_iou_paired(boxes_a: ArrayLike, boxes_b: ArrayLike) -> Array:
    """Rotated BEV IoU ``(N,)`` of each box ``boxes_a[i]`` with ``boxes_b[i]`` (both ``(N, 7)``);
    the diagonal of :func:`bev_iou` without computing the rest."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    if len(a) == 0:
        return np.zeros(0, dtype=np.float64)
    inter = _intersection_area(bev_corners(a), bev_corners(b))
    union = a[:, 3] * a[:, 4] + b[:, 3] * b[:, 4] - inter
    return np.where(union > 0, inter / np.maximum(union, _EPS), 0.0)


def iou_3d(boxes_a: ArrayLike, boxes_b: ArrayLike) -> Array:
    """3D IoU ``(N, M)`` of upright ``boxes_a (N, 7)`` and ``boxes_b (M, 7)`` (same frame)."""
    a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 7)
    inter_bev = _pairwise_bev_intersection(a, b)
    top = np.minimum((a[:, 2] + a[:, 5] / 2)[:, None], (b[:, 2] + b[:, 5] / 2)[None, :])
    bottom = np.maximum((a[:, 2] - a[:, 5] / 2)[:, None], (b[:, 2] - b[:, 5] / 2)[None, :])
    inter = inter_bev * np.clip(top - bottom, 0.0, None)
    vol_a = a[:, 3] * a[:, 4] * a[:, 5]
    vol_b = b[:, 3] * b[:, 4] * b[:, 5]
    union = vol_a[:, None] + vol_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, _EPS), 0.0)


def points_in_boxes(points: ArrayLike, boxes: ArrayLike) -> npt.NDArray[np.bool_]:
    """Which points lie in which boxes: ``(M, N)`` bool for ``points (N, >=3)``, ``boxes (M, 7)``.

    Points on a face count as inside. Both in the same frame.
    """
    p = np.asarray(points, dtype=np.float64)[:, :3]
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    d = p[None, :, :] - b[:, None, :3]  # (M, N, 3)
    c, s = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    local_x = c * d[..., 0] + s * d[..., 1]
    local_y = -s * d[..., 0] + c * d[..., 1]
    return (
        (np.abs(local_x) <= b[:, 3:4] / 2)
        & (np.abs(local_y) <= b[:, 4:5] / 2)
        & (np.abs(d[..., 2]) <= b[:, 5:6] / 2)
    )
