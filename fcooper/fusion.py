"""Feature fusion of the paper §3.1-3.2 and its baselines, as pure tensor functions (README.md).

- :func:`vff` — voxel feature fusion: sender voxels moved into the receiver grid by ``T_r_s``;
  a centre within ``tol`` of a voxel boundary touches the neighbour across it, per axis, which
  gives the paper's cases (a) 1, (b) 2, (c) 4 and (d) 8 connected receiver voxels; maxout.
- :func:`sff` — spatial feature fusion: the sender's BEV map resampled into the receiver's grid
  by the 2D rigid part of ``T_r_s`` (nearest cell, so empty stays empty); maxout on overlap;
  optional channel selection (channels not sent keep the receiver's values).
- :func:`raw_points` — Cooper's raw fusion: sender points moved into the receiver frame.
- :func:`late_boxes` — late fusion: every vehicle's boxes in the receiver frame, then NMS and
  box voting.

Features are post-ReLU (>= 0), so a missing feature is 0 and maxout needs no mask. Everything is
vectorised: sort/unique and scatter-reduce, never a Python loop over voxels or cells.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from fcooper.geometry import transform_boxes, transform_points
from fcooper.model.detector import Detections, VoxelFeatures
from fcooper.model.nms import nms_vote
from fcooper.voxel import VoxelGrid

__all__ = [
    "FusedVoxels",
    "late_boxes",
    "maxout",
    "raw_points",
    "sff",
    "vff",
    "vff_connections",
]

Matrix = npt.NDArray[np.float64]

# Per-axis choice of "the voxel the centre falls in" (0) or "its neighbour across the nearer
# boundary" (1): all 8 combinations for x, y, z.
_CORNERS = torch.tensor([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=torch.long)


@dataclass(frozen=True)
class FusedVoxels:
    """VFF result: the union voxel table and what was lost on the way.

    dropped: sender voxels whose every connected voxel lies outside the receiver grid.
    """

    table: VoxelFeatures
    dropped: int


def vff_connections(
    coords: torch.Tensor,
    T_r_s: Matrix,
    grid: VoxelGrid,
    tol: float,
    sender_grid: VoxelGrid | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Receiver voxels connected to each sender voxel (paper §3.1, Fig. 5 cases a-d).

    coords: (V, 3) int64 sender voxel coordinates in ``sender_grid`` (default ``grid``; sender
            LiDAR frame).
    T_r_s:  (4, 4) sender -> receiver transform.
    grid:   the receiver's grid (an area tile's may be larger, with the same voxel size).
    tol:    metres; a centre closer than this to a boundary also touches the voxel beyond it.
    Returns ``(source, target)``: (E,) indices into ``coords`` and (E, 3) receiver coordinates,
    E = sum over voxels of 1, 2, 4 or 8; targets outside the grid are already removed.
    """
    device = coords.device
    size = torch.tensor(grid.voxel_size, dtype=torch.float64, device=device)
    lo = torch.tensor(grid.range_min, dtype=torch.float64, device=device)
    dims = torch.tensor(grid.grid_size, dtype=torch.long, device=device)
    T = torch.as_tensor(T_r_s, dtype=torch.float64, device=device)
    src = sender_grid or grid
    src_lo = torch.tensor(src.range_min, dtype=torch.float64, device=device)
    src_size = torch.tensor(src.voxel_size, dtype=torch.float64, device=device)
    centres = src_lo + (coords.double() + 0.5) * src_size  # (V, 3) sender frame
    moved = centres @ T[:3, :3].T + T[:3, 3]  # (V, 3) receiver frame
    u = (moved - lo) / size  # continuous voxel coordinate
    base = torch.floor(u).long()
    if tol <= 0:  # case (a) only: the voxel the centre falls in
        inside = ((base >= 0) & (base < dims)).all(dim=1)
        return torch.nonzero(inside)[:, 0], base[inside]
    frac = u - base
    t = torch.as_tensor(tol, dtype=torch.float64, device=device) / size  # tol in voxel units
    step = torch.where(frac < t, -1, torch.where(frac > 1 - t, 1, 0))  # (V, 3) in {-1, 0, 1}
    # Corner k of _CORNERS moves along the axes of its bits (x = 4, y = 2, z = 1); a voxel
    # reaches the corners that move only along axes it steps on: 1, 2, 4 or 8 of them.
    moves = (step != 0).long()
    axes = moves[:, 0] << 2 | moves[:, 1] << 1 | moves[:, 2]  # (V,)
    k = torch.arange(8, device=device)
    source, corner = ((k[None] & ~axes[:, None]) == 0).nonzero(as_tuple=True)  # (E,), (E,)
    target = base[source] + _CORNERS.to(device)[corner] * step[source]  # (E, 3)
    inside = ((target >= 0) & (target < dims)).all(dim=1)
    return source[inside], target[inside]


