"""The area frame and its tiles: the lattice, crops over clusters of uploads, which
elements fall in which tile, which boxes a tile keeps (:mod:`fcooper.area`)."""

from __future__ import annotations

import copy
import math
import threading
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from fcooper.errors import ConfigError
from fcooper.geometry import bev_iou, pose_to_matrix
from fcooper.model import Detector
from fcooper.model.anchors import make_anchors
from fcooper.model.refine import GRID_ALONG, GRID_STEP
from fcooper.model.rpn import RPN_STRIDE
from fcooper.voxel import VoxelGrid

Matrix = npt.NDArray[np.float64]
TileKey = tuple[int, int]
# A tile as AreaResult.tiles names it: (i, j) on the area's lattice; (c,) the crop of cluster
# c; (c, i, j) a tile of cluster c's lattice when its crop would be too large.
TileName = tuple[int, ...]
# x_min, y_min, x_max, y_max in the area frame (m)
Box = tuple[float, float, float, float]
# Metres from a seam within which a box may overlap one of the other tile's: a car's length.
_SEAM = 6.0
# The largest crop side (cells): 256 m for lite, 16 of its areas. The maps of one pass stay
# under ~0.3 GB (spatial map, RPN blocks, refiner samples), a bound the edge's memory budget
# counts; a longer cluster runs on tiles of this size with the exact margin.
MAX_CROP_CELLS = 512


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
    kinds:   the payload kinds fused as an area; the others are answered per receiver. VFF
             and late fusion are there by default: on the test split an area pass (aligned
             axes) came within 1.6 points of per-receiver AP@0.7 near and 2-4 above it far,
             while SFF lost 5-7 points near and raw 1-22 (benchmarks/results/area.md).
    """

    origin: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    z: float | None = None
    extent: tuple[float, float, float, float] | None = None
    tile_cells: tuple[int, int] | None = None
    margin_cells: int | None = None
    tol: float = 0.0
    kinds: tuple[str, ...] = ("voxel", "boxes")

    def __post_init__(self) -> None:
        unknown = set(self.kinds) - {"voxel", "spatial", "points", "boxes"}
        if unknown:
            raise ConfigError(f"area kinds must be voxel, spatial, points or boxes, got {unknown}")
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
    """The tiles' geometry in the area frame: a tile's cells, its margins along x and y (cells
    shared with the neighbour on that side), the voxel size and where tile (0, 0) is centred."""

    cells: tuple[int, int]
    margin: tuple[int, int]
    voxel: tuple[float, float]
    offset: tuple[float, float] = (0.0, 0.0)  # the centre of tile (0, 0) in the area frame

    @property
    def core(self) -> tuple[float, float]:
        return (
            (self.cells[0] - 2 * self.margin[0]) * self.voxel[0],
            (self.cells[1] - 2 * self.margin[1]) * self.voxel[1],
        )

    @property
    def reach(self) -> tuple[float, float]:
        """Half a tile's side (m): its grid reaches this far from its centre."""
        return self.cells[0] * self.voxel[0] / 2, self.cells[1] * self.voxel[1] / 2

    def centre(self, key: TileKey) -> tuple[float, float]:
        cx, cy = self.core
        return self.offset[0] + key[0] * cx, self.offset[1] + key[1] * cy


def in_box(xy: npt.NDArray[np.floating], box: Box) -> npt.NDArray[np.bool_]:
    """``(E,)`` which of the positions ``xy (E, 2+)`` lie in ``box`` (lower bounds inclusive)."""
    x, y = xy[:, 0], xy[:, 1]
    return (x >= box[0]) & (x < box[2]) & (y >= box[1]) & (y < box[3])


def _crop(
    detector: Detector,
    area: Area,
    xy: npt.NDArray[np.float64],
    window: Box | None = None,
) -> _Lattice:
    """One tile over the data ``xy (E, 2)`` (area frame) within the extent and the ``window``
    (x_min, y_min, x_max, y_max, area frame; None: everywhere): its bounding box
    grown by the area's ``margin_cells`` (none by default: per receiver too, the grid ends
    where the data does), on the lattice of the RPN's total stride, sides rounded up to a
    multiple of 32 cells (so that few tile sizes, each a cached :func:`tile_detector`, serve
    slot after slot)."""
    cfg = detector.config
    stride = 2 ** len(cfg.rpn_blocks)
    voxel = np.array(cfg.grid.voxel_size[:2])
    for bounds in (area.extent, window):
        if bounds is not None:
            xy = xy[in_box(xy, bounds)]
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
        (0, 0),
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
    return _Lattice(cells, (margin, margin), (cfg.grid.voxel_size[0], cfg.grid.voxel_size[1]))


