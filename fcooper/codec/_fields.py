"""Field rules that encode and decode share: one definition of a valid header, grid, channel list.

Each raises :class:`CodecError` naming the wire key, so a sender and the edge report a bad
field in the same words; a message quotes a value only through :func:`describe`, which keeps it
short whatever the value's size.
"""

from __future__ import annotations

import contextlib
import math
import re
from collections import Counter
from collections.abc import Sequence

import numpy as np

from fcooper.errors import CodecError

_VEHICLE_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_MODEL = re.compile(r"[\x21-\x7e]{1,128}")  # printable ASCII, no spaces
_POSE = np.dtype("<f8")
_MAX_SIGMA = 1e6  # m or degrees: any larger "accuracy" is a broken GPS/IMU, not a measurement
MAX_SEQ = (1 << 63) - 1
_SHOWN = 40  # characters of a value that an error message quotes
_DEPTH = 2  # list levels that an error message looks into


def describe(value: object) -> str:
    """``value`` as an error message quotes it: at most 40 characters of its repr.

    A message must not grow with what was received: a 32 MB bin in ``vehicle_id`` would
    otherwise become a 128-million-character line in the edge's log and reply. Strings, bins and
    lists longer than 40 are named by type and length, and the repr is built only from the parts
    shown, so describing costs little whatever the value holds.
    """
    text = _brief(value, _DEPTH)
    return text if len(text) <= _SHOWN else text[: _SHOWN - 3] + "..."


def _brief(value: object, depth: int) -> str:
    if isinstance(value, str | bytes | bytearray) and len(value) <= _SHOWN:
        return repr(value)
    if isinstance(value, list | tuple) and len(value) <= _SHOWN and depth > 0:
        items = ", ".join(_brief(item, depth - 1) for item in value)
        return f"[{items}]" if isinstance(value, list) else f"({items})"
    if isinstance(value, str | bytes | bytearray | list | tuple | dict | set | frozenset):
        return f"{type(value).__name__} of length {len(value)}"
    if isinstance(value, int) and value.bit_length() > 128:
        # Past 4300 digits Python refuses to print an int at all (ValueError).
        return f"int of {value.bit_length()} bits"
    return repr(value)


