"""Area fusion: one detector pass per capture slot over the area the vehicles cover.

Per-receiver fusion (:func:`fcooper.edge.fuse_and_detect`) runs the middle layers, the RPN,
NMS and the refiner once per vehicle, each in its own frame: three cars 20 m apart fuse almost
the same features three times. An edge perceives its *area* instead (docs/edge.md, "Area
fusion"). A capture slot, from its uploads to each vehicle's answer:

1. **Tiles.** The area frame is fixed in the world (:class:`Area`: origin, heading, extent;
   an RSU aligns it with its main road). A lattice of tiles fixed in that frame covers it:
   tile ``(i, j)`` has the *core* ``[i - 1/2, i + 1/2) x core_x`` (likewise y) around its
   centre and a grid of ``core + 2 margin`` cells, on the detector's voxel size. The margin
   is at least the RPN's receptive field (:func:`receptive_radius`), so every box whose
   centre lies in a core is computed from the same features as in one grid over the whole
   area. Core sizes are multiples of the RPN's total stride: every tile's cells and anchors
   are a window of one lattice, stable from slot to slot.
2. **Placement.** Every upload's elements (voxels, BEV cells, points) are moved once into the
   area frame and assigned to each tile whose grid they fall in (:func:`_tile_members`); a
   tile with no element is never run.
3. **Fusion, per tile.** The tile is a receiver with nothing of its own: each upload's
   elements in it are fused in by the paper's maxout (VFF, SFF) or concatenated (raw),
   then middle layers, RPN, NMS/voting and refiner run once (:func:`fcooper.edge.fuse`,
   :func:`fcooper.edge.finish`) on a detector that shares the trained weights and has the
   tile's grid (:func:`tile_detector`). Late fusion has no map: every upload's boxes are
   moved into the area frame and merged by one NMS and vote.
4. **Deduplication.** A tile keeps the boxes centred in its core, the core stretched to the
   tile's edge on every side whose neighbour did not run; boxes of different tiles that still
   overlap (at the detector's NMS IoU) keep the higher score.
5. **Answers.** Each vehicle's answer is the area's boxes centred inside its own detection
   range (the detector's BEV range in its LiDAR frame, as evaluation counts), in its frame and
   the world's, each with ``seen_by``: the uploads with features under the box
   (:class:`AreaAnswer`).

Uploads that cannot join the area pass are answered as :func:`fuse_and_detect` would, with
the others of their kind: a pose sigma worse than the gate, or a position outside the area.
One slot's uploads are the caller's choice (the edge's slot board); a frame of another model,
grid or channel count raises :class:`ModelMismatchError` as it would per receiver.
"""

from __future__ import annotations

import copy
import math
import threading
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
import torch

from fcooper.codec import BoxesPayload, PointsPayload, SpatialPayload, VoxelPayload, WireFrame
from fcooper.edge import (
    MODES,
    EdgeResult,
    FusionSettings,
    _pose_trusted,
    check_model,
    check_values,
    finish,
    fuse,
    fuse_and_detect,
    fusion_input,
)
from fcooper.errors import ConfigError
from fcooper.geometry import bev_iou, invert, pose_to_matrix, transform_boxes, transform_points
from fcooper.model import Detections, Detector, VoxelFeatures
from fcooper.model.anchors import make_anchors
from fcooper.model.nms import nms_vote
from fcooper.model.refine import GRID_ALONG, GRID_STEP
from fcooper.model.rpn import RPN_STRIDE
from fcooper.vehicle import Stopwatch
from fcooper.voxel import VoxelGrid

__all__ = [
    "Area",
    "AreaAnswer",
    "AreaResult",
    "fuse_area",
    "receptive_radius",
    "tile_detector",
]

Matrix = npt.NDArray[np.float64]
TileKey = tuple[int, int]

# A box sampled on this many points along x across its footprint for ``seen_by``.
_SEEN_SAMPLES = (5, 3)
# Metres from a seam within which a box may overlap one of the other tile's: a car's length.
_SEAM = 6.0


