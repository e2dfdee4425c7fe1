"""What the area pass reads of each upload: its elements' positions, the subset in a tile,
where moved features truly lie against their cells, and who has features under a box
(:mod:`fcooper.area`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import torch

from fcooper.area._tiles import Matrix
from fcooper.codec import BoxesPayload, PointsPayload, SpatialPayload, VoxelPayload, WireFrame
from fcooper.edge import (
    fusion_input,
)
from fcooper.fusion import maxout
from fcooper.geometry import bev_iou, invert, transform_boxes, transform_points
from fcooper.model import Detector, VoxelFeatures
from fcooper.voxel import VoxelGrid

# A box sampled on this many points along x across its footprint for ``seen_by``.
_SEEN_SAMPLES = (5, 3)


def _positions(frame: WireFrame, detector: Detector) -> npt.NDArray[np.float64]:
    """The upload's elements, ``(E, 3)`` metres in its LiDAR frame: voxel or cell centres,
    points, or box centres."""
    grid = detector.config.grid
    payload = frame.payload
    lo, size = np.array(grid.range_min), np.array(grid.voxel_size)
    if isinstance(payload, VoxelPayload):
        return lo + (payload.coords.astype(np.float64) + 0.5) * size
    if isinstance(payload, SpatialPayload):
        xy = lo[:2] + (payload.cells.astype(np.float64) + 0.5) * size[:2]
        return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
    if isinstance(payload, PointsPayload):
        return payload.points[:, :3].astype(np.float64)
    return payload.boxes[:, :3].astype(np.float64)


def _subset(frame: WireFrame, index: npt.NDArray[np.int64]) -> object:
    """The fusion input (:func:`fcooper.edge.fusion_input`) of the upload's elements ``index``."""
    payload = frame.payload
    if isinstance(payload, VoxelPayload):
        table = payload.to_features()
        rows = torch.from_numpy(index)
        return VoxelFeatures(table.coords[rows], table.keys[rows], table.features[rows])
    if isinstance(payload, PointsPayload):
        return payload.points[index]
    return fusion_input(payload)  # a BEV map is warped cell by cell: the tile picks its cells


def _placed_voxels(
    members: Sequence[tuple[VoxelFeatures, npt.NDArray[np.float64], npt.NDArray[np.int64]]],
    grid: VoxelGrid,
) -> VoxelFeatures:
    """VFF with ``tol = 0`` of every member's voxels ``index`` in the tile's ``grid``, in one
    step: ``(table, xyz (E, 3) tile frame, index (E,))`` per upload, the centres those of
    ``table``'s rows ``index`` moved into the tile. Each voxel lands in the one cell its centre
    falls in (voxels outside the grid are left out); maxout where several land in one."""
    lo = np.array(grid.range_min)
    size = np.array(grid.voxel_size)
    dims = np.array(grid.grid_size)
    parts = []
    for table, xyz, index in members:
        cells = np.floor((xyz - lo) / size).astype(np.int64)
        inside = ((cells >= 0) & (cells < dims)).all(axis=1)
        rows = index[inside]
        whole = len(rows) == len(table)  # the usual crop: every voxel, no copy of features
        features = table.features if whole else table.features[torch.from_numpy(rows)]
        parts.append((grid.keys(torch.from_numpy(cells[inside])), features))
    if not parts:
        return VoxelFeatures(torch.zeros((0, 3)).long(), torch.zeros(0).long(), torch.zeros(0, 0))
    return maxout(parts, grid)


def _offsets(xy: npt.NDArray[np.float64], grid: VoxelGrid) -> torch.Tensor:
    """Where the moved features truly lie against the cells they were put in: ``(3, ny, nx)``
    the summed x, y offsets (m, tile frame) and the count per cell of ``grid``, over every
    moved element's ``xy (E, 2)`` (tile frame). A voxel or cell lands in the cell its moved
    centre falls in, up to half a cell from where it was seen."""
    nx, ny, _ = grid.grid_size
    lo = np.array(grid.range_min[:2])
    size = np.array(grid.voxel_size[:2])
    cells = np.floor((xy - lo) / size).astype(np.int64)
    ok = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
    delta = xy[ok] - (lo + (cells[ok] + 0.5) * size)
    flat = cells[ok, 1] * nx + cells[ok, 0]
    sums = np.stack(
        [np.bincount(flat, w, minlength=ny * nx) for w in (delta[:, 0], delta[:, 1], None)]
    )
    return torch.from_numpy(sums.reshape(3, ny, nx))