def is_int(value: object) -> bool:
    """A Python or numpy integer, not a bool (msgpack's true would pass ``isinstance(_, int)``)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def check_vehicle_id(value: object) -> str:
    if not isinstance(value, str) or not _VEHICLE_ID.fullmatch(value):
        raise CodecError(
            "vehicle_id", f"{describe(value)} is not 1-64 characters of [A-Za-z0-9_.-]"
        )
    return value


def check_model(value: object) -> str:
    if not isinstance(value, str) or not _MODEL.fullmatch(value):
        raise CodecError("model", f"{describe(value)} is not 1-128 printable ASCII characters")
    return value


def check_seq(value: object) -> int:
    if not is_int(value) or not 0 <= value <= MAX_SEQ:  # type: ignore[operator]
        raise CodecError("seq", f"{describe(value)} is not an int in 0..2**63-1")
    return int(value)  # type: ignore[call-overload]


def check_time(value: object) -> float:
    """A finite capture time; an int is taken as a float (encode always writes float64)."""
    t = math.nan
    if is_int(value) or isinstance(value, float | np.floating):
        with contextlib.suppress(OverflowError):  # an int past float's range
            t = float(value)  # type: ignore[arg-type]
    if not math.isfinite(t):
        raise CodecError("t", f"{describe(value)} is not a finite float (seconds)")
    return t


def pose_bytes(pose: Sequence[float]) -> bytes:
    try:
        values = np.asarray(pose, dtype=_POSE)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CodecError("pose", f"expected 6 floats, got {describe(pose)}") from exc
    if values.shape != (6,) or not np.isfinite(values).all():
        raise CodecError(
            "pose", f"expected 6 finite floats x, y, z, roll, pitch, yaw; got {describe(pose)}"
        )
    return values.tobytes()


def pose_from_bytes(value: object) -> tuple[float, float, float, float, float, float]:
    if not isinstance(value, bytes) or len(value) != 6 * _POSE.itemsize:
        raise CodecError("pose", "expected 48 bytes: <f8 x 6 x, y, z, roll, pitch, yaw")
    pose = np.frombuffer(value, dtype=_POSE)
    if not np.isfinite(pose).all():
        raise CodecError("pose", "non-finite value")
    x, y, z, roll, pitch, yaw = (float(p) for p in pose)
    return (x, y, z, roll, pitch, yaw)


def pose_sigma_bytes(sigma: Sequence[float]) -> bytes:
    try:
        values = np.asarray(sigma, dtype=_POSE)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CodecError("pose_sigma", f"expected 2 floats, got {describe(sigma)}") from exc
    if values.shape != (2,) or not _sane_sigma(values):
        raise CodecError(
            "pose_sigma",
            f"expected 2 floats in 0..{_MAX_SIGMA:g} (m, degrees); got {describe(sigma)}",
        )
    return values.tobytes()


def pose_sigma_from_bytes(value: object) -> tuple[float, float]:
    if not isinstance(value, bytes) or len(value) != 2 * _POSE.itemsize:
        raise CodecError("pose_sigma", "expected 16 bytes: <f8 x 2 (m, degrees)")
    sigma = np.frombuffer(value, dtype=_POSE)
    if not _sane_sigma(sigma):
        raise CodecError("pose_sigma", f"values must be finite and in 0..{_MAX_SIGMA:g}")
    return (float(sigma[0]), float(sigma[1]))


def _sane_sigma(values: np.ndarray) -> bool:
    """Finite, >= 0 and at most 1e6: an edge gates neighbours by comparing against it."""
    return bool(np.all((values >= 0) & (values <= _MAX_SIGMA)))  # False for NaN too


def check_detections(boxes: np.ndarray, scores: np.ndarray) -> None:
    if bool((boxes[:, 3:6] < 0).any()):
        raise CodecError("boxes", "negative box size (l, w, h)")
    if bool(((scores < 0) | (scores > 1)).any()):
        raise CodecError("scores", "value outside [0, 1]")


def check_grid(grid: object, dims: int, max_cells: int) -> tuple[int, ...]:
    if not isinstance(grid, list | tuple) or len(grid) != dims or not all(map(is_int, grid)):
        raise CodecError("grid", f"expected {dims} ints, got {describe(grid)}")
    cells = 1
    for size in grid:
        if size < 1:
            raise CodecError("grid", f"sizes must be >= 1, got {describe(list(grid))}")
        cells *= size
    if cells > max_cells:
        raise CodecError(
            "grid", f"{describe(list(grid))} has {describe(cells)} cells, limit {max_cells}"
        )
    return tuple(int(s) for s in grid)


def check_channels(
    channels: list[int], kind: str, total: int | None, max_channels: int | None
) -> list[int]:
    """Channel indices: unique ints (at most ``max_channels``); voxel: exactly 0..C-1 in order;
    spatial: each in 0..total-1."""
    if not all(map(is_int, channels)):
        raise CodecError("channels", "expected a list of ints")
    if not channels or (max_channels is not None and len(channels) > max_channels):
        raise CodecError("channels", f"{len(channels)} channels, expected 1..{max_channels}")
    values = [int(c) for c in channels]
    if kind == "voxel":
        if values != list(range(len(values))):
            raise CodecError("channels", "a voxel payload carries all C channels, 0..C-1 in order")
        return values
    if len(set(values)) != len(values):
        repeated = next(c for c, count in Counter(values).items() if count > 1)
        raise CodecError("channels", f"duplicate channel index {describe(repeated)}")
    top = total if total is not None else 0
    if min(values) < 0 or max(values) >= top:
        raise CodecError("channels", f"indices must be in 0..{top - 1} (num_channels = {top})")
    return values


def check_num_channels(value: object, max_channels: int | None) -> int:
    top = max_channels if max_channels is not None else MAX_SEQ
    if not is_int(value) or not 1 <= value <= top:  # type: ignore[operator]
        raise CodecError("num_channels", f"{describe(value)} is not an int in 1..{top}")
    return int(value)  # type: ignore[call-overload]
