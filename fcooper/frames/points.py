"""LiDAR clouds as KITTI-style ``.bin`` files: raw little-endian float32 ``N x 4``, no header.

Columns are x, y, z (metres, LiDAR frame: x forward, y left, z up) and intensity in [0, 1]
(docs/formats.md). A 0-byte file is a valid empty cloud.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from fcooper.errors import FrameError
from fcooper.frames._io import write_atomic

__all__ = ["check_points", "read_points_bin", "write_points_bin"]

# Intensity is stored as float32; allow the rounding of a value computed in float64 and clipped
# to [0, 1] before the cast, nothing more.
_INTENSITY_TOL = 1e-5

_BYTES_PER_POINT = 16  # 4 x float32


def check_points(path: str | Path, points: npt.NDArray[np.floating]) -> None:
    """Raise :class:`FrameError` (naming ``path``) unless ``points`` is a valid ``(N, 4)`` cloud.

    Valid: 2-D with 4 columns, every value finite, intensity (column 3) in [0, 1].
    """
    if points.ndim != 2 or points.shape[1] != 4:
        raise FrameError(path, f"points must be N x 4 (x, y, z, intensity), got {points.shape}")
    finite = np.isfinite(points)
    if not finite.all():
        row = int(np.flatnonzero(~finite.all(axis=1))[0])
        raise FrameError(path, f"non-finite value (NaN or inf) in point {row} of {len(points)}")
    intensity = points[:, 3]
    bad = (intensity < -_INTENSITY_TOL) | (intensity > 1.0 + _INTENSITY_TOL)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FrameError(
            path, f"intensity {float(intensity[row])} of point {row} is outside [0, 1]"
        )


def read_points_bin(path: str | Path) -> npt.NDArray[np.float32]:
    """Read and validate a ``.bin`` cloud.

    Returns: ``(N, 4)`` float32 x, y, z, intensity — metres, LiDAR frame (a fresh, writable array).
    Raises: :class:`FrameError` for a missing/unreadable file, a byte count that is not a
    multiple of 16, non-finite values or intensity outside [0, 1].
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError as exc:
        raise FrameError(p, "missing file") from exc
    except OSError as exc:
        raise FrameError(p, f"cannot read: {exc}") from exc
    if len(raw) % _BYTES_PER_POINT:
        raise FrameError(
            p, f"{len(raw)} bytes is not a multiple of {_BYTES_PER_POINT} (float32 N x 4)"
        )
    # astype copies: the result owns writable memory instead of viewing the immutable bytes.
    points = np.frombuffer(raw, dtype="<f4").reshape(-1, 4).astype(np.float32)
    check_points(p, points)
    return points


def write_points_bin(path: str | Path, points: npt.NDArray[np.floating]) -> None:
    """Write ``points (N, 4)`` (x, y, z, intensity; LiDAR frame) as little-endian float32.

    The cloud is validated first (:func:`check_points`); float32 input round-trips bit-exactly
    through :func:`read_points_bin`, wider floats are rounded to float32. The file is written
    to a temporary name and renamed, so a concurrent reader never sees half a cloud.
    """
    p = Path(path)
    check_points(p, points)
    data = np.ascontiguousarray(points, dtype="<f4").tobytes()
    write_atomic(p, data)