def vff(
    receiver: VoxelFeatures,
    senders: Sequence[tuple[VoxelFeatures, Matrix]],
    grid: VoxelGrid,
    tol: float,
    sender_grid: VoxelGrid | None = None,
) -> FusedVoxels:
    """Voxel feature fusion: maxout of the receiver's and every sender's voxel features.

    receiver: the receiver's table (its own grid). senders: ``(table, T_r_s)`` pairs, any number
    (0..K), in any order (maxout is commutative), their coordinates in ``sender_grid`` (default
    ``grid``). Returns the union table in the receiver grid.
    """
    parts = [(receiver.keys, receiver.features)]
    dropped = 0
    for table, T_r_s in senders:
        source, target = vff_connections(table.coords, T_r_s, grid, tol, sender_grid)
        dropped += len(table) - int(torch.unique(source).numel())
        parts.append((grid.keys(target), table.features[source]))
    if len(parts) == 1:
        return FusedVoxels(receiver, 0)
    return FusedVoxels(maxout(parts, grid), dropped)


def maxout(parts: Sequence[tuple[torch.Tensor, torch.Tensor]], grid: VoxelGrid) -> VoxelFeatures:
    """Element-wise max of voxel features that share a key: ``parts`` are ``(keys (V_k,),
    features (V_k, C))`` of ``grid`` (a key may repeat, within a part and across parts) ->
    one table of the union of keys, increasing (paper §3.1's maxout)."""
    keys = torch.cat([k for k, _ in parts])
    unique, inverse = torch.unique(keys, sorted=True, return_inverse=True)
    channels = parts[0][1].shape[1]
    fused = parts[0][1].new_zeros((len(unique), channels))
    if torch.is_grad_enabled() and any(f.requires_grad for _, f in parts):
        # Training: one out-of-place reduction (in place, autograd could not go back through).
        feats = torch.cat([f for _, f in parts])
        index = inverse[:, None].expand_as(feats)
        fused = fused.scatter_reduce(0, index, feats, reduce="amax", include_self=True)
        return VoxelFeatures(grid.coords(unique), unique, fused)
    start = 0
    for k, f in parts:  # one part at a time: no copy of every feature into one tensor
        index = inverse[start : start + len(k), None].expand(-1, channels)
        fused.scatter_reduce_(0, index, f, reduce="amax", include_self=True)
        start += len(k)
    return VoxelFeatures(grid.coords(unique), unique, fused)