def _tile_members(
    xy: npt.NDArray[np.floating], lattice: _Lattice, bounds: tuple[int, int, int, int] | None
) -> dict[TileKey, npt.NDArray[np.int64]]:
    """For area-frame positions ``xy (E, 2)``, the indices of those inside each tile's grid
    or less than a voxel beyond it (VFF's ``tol`` connects such a voxel to the grid's edge):
    up to 4 tiles each, as a margin is at most half a core. Per axis first (whether the tile
    before, its own, the one after reaches an element), then only the combinations some element
    has: a corridor's row of strips is one row along y."""
    (cx, cy), (rx, ry) = lattice.core, lattice.reach
    rx, ry = rx + lattice.voxel[0], ry + lattice.voxel[1]
    xy = xy - np.array(lattice.offset)
    base = np.floor(xy / np.array([cx, cy]) + 0.5).astype(np.int64)  # the tile whose core holds it
    reaches = [
        {d: np.abs(xy[:, a] - (base[:, a] + d) * core) < r for d in (-1, 0, 1)}
        for a, core, r in ((0, cx, rx), (1, cy, ry))
    ]
    members: dict[TileKey, list[npt.NDArray[np.int64]]] = {}
    for di, along_x in reaches[0].items():
        if not along_x.any():
            continue
        for dj, along_y in reaches[1].items():
            index = np.flatnonzero(along_x & along_y)
            if not len(index):
                continue
            i, j = base[index, 0] + di, base[index, 1] + dj
            if bounds is not None:
                i0, j0, i1, j1 = bounds
                ok = (i >= i0) & (i <= i1) & (j >= j0) & (j <= j1)
                index, i, j = index[ok], i[ok], j[ok]
                if not len(index):
                    continue
            # a few tiles: a dense tile number, sorted stably (radix for small integers)
            (ilo, jlo), span = (int(i.min()), int(j.min())), int(j.max() - j.min()) + 1
            number = (i - ilo) * span + (j - jlo)
            small = np.int16 if number.max() < np.iinfo(np.int16).max else np.int64
            order = np.argsort(number.astype(small), kind="stable")
            number, index = number[order], index[order]
            starts = np.flatnonzero(np.r_[True, number[1:] != number[:-1]])
            for start, stop in zip(starts, [*starts[1:], len(number)], strict=True):
                key = (ilo + int(number[start]) // span, jlo + int(number[start]) % span)
                members.setdefault(key, []).append(index[start:stop])
    return {k: v[0] if len(v) == 1 else np.sort(np.concatenate(v)) for k, v in members.items()}


def _members_by_upload(
    places: Sequence[npt.NDArray[np.floating]],
    uploads: Sequence[int],
    lattice: _Lattice,
    bounds: tuple[int, int, int, int] | None,
) -> dict[TileKey, list[tuple[int, npt.NDArray[np.int64]]]]:
    """:func:`_tile_members` of the elements of ``uploads`` (indices into ``places``), in one
    call over all of them: per tile, ``(upload, its element indices)`` in upload order."""
    starts = np.cumsum([0, *(len(places[n]) for n in uploads)])
    every = np.concatenate([places[n] for n in uploads]) if uploads else np.zeros((0, 2))
    members: dict[TileKey, list[tuple[int, npt.NDArray[np.int64]]]] = {}
    for key, index in _tile_members(every, lattice, bounds).items():
        cut = np.searchsorted(index, starts)  # index is sorted: each upload's run
        members[key] = [
            (n, index[a:b] - starts[u])
            for u, (n, a, b) in enumerate(zip(uploads, cut[:-1], cut[1:], strict=True))
            if b > a
        ]
    return members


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
    overlap = bev_iou(boxes[order]) > iou
    overlap &= tiles[order][:, None] != tiles[order][None, :]
    removed = np.zeros(len(order), dtype=bool)
    for a in range(len(order)):
        if not removed[a]:
            removed |= overlap[a] & (np.arange(len(order)) > a)
    dropped = np.zeros(len(boxes), dtype=bool)
    dropped[order[removed]] = True
    return np.flatnonzero(~dropped)


@dataclass(frozen=True)
class _Plan:
    """One tile to run: its lattice and key there, the uploads' elements in it (upload index,
    element indices), the keys of the tiles that run beside it on that lattice, and its name
    in :attr:`AreaResult.tiles` (:data:`TileName`)."""

    lattice: _Lattice
    key: TileKey
    members: list[tuple[int, npt.NDArray[np.int64]]]
    ran: frozenset[TileKey]
    name: TileName


def _plans(
    detector: Detector,
    area: Area,
    places: Sequence[npt.NDArray[np.floating]],
    clusters: Sequence[Sequence[int]],
    window: Box | None = None,
) -> list[_Plan]:
    """The tiles of one pass over the uploads' elements ``places`` (area frame xy, one array
    per upload): the lattice's tiles that hold data, or one crop per cluster of uploads
    (``clusters``, :func:`_clusters`; with ``window``, each crop over the data in it); a
    cluster whose crop would pass :data:`MAX_CROP_CELLS` on a side runs on a lattice of tiles
    that size instead (with the exact margin), which bounds every pass's maps."""
    if area.tile_cells is not None:
        lattice = _lattice(detector, area)
        return _lattice_plans(
            detector, lattice, places, range(len(places)), None, _bounds(area, lattice)
        )
    plans = []
    for c, cluster in enumerate(clusters):
        lattice = _crop(detector, area, np.concatenate([places[n] for n in cluster]), window)
        if max(lattice.cells) > MAX_CROP_CELLS:
            strips = _strips(detector, lattice)
            plans += _lattice_plans(
                detector, strips, places, cluster, c, _strip_bounds(lattice, strips)
            )
            continue
        inside = _members_by_upload(places, cluster, lattice, (0, 0, 0, 0)).get((0, 0), [])
        if inside:
            plans.append(_Plan(lattice, (0, 0), inside, frozenset({(0, 0)}), (c,)))
    return plans


def _strips(detector: Detector, crop: _Lattice) -> _Lattice:
    """Tiles over a crop too long for one pass: along each axis where the crop passes
    :data:`MAX_CROP_CELLS`, tiles that long with the exact margin; along the other, the crop's
    own width and no margin (a corridor becomes a row of tiles as wide as its data)."""
    stride = 2 ** len(detector.config.rpn_blocks)
    margin = -(-receptive_radius(detector) // (stride // 2)) * (stride // 2)
    cells, margins, offset = [], [], []
    for axis in range(2):
        n, v = crop.cells[axis], crop.voxel[axis]
        lo = crop.offset[axis] - n * v / 2
        if n <= MAX_CROP_CELLS:
            cells.append(n)
            margins.append(0)
            offset.append(crop.offset[axis])
        else:
            core = MAX_CROP_CELLS - 2 * margin
            cells.append(MAX_CROP_CELLS)
            margins.append(margin)
            offset.append(lo + core * v / 2)
    return _Lattice(
        (cells[0], cells[1]), (margins[0], margins[1]), crop.voxel, (offset[0], offset[1])
    )


def _strip_bounds(crop: _Lattice, strips: _Lattice) -> tuple[int, int, int, int]:
    """Lattice indices of the strips that cover the crop: ``(0, 0, count_x - 1, count_y - 1)``."""
    counts = [math.ceil(crop.cells[a] * crop.voxel[a] / strips.core[a] - 1e-9) for a in range(2)]
    return 0, 0, counts[0] - 1, counts[1] - 1


def _lattice_plans(
    detector: Detector,
    lattice: _Lattice,
    places: Sequence[npt.NDArray[np.floating]],
    uploads: Sequence[int],
    cluster: int | None,
    bounds: tuple[int, int, int, int] | None,
) -> list[_Plan]:
    """The tiles of ``lattice`` within ``bounds`` that hold data of ``uploads``, named
    ``(i, j)``, or ``(cluster, i, j)`` for the strips of a cluster too large for one crop."""
    members = _members_by_upload(places, uploads, lattice, bounds)
    ran = frozenset(members)
    prefix = () if cluster is None else (cluster,)
    return [_Plan(lattice, k, members[k], ran, (*prefix, *k)) for k in sorted(members)]


def _clusters(detector: Detector, places: Sequence[npt.NDArray[np.floating]]) -> list[list[int]]:
    """Uploads whose data lie within the receptive radius of each other's (bounding boxes in
    the area frame), transitively: each cluster is one crop, independent of the others."""
    gap = receptive_radius(detector) * detector.config.grid.voxel_size[0]
    sizes = np.array([len(xy) for xy in places])
    full = np.flatnonzero(sizes)
    boxes = np.full((len(places), 4), np.nan)  # each upload's data: x, y min, then max
    if len(full):
        every = np.concatenate([places[int(n)] for n in full])
        starts = np.cumsum(sizes[full]) - sizes[full]
        boxes[full, :2] = np.minimum.reduceat(every, starts)
        boxes[full, 2:] = np.maximum.reduceat(every, starts)
    near = (boxes[:, None, :2] - gap <= boxes[None, :, 2:]).all(axis=2)
    near &= (boxes[None, :, :2] - gap <= boxes[:, None, 2:]).all(axis=2)
    np.fill_diagonal(near, True)
    label = np.arange(len(places))
    while True:  # each upload takes the least label among its near ones, until none changes
        least = np.where(near, label[None, :], len(places)).min(axis=1)
        if (least == label).all():
            break
        label = least[least]  # and jumps along the chain: a few rounds, not one per link
    groups: dict[int, list[int]] = {}
    for i in range(len(places)):
        if len(places[i]):
            groups.setdefault(int(label[i]), []).append(i)
    return list(groups.values())
