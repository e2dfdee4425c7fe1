"""Strict checks of parsed JSON/YAML values, each failure a :class:`FrameError` naming the file.

The frame formats are small and fixed (docs/formats.md, "Frame directories"), so readers reject
what they do not know (unknown keys, wrong lengths, non-finite numbers) instead of guessing: a
typo in a hand-edited file then fails loudly at the file, not later as a wrong pose.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fcooper.errors import FrameError


def check_keys(
    path: Path,
    obj: object,
    what: str,
    required: Collection[str],
    optional: Collection[str] = (),
) -> dict[str, object]:
    """``obj`` must be a mapping with every ``required`` key and no keys but those + ``optional``.

    ``what`` names the object in messages (``"frame"``, ``"label 3"``).
    """
    if not isinstance(obj, dict):
        raise FrameError(path, f"{what} must be an object, got {type(obj).__name__}")
    allowed = set(required) | set(optional)
    unknown = sorted(str(k) for k in obj if k not in allowed)
    if unknown:
        raise FrameError(
            path, f"unknown key {unknown[0]!r} in {what} (allowed: {', '.join(sorted(allowed))})"
        )
    missing = [k for k in required if k not in obj]
    if missing:
        raise FrameError(path, f"missing key {missing[0]!r} in {what}")
    return obj


def number(path: Path, value: object, name: str) -> float:
    """A finite JSON number (int or float, not bool) as ``float``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise FrameError(path, f"{name} must be a number, got {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise FrameError(path, f"{name} is non-finite ({out})")
    return out


def integer(path: Path, value: object, name: str, minimum: int | None = None) -> int:
    """A JSON integer (not bool, not float), at least ``minimum`` when given."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise FrameError(path, f"{name} must be an integer, got {type(value).__name__}")
    if minimum is not None and value < minimum:
        raise FrameError(path, f"{name} must be >= {minimum}, got {value} (negative)")
    return value


def string(path: Path, value: object, name: str) -> str:
    """A non-empty string."""
    if not isinstance(value, str) or not value:
        raise FrameError(path, f"{name} must be a non-empty string, got {value!r}")
    return value


def vector(path: Path, value: object, name: str, length: int) -> npt.NDArray[np.float64]:
    """A list of exactly ``length`` finite numbers as a ``(length,)`` float64 array."""
    if not isinstance(value, list):
        raise FrameError(
            path, f"{name} must be a list of {length} numbers, got {type(value).__name__}"
        )
    if len(value) != length:
        raise FrameError(path, f"{name} must have length {length}, got {len(value)}")
    return np.array([number(path, v, f"{name}[{i}]") for i, v in enumerate(value)])