@dataclass(frozen=True)
class Area:
    """The region an edge perceives, and the tile lattice over it.

    origin:  x, y of the area frame's origin in the world frame (m); a tile is centred on it.
    yaw:     heading of the area frame's x axis in the world (rad), e.g. along the main road.
    z:       world height of the tiles' LiDAR-frame origin (m), where the detector expects its
             sensor (about 1.73 m above the road); None: the median of the slot's poses.
    extent:  x_min, y_min, x_max, y_max in the area frame (m): tiles whose core meets it run;
             None: wherever there is data.
    tile_cells: a tile's BEV grid (nx, ny) in cells, margins included, on a lattice fixed in
             the area frame; None: one tile over the slot's data (its bounding box on the
             RPN's stride lattice: no seams and no margins to pay for, docs/edge.md).
    margin_cells: cells of each tile shared with its neighbours; None: the RPN's receptive
             radius plus the refiner's reach (:func:`receptive_radius`), the exact choice.
             With one tile over the data: cells of padding around it (None: 0).
    tol:     VFF's boundary tolerance (m) when uploads are moved into a tile. 0: every voxel
             goes to the one cell its centre falls in, and the boxes are moved back by the
             features' mean offset (:func:`_shifted`). The paper's 0.1 m, meant for a sender
             joining a receiver's own grid, copies 40 % of the voxels into a neighbour when
             every upload is moved: single-vehicle AP@0.7 near fell 94.6 -> 77.3 (HDL-64E,
             test scenes, grid half a voxel off; 94.6 -> 93.8 at tol 0, docs/edge.md).
    """

    origin: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    z: float | None = None
    extent: tuple[float, float, float, float] | None = None
    tile_cells: tuple[int, int] | None = None
    margin_cells: int | None = None
    tol: float = 0.0

    def __post_init__(self) -> None:
        values = (
            *self.origin,
            self.yaw,
            *(self.extent or ()),
            *(() if self.z is None else (self.z,)),
        )
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f"area: origin, yaw, z and extent must be finite, got {self}")
        if self.extent is not None and not (
            self.extent[0] < self.extent[2] and self.extent[1] < self.extent[3]
        ):
            raise ConfigError(
                f"area extent must be (x_min, y_min, x_max, y_max), got {self.extent}"
            )
        if self.margin_cells is not None and self.margin_cells < 0:
            raise ConfigError(f"area margin_cells must be >= 0, got {self.margin_cells}")
        if not (math.isfinite(self.tol) and self.tol >= 0):
            raise ConfigError(f"area tol must be finite and >= 0, got {self.tol}")

    def matrix(self, z: float) -> Matrix:
        """``T_world_area`` (4, 4), level, with its origin at height ``z``."""
        return pose_to_matrix(np.array([*self.origin, z, 0.0, 0.0, self.yaw]))


@dataclass(frozen=True)
class AreaAnswer(EdgeResult):
    """One vehicle's answer from the area pass: :class:`EdgeResult` (boxes in its LiDAR frame
    and the world's, its fused neighbours: the uploads that share a tile with it) and, per box,
    ``seen_by``: the ids of the uploads with features under it."""

    seen_by: tuple[tuple[str, ...], ...] = ()


@dataclass(frozen=True)
class AreaResult:
    """One slot's area pass.

    boxes:   (M, 7) float64 every box of the area, world frame; scores (M,).
    seen_by: per box, the uploads with features under it.
    tiles:   the lattice indices of the tiles that ran.
    answers: per vehicle id, its :class:`AreaAnswer`.
    times:   seconds per stage over the slot: ``place``, then the tiles' ``fuse``, ``middle``
             (VFF, raw), ``voxelize``/``vfe`` (raw), ``rpn``, ``nms``, ``refine``, then
             ``dedup`` and ``answer``.
    """

    boxes: npt.NDArray[np.float64]
    scores: npt.NDArray[np.float64]
    seen_by: tuple[tuple[str, ...], ...]
    tiles: tuple[TileKey, ...]
    answers: dict[str, AreaAnswer]
    times: dict[str, float] = field(default_factory=dict)


