"""The loaded detector and what follows from it: the codec limits and the memory budget.

The edge checks grid, channel count and model against its own detector before it builds
anything (issue 14 §5): the :class:`~fcooper.codec.CodecLimits` it decodes with are derived
from the detector, so a 159-byte spatial body declaring a 4096 x 4096 grid is refused by the
decoder instead of asking ``to_map()`` for 0.5 GB, and the inflated size of a frame is capped at
the largest frame this model can be sent (float32 features in every cell of the grid).

Memory is bounded and known: :func:`memory_budget` adds up what requests in flight, decoding,
the store and fusion may take at most, and :func:`load_model` refuses to start an edge whose
sum exceeds ``memory_budget_bytes`` (:class:`~fcooper.errors.ConfigError`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from edge_server.settings import EdgeSettings
from fcooper.area import MAX_CROP_CELLS
from fcooper.codec import CodecLimits
from fcooper.errors import ConfigError
from fcooper.model import DetectorConfig
from fcooper.model.weights import LoadedWeights, load_detector

__all__ = ["EdgeModel", "MemoryBudget", "codec_limits", "load_model", "memory_budget"]

log = logging.getLogger(__name__)

_HEADER_BYTES = 4096  # the msgpack map's keys, pose, model id, channel list: well under this
_VARINT_MAX = 10  # LEB128 bytes of the largest 64-bit key gap
_F32 = 4
_INT64 = 8


@dataclass(frozen=True)
class MemoryBudget:
    """Upper bounds in bytes on what the edge holds at once (shown in ``GET /v1/info``).

    bodies:   ``max_in_flight`` request bodies of at most ``max_body_bytes`` each (in area
              fusion a request lets its body go once its frame is stored);
    decoding: ``decode_workers`` x (the inflated map + msgpack's copies of its bins + the
              decoded arrays, twice for the conversions that pass through a copy);
    store:    ``max_store_bytes`` of decoded frames;
    fusion:   per receiver, (``inference_workers`` + the re-fusion thread) x (1 +
              ``max_neighbours``) dense maps of the detector's grid (the receiver's and every
              fused neighbour's features in the receiver's grid, twice for the copies fusion
              makes; at most ``max_vehicles`` take part); per area, ``inference_workers`` x
              (every stored table, at most ``max_store_bytes``, + 8 maps of the largest crop,
              :data:`fcooper.area.MAX_CROP_CELLS` a side).
    """

    bodies: int
    decoding: int
    store: int
    fusion: int
    budget: int

    @property
    def total(self) -> int:
        return self.bodies + self.decoding + self.store + self.fusion


@dataclass(frozen=True)
class EdgeModel:
    """The detector an edge serves, with the limits and budget derived from it."""

    loaded: LoadedWeights
    weights: Path
    limits: CodecLimits
    max_body_bytes: int
    memory: MemoryBudget

    @property
    def model_id(self) -> str:
        return self.loaded.model_id

    @property
    def config(self) -> DetectorConfig:
        return self.loaded.detector.config


def _decoded_bytes(config: DetectorConfig, max_points: int) -> int:
    """The largest decoded payload: float32 features + int64 coordinates and keys per voxel or
    cell (a decoded frame's keys are unique and inside the grid, so N <= cells), or points."""
    nx, ny, nz = config.grid.grid_size
    voxels = nx * ny * nz * (_F32 * config.voxel_channels + 4 * _INT64)
    cells = nx * ny * (_F32 * config.spatial_channels + 3 * _INT64)
    points = max_points * _F32 * 8  # points (N, 4) or boxes (N, 7) + scores (N,)
    return max(voxels, cells, points)


def _largest_frame(config: DetectorConfig, max_points: int) -> int:
    """The inflated size of the largest frame this detector can be sent (f32 features)."""
    nx, ny, nz = config.grid.grid_size
    voxels = nx * ny * nz * (_F32 * config.voxel_channels + _VARINT_MAX)
    cells = nx * ny * (_F32 * config.spatial_channels + _VARINT_MAX)
    points = max_points * _F32 * 8
    return max(voxels, cells, points) + _HEADER_BYTES


def codec_limits(config: DetectorConfig, settings: EdgeSettings) -> tuple[CodecLimits, int]:
    """The decoder's limits for ``config`` and the request body cap.

    max_grid_cells is the detector's voxel grid (nx * ny * nz >= the BEV grid's nx * ny);
    max_channels the wider of the voxel and spatial features; max_n the grid's voxels or
    ``max_points``, whichever is larger. Unset byte caps default to the largest f32 frame; a
    compressed body may exceed what it inflates to only by its container (zstd: 3 bytes per
    128 KiB block; gzip: 5 per 64 KiB), hence the small margin.
    """
    nx, ny, nz = config.grid.grid_size
    inflated = settings.max_decompressed_bytes or _largest_frame(config, settings.max_points)
    body = settings.max_body_bytes or inflated + inflated // 1024 + _HEADER_BYTES
    limits = CodecLimits(
        max_compressed_bytes=body,
        max_decompressed_bytes=inflated,
        max_n=max(nx * ny * nz, settings.max_points),
        max_channels=max(config.voxel_channels, config.spatial_channels),
        max_grid_cells=nx * ny * nz,
        dtypes=settings.dtypes,
    )
    return limits, body


def memory_budget(
    config: DetectorConfig, limits: CodecLimits, settings: EdgeSettings
) -> MemoryBudget:
    """What the edge may hold at once for ``config`` under ``settings`` (:class:`MemoryBudget`)."""
    nx, ny, nz = config.grid.grid_size
    decoded = _decoded_bytes(config, settings.max_points)
    per_decode = 2 * limits.max_decompressed_bytes + 2 * decoded
    dense = _F32 * max(nx * ny * nz * config.voxel_channels, nx * ny * config.spatial_channels)
    fused = min(settings.max_vehicles, 1 + settings.max_neighbours)
    fusion = (settings.inference_workers + 1) * fused * 2 * dense
    if settings.fusion == "area":
        # A pass holds every stored table (at most the store's bytes) and the maps of its
        # largest crop: the dense scatter, the spatial map, the RPN's blocks and upsampled
        # concatenation (about 3 maps), the refiner's samples: 8 spatial maps is an upper bound.
        crop = _F32 * MAX_CROP_CELLS**2 * max(nz * config.voxel_channels, config.spatial_channels)
        fusion = settings.inference_workers * (settings.max_store_bytes + 8 * crop)
    return MemoryBudget(
        bodies=settings.max_in_flight * limits.max_compressed_bytes,
        decoding=settings.decode_workers * per_decode,
        store=settings.max_store_bytes,
        fusion=fusion,
        budget=settings.memory_budget_bytes,
    )


def load_model(settings: EdgeSettings) -> EdgeModel:
    """Load ``settings.weights`` and derive limits and budget; :class:`ConfigError` when the
    budget does not fit (:class:`~fcooper.errors.WeightsError` for a bad weights file)."""
    loaded = load_detector(settings.weights, precision=settings.precision)
    limits, body = codec_limits(loaded.detector.config, settings)
    memory = memory_budget(loaded.detector.config, limits, settings)
    if memory.total > memory.budget:
        raise ConfigError(
            f"memory_budget_bytes {memory.budget} is too small: bodies {memory.bodies} + "
            f"decoding {memory.decoding} + store {memory.store} + fusion {memory.fusion} = "
            f"{memory.total}; lower max_in_flight, decode_workers, max_store_bytes or "
            "max_vehicles, or raise the budget"
        )
    log.info(
        "model %s from %s, RPN in %s; memory bound %d of %d bytes",
        loaded.model_id,
        settings.weights,
        loaded.detector.rpn.precision,
        memory.total,
        memory.budget,
    )
    return EdgeModel(loaded, settings.weights, limits, body, memory)
