"""F-Cooper edge: the shared core that every vehicle and the edge server run.

Subpackages and modules follow the paper's stages (see DESIGN.md §2): ``geometry`` (poses, boxes,
IoU), ``frames`` (frame directories on disk), ``sim`` (the multi-vehicle LiDAR simulator),
``inspection`` and ``bev`` (what a scene holds, and its bird's-eye view).
"""

from fcooper.errors import (
    CodecError,
    ConfigError,
    FCooperError,
    FrameError,
    InputError,
    ModelMismatchError,
    SimError,
    WeightsError,
)

__all__ = [
    "CodecError",
    "ConfigError",
    "FCooperError",
    "FrameError",
    "InputError",
    "ModelMismatchError",
    "SimError",
    "WeightsError",
    "__version__",
]

__version__ = "0.1.0"