def receptive_radius(detector: Detector) -> int:
    """BEV cells around a box's anchor that can change its score, residuals or refinement:
    the RPN's receptive radius plus the refiner's sampling reach (:mod:`fcooper.model.refine`),
    from the config. Each block's stride-2 3x3 convolution reaches one cell at its input's
    stride, each further 3x3 one at the block's; the transposed upsampling mixes no cells but
    places an output up to a deep cell's width off its centre.

    For ``lite``: 33 + 6 (RPN) + 7 (refiner) = 46 cells (23 m); tests check that the RPN part
    bounds the gradient's support.
    """
    cfg = detector.config
    radius, stride = 0, 1
    for _, repeats in cfg.rpn_blocks:
        radius += stride  # the stride-2 3x3 convolution, at the input's stride
        stride *= 2
        radius += repeats * stride  # 3x3 convolutions at the block's stride
    radius += stride - RPN_STRIDE
    reach = 0
    if detector.refiner is not None:
        reach = math.ceil((GRID_ALONG // 2) * GRID_STEP / cfg.grid.voxel_size[0]) + 1
    return radius + reach


_TILE_SIZES = 32  # tile sizes kept per detector (each holds its grid's anchors)
_TILE_LOCK = threading.Lock()
_TILE_DETECTORS: weakref.WeakKeyDictionary[Detector, dict[tuple[int, int], Detector]] = (
    weakref.WeakKeyDictionary()
)


def tile_detector(detector: Detector, cells: tuple[int, int]) -> Detector:
    """A detector with ``detector``'s modules (shared, not copied) on a BEV grid of
    ``cells = (nx, ny)`` centred on its frame, the same voxel size and z range, and
    ``max_detections`` scaled with the area. ``detector`` itself for its own size."""
    cfg = detector.config
    nx, ny, _ = cfg.grid.grid_size
    if cells == (nx, ny):
        return detector
    with _TILE_LOCK:  # inference workers share the cache
        return _tile_detector(detector, cells)


def _tile_detector(detector: Detector, cells: tuple[int, int]) -> Detector:
    cfg = detector.config
    nx, ny, _ = cfg.grid.grid_size
    cache = _TILE_DETECTORS.setdefault(detector, {})
    if cells in cache:
        cache[cells] = cache.pop(cells)  # most recently used last
    else:
        while len(cache) >= _TILE_SIZES:
            cache.pop(next(iter(cache)))
        vx, vy, _ = cfg.grid.voxel_size
        half_x, half_y = cells[0] * vx / 2, cells[1] * vy / 2
        grid = VoxelGrid(
            (-half_x, -half_y, cfg.grid.range_min[2]),
            (half_x, half_y, cfg.grid.range_max[2]),
            cfg.grid.voxel_size,
        )
        scale = cells[0] * cells[1] / (nx * ny)
        # A shallow copy with its own module, parameter and buffer tables: the trained modules
        # are shared, nothing is initialised (no draw from torch's global generator).
        tile = copy.copy(detector)
        tile._modules = dict(detector._modules)
        tile._parameters = dict(detector._parameters)
        tile._buffers = dict(detector._buffers)
        tile.config = replace(cfg, grid=grid, max_detections=math.ceil(cfg.max_detections * scale))
        tile.anchors = make_anchors(tile.config).to(detector.device)
        cache[cells] = tile
    return cache[cells]


@dataclass(frozen=True)
class _Lattice:
    """The tiles' geometry in the area frame: core sizes and margin in cells and metres."""

    cells: tuple[int, int]
    margin: int
    voxel: tuple[float, float]
    offset: tuple[float, float] = (0.0, 0.0)  # the centre of tile (0, 0) in the area frame

    @property
    def core(self) -> tuple[float, float]:
        return (
            (self.cells[0] - 2 * self.margin) * self.voxel[0],
            (self.cells[1] - 2 * self.margin) * self.voxel[1],
        )

    @property
    def reach(self) -> tuple[float, float]:
        """Half a tile's side (m): its grid reaches this far from its centre."""
        return self.cells[0] * self.voxel[0] / 2, self.cells[1] * self.voxel[1] / 2

    def centre(self, key: TileKey) -> tuple[float, float]:
        cx, cy = self.core
        return self.offset[0] + key[0] * cx, self.offset[1] + key[1] * cy


def _crop(detector: Detector, area: Area, xy: npt.NDArray[np.float64]) -> _Lattice:
    """One tile over the data ``xy (E, 2)`` (area frame) within the extent: its bounding box
    grown by the area's ``margin_cells`` (none by default: per receiver too, the grid ends
    where the data does), on the lattice of the RPN's total stride, sides rounded up to a
    multiple of 32 cells (so that few tile sizes, each a cached :func:`tile_detector`, serve
    slot after slot)."""
    cfg = detector.config
    stride = 2 ** len(cfg.rpn_blocks)
    voxel = np.array(cfg.grid.voxel_size[:2])
    if area.extent is not None:
        x0, y0, x1, y1 = area.extent
        inside = (xy[:, 0] >= x0) & (xy[:, 0] < x1) & (xy[:, 1] >= y0) & (xy[:, 1] < y1)
        xy = xy[inside]
    if not len(xy):
        xy = np.zeros((1, 2))
    step = stride * voxel
    pad = (area.margin_cells or 0) * voxel
    lo = np.floor((xy.min(axis=0) - pad) / step) * step
    hi = np.ceil((xy.max(axis=0) + voxel + pad) / step) * step
    cells = np.maximum(np.ceil((hi - lo) / voxel / 32).astype(np.int64) * 32, 32)
    hi = lo + cells * voxel
    centre = (lo + hi) / 2
    return _Lattice(
        (int(cells[0]), int(cells[1])),
        0,
        (float(voxel[0]), float(voxel[1])),
        (float(centre[0]), float(centre[1])),
    )


def _lattice(detector: Detector, area: Area) -> _Lattice:
    cfg = detector.config
    assert area.tile_cells is not None
    cells = area.tile_cells
    stride = 2 ** len(cfg.rpn_blocks)
    margin = receptive_radius(detector) if area.margin_cells is None else area.margin_cells
    # Cores a whole number of RPN strides: every tile a window of one cell and anchor lattice.
    margin = -(-margin // (stride // 2)) * (stride // 2)
    if any(c % stride for c in cells) or any(c - 2 * margin < stride for c in cells):
        raise ConfigError(
            f"area tiles of {cells} cells need sides divisible by {stride} and larger than "
            f"twice the margin ({margin} cells) plus {stride}"
        )
    return _Lattice(cells, margin, (cfg.grid.voxel_size[0], cfg.grid.voxel_size[1]))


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


def _tile_members(
    xy: npt.NDArray[np.floating], lattice: _Lattice, bounds: tuple[int, int, int, int] | None
) -> dict[TileKey, npt.NDArray[np.int64]]:
    """For area-frame positions ``xy (E, 2)``, the indices of those inside each tile's grid
    or less than a voxel beyond it (VFF's ``tol`` connects such a voxel to the grid's edge):
    up to 4 tiles each, as a margin is at most half a core."""
    (cx, cy), (rx, ry) = lattice.core, lattice.reach
    rx, ry = rx + lattice.voxel[0], ry + lattice.voxel[1]
    xy = xy - np.array(lattice.offset)
    base = np.floor(xy / np.array([cx, cy]) + 0.5).astype(np.int64)  # the tile whose core holds it
    members: dict[TileKey, list[npt.NDArray[np.int64]]] = {}
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            i, j = base[:, 0] + di, base[:, 1] + dj
            inside = (np.abs(xy[:, 0] - i * cx) < rx) & (np.abs(xy[:, 1] - j * cy) < ry)
            if bounds is not None:
                i0, j0, i1, j1 = bounds
                inside &= (i >= i0) & (i <= i1) & (j >= j0) & (j <= j1)
            index = np.nonzero(inside)[0]
            if not len(index):
                continue
            keys = i[index] * (1 << 32) + j[index]
            order = np.argsort(keys, kind="stable")
            keys, index = keys[order], index[order]
            starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
            for start, stop in zip(starts, [*starts[1:], len(keys)], strict=True):
                key = (int(i[index[start]]), int(j[index[start]]))
                members.setdefault(key, []).append(index[start:stop])
    return {k: np.sort(np.concatenate(v)) for k, v in members.items()}


def _bounds(area: Area, lattice: _Lattice) -> tuple[int, int, int, int] | None:
    """The lattice indices ``(i0, j0, i1, j1)`` of the tiles whose core meets the extent."""
    if area.extent is None:
        return None
    (cx, cy) = lattice.core
    x0, y0, x1, y1 = area.extent
    return (
        math.floor((x0 - cx / 2) / cx) + 1,
        math.floor((y0 - cy / 2) / cy) + 1,
        math.ceil((x1 + cx / 2) / cx) - 1,
        math.ceil((y1 + cy / 2) / cy) - 1,
    )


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


def _offsets(
    elements: Sequence[tuple[npt.NDArray[np.float64], Matrix]], grid: VoxelGrid
) -> torch.Tensor:
    """Where the moved features truly lie against the cells they were put in: ``(3, ny, nx)``
    the summed x, y offsets (m, tile frame) and the count per cell of ``grid``, over every
    upload's elements ``(E, 3)`` (its LiDAR frame) with their ``T_tile_s``. A voxel or cell
    lands in the cell its moved centre falls in, up to half a cell from where it was seen."""
    nx, ny, _ = grid.grid_size
    lo = np.array(grid.range_min[:2])
    size = np.array(grid.voxel_size[:2])
    sums = np.zeros((3, ny * nx))
    for positions, T in elements:
        xy = transform_points(positions, T)[:, :2]
        cells = np.floor((xy - lo) / size).astype(np.int64)
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
        delta = xy[ok] - (lo + (cells[ok] + 0.5) * size)
        flat = cells[ok, 1] * nx + cells[ok, 0]
        for axis in range(2):
            np.add.at(sums[axis], flat, delta[:, axis])
        np.add.at(sums[2], flat, 1.0)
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


def _keep_mask(
    boxes: Matrix, key: TileKey, lattice: _Lattice, ran: frozenset[TileKey]
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Which boxes (tile frame) the tile keeps: those centred in its core, unbounded on each
    side whose neighbour did not run (a refined box may lie past the grid's edge, as per
    receiver); and which of those lie within :data:`_SEAM` of a seam with a tile that ran."""
    cx, cy = lattice.core
    i, j = key
    x, y = boxes[:, 0], boxes[:, 1]
    lo_x = -math.inf if (i - 1, j) not in ran else -cx / 2
    hi_x = math.inf if (i + 1, j) not in ran else cx / 2
    lo_y = -math.inf if (i, j - 1) not in ran else -cy / 2
    hi_y = math.inf if (i, j + 1) not in ran else cy / 2
    keep = (x >= lo_x) & (x < hi_x) & (y >= lo_y) & (y < hi_y)
    seam = (x < lo_x + _SEAM) | (x > hi_x - _SEAM) | (y < lo_y + _SEAM) | (y > hi_y - _SEAM)
    return keep, (keep & seam)


def _cross_tile_dedup(
    boxes: Matrix,
    scores: npt.NDArray[np.float64],
    tiles: npt.NDArray[np.int64],
    seam: npt.NDArray[np.bool_],
    iou: float,
) -> npt.NDArray[np.int64]:
    """Indices kept: of boxes near a seam (``seam``) from *different* tiles overlapping at BEV
    IoU > ``iou``, the higher score (greedy). Boxes of one tile already passed its NMS, and a
    box farther than a car from every seam overlaps no other tile's."""
    near = np.flatnonzero(seam)
    if len(np.unique(tiles[near])) < 2:
        return np.arange(len(boxes))
    order = near[np.argsort(-scores[near], kind="stable")]
    overlap = bev_iou(boxes[order], boxes[order]) > iou
    overlap &= tiles[order][:, None] != tiles[order][None, :]
    removed = np.zeros(len(order), dtype=bool)
    for a in range(len(order)):
        if not removed[a]:
            removed |= overlap[a] & (np.arange(len(order)) > a)
    dropped = np.zeros(len(boxes), dtype=bool)
    dropped[order[removed]] = True
    return np.flatnonzero(~dropped)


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
    flat = np.concatenate(
        [samples.reshape(-1, 2), np.zeros((samples.shape[0] * samples.shape[1], 1))], 1
    )
    grid = detector.config.grid
    nx, ny, _ = grid.grid_size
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
        else:
            local = transform_points(flat, invert(T_world_s))[:, :2]
            cells = _cells(local, grid)
            ok = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
            occupied = np.zeros(len(cells), dtype=bool)
            occupied[ok] = mask[cells[ok, 1], cells[ok, 0]]
            hit = occupied.reshape(samples.shape[:2]).any(axis=1)
        for m in np.nonzero(hit)[0]:
            seen[m].append(frame.vehicle_id)
    return [tuple(s) for s in seen]


def _split(
    detector: Detector,
    uploads: Sequence[WireFrame],
    area: Area,
    settings: FusionSettings,
    model: str | None,
) -> tuple[list[WireFrame], list[WireFrame]]:
    """The uploads whose data joins the area pass (a trusted pose), and those answered per
    receiver: an untrusted pose, or a position outside the area's extent (its data, inside
    the area, still joins; its range is not the area's to answer)."""
    joined, alone = [], []
    T_area_world = invert(area.matrix(0.0))
    for frame in uploads:
        check_model(detector, frame, model)
        check_values(frame)
        x, y = transform_points(np.array([frame.pose[:3]]), T_area_world)[0, :2]
        e = area.extent
        trusted = _pose_trusted(frame, settings.pose_gate)
        if trusted:
            joined.append(frame)
        if not trusted or (e is not None and not (e[0] <= x < e[2] and e[1] <= y < e[3])):
            alone.append(frame)
    return joined, alone


@torch.no_grad()
def fuse_area(
    detector: Detector,
    uploads: Sequence[WireFrame],
    area: Area | None = None,
    settings: FusionSettings | None = None,
    *,
    model: str | None = None,
) -> AreaResult:
    """One capture slot's uploads -> the area's boxes and every vehicle's answer (the steps of
    the module docstring). ``uploads``: one frame per vehicle, of one slot; several kinds may
    mix (each kind is its own pass: a VFF table cannot join an SFF map). ``model`` and the
    errors as in :func:`fcooper.edge.fuse_and_detect`."""
    area = area or Area()
    settings = settings or FusionSettings()
    detector.eval()
    clock = Stopwatch()
    joined, alone = _split(detector, uploads, area, settings, model)
    boxes: list[Matrix] = []
    scores: list[npt.NDArray[np.float64]] = []
    seen: list[tuple[str, ...]] = []
    answers: dict[str, AreaAnswer] = {}
    ran: list[TileKey] = []
    for kind in dict.fromkeys(f.kind for f in joined):
        group = [f for f in joined if f.kind == kind]
        kind_boxes, kind_scores, tiles, shared = _pass(detector, group, area, settings, clock)
        ran += [t for t in tiles if t not in ran]
        poses = [pose_to_matrix(np.asarray(f.pose)) for f in group]
        with clock.stage("answer"):
            kind_seen = _seen_by(kind_boxes, group, poses, detector)
            for frame, T_world_r in zip(group, poses, strict=True):
                if any(frame is f for f in alone):
                    continue
                answers[frame.vehicle_id] = _answer(
                    detector, frame, T_world_r, kind_boxes, kind_scores, kind_seen, group, shared
                )
        boxes.append(kind_boxes)
        scores.append(kind_scores)
        seen += kind_seen
    for frame in alone:  # per receiver, with the others of its kind
        others = [f for f in uploads if f is not frame]
        result = fuse_and_detect(detector, frame, others, settings, model=model)
        answers[frame.vehicle_id] = AreaAnswer(**vars(result))
    return AreaResult(
        np.concatenate(boxes) if boxes else np.zeros((0, 7)),
        np.concatenate(scores) if scores else np.zeros(0),
        tuple(seen),
        tuple(ran),
        answers,
        clock.times,
    )


@dataclass(frozen=True)
class _Plan:
    """One tile to run: its lattice and key there, the uploads' elements in it (upload index,
    element indices), the keys of the tiles that run beside it on that lattice, and its name
    in :attr:`AreaResult.tiles` (the lattice key; ``(cluster, 0)`` for crops)."""

    lattice: _Lattice
    key: TileKey
    members: list[tuple[int, npt.NDArray[np.int64]]]
    ran: frozenset[TileKey]
    name: TileKey


def _plans(
    detector: Detector, area: Area, places: Sequence[npt.NDArray[np.floating]]
) -> list[_Plan]:
    """The tiles of one pass over the uploads' elements ``places`` (area frame xy, one array
    per upload): the lattice's tiles that hold data, or one crop per cluster of uploads."""
    if area.tile_cells is not None:
        lattice = _lattice(detector, area)
        bounds = _bounds(area, lattice)
        members: dict[TileKey, list[tuple[int, npt.NDArray[np.int64]]]] = {}
        for n, xy in enumerate(places):
            for key, index in _tile_members(xy, lattice, bounds).items():
                members.setdefault(key, []).append((n, index))
        ran = frozenset(members)
        return [_Plan(lattice, k, members[k], ran, k) for k in sorted(members)]
    plans = []
    for c, cluster in enumerate(_clusters(detector, places)):
        lattice = _crop(detector, area, np.concatenate([places[n] for n in cluster]))
        inside = [
            (n, index)
            for n in cluster
            for index in _tile_members(places[n], lattice, (0, 0, 0, 0)).values()
        ]
        if inside:
            plans.append(_Plan(lattice, (0, 0), inside, frozenset({(0, 0)}), (c, 0)))
    return plans


def _clusters(detector: Detector, places: Sequence[npt.NDArray[np.floating]]) -> list[list[int]]:
    """Uploads whose data lie within the receptive radius of each other's (bounding boxes in
    the area frame), transitively: each cluster is one crop, independent of the others."""
    gap = receptive_radius(detector) * detector.config.grid.voxel_size[0]
    boxes = np.array(
        [np.r_[xy.min(axis=0), xy.max(axis=0)] if len(xy) else np.full(4, np.nan) for xy in places]
    )
    near = (boxes[:, None, :2] - gap <= boxes[None, :, 2:]).all(axis=2)
    near &= (boxes[None, :, :2] - gap <= boxes[:, None, 2:]).all(axis=2)
    label = list(range(len(places)))

    def root(i: int) -> int:
        while label[i] != i:
            label[i] = label[label[i]]
            i = label[i]
        return i

    for i, j in zip(*np.nonzero(near), strict=True):
        label[root(int(i))] = root(int(j))
    groups: dict[int, list[int]] = {}
    for i in range(len(places)):
        if len(places[i]):
            groups.setdefault(root(i), []).append(i)
    return list(groups.values())


def _pass(
    detector: Detector,
    group: Sequence[WireFrame],
    area: Area,
    settings: FusionSettings,
    clock: Stopwatch,
) -> tuple[Matrix, npt.NDArray[np.float64], list[TileKey], dict[str, set[TileKey]]]:
    """One kind's area pass: world boxes (M, 7), scores (M,), the tiles that ran, and per
    upload the tiles its elements reached."""
    cfg = detector.config
    z = area.z if area.z is not None else float(np.median([f.pose[2] for f in group]))
    T_world_area = area.matrix(z)
    T_area_world = invert(T_world_area)
    links = [T_area_world @ pose_to_matrix(np.asarray(f.pose)) for f in group]
    kind = group[0].kind
    if kind == "boxes":  # late fusion: no map, one NMS and vote over the area
        with clock.stage("fuse"):
            moved = [
                transform_boxes(f.payload.boxes.astype(np.float64), T)
                for f, T in zip(group, links, strict=True)
                if isinstance(f.payload, BoxesPayload)
            ]
            every = np.concatenate(moved)
            every_scores = np.concatenate(
                [f.payload.scores for f in group if isinstance(f.payload, BoxesPayload)]
            )
            kept_boxes, kept_scores = nms_vote(
                torch.from_numpy(every),
                torch.from_numpy(every_scores).double(),
                cfg.nms_iou,
                cfg.vote_iou,
            )
        world = transform_boxes(kept_boxes.numpy(), T_world_area)
        return (
            world,
            kept_scores.numpy().astype(np.float64),
            [],
            {f.vehicle_id: set() for f in group},
        )
    with clock.stage("place"):
        places = [
            transform_points(_positions(f, detector), T)[:, :2]
            for f, T in zip(group, links, strict=True)
        ]
        plans = _plans(detector, area, places)
        shared: dict[str, set[TileKey]] = {f.vehicle_id: set() for f in group}
        for plan in plans:
            for n, _ in plan.members:
                shared[group[n].vehicle_id].add(plan.name)
    boxes: list[Matrix] = []
    scores: list[npt.NDArray[np.float64]] = []
    owner: list[npt.NDArray[np.int64]] = []
    seams: list[npt.NDArray[np.bool_]] = []
    for t, plan in enumerate(plans):
        lattice, key, members = plan.lattice, plan.key, plan.members
        tile_det = tile_detector(detector, lattice.cells)
        cx, cy = lattice.centre(key)
        T_area_tile = pose_to_matrix(np.array([cx, cy, 0.0, 0.0, 0.0, 0.0]))
        T_tile_area = invert(T_area_tile)
        senders = [(_subset(group[n], index), T_tile_area @ links[n]) for n, index in members]
        spatial = fuse(
            tile_det,
            kind,
            _empty_input(tile_det, kind),  # type: ignore[arg-type]
            senders,
            tol=area.tol,
            clock=clock,
            sender_grid=cfg.grid,
        )
        sensors = torch.tensor(np.array([(T_tile_area @ links[n])[:2, 3] for n, _ in members]))
        found = finish(tile_det, spatial, clock, sensors)
        local = found.boxes.double().cpu().numpy()
        if kind in ("voxel", "spatial"):
            with clock.stage("shift"):
                elements = [
                    (
                        _positions(group[n], detector)[index if kind == "voxel" else slice(None)],
                        T_tile_area @ links[n],
                    )
                    for n, index in members
                ]
                local = _shifted(
                    local, _offsets(elements, tile_det.config.grid), tile_det.config.grid
                )
        keep, seam = _keep_mask(local, key, lattice, plan.ran)
        boxes.append(transform_boxes(local[keep], T_world_area @ T_area_tile))
        scores.append(found.scores.double().cpu().numpy()[keep])
        owner.append(np.full(int(keep.sum()), t))
        seams.append(seam[keep])
    with clock.stage("dedup"):
        world = np.concatenate(boxes)
        world_scores = np.concatenate(scores)
        index = _cross_tile_dedup(
            world, world_scores, np.concatenate(owner), np.concatenate(seams), cfg.nms_iou
        )
        order = index[np.argsort(-world_scores[index], kind="stable")]
    return world[order], world_scores[order], [p.name for p in plans], shared


def _answer(
    detector: Detector,
    frame: WireFrame,
    T_world_r: Matrix,
    boxes: Matrix,
    scores: npt.NDArray[np.float64],
    seen: Sequence[tuple[str, ...]],
    group: Sequence[WireFrame],
    shared: dict[str, set[TileKey]],
) -> AreaAnswer:
    """The area's boxes centred in the vehicle's detection range, in its frame."""
    local = transform_boxes(boxes, invert(T_world_r)) if len(boxes) else np.zeros((0, 7))
    inside = detector.config.grid.in_bev_range(torch.from_numpy(local)).numpy()
    own_tiles = shared[frame.vehicle_id]
    fused = tuple(
        f.vehicle_id
        for f in group
        if f.vehicle_id != frame.vehicle_id and (own_tiles & shared[f.vehicle_id] or not own_tiles)
    )
    detections = Detections(
        torch.from_numpy(local[inside]).float(), torch.from_numpy(scores[inside]).float()
    )
    return AreaAnswer(
        detections,
        boxes[inside],
        MODES[frame.kind],
        fused,
        (),
        {},
        tuple(s for s, k in zip(seen, inside, strict=True) if k),
    )
