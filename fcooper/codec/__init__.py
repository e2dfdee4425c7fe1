"""Wire format v1 (docs/formats.md): one vehicle frame as one compressed msgpack map.

The HTTP body is the map, compressed whole (``Content-Encoding: zstd`` or ``gzip``). Arrays are
msgpack ``bin`` of little-endian numbers, never lists of floats; ``pose`` too::

    zstd | gzip ( msgpack map {
      "v":            1                         int, wire version (anything else is refused)
      "vehicle_id":   "car0"                    str [A-Za-z0-9_.-]{1,64}
      "seq":          17                        int >= 0, increasing per vehicle
      "t":            12.0                      float64, capture time (s, shared clock)
      "pose":         bin 48                    <f8 x 6: x, y, z, roll, pitch, yaw of the LiDAR
                                                in the world frame (m, rad)
      "pose_sigma":   bin 16                    optional, <f8 x 2: the sender's reported GPS/IMU
                                                accuracy of pose, position (m) and orientation
                                                (deg), each finite in 0..1e6; left out when
                                                not reported
      "kind":         "voxel" | "spatial" | "points" | "boxes"
      "model":        "lite:0123abcd"           str, preset + weights hash (printable ASCII)
      -- kind "voxel" (VFF) and "spatial" (SFF) --
      "grid":         [nx, ny, nz] | [nx, ny]   ints: the grid the coordinates index
      "n":            N                         voxels / BEV cells sent
      "coords":       bin                       N sorted linear keys (voxel ix + nx*(iy + ny*iz),
                                                cell ix + nx*iy), gap-coded g0 = k0,
                                                gi = ki - k(i-1) - 1, unsigned LEB128 varints
      "channels":     [c0, c1, ...]             K channel indices sent (voxel: 0..C-1)
      "num_channels": S                         spatial only: channels of the full map
      "dtype":        "f32" | "f16" | "u8"
      "scales":       bin                       u8 only: <f4 x K, x = q * scale per channel
      "feats":        bin                       N x K row-major, <f4 | <f2 | u1, row i <-> key i
      -- kind "points" (raw fusion) --
      "n":            N
      "points":       bin                       <f4 N x 4: x, y, z, intensity (m, LiDAR frame)
      -- kind "boxes" (late fusion) --
      "n":            N
      "boxes":        bin                       <f4 N x 7: x, y, z, l, w, h, yaw (m, rad)
      "scores":       bin                       <f4 N, in [0, 1]
    } )

Keys are written in this order and ``t`` as float64, so encoding is deterministic; the decoder
accepts any order but exactly this key set for the kind (``pose_sigma`` may be left out), each
key once: a repeated key is refused, not resolved, so no two readers see different frames. Why
each choice: ``_coords`` (keys), ``_feats`` (dtypes, the u8 scheme), ``_compression`` (the
inflate cap); ``wire`` checks fields.

Modules: ``frame`` (the decoded frame and its four payloads), ``wire`` (encode, decode and the
field checks), ``limits`` (what a decoder accepts); the private ``_coords``, ``_feats``,
``_compression`` and ``_fields`` say why each encoding is what it is.

A vehicle (:func:`fcooper.vehicle.extract` builds the payload from a LiDAR frame)::

    payload = VoxelPayload.from_features(table, detector.config.grid)   # or SpatialPayload.from_map
    frame = WireFrame(vehicle_id, seq, t, pose, model_id, payload, pose_sigma=(0.3, 0.5))
    body = encode(frame, dtype="f16")

The edge, with ``Content-Encoding`` as ``compression``::

    frame = decode(body, compression, limits)      # CodecError(field, problem) on any violation
    table = frame.payload.to_features()            # or .to_map(), .to_detections(), .points
"""

from fcooper.codec._compression import COMPRESSIONS
from fcooper.codec.frame import (
    KINDS,
    WIRE_VERSION,
    BoxesPayload,
    Payload,
    PointsPayload,
    SpatialPayload,
    VoxelPayload,
    WireFrame,
)
from fcooper.codec.limits import DEFAULT_LIMITS, DTYPES, CodecLimits
from fcooper.codec.wire import decode, encode
from fcooper.errors import CodecError

__all__ = [
    "COMPRESSIONS",
    "DEFAULT_LIMITS",
    "DTYPES",
    "KINDS",
    "WIRE_VERSION",
    "BoxesPayload",
    "CodecError",
    "CodecLimits",
    "Payload",
    "PointsPayload",
    "SpatialPayload",
    "VoxelPayload",
    "WireFrame",
    "decode",
    "encode",
]
