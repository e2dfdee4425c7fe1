"""F-Cooper edge: the shared core that every vehicle and the edge server run ("same model").

The runtime core, what a vehicle and the edge execute (none of it imports the lab):

- ``geometry``: poses, SE(3), box formats, rotated IoU; ``frames``: frame directories on disk;
  ``mounting``: a cloud levelled to the detector's sensor height and attitude; ``vocabulary``:
  the wire's kinds, compressions and feature encodings (no torch);
- ``voxel``: points -> voxels; ``model``: the VoxelNet-style detector, stage by stage;
- ``fusion``: VFF, SFF, raw and late fusion as tensor functions; ``reducers``: channel and
  foreground selection; ``codec``: wire format v1;
- the seam: ``vehicle`` (points -> payload) and ``edge`` (payloads -> boxes, who was fused
  and why), ``area`` (one capture slot's payloads -> the area's boxes and every vehicle's
  answer, one detector pass per tile), ``footprint`` (no detection of a vehicle's own car in
  its answer), and ``cooperative`` (both, over the codec, for frames on disk);
- ``signing``: per-vehicle Ed25519 frame signatures; ``errors``: the error tree every boundary
  maps once; ``heap``: the allocator setting a process running the detector starts with.

Beside it: ``sim`` (the multi-vehicle LiDAR simulator), ``lab`` (the offline lab: samples,
datasets, training, evaluation, reports, inspection) and ``cli`` (the ``fcooper`` command).
"""

from fcooper.errors import (
    CodecError,
    ConfigError,
    FCooperError,
    FrameError,
    InputError,
    ModelMismatchError,
    SignatureError,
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
    "SignatureError",
    "SimError",
    "WeightsError",
    "__version__",
]

__version__ = "0.1.0"
