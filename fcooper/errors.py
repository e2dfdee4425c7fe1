"""The error hierarchy of the shared core.

Every error a user can cause (a bad file, a bad option, a bad payload) is one of these, so that
each CLI maps them to an exit code in one place and the edge maps them to HTTP statuses in one
place::

    FCooperError
     ├── InputError          data handed to the vehicle/edge seam is invalid (non-finite
     │    │                  points or pose, a payload that is not one): ``field`` names it
     │    └── CodecError     a wire frame breaks the format or the receiver's limits
     ├── ModelMismatchError  a payload was made by another model, grid or channel count (409)
     ├── SignatureError      a frame's signature is missing, malformed or false; a bad key
     ├── FrameError          a frame directory or file on disk is missing or malformed
     ├── ConfigError         an option or configuration value is out of range
     ├── SimError            the simulator cannot build the requested scene
     └── WeightsError        a checkpoint is missing, corrupt or made for another model
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "CodecError",
    "ConfigError",
    "FCooperError",
    "FrameError",
    "InputError",
    "ModelMismatchError",
    "SignatureError",
    "SimError",
    "WeightsError",
]


class FCooperError(Exception):
    """Base of every error the core raises on purpose."""


class SignatureError(FCooperError):
    """A frame's signature is missing, malformed or does not verify (:mod:`fcooper.signing`),
    or a key file is unreadable or not an Ed25519 key (the message names the file)."""


class FrameError(FCooperError):
    """A frame file or directory is missing or malformed.

    The message always starts with the offending path, then says what is wrong, e.g.
    ``/data/s/car0/000003.bin: 1234 bytes is not a multiple of 16 (float32 N x 4)``.
    """

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class InputError(FCooperError):
    """Data handed to the seam (:mod:`fcooper.vehicle`, :mod:`fcooper.edge`) is invalid.

    ``field`` is the input at fault (``"points"``, ``"pose"``, ``"kind"``, ...), a short fixed word
    fit for a metric label; the message starts with it, e.g. ``points: 3 non-finite values``.
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")


class CodecError(InputError):
    """A wire frame cannot be encoded or decoded (docs/formats.md, "Wire format v1").

    ``field`` is the wire key or stage at fault (``"feats"``, ``"body"``, ``"compression"``, ...);
    the message starts with it, e.g. ``feats: 1234 bytes, expected N*C*2 = 1200 for N=100, C=6,
    f16``.
    """


class ModelMismatchError(FCooperError):
    """A payload was produced by another model than the one asked to use it (the paper's "same
    model" assumption; docs/edge.md, "Errors"): another weights hash, grid or channel count. The
    edge answers 409. ``field`` names the part that differs (``"model"``, ``"grid"``,
    ``"channels"``).
    """

    def __init__(self, field: str, expected: object, got: object) -> None:
        self.field = field
        self.expected = expected
        self.got = got
        super().__init__(f"{field}: this detector expects {expected}, the frame has {got}")


class ConfigError(FCooperError):
    """An option or configuration value is invalid (named in the message)."""


class SimError(FCooperError):
    """The simulator cannot build or render the requested scene."""


class WeightsError(FCooperError):
    """A weights file is missing, corrupt, or does not fit the model it is loaded into."""
