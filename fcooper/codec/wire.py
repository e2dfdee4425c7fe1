"""encode / decode: a :class:`WireFrame` <-> one compressed msgpack map (layout in the package doc).

Both directions check the same rules, so whatever :func:`encode` accepts :func:`decode` returns
(within the dtype's precision), and a sender learns of a bad frame before the radio does.
:func:`decode` trusts nothing: every length, count and index is checked against the frame's own
header and the :class:`CodecLimits` before memory in proportion to it is allocated, and any
failure of the libraries below (msgpack, zstd, zlib) comes out as one :class:`CodecError`.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import msgpack
import numpy as np

from fcooper.codec import _coords, _feats, _fields
from fcooper.codec._compression import check_options, compress, decompress
from fcooper.codec.frame import (
    KINDS,
    WIRE_VERSION,
    BoxesPayload,
    FloatArray,
    Payload,
    PointsPayload,
    SpatialPayload,
    VoxelPayload,
    WireFrame,
)
from fcooper.codec.limits import DEFAULT_LIMITS, DTYPES, MAX_GRID_CELLS, CodecLimits
from fcooper.errors import CodecError

__all__ = ["decode", "encode"]

_MAX_STR = 128
_MAX_KEYS = 32

_HEADER = ("v", "vehicle_id", "seq", "t", "pose", "kind", "model")
_OPTIONAL = ("pose_sigma",)  # header keys a sender may leave out
_FEATURE_KEYS = ("grid", "n", "coords", "channels", "dtype", "feats")
_KEYS: dict[str, tuple[str, ...]] = {
    "voxel": _HEADER + _FEATURE_KEYS,
    "spatial": (*_HEADER, *_FEATURE_KEYS, "num_channels"),
    "points": (*_HEADER, "n", "points"),
    "boxes": (*_HEADER, "n", "boxes", "scores"),
}


def encode(
    frame: WireFrame, *, compression: str = "zstd", dtype: str = "f16", level: int = 1
) -> bytes:
    """The compressed body of ``frame``: send it with ``Content-Encoding: <compression>``.

    compression: ``"zstd"`` (levels 1-22) or ``"gzip"`` (1-9). Level 1 is the default: on
                 f16 and u8 VFF/SFF payloads of the lite preset (HDL-64 and VLP-16 frames) zstd 1
                 came out 1-5 % smaller and 1.2-1.5x faster end to end than zstd 3; float
                 mantissas leave little for a deeper match search to find.
    dtype:       feature encoding for voxel and spatial payloads, ``"f32" | "f16" | "u8"``;
                 points and boxes are always float32.
    Deterministic for given inputs and library versions; the frame's arrays are not modified.
    Raises :class:`CodecError` naming the field when the frame breaks the format.
    """
    if dtype not in DTYPES:
        raise CodecError("dtype", f"{_fields.describe(dtype)} is not one of {list(DTYPES)}")
    compression = check_options(compression, level)
    payload = _payload_fields(frame.payload, dtype)
    fields: dict[str, Any] = {
        "v": WIRE_VERSION,
        "vehicle_id": _fields.check_vehicle_id(frame.vehicle_id),
        "seq": _fields.check_seq(frame.seq),
        "t": _fields.check_time(frame.t),
        "pose": _fields.pose_bytes(frame.pose),
    }
    if frame.pose_sigma is not None:
        fields["pose_sigma"] = _fields.pose_sigma_bytes(frame.pose_sigma)
    fields.update(kind=frame.kind, model=_fields.check_model(frame.model), **payload)
    # Keys in a fixed order and t as float64: msgpack output is then a function of the frame.
    body = msgpack.packb(fields, use_bin_type=True)
    return compress(body, compression, level)


def decode(
    body: bytes | bytearray | memoryview, compression: str, limits: CodecLimits = DEFAULT_LIMITS
) -> WireFrame:
    """The frame in ``body``, compressed as ``compression`` (the request's Content-Encoding).

    Checks, in order: the body's size, the inflated size (refused while inflating), the msgpack
    structure, the version, the kind and its exact key set, then each field. Raises
    :class:`CodecError` naming the field on any violation, never another exception.
    """
    data = _readable(body)
    if len(data) > limits.max_compressed_bytes:
        raise CodecError(
            "body", f"{len(data)} bytes compressed, limit {limits.max_compressed_bytes}"
        )
    raw = decompress(data, compression, limits.max_decompressed_bytes)
    fields = _unpack(raw, limits)
    kind = _check_keys(fields)
    vehicle_id = _fields.check_vehicle_id(fields["vehicle_id"])
    seq = _fields.check_seq(fields["seq"])
    t = _fields.check_time(fields["t"])
    pose = _fields.pose_from_bytes(fields["pose"])
    pose_sigma = (
        _fields.pose_sigma_from_bytes(fields["pose_sigma"]) if "pose_sigma" in fields else None
    )
    model = _fields.check_model(fields["model"])
    payload: Payload
    if kind in ("voxel", "spatial"):
        payload = _feature_payload(kind, fields, limits)
    elif kind == "points":
        n = _count(fields, limits)
        payload = PointsPayload(_float_rows(fields, "points", n, 4))
    else:
        n = _count(fields, limits)
        boxes = _float_rows(fields, "boxes", n, 7)
        scores = _float_rows(fields, "scores", n, 1).reshape(n)
        _fields.check_detections(boxes, scores)
        payload = BoxesPayload(boxes, scores)
    return WireFrame(vehicle_id, seq, t, pose, model, payload, pose_sigma)


# -- structure -------------------------------------------------------------------------------


def _readable(body: object) -> memoryview:
    """``body`` as one flat run of bytes, or CodecError: a strided or released memoryview
    would otherwise fail inside zstd or zlib with BufferError or ValueError, and a view of wider
    items would have ``len`` count items rather than the bytes the size limit is about."""
    if not isinstance(body, bytes | bytearray | memoryview):
        raise CodecError("body", f"expected bytes, got {type(body).__name__}")
    try:
        return memoryview(body).cast("B")
    except (TypeError, ValueError, BufferError) as exc:
        raise CodecError("body", f"not a readable buffer: {exc}") from exc


class _ContainerBudget:
    """msgpack list/map hooks that cap the elements of all containers together.

    msgpack turns one byte into an 8-byte list slot (and more for the objects in it), so 32 MB
    of nested lists could take a gigabyte. A frame has one map and two short lists: completed
    containers are counted here, and the open ones are at most msgpack's nesting depth times
    ``max_array_len``, so what decoding builds stays small whatever the body holds.
    """

    def __init__(self, budget: int) -> None:
        self.left = budget

    def __call__(self, container: Any) -> Any:
        self.left -= len(container)
        if self.left < 0:
            raise CodecError("frame", "more list or map elements than any frame has")
        return container

    def map(self, pairs: list[tuple[Any, Any]]) -> dict[Any, Any]:
        """A map from its key-value pairs, refused when a key repeats: msgpack would keep the
        last value and another parser the first, so two readers could see different frames."""
        fields = dict(self(pairs))
        if len(fields) < len(pairs):
            counts = Counter(key for key, _ in pairs)
            repeated = next(key for key, count in counts.items() if count > 1)
            raise CodecError("frame", f"duplicate key {_fields.describe(repeated)}")
        return fields


def _unpack(raw: bytes | bytearray, limits: CodecLimits) -> dict[str, Any]:
    budget = _ContainerBudget(_MAX_KEYS + 2 * limits.max_channels + 8)
    try:
        fields = msgpack.unpackb(
            raw,
            raw=False,
            strict_map_key=True,
            use_list=True,
            list_hook=budget,
            object_pairs_hook=budget.map,
            max_str_len=_MAX_STR,
            max_bin_len=limits.max_decompressed_bytes,
            max_array_len=max(limits.max_channels, 8),
            max_map_len=_MAX_KEYS,
            max_ext_len=0,
        )
    except (ValueError, TypeError, OverflowError, msgpack.UnpackException) as exc:
        raise CodecError("body", f"not a valid msgpack document: {exc}") from exc
    if not isinstance(fields, dict):
        raise CodecError("frame", f"expected a msgpack map, got {type(fields).__name__}")
    return fields


def _check_keys(fields: dict[str, Any]) -> str:
    """Version, kind and the exact key set; returns the kind."""
    if "v" not in fields:
        raise CodecError("v", "missing")
    if not _fields.is_int(fields["v"]) or fields["v"] != WIRE_VERSION:
        raise CodecError(
            "v", f"version {_fields.describe(fields['v'])} is not supported (this codec reads 1)"
        )
    if "kind" not in fields:
        raise CodecError("kind", "missing")
    kind = fields["kind"]
    if kind not in KINDS:
        raise CodecError("kind", f"{_fields.describe(kind)} is not one of {list(KINDS)}")
    expected = _KEYS[kind]
    allowed = (*expected, *_OPTIONAL)
    if kind in ("voxel", "spatial"):
        allowed += ("scales",)
    unknown = [key for key in fields if key not in allowed]
    if unknown:
        raise CodecError("frame", f"unknown key {_fields.describe(unknown[0])} for kind {kind}")
    for key in expected:
        if key not in fields:
            raise CodecError(key, "missing")
    return str(kind)


def _count(fields: dict[str, Any], limits: CodecLimits) -> int:
    n = fields["n"]
    if not _fields.is_int(n) or not 0 <= n <= limits.max_n:
        raise CodecError("n", f"{_fields.describe(n)} is not an int in 0..{limits.max_n}")
    return int(n)


def _bin(fields: dict[str, Any], key: str) -> bytes:
    value = fields[key]
    if not isinstance(value, bytes):
        raise CodecError(key, f"expected msgpack bin, got {type(value).__name__}")
    return value


def _float_rows(fields: dict[str, Any], key: str, n: int, width: int) -> np.ndarray:
    """A ``<f4 (n, width)`` array, length-checked first, then checked finite."""
    data = _bin(fields, key)
    if len(data) != 4 * n * width:
        raise CodecError(
            key, f"{len(data)} bytes, expected N*{width}*4 = {4 * n * width} for N={n}, f32"
        )
    out = np.frombuffer(data, dtype="<f4").astype(np.float32).reshape(n, width)
    if not np.isfinite(out).all():
        raise CodecError(key, "non-finite value")
    return out


# -- feature payloads ------------------------------------------------------------------------


def _host_floats(values: object, field: str, width: int) -> FloatArray:
    """``values`` as a C-contiguous float32 ``(N, width)`` copy or view, checked finite."""
    array = np.asarray(values)
    if array.ndim != 2 or array.shape[1] != width or array.dtype.kind not in "fiu":
        raise CodecError(field, f"expected numbers (N, {width}), got {array.dtype} {array.shape}")
    array = np.ascontiguousarray(array, dtype=np.float32)
    if not np.isfinite(array).all():
        raise CodecError(field, "non-finite value")
    return array


def _payload_fields(payload: Payload, dtype: str) -> dict[str, Any]:
    """The wire fields of ``payload`` in wire order, checked as :func:`decode` would check them
    (bar the receiver's limits, which only the receiver knows)."""
    if isinstance(payload, PointsPayload):
        points = _host_floats(payload.points, "points", 4)
        return {"n": len(points), "points": points.astype("<f4").tobytes()}
    if isinstance(payload, BoxesPayload):
        boxes = _host_floats(payload.boxes, "boxes", 7)
        scores = _host_floats(np.asarray(payload.scores).reshape(-1, 1), "scores", 1)
        if len(scores) != len(boxes):
            raise CodecError("scores", f"{len(scores)} scores for {len(boxes)} boxes")
        _fields.check_detections(boxes, scores)
        return {
            "n": len(boxes),
            "boxes": boxes.astype("<f4").tobytes(),
            "scores": scores.astype("<f4").tobytes(),
        }
    if isinstance(payload, VoxelPayload):
        coords, total = payload.coords, None
    elif isinstance(payload, SpatialPayload):
        coords, total = payload.cells, _fields.check_num_channels(payload.num_channels, None)
    else:
        raise CodecError("kind", f"not a payload: {type(payload).__name__}")
    grid = _fields.check_grid(payload.grid, 3 if payload.kind == "voxel" else 2, MAX_GRID_CELLS)
    features = np.asarray(payload.features)
    if features.ndim != 2 or features.dtype.kind != "f":
        raise CodecError("feats", f"expected floats (N, C), got {features.dtype} {features.shape}")
    features = np.ascontiguousarray(features, dtype=np.float32)
    n, k = features.shape
    if isinstance(payload, VoxelPayload):
        channels = list(range(k))
    else:
        channels = np.asarray(payload.channels).reshape(-1).tolist()
        if len(channels) != k:
            raise CodecError("channels", f"{len(channels)} channels for features with C={k}")
    channels = _fields.check_channels(channels, payload.kind, total, None)
    order, keys = _coords.sorted_keys(coords, grid, n)
    if order is not None:
        features = features[order]
    peak = _feats.check_features(features, "feats")
    feats, scales = _feats.pack_features(features, dtype, peak)
    fields: dict[str, Any] = {
        "grid": list(grid),
        "n": n,
        "coords": _coords.encode_keys(keys),
        "channels": channels,
    }
    if total is not None:
        fields["num_channels"] = total
    fields["dtype"] = dtype
    if scales is not None:
        fields["scales"] = scales
    fields["feats"] = feats
    return fields


def _feature_payload(
    kind: str, fields: dict[str, Any], limits: CodecLimits
) -> VoxelPayload | SpatialPayload:
    """Decode a voxel or spatial payload: every count and length before any array."""
    grid = _fields.check_grid(fields["grid"], 3 if kind == "voxel" else 2, limits.max_grid_cells)
    n = _count(fields, limits)
    total = (
        _fields.check_num_channels(fields["num_channels"], limits.max_channels)
        if kind == "spatial"
        else None
    )
    raw_channels = fields["channels"]
    if not isinstance(raw_channels, list):
        raise CodecError("channels", f"expected a list of ints, got {type(raw_channels).__name__}")
    channels = _fields.check_channels(raw_channels, kind, total, limits.max_channels)
    dtype = fields["dtype"]
    if dtype not in limits.dtypes:
        raise CodecError("dtype", f"{_fields.describe(dtype)} is not one of {list(limits.dtypes)}")
    scales = fields.get("scales")
    if dtype == "u8" and scales is None:
        raise CodecError("scales", "missing (required with dtype u8)")
    if dtype != "u8" and scales is not None:
        raise CodecError("scales", f"only sent with dtype u8, not {dtype}")
    keys = _coords.decode_keys(_bin(fields, "coords"), n, grid)
    if scales is not None:
        scales = _bin(fields, "scales")
    features = _feats.unpack_features(_bin(fields, "feats"), scales, n, len(channels), dtype)
    coords = _coords.unravel_keys(keys, grid)
    if kind == "voxel":
        return VoxelPayload(coords, features, (grid[0], grid[1], grid[2]))
    assert total is not None
    return SpatialPayload(
        cells=coords,
        features=features,
        channels=np.asarray(channels, dtype=np.int64),
        grid=(grid[0], grid[1]),
        num_channels=total,
    )
