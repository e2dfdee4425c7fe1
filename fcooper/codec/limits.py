"""What a decoder accepts: the bounds checked before the memory they guard is allocated."""

from __future__ import annotations

from dataclasses import dataclass

from fcooper.errors import ConfigError
from fcooper.vocabulary import DTYPES

__all__ = ["DEFAULT_LIMITS", "DTYPES", "MAX_GRID_CELLS", "CodecLimits"]


# Linear keys are gap-coded as unsigned varints and summed in int64: 2**40 cells times the
# largest N keeps every partial sum far from 2**63 (see CodecLimits.__post_init__).
MAX_GRID_CELLS = 1 << 40


@dataclass(frozen=True)
class CodecLimits:
    """Bounds on one decoded frame; the edge publishes them in ``GET /v1/info``.

    max_compressed_bytes:   the body as received (the HTTP layer should cap its reads here too).
    max_decompressed_bytes: the msgpack map after zstd/gzip; decompression stops just past it,
                            so a zip bomb costs at most this much memory.
    max_n:                  voxels, BEV cells, points or boxes in one frame.
    max_channels:           feature channels sent (C, K) and in the full spatial map (S).
    max_grid_cells:         product of the declared grid; bounds a dense map rebuilt from a
                            payload (the ``paper`` preset's grid is 352 x 400 x 10 = 1.4 M).
    dtypes:                 feature encodings accepted, a subset of :data:`DTYPES`.
    """

    max_compressed_bytes: int = 4_000_000
    max_decompressed_bytes: int = 32_000_000
    max_n: int = 500_000
    max_channels: int = 256
    max_grid_cells: int = 1 << 24
    dtypes: tuple[str, ...] = DTYPES

    def __post_init__(self) -> None:
        for name in ("max_compressed_bytes", "max_decompressed_bytes", "max_n", "max_channels"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"CodecLimits.{name} must be a positive int, got {value!r}")
        if not 1 <= self.max_grid_cells <= MAX_GRID_CELLS:
            raise ConfigError(
                f"CodecLimits.max_grid_cells must be in 1..2**40, got {self.max_grid_cells}"
            )
        if self.max_n > 1 << 22:
            # N * 2**40 must stay below 2**63 when gap-coded keys are summed.
            raise ConfigError(f"CodecLimits.max_n must be at most 2**22, got {self.max_n}")
        unknown = set(self.dtypes) - set(DTYPES)
        if unknown or not self.dtypes:
            raise ConfigError(f"CodecLimits.dtypes must be a non-empty subset of {DTYPES}")


DEFAULT_LIMITS = CodecLimits()