def _shifted(boxes: Matrix, offsets: torch.Tensor, grid: VoxelGrid) -> Matrix:
    """``boxes (M, 7)`` (tile frame) moved by the mean offset of the features under each
    footprint (:func:`_offsets`): the detector placed them on features that sit, on average,
    that far from where they were seen."""
    if not len(boxes):
        return boxes
    nx, ny, _ = grid.grid_size
    samples = _footprint_samples(boxes)  # (M, P, 2)
    cells = _cells(samples.reshape(-1, 2), grid)
    ok = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
    flat = offsets.numpy().reshape(3, -1)
    picked = np.zeros((3, len(cells)))
    picked[:, ok] = flat[:, cells[ok, 1] * nx + cells[ok, 0]]
    picked = picked.reshape(3, *samples.shape[:2]).sum(axis=2)  # (3, M)
    moved = boxes.copy()
    moved[:, :2] += (picked[:2] / np.maximum(picked[2], 1.0)).T
    return moved


def _empty_input(detector: Detector, kind: str) -> object:
    """A tile's own contribution: nothing (features are >= 0, so 0 is "missing")."""
    cfg = detector.config
    nx, ny, _ = cfg.grid.grid_size
    if kind == "voxel":
        none = torch.zeros((0, 3), dtype=torch.long)
        return VoxelFeatures(none, none[:, 0], torch.zeros((0, cfg.voxel_channels)))
    if kind == "spatial":
        return torch.zeros((cfg.spatial_channels, ny, nx))
    return np.zeros((0, 4), dtype=np.float32)


def _occupancy(frame: WireFrame, detector: Detector) -> npt.NDArray[np.bool_] | None:
    """The upload's occupied BEV cells ``(ny, nx)`` in its own grid; None for boxes."""
    grid = detector.config.grid
    nx, ny, _ = grid.grid_size
    payload = frame.payload
    mask = np.zeros((ny, nx), dtype=bool)
    if isinstance(payload, VoxelPayload):
        mask[payload.coords[:, 1], payload.coords[:, 0]] = True
    elif isinstance(payload, SpatialPayload):
        mask[payload.cells[:, 1], payload.cells[:, 0]] = True
    elif isinstance(payload, PointsPayload):
        cells = _cells(payload.points[:, :2].astype(np.float64), grid)
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
        mask[cells[ok, 1], cells[ok, 0]] = True
    else:
        return None
    return mask


def _cells(xy: npt.NDArray[np.floating], grid: VoxelGrid) -> npt.NDArray[np.int64]:
    lo = np.array(grid.range_min[:2])
    return np.floor((xy - lo) / np.array(grid.voxel_size[:2])).astype(np.int64)


def _footprint_samples(boxes: Matrix) -> npt.NDArray[np.float64]:
    """``(M, P, 2)`` points spread over each box's BEV footprint (world frame)."""
    na, nc = _SEEN_SAMPLES
    u = (np.arange(na) + 0.5) / na - 0.5
    v = (np.arange(nc) + 0.5) / nc - 0.5
    uu, vv = (a.ravel() for a in np.meshgrid(u, v, indexing="ij"))
    c, s = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])
    along, across = uu[None] * boxes[:, 3:4], vv[None] * boxes[:, 4:5]
    x = boxes[:, 0:1] + along * c - across * s
    y = boxes[:, 1:2] + along * s + across * c
    return np.stack([x, y], axis=-1)


def _seen_by(
    boxes: Matrix,
    frames: Sequence[WireFrame],
    poses: Sequence[Matrix],
    detector: Detector,
) -> list[tuple[str, ...]]:
    """Per world box, the uploads with an occupied cell under its footprint (late fusion:
    whose own boxes overlap it)."""
    seen: list[list[str]] = [[] for _ in range(len(boxes))]
    if not len(boxes):
        return []
    samples = _footprint_samples(boxes)  # (M, P, 2)
    grid = detector.config.grid
    nx, ny, _ = grid.grid_size
    # An upload's grid reaches this far from its sensor; a box farther than that plus its own
    # half diagonal has no sample in it (on a long road most boxes, for most uploads).
    reach = math.hypot(*(max(abs(grid.range_min[a]), abs(grid.range_max[a])) for a in range(2)))
    radius = 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])
    for frame, T_world_s in zip(frames, poses, strict=True):
        mask = _occupancy(frame, detector)
        if mask is None:
            assert isinstance(frame.payload, BoxesPayload)
            theirs = transform_boxes(frame.payload.boxes.astype(np.float64), T_world_s)
            hit = (
                (bev_iou(boxes, theirs) > 0).any(axis=1)
                if len(theirs)
                else np.zeros(len(boxes), bool)
            )
            near = np.arange(len(boxes))
        else:
            near = np.flatnonzero(np.hypot(*(boxes[:, :2] - T_world_s[:2, 3]).T) <= reach + radius)
            flat = samples[near].reshape(-1, 2)
            flat = np.concatenate([flat, np.zeros((len(flat), 1))], 1)
            cells = _cells(transform_points(flat, invert(T_world_s))[:, :2], grid)
            ok = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
            occupied = np.zeros(len(cells), dtype=bool)
            occupied[ok] = mask[cells[ok, 1], cells[ok, 0]]
            hit = occupied.reshape(len(near), samples.shape[1]).any(axis=1)
        for m in near[hit]:
            seen[m].append(frame.vehicle_id)
    return [tuple(s) for s in seen]
