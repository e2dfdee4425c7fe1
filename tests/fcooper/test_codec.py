"""Wire format v1 (docs/formats.md): round trips, every limit, zip bombs, hostile bodies."""

from __future__ import annotations

import contextlib
import struct
import tracemalloc
import zlib
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import msgpack
import numpy as np
import pytest
import torch
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from fcooper.codec import (
    COMPRESSIONS,
    DTYPES,
    BoxesPayload,
    CodecError,
    CodecLimits,
    Payload,
    PointsPayload,
    SpatialPayload,
    VoxelPayload,
    WireFrame,
    decode,
    encode,
)
from fcooper.fusion import sff
from fcooper.model import Detections, VoxelFeatures
from fcooper.voxel import VoxelGrid

FAST = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
POSE = (1.0, -2.0, 0.5, 0.01, -0.02, 1.5)
MiB = 1 << 20


def _frame(payload: Payload, **header: Any) -> WireFrame:
    fields = {"vehicle_id": "car-0.a_1", "seq": 7, "t": 12.25, "pose": POSE, "model": "lite:0a1b"}
    fields.update(header)
    return WireFrame(payload=payload, **fields)


def _voxels(n: int = 10, c: int = 6, grid: tuple[int, int, int] = (8, 8, 4)) -> VoxelPayload:
    rng = np.random.default_rng(n * 100 + c)
    keys = np.sort(rng.choice(grid[0] * grid[1] * grid[2], n, replace=False))
    coords = np.stack([keys % grid[0], keys // grid[0] % grid[1], keys // (grid[0] * grid[1])], 1)
    features = rng.uniform(0, 3, (n, c)).astype(np.float32)
    return VoxelPayload(coords.astype(np.int64), features, grid)


def _cells(n: int = 10, channels: tuple[int, ...] = (3, 1, 4)) -> SpatialPayload:
    rng = np.random.default_rng(n)
    keys = np.sort(rng.choice(16 * 8, n, replace=False))
    cells = np.stack([keys % 16, keys // 16], 1).astype(np.int64)
    features = rng.uniform(0, 3, (n, len(channels))).astype(np.float32)
    return SpatialPayload(cells, features, np.array(channels), (16, 8), 6)


def _wire_map(frame: WireFrame, dtype: str = "f16") -> dict[str, Any]:
    """The msgpack map that ``encode`` writes, to tamper with."""
    raw = zstandard.ZstdDecompressor().decompress(encode(frame, dtype=dtype))
    fields: dict[str, Any] = msgpack.unpackb(raw, raw=False)
    return fields


def _pack(fields: Any) -> bytes:
    return bytes(zstandard.ZstdCompressor().compress(msgpack.packb(fields, use_bin_type=True)))


def _rejects(
    body: bytes | memoryview,
    field: str,
    limits: CodecLimits | None = None,
    match: str | None = None,
) -> str:
    with pytest.raises(CodecError, match=match) as info:
        decode(body, "zstd", limits or CodecLimits())
    assert info.value.field == field, str(info.value)
    assert str(info.value).startswith(f"{field}: ")
    return str(info.value)


# -- round trips -----------------------------------------------------------------------------

_VALUES = st.floats(0, 1e4, width=32, allow_subnormal=False)


@st.composite
def _voxel_payloads(draw: st.DrawFn) -> VoxelPayload:
    grid = draw(st.tuples(*[st.integers(1, 12)] * 3))
    cells = grid[0] * grid[1] * grid[2]
    keys = np.array(draw(st.lists(st.integers(0, cells - 1), unique=True, max_size=40)), np.int64)
    c = draw(st.integers(1, 8))
    features = draw(hnp.arrays(np.float32, (len(keys), c), elements=_VALUES))
    coords = np.stack([keys % grid[0], keys // grid[0] % grid[1], keys // (grid[0] * grid[1])], 1)
    return VoxelPayload(coords.reshape(-1, 3), features, grid)  # keys in drawn (random) order


@st.composite
def _spatial_payloads(draw: st.DrawFn) -> SpatialPayload:
    nx, ny, s = draw(st.integers(1, 20)), draw(st.integers(1, 20)), draw(st.integers(1, 10))
    channels = draw(st.lists(st.integers(0, s - 1), unique=True, min_size=1))
    keys = np.array(draw(st.lists(st.integers(0, nx * ny - 1), unique=True, max_size=40)), np.int64)
    features = draw(hnp.arrays(np.float32, (len(keys), len(channels)), elements=_VALUES))
    cells = np.stack([keys % nx, keys // nx], 1).reshape(-1, 2)
    return SpatialPayload(cells, features, np.array(channels, np.int64), (nx, ny), s)


_FINITE = st.floats(-1e6, 1e6, width=32)


@st.composite
def _points_payloads(draw: st.DrawFn) -> PointsPayload:
    n = draw(st.integers(0, 30))
    return PointsPayload(draw(hnp.arrays(np.float32, (n, 4), elements=_FINITE)))


@st.composite
def _boxes_payloads(draw: st.DrawFn) -> BoxesPayload:
    n = draw(st.integers(0, 30))
    boxes = draw(hnp.arrays(np.float32, (n, 7), elements=_FINITE))
    boxes[:, 3:6] = np.abs(boxes[:, 3:6])
    scores = draw(hnp.arrays(np.float32, (n,), elements=st.floats(0, 1, width=32)))
    return BoxesPayload(boxes, scores)


_SIGMAS = st.floats(0, 1e6)

_PAYLOADS = {
    "voxel": _voxel_payloads(),
    "spatial": _spatial_payloads(),
    "points": _points_payloads(),
    "boxes": _boxes_payloads(),
}


def _key_order(coords: np.ndarray, grid: tuple[int, ...]) -> np.ndarray:
    keys = np.zeros(len(coords), np.int64)
    stride = 1
    for axis, size in enumerate(grid):
        keys += coords[:, axis] * stride
        stride *= size
    return np.argsort(keys)


def _assert_features(got: np.ndarray, sent: np.ndarray, dtype: str) -> None:
    assert got.dtype == np.float32 and got.shape == sent.shape and got.flags.writeable
    if dtype == "f32":
        np.testing.assert_array_equal(got, sent)
    elif dtype == "f16":  # exactly float16's round-to-nearest-even
        np.testing.assert_array_equal(got, sent.astype(np.float16).astype(np.float32))
    else:  # within half a step of the channel's scale = max / 255
        scale = (sent.max(axis=0) if len(sent) else np.zeros(sent.shape[1])) / 255
        assert np.all(np.abs(got - sent) <= scale * 0.5001 + 1e-7 * sent + 1e-40)


@pytest.mark.parametrize("compression", COMPRESSIONS)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", list(_PAYLOADS))
@FAST
@given(data=st.data())
def test_round_trip(kind: str, dtype: str, compression: str, data: st.DataObject) -> None:
    payload = data.draw(_PAYLOADS[kind])
    sigma = data.draw(st.none() | st.tuples(_SIGMAS, _SIGMAS))
    frame = _frame(payload, seq=data.draw(st.integers(0, 2**63 - 1)), pose_sigma=sigma)
    out = decode(encode(frame, compression=compression, dtype=dtype), compression)
    assert (out.vehicle_id, out.seq, out.t, out.pose, out.pose_sigma, out.model, out.kind) == (
        frame.vehicle_id,
        frame.seq,
        frame.t,
        frame.pose,
        sigma,
        frame.model,
        kind,
    )
    got = out.payload
    if isinstance(payload, VoxelPayload | SpatialPayload):
        assert isinstance(got, type(payload))
        sent_coords = payload.coords if isinstance(payload, VoxelPayload) else payload.cells
        got_coords = got.coords if isinstance(got, VoxelPayload) else got.cells  # type: ignore[union-attr]
        order = _key_order(sent_coords, payload.grid)  # decode returns key order
        np.testing.assert_array_equal(got_coords, sent_coords[order])
        assert got_coords.dtype == np.int64 and got.grid == payload.grid
        _assert_features(got.features, payload.features[order], dtype)
        if isinstance(payload, SpatialPayload):
            assert isinstance(got, SpatialPayload)
            np.testing.assert_array_equal(got.channels, payload.channels)
            assert got.num_channels == payload.num_channels
    elif isinstance(payload, PointsPayload):
        assert isinstance(got, PointsPayload)
        np.testing.assert_array_equal(got.points, payload.points)
    else:
        assert isinstance(got, BoxesPayload)
        np.testing.assert_array_equal(got.boxes, payload.boxes)
        np.testing.assert_array_equal(got.scores, payload.scores)


def test_u8_by_hand() -> None:
    """Channel 0 spans [0, 2.55]: scale 0.01, so 1.004 -> q 100 -> 1.0; channel 1 is all zero."""
    payload = VoxelPayload(
        np.array([[0, 0, 0], [1, 0, 0]]),
        np.array([[1.004, 0.0], [2.55, 0.0]], np.float32),
        (2, 1, 1),
    )
    out = decode(encode(_frame(payload), dtype="u8"), "zstd").payload
    assert isinstance(out, VoxelPayload)
    np.testing.assert_allclose(out.features, [[1.0, 0.0], [2.55, 0.0]], rtol=1e-6)


def test_coords_are_one_varint_byte_per_neighbour() -> None:
    """Keys 0, 1, 2, 300: gaps 0, 0, 0, 297 -> 1 + 1 + 1 + 2 bytes of LEB128."""
    coords = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [300 % 20, 300 // 20, 0]])
    payload = VoxelPayload(coords, np.ones((4, 1), np.float32), (20, 20, 1))
    assert _wire_map(_frame(payload))["coords"] == bytes([0, 0, 0, 0xA9, 0x02])


def test_pose_sigma_follows_pose_and_only_when_reported() -> None:
    """An unreported sigma leaves no key, so frames without one are the bytes they always were."""
    reported = _wire_map(_frame(_voxels(), pose_sigma=(0.25, 1.5)))
    keys = list(reported)
    assert keys[keys.index("pose") + 1] == "pose_sigma"
    assert reported["pose_sigma"] == struct.pack("<2d", 0.25, 1.5)
    assert "pose_sigma" not in _wire_map(_frame(_voxels()))
    assert decode(encode(_frame(_voxels())), "zstd").pose_sigma is None


def test_unsized_zstd_frame_decodes() -> None:
    """A client that streams its body writes no content size; that is fine within the cap."""
    raw = msgpack.packb(_wire_map(_frame(_voxels())), use_bin_type=True)
    body = zstandard.ZstdCompressor(write_content_size=False).compress(raw)
    assert zstandard.frame_content_size(body) == -1
    assert len(decode(body, "zstd").payload.features) == 10  # type: ignore[union-attr]


# -- torch containers ------------------------------------------------------------------------


def test_voxel_features_round_trip() -> None:
    grid = VoxelGrid((0.0, 0.0, 0.0), (8.0, 8.0, 4.0), (1.0, 1.0, 1.0))
    coords = torch.tensor([[1, 2, 0], [7, 7, 3], [0, 0, 1]])
    keys = grid.keys(coords)
    order = torch.argsort(keys)
    table = VoxelFeatures(coords[order], keys[order], torch.rand(3, 5))
    out = decode(encode(_frame(VoxelPayload.from_features(table, grid)), dtype="f32"), "zstd")
    assert isinstance(out.payload, VoxelPayload)
    back = out.payload.to_features()
    for a, b in [
        (back.coords, table.coords),
        (back.keys, table.keys),
        (back.features, table.features),
    ]:
        torch.testing.assert_close(a, b)


def test_spatial_map_round_trip_feeds_sff() -> None:
    torch.manual_seed(0)
    S, H, W = 6, 8, 16
    sender = torch.relu(torch.randn(S, H, W)) * (torch.rand(1, H, W) < 0.3)  # sparse, post-ReLU
    channels = [4, 0, 2]
    payload = SpatialPayload.from_map(sender, channels)
    assert payload.grid == (W, H) and payload.num_channels == S
    assert len(payload.cells) == int((sender[channels] != 0).any(dim=0).sum())
    out = decode(encode(_frame(payload), compression="gzip", dtype="f32"), "gzip").payload
    assert isinstance(out, SpatialPayload)
    torch.testing.assert_close(out.to_map(), sender[channels])
    dense = sender.clone()
    dense[[1, 3, 5]] = 0
    torch.testing.assert_close(out.to_map(dense=True), dense)
    grid = VoxelGrid((0.0, 0.0, 0.0), (16.0, 8.0, 2.0), (1.0, 1.0, 2.0))
    receiver = torch.relu(torch.randn(S, H, W))
    chans = torch.from_numpy(out.channels)
    expected = sff(receiver, [(sender[channels], np.eye(4))], grid, torch.tensor(channels))
    torch.testing.assert_close(sff(receiver, [(out.to_map(), np.eye(4))], grid, chans), expected)


def test_from_map_refuses_bad_channels() -> None:
    with pytest.raises(CodecError, match=r"channels: indices must be in 0\.\.3"):
        SpatialPayload.from_map(torch.zeros(4, 2, 2), [1, 4])
    with pytest.raises(CodecError, match="spatial_map"):
        SpatialPayload.from_map(torch.zeros(2, 2))


def test_detections_round_trip() -> None:
    dets = Detections(torch.rand(4, 7), torch.rand(4))
    out = decode(encode(_frame(BoxesPayload.from_detections(dets))), "zstd").payload
    assert isinstance(out, BoxesPayload)
    back = out.to_detections()
    torch.testing.assert_close(back.boxes, dets.boxes)
    torch.testing.assert_close(back.scores, dets.scores)


def test_empty_spatial_map() -> None:
    payload = SpatialPayload.from_map(torch.zeros(4, 3, 5))
    out = decode(encode(_frame(payload), dtype="u8"), "zstd").payload
    assert isinstance(out, SpatialPayload)
    assert out.cells.shape == (0, 2) and out.features.shape == (0, 4)
    assert out.to_map().shape == (4, 3, 5)


# -- limits and malformed fields -------------------------------------------------------------


def _set(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(fields: dict[str, Any]) -> None:
        fields[key] = value

    return edit


def _drop(key: str) -> Callable[[dict[str, Any]], None]:
    return lambda fields: fields.pop(key)  # type: ignore[no-any-return]


def _nan_feats(fields: dict[str, Any]) -> None:
    feats = np.frombuffer(fields["feats"], "<f4").copy()
    feats[3] = np.nan
    fields["feats"] = feats.tobytes()


def _f32(*shape: int, value: float) -> bytes:
    return np.full(shape, value, "<f4").tobytes()


_POINTS = PointsPayload(np.zeros((5, 4), np.float32))
_BOXES = BoxesPayload(np.ones((2, 7), np.float32), np.ones(2, np.float32))
_Edit = Callable[[dict[str, Any]], None]


def _case(
    name: str,
    field: str,
    edit: _Edit | None = None,
    words: str = "",
    *,
    payload: Payload | None = None,
    dtype: str = "f16",
    limits: CodecLimits | None = None,
) -> Any:
    """One hostile frame: ``payload`` (default: 10 voxels x 6 channels on an 8 x 8 x 4 grid)
    encoded as ``dtype``, its wire map changed by ``edit``, decoded under ``limits``."""
    return pytest.param(payload or _voxels(), dtype, edit, limits, field, words, id=name)


_VIOLATIONS = [
    _case("n too large", "n", words="0..10", payload=_voxels(20), limits=CodecLimits(max_n=10)),
    _case("C too large", "channels", payload=_voxels(c=8), limits=CodecLimits(max_channels=4)),
    _case("S too large", "num_channels", payload=_cells(), limits=CodecLimits(max_channels=4)),
    _case("grid too large", "grid", limits=CodecLimits(max_grid_cells=100)),
    _case("bad dtype", "dtype", _set("dtype", "f64"), "f64"),
    _case("dtype refused", "dtype", dtype="f32", limits=CodecLimits(dtypes=("f16",))),
    _case("coord outside grid", "coords", _set("grid", [2, 2, 2]), "grid"),
    _case("key past the grid", "coords", _set("grid", [8, 8, 3]), "outside the grid"),
    _case("NaN in feats", "feats", _nan_feats, "NaN", dtype="f32"),
    _case("negative feature", "feats", _set("feats", _f32(60, value=-1)), "negative", dtype="f32"),
    _case("NaN in pose", "pose", _set("pose", struct.pack("<6d", 0, 0, np.nan, 0, 0, 0))),
    _case("inf time", "t", _set("t", float("inf"))),
    _case(
        "feats length",
        "feats",
        lambda f: f.update(feats=f["feats"][:-2]),
        "feats: 118 bytes, expected N*C*2 = 120 for N=10, C=6, f16",
    ),
    _case("coords length", "coords", lambda f: f.update(coords=f["coords"][:-1])),
    _case("truncated varint", "coords", _set("coords", b"\x80" * 10), "truncated"),
    _case(
        "non-canonical varint", "coords", _set("coords", b"\x85\x00"), "canon", payload=_voxels(1)
    ),
    _case("points length", "points", _set("n", 6), "expected N*4*4 = 96", payload=_POINTS),
    _case("inf in points", "points", _set("points", _f32(5, 4, value=np.inf)), payload=_POINTS),
    _case("score above 1", "scores", _set("scores", _f32(2, value=1.5)), payload=_BOXES),
    _case("negative box size", "boxes", _set("boxes", _f32(2, 7, value=-1)), payload=_BOXES),
    _case("unknown key", "frame", _set("extra", 1), "'extra'"),
    _case("missing key", "seq", _drop("seq"), "missing"),
    _case("missing scales", "scales", _drop("scales"), "missing", dtype="u8"),
    _case("stray scales", "scales", _set("scales", b"\0" * 24), "u8"),
    _case("NaN scale", "scales", _set("scales", _f32(6, value=np.nan)), "NaN", dtype="u8"),
    _case("huge scale", "scales", _set("scales", _f32(6, value=3e38)), "infinite", dtype="u8"),
    _case("wrong version", "v", _set("v", 2), "version 2"),
    _case("missing version", "v", _drop("v"), "missing"),
    _case("wrong kind", "kind", _set("kind", "mesh"), "mesh"),
    _case("missing kind", "kind", _drop("kind"), "missing"),
    _case("kind of other keys", "frame", _set("kind", "points"), "unknown key"),
    _case("bad vehicle_id", "vehicle_id", _set("vehicle_id", "car 0")),
    _case("long vehicle_id", "vehicle_id", _set("vehicle_id", "c" * 65)),
    _case("empty model", "model", _set("model", "")),
    _case("duplicate channels", "channels", _set("channels", [1, 1, 4]), "dup", payload=_cells()),
    _case("channel past S", "channels", _set("channels", [1, 2, 6]), "0..5", payload=_cells()),
    _case("voxel channel gap", "channels", _set("channels", [0, 1, 2, 3, 4, 6]), "0..C-1"),
    _case("channels as bin", "channels", _set("channels", b"\x01"), payload=_cells()),
    _case("seq as str", "seq", _set("seq", "7")),
    _case("negative seq", "seq", _set("seq", -1)),
    _case("n as bool", "n", _set("n", True)),
    _case("grid of floats", "grid", _set("grid", [8.0, 8.0, 4.0])),
    _case("coords as list", "coords", _set("coords", [0, 1]), "bin"),
    _case("negative sigma", "pose_sigma", _set("pose_sigma", struct.pack("<2d", -0.1, 1))),
    _case("NaN sigma", "pose_sigma", _set("pose_sigma", struct.pack("<2d", 0.1, np.nan))),
    _case("huge sigma", "pose_sigma", _set("pose_sigma", struct.pack("<2d", 2e6, 1)), "0..1e+06"),
    _case("short sigma", "pose_sigma", _set("pose_sigma", bytes(8)), "16 bytes"),
    _case("sigma as list", "pose_sigma", _set("pose_sigma", [0.1, 1.0]), "16 bytes"),
    _case("nil sigma", "pose_sigma", _set("pose_sigma", None), "16 bytes"),
]


@pytest.mark.parametrize(("payload", "dtype", "edit", "limits", "field", "words"), _VIOLATIONS)
def test_violation_names_the_field(
    payload: Payload,
    dtype: str,
    edit: _Edit | None,
    limits: CodecLimits | None,
    field: str,
    words: str,
) -> None:
    fields = _wire_map(_frame(payload), dtype)
    if edit is not None:
        edit(fields)
    assert words in _rejects(_pack(fields), field, limits)


def test_size_limits_name_the_body() -> None:
    body = encode(_frame(_voxels(200, 16)), dtype="f32")
    assert len(body) > 1000
    _rejects(body, "body", CodecLimits(max_compressed_bytes=1000), "compressed")
    _rejects(body, "body", CodecLimits(max_decompressed_bytes=1000), "declares")
    gz = encode(_frame(_voxels(200, 16)), compression="gzip", dtype="f32")
    with pytest.raises(CodecError, match="body: decompresses to more than"):
        decode(gz, "gzip", CodecLimits(max_decompressed_bytes=1000))


def test_limits_are_inclusive() -> None:
    """A frame exactly at every limit passes; one unit less refuses it."""
    body = encode(_frame(_voxels(20, 8)))
    raw = len(zstandard.ZstdDecompressor().decompress(body))
    exact = CodecLimits(
        max_compressed_bytes=len(body),
        max_decompressed_bytes=raw,
        max_n=20,
        max_channels=8,
        max_grid_cells=8 * 8 * 4,
    )
    assert len(decode(body, "zstd", exact).payload.features) == 20  # type: ignore[union-attr]
    for name, field in [
        ("max_compressed_bytes", "body"),
        ("max_decompressed_bytes", "body"),
        ("max_n", "n"),
        ("max_channels", "channels"),
        ("max_grid_cells", "grid"),
    ]:
        tighter = replace(exact, **{name: getattr(exact, name) - 1})
        _rejects(body, field, tighter)


def test_unknown_compression() -> None:
    with pytest.raises(CodecError, match="compression: 'br'") as info:
        decode(b"abc", "br")
    assert info.value.field == "compression"
    assert decode(encode(_frame(_voxels()), compression="gzip"), "GZip").seq == 7  # HTTP names


def test_container_bombs_are_refused() -> None:
    fields = _wire_map(_frame(_cells()))
    fields["channels"] = [[0] * 200] * 200  # 200 lists of 200: would be 40k slots
    _rejects(_pack(fields), "frame", match="elements")
    deep = zstandard.ZstdCompressor().compress(b"\x91" * 100_000 + b"\x00")  # 1e5 nested lists
    _rejects(deep, "body", match="msgpack")


def _one_voxel(coords: Any, features: Any, grid: tuple[int, int, int] = (2, 2, 2)) -> WireFrame:
    return _frame(VoxelPayload(np.array(coords), np.array(features, np.float32), grid))


_ENCODE_ERRORS = [
    pytest.param(lambda: encode(_one_voxel([[1, 0, 0]] * 2, [[1.0]] * 2)), "coords", id="dups"),
    pytest.param(lambda: encode(_one_voxel([[2, 0, 0]], [[1.0]])), "coords", id="outside grid"),
    pytest.param(lambda: encode(_one_voxel([[0, 0, 0]], [[np.nan]])), "feats", id="NaN"),
    pytest.param(lambda: encode(_one_voxel([[0, 0, 0]], [[-1.0]])), "feats", id="negative"),
    pytest.param(lambda: encode(_one_voxel([[0, 0, 0]], [[7e4]])), "feats", id="f16 overflow"),
    pytest.param(lambda: encode(_one_voxel([[0, 0, 0]], [[1.0]] * 2)), "coords", id="N mismatch"),
    pytest.param(
        lambda: encode(
            _frame(SpatialPayload(np.zeros((1, 2), int), np.ones((1, 2)), np.array([0]), (2, 2), 3))
        ),
        "channels",
        id="K mismatch",
    ),
    pytest.param(lambda: encode(_frame(_voxels(), vehicle_id="a/b")), "vehicle_id", id="id"),
    pytest.param(lambda: encode(_frame(_voxels(), pose=(0.0,) * 5)), "pose", id="short pose"),
    pytest.param(lambda: encode(_frame(_voxels(), t=float("nan"))), "t", id="NaN time"),
    pytest.param(lambda: encode(_frame(_voxels()), dtype="bf16"), "dtype", id="dtype"),
    pytest.param(lambda: encode(_frame(_voxels()), compression="lz4"), "compression", id="lz4"),
    pytest.param(
        lambda: encode(_frame(_voxels()), compression="gzip", level=12), "level", id="level"
    ),
    *[
        pytest.param(
            lambda sigma=sigma: encode(_frame(_voxels(), pose_sigma=sigma)),
            "pose_sigma",
            id=f"sigma {sigma}",
        )
        for sigma in [(-1.0, 0.0), (0.5, np.nan), (np.inf, 1.0), (2e6, 1.0), (0.5,), ("a", "b")]
    ],
]


@pytest.mark.parametrize(("make", "field"), _ENCODE_ERRORS)
def test_encode_refuses_what_decode_would(make: Callable[[], bytes], field: str) -> None:
    with pytest.raises(CodecError) as info:
        make()
    assert info.value.field == field, str(info.value)


# -- zip bombs -------------------------------------------------------------------------------


def _zstd_frame_declaring(content_size: int, block: bytes) -> bytes:
    """A zstd frame (RFC 8878 §3.1.1) with one raw block and the declared size we choose."""
    magic = struct.pack("<I", 0xFD2FB528)
    descriptor = bytes([0b1100_0000])  # Frame_Content_Size_Flag 3: an 8-byte size field follows
    window = bytes([(20 - 10) << 3])  # Window_Descriptor: 2**20 bytes
    block_header = (1 | (0 << 1) | (len(block) << 3)).to_bytes(3, "little")  # last, raw
    return magic + descriptor + window + struct.pack("<Q", content_size) + block_header + block


def _peak_bytes(run: Callable[[], object]) -> int:
    tracemalloc.start()
    with contextlib.suppress(CodecError):
        run()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


def test_declared_10_gb_is_refused_without_allocating() -> None:
    body = _zstd_frame_declaring(10 * 2**30, bytes(1000))
    assert len(body) < 1100 and zstandard.frame_content_size(body) == 10 * 2**30
    _rejects(body, "body", match="declares 10737418240 bytes")
    assert _peak_bytes(lambda: decode(body, "zstd")) < 100_000


def test_lying_declared_size_is_refused() -> None:
    _rejects(_zstd_frame_declaring(100, bytes(1000)), "body", match="zstd")


def _zstd_zeros_unsized(total: int) -> bytes:
    cobj = zstandard.ZstdCompressor(write_content_size=False).compressobj()
    chunk = bytes(MiB)
    return b"".join(cobj.compress(chunk) for _ in range(total // MiB)) + cobj.flush()


def _gzip_zeros(total: int) -> bytes:
    gz = zlib.compressobj(9, zlib.DEFLATED, 31)
    chunk = bytes(MiB)
    return b"".join(gz.compress(chunk) for _ in range(total // MiB)) + gz.flush()


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_zip_bomb_stops_at_the_cap(compression: str) -> None:
    """64 MiB of zeros in a few kB and no declared size: inflation stops just past the limit."""
    body = _zstd_zeros_unsized(64 * MiB) if compression == "zstd" else _gzip_zeros(64 * MiB)
    assert len(body) < 100_000
    small = CodecLimits(max_decompressed_bytes=MiB)
    with pytest.raises(CodecError, match="body: decompresses to more than the limit"):
        decode(body, compression, small)
    assert _peak_bytes(lambda: decode(body, compression, small)) < 4 * MiB
    assert _peak_bytes(lambda: decode(body, compression)) < 40 * MiB  # default 32 MB cap


# -- hostile and broken bodies ---------------------------------------------------------------


@pytest.mark.parametrize("compression", COMPRESSIONS)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_truncated_body_is_refused(compression: str, data: st.DataObject) -> None:
    body = encode(_frame(_voxels()), compression=compression)
    cut = data.draw(st.integers(0, len(body) - 1))
    with pytest.raises(CodecError):
        decode(body[:cut], compression)


def test_truncated_unsized_zstd_and_trailing_bytes_are_refused() -> None:
    raw = msgpack.packb(_wire_map(_frame(_voxels())), use_bin_type=True)
    body = zstandard.ZstdCompressor(write_content_size=False, write_checksum=True).compress(raw)
    for cut in (len(body) - 1, len(body) - 4, len(body) // 2):
        _rejects(body[:cut], "body")
    _rejects(body + b"\0", "body", match="trailing")
    sized = encode(_frame(_voxels()))
    _rejects(sized + sized, "body")
    gz = encode(_frame(_voxels()), compression="gzip")
    with pytest.raises(CodecError, match="trailing"):
        decode(gz + b"x", "gzip")


_PREFIXES = st.sampled_from([b"", b"\x28\xb5\x2f\xfd", b"\x1f\x8b\x08\x00"])


@pytest.mark.parametrize("compression", COMPRESSIONS)
@settings(max_examples=60, deadline=None)
@given(prefix=_PREFIXES, tail=st.binary(max_size=300))
def test_random_bytes_are_refused(compression: str, prefix: bytes, tail: bytes) -> None:
    with pytest.raises(CodecError):
        decode(prefix + tail, compression)


@settings(max_examples=60, deadline=None)
@given(raw=st.binary(max_size=300))
def test_random_msgpack_bytes_are_refused(raw: bytes) -> None:
    with pytest.raises(CodecError):
        decode(bytes(zstandard.ZstdCompressor().compress(raw)), "zstd")


_MSGPACK_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None)
@given(value=_MSGPACK_VALUES)
def test_random_msgpack_documents_are_refused(value: Any) -> None:
    with pytest.raises(CodecError):
        decode(_pack(value), "zstd")


@pytest.mark.parametrize("dtype", DTYPES)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_corrupted_frames_decode_or_raise_codec_error(dtype: str, data: st.DataObject) -> None:
    """Flip bytes of a valid msgpack map: the result is a frame or a CodecError, nothing else."""
    raw = bytearray(msgpack.packb(_wire_map(_frame(_cells()), dtype), use_bin_type=True))
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    try:
        frame = decode(bytes(zstandard.ZstdCompressor().compress(bytes(raw))), "zstd")
    except CodecError:
        return
    assert isinstance(frame, WireFrame)


_HUGE = bytes(5 * MiB)  # a few kB once compressed, 5 MB once inflated


@pytest.mark.parametrize(
    "key",
    [
        *("v", "vehicle_id", "seq", "t", "pose", "pose_sigma", "kind", "model"),
        *("grid", "n", "channels", "num_channels", "dtype"),
    ],
)
def test_huge_field_is_not_quoted_whole(key: str) -> None:
    """A 5 MB bin where a short value belongs: the message names the field and stays short."""
    fields = _wire_map(_frame(_cells()))
    fields[key] = _HUGE
    message = _rejects(_pack(fields), key)
    assert len(message) < 300, message[:300]


def test_huge_values_in_lists_keys_and_encode_are_not_quoted_whole() -> None:
    fields = _wire_map(_frame(_cells()))
    fields["grid"] = [_HUGE, _HUGE]
    assert len(_rejects(_pack(fields), "grid")) < 300
    hostile: dict[Any, Any] = {**_wire_map(_frame(_cells())), _HUGE: 1}
    assert len(_rejects(_pack(hostile), "frame", match="unknown key bytes of length")) < 300
    headers: list[dict[str, Any]] = [
        {"vehicle_id": "c" * MiB},
        {"seq": 10**5000},  # past 4300 digits an int has no repr at all
        {"model": "m" * MiB},
    ]
    for header in headers:
        with pytest.raises(CodecError) as info:
            encode(_frame(_voxels(), **header))
        assert len(str(info.value)) < 300


def _packed_with_repeat(fields: dict[Any, Any], key: Any, value: Any) -> bytes:
    """``fields`` as a msgpack map with ``key`` written a second time, last, as ``value``."""
    packer = msgpack.Packer(use_bin_type=True)
    raw = packer.pack_map_header(len(fields) + 1)
    for k, v in [*fields.items(), (key, value)]:
        raw += packer.pack(k) + packer.pack(v)
    return bytes(zstandard.ZstdCompressor().compress(raw))


@pytest.mark.parametrize(("key", "value"), [("seq", 8), ("seq", 7), ("vehicle_id", "car1")])
def test_duplicate_keys_are_refused(key: str, value: Any) -> None:
    """msgpack would keep the last value, another parser the first: neither is taken."""
    fields = _wire_map(_frame(_voxels()))
    _rejects(_packed_with_repeat(fields, key, value), "frame", match=f"duplicate key '{key}'")


def test_duplicate_huge_key_is_not_quoted_whole() -> None:
    fields: dict[Any, Any] = {**_wire_map(_frame(_voxels())), _HUGE: 0}
    message = _rejects(_packed_with_repeat(fields, _HUGE, 1), "frame", match="duplicate key")
    assert len(message) < 300


def test_unreadable_buffers_are_refused() -> None:
    body = encode(_frame(_voxels()))
    strided = np.frombuffer(body + body, np.uint8)[::2].data
    _rejects(strided, "body", match="buffer")
    released = memoryview(body)
    released.release()
    _rejects(released, "body", match="buffer")
    with pytest.raises(CodecError, match="body: expected bytes, got str"):
        decode("body", "zstd")  # type: ignore[arg-type]


def test_a_buffer_of_rows_is_read_and_measured_as_bytes() -> None:
    body = encode(_frame(_voxels()))
    rows = np.frombuffer(body, np.uint8).reshape(1, -1).data  # len(rows) == 1
    assert decode(rows, "zstd").seq == 7
    _rejects(rows, "body", CodecLimits(max_compressed_bytes=len(body) - 1), "compressed")


# -- determinism -----------------------------------------------------------------------------


@pytest.mark.parametrize("compression", COMPRESSIONS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_encoding_is_deterministic_and_pure(dtype: str, compression: str) -> None:
    payload = _cells(40)
    for array in (payload.cells, payload.features, payload.channels):
        array.setflags(write=False)  # any write inside encode would raise
    before = [payload.cells.copy(), payload.features.copy(), payload.channels.copy()]
    first = encode(_frame(payload), compression=compression, dtype=dtype)
    assert encode(_frame(payload), compression=compression, dtype=dtype) == first
    for array, copy in zip(
        (payload.cells, payload.features, payload.channels), before, strict=True
    ):
        np.testing.assert_array_equal(array, copy)
    shuffled = np.random.default_rng(0).permutation(40)
    other = SpatialPayload(
        payload.cells[shuffled], payload.features[shuffled], payload.channels, (16, 8), 6
    )
    assert encode(_frame(other), compression=compression, dtype=dtype) == first


def test_a_payload_counts_what_it_carries() -> None:
    rows = np.zeros((5, 3), np.int64)
    assert VoxelPayload(rows, np.zeros((5, 2), np.float32), (4, 4, 2)).elements == 5
    cells = SpatialPayload(rows[:3, :2], np.zeros((3, 1), np.float32), np.arange(1), (4, 4), 8)
    assert cells.elements == 3
    assert PointsPayload(np.zeros((7, 4), np.float32)).elements == 7
    assert BoxesPayload(np.zeros((0, 7), np.float32), np.zeros(0, np.float32)).elements == 0