def _bev_warp_indices(
    T_r_s: Matrix, grid: VoxelGrid, device: torch.device, sender_grid: VoxelGrid
) -> tuple[torch.Tensor, torch.Tensor]:
    """For every receiver BEV cell of ``grid``, the ``sender_grid`` cell its centre falls in.

    Returns ``(cells, source)``: receiver linear cell indices ``iy * nx + ix`` that have a
    sender cell, and the matching sender linear cell indices ``jy * nx_s + jx``. Uses the
    inverse transform, so the warped map has no holes where a rotation would leave
    forward-mapped cells apart.
    """
    nx, ny, _ = grid.grid_size
    vx, vy = grid.voxel_size[0], grid.voxel_size[1]
    x0, y0 = grid.range_min[0], grid.range_min[1]
    snx, sny, _ = sender_grid.grid_size
    svx, svy = sender_grid.voxel_size[0], sender_grid.voxel_size[1]
    sx0, sy0 = sender_grid.range_min[0], sender_grid.range_min[1]
    # 2D rigid part of T_s_r = inv(T_r_s): yaw and x, y (ground vehicles on level ground).
    yaw = math.atan2(T_r_s[1, 0], T_r_s[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    tx, ty = float(T_r_s[0, 3]), float(T_r_s[1, 3])
    iy, ix = torch.meshgrid(
        torch.arange(ny, device=device), torch.arange(nx, device=device), indexing="ij"
    )
    px = x0 + (ix.double() + 0.5) * vx - tx  # receiver cell centres, relative to the sender
    py = y0 + (iy.double() + 0.5) * vy - ty
    sx = c * px + s * py  # rotate by -yaw: receiver frame -> sender frame
    sy = -s * px + c * py
    jx = torch.floor((sx - sx0) / svx).long()
    jy = torch.floor((sy - sy0) / svy).long()
    ok = (jx >= 0) & (jx < snx) & (jy >= 0) & (jy < sny)
    cells = (iy * nx + ix)[ok]
    return cells, (jy * snx + jx)[ok]


def sff(
    receiver: torch.Tensor,
    senders: Sequence[tuple[torch.Tensor, Matrix]],
    grid: VoxelGrid,
    channels: torch.Tensor | None = None,
    sender_grid: VoxelGrid | None = None,
) -> torch.Tensor:
    """Spatial feature fusion of BEV maps ``(S, H, W)`` (H = ny, W = nx of ``grid``).

    senders: ``(map, T_r_s)`` pairs on ``sender_grid`` (default ``grid``: ``(S, H, W)``); a map
    holds all S channels, or only ``channels`` (then it is ``(len(channels), Hs, Ws)``: the
    channels sent, in that order). Channels a sender did not send keep the receiver's values.
    Returns the fused ``(S, H, W)`` map; inputs are unchanged.
    """
    S, H, W = receiver.shape
    src = sender_grid or grid
    Ws, Hs, _ = src.grid_size
    fused = receiver.reshape(S, H * W).clone()
    sent = (
        torch.arange(S, device=receiver.device)
        if channels is None
        else channels.to(receiver.device)
    )
    part = fused[sent]  # (len(sent), H*W) copy of the channels senders may raise
    for sender_map, T_r_s in senders:
        if sender_map.shape != (len(sent), Hs, Ws):
            raise ValueError(
                f"sender map {tuple(sender_map.shape)} does not match {len(sent)} channels "
                f"on the sender grid {Hs} x {Ws}"
            )
        flat = sender_map.reshape(len(sent), Hs * Ws)
        cells, source = _bev_warp_indices(T_r_s, grid, receiver.device, src)
        # Keep the map sparse: only the sender's occupied cells can raise a maximum.
        occupied = (flat.amax(dim=0) > 0)[source]
        cells, source = cells[occupied], source[occupied]
        part[:, cells] = torch.maximum(part[:, cells], flat[:, source])
    fused[sent] = part
    return fused.reshape(S, H, W)


def raw_points(
    receiver: npt.NDArray[np.float32], senders: Sequence[tuple[npt.NDArray[np.float32], Matrix]]
) -> npt.NDArray[np.float32]:
    """Cooper: ``(N, 4)`` receiver points plus every sender's ``(N_k, 4)`` moved by ``T_r_s``."""
    return np.concatenate([receiver, *(transform_points(p, T) for p, T in senders)], axis=0)


def late_boxes(
    receiver: Detections,
    senders: Sequence[tuple[Detections, Matrix]],
    grid: VoxelGrid,
    iou_threshold: float,
    vote_iou: float = 0.0,
) -> Detections:
    """Late fusion: every vehicle's boxes in the receiver frame, those centred inside the
    receiver's BEV range (``grid``, where every other mode's boxes lie by construction) merged
    by rotated NMS, then (if ``vote_iou``) each kept box voted with the others' boxes of that car
    (:func:`nms_vote`)."""
    boxes = [receiver.boxes]
    scores = [receiver.scores]
    for dets, T_r_s in senders:
        moved = torch.from_numpy(transform_boxes(dets.boxes.detach().cpu().double().numpy(), T_r_s))
        inside = grid.in_bev_range(moved)
        boxes.append(moved[inside].to(receiver.boxes))
        scores.append(dets.scores[inside.to(dets.scores.device)].to(receiver.scores))
    all_boxes, all_scores = torch.cat(boxes), torch.cat(scores)
    return Detections(*nms_vote(all_boxes, all_scores, iou_threshold, vote_iou))
