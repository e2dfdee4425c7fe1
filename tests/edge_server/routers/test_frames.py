"""POST /v1/frames: the answer's schema, every fusion mode, and every class of bad input
refused with its status and a message naming the problem, a valid frame still served after."""

from __future__ import annotations

import gzip
import math
import struct
from collections.abc import Callable
from typing import Any

import httpx
import msgpack
import numpy as np
import pytest
import zstandard

from edge_server.app import create_app
from fcooper.codec import SpatialPayload, WireFrame, encode
from fcooper.signing import HEADERS, sign_frame

from ..conftest import EdgeFactory, Fleet, running

pytestmark = pytest.mark.asyncio

STAGES = {
    "receive",
    "decode",
    "slot_wait",
    "queue",
    "fuse",
    "middle",
    "rpn",
    "nms",
    "refine",
    "total",
}
# The agreed answer of POST /v1/frames (load generators are written against it).
SCHEMA = {"vehicle_id", "seq", "t", "mode", "boxes", "world_boxes", "scores", "fused"}
SCHEMA |= {"skipped", "times_ms", "seen_by"}


def _mutate(body: bytes, change: Callable[[dict[str, Any]], None]) -> bytes:
    """The frame in ``body`` with its msgpack map changed, re-encoded as a sender would."""
    fields = msgpack.unpackb(zstandard.ZstdDecompressor().decompress(body), raw=False)
    change(fields)
    return zstandard.ZstdCompressor().compress(msgpack.packb(fields, use_bin_type=True))


async def _post(
    client: httpx.AsyncClient, fleet: Fleet, vid: str, seq: int, body: bytes, **headers: str
) -> httpx.Response:
    """Post ``body`` signed correctly by ``vid`` as frame ``seq`` (capture time ``seq``), with
    ``headers`` (a Content-Encoding among them is signed)."""
    encoding = headers.get("Content-Encoding", "zstd")
    signed = fleet.headers(vid, seq, float(seq), body, encoding=encoding) | headers
    return await client.post("/v1/frames", content=body, headers=signed)


async def test_a_frame_is_answered_in_the_agreed_schema(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as client:
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=4.0, seed=1))
        response = await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
    assert response.status_code == 200, response.text
    answer = response.json()
    assert set(answer) == SCHEMA
    assert (answer["vehicle_id"], answer["seq"], answer["t"], answer["mode"]) == (
        "car0",
        0,
        0,
        "vff",
    )
    assert answer["fused"] == ["car1"] and answer["skipped"] == []
    assert len(answer["boxes"]) == len(answer["world_boxes"]) == len(answer["scores"]) > 0
    assert all(len(b) == 7 for b in answer["boxes"] + answer["world_boxes"])
    # The receiver sits at x = 0 with no rotation: world = LiDAR frame + (0, 0, 1.7).
    np.testing.assert_allclose(
        np.array(answer["world_boxes"]) - np.array(answer["boxes"]),
        np.tile([0, 0, 1.7, 0, 0, 0, 0], (len(answer["boxes"]), 1)),
        atol=1e-4,
    )
    assert set(answer["times_ms"]) == STAGES
    assert answer["times_ms"]["total"] >= answer["times_ms"]["rpn"] > 0
    assert 0 <= answer["times_ms"]["receive"] < answer["times_ms"]["total"]


@pytest.mark.parametrize(
    ("kind", "mode", "stages"),
    [
        ("voxel", "vff", {"fuse", "middle", "rpn", "nms", "refine"}),
        ("spatial", "sff", {"fuse", "rpn", "nms", "refine"}),
        ("points", "raw", {"fuse", "voxelize", "vfe", "middle", "rpn", "nms", "refine"}),
        ("boxes", "late", {"fuse"}),
    ],
)
async def test_every_kind_is_fused_with_its_neighbour(
    edge: EdgeFactory, fleet: Fleet, kind: str, mode: str, stages: set[str]
) -> None:
    async with edge() as client:
        first = await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, kind=kind, seed=1))
        second = await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0, kind=kind, x=3.0))
    assert first.status_code == second.status_code == 200, second.text
    assert second.json()["mode"] == mode and second.json()["fused"] == ["car1"]
    assert set(second.json()["times_ms"]) == stages | {
        "receive",
        "decode",
        "slot_wait",
        "queue",
        "total",
    }


async def test_skipped_neighbours_say_why(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as client:
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, kind="spatial"))
        await client.post("/v1/frames", **fleet.upload("car2", 0, 0.0, x=500.0))
        await client.post("/v1/frames", **fleet.upload("car3", 0, 0.5))
        answer = (await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))).json()
    assert answer["fused"] == []
    reasons = {s["vehicle_id"]: s["reason"] for s in answer["skipped"]}
    assert reasons == {"car1": "kind", "car2": "range", "car3": "skew"}


# Bodies of frame seq 1 (headers: seq 1, t 1.0), each breaking one rule.


def _random_bytes(fleet: Fleet) -> bytes:
    return np.random.default_rng(0).bytes(500)


def _truncated_msgpack(fleet: Fleet) -> bytes:
    raw = zstandard.ZstdDecompressor().decompress(fleet.body("car0", 1, 1.0))
    return zstandard.ZstdCompressor().compress(raw[:200])


def _wrong_type(fleet: Fleet) -> bytes:
    return _mutate(fleet.body("car0", 1, 1.0), lambda fields: fields.update(n="many"))


def _nan_feature(fleet: Fleet) -> bytes:
    def change(fields: dict[str, Any]) -> None:
        fields["feats"] = struct.pack("<e", math.nan) + fields["feats"][2:]

    return _mutate(fleet.body("car0", 1, 1.0), change)


def _inf_pose(fleet: Fleet) -> bytes:
    def change(fields: dict[str, Any]) -> None:
        fields["pose"] = struct.pack("<6d", math.inf, 0, 0, 0, 0, 0)

    return _mutate(fleet.body("car0", 1, 1.0), change)


def _outside_the_grid(fleet: Fleet) -> bytes:
    def change(fields: dict[str, Any]) -> None:
        # The first key gap becomes 2**21 - 1 (LEB128 ff ff 7f): far past the tiny grid.
        fields["coords"] = bytes([0xFF, 0xFF, 0x7F]) + fields["coords"][1:]

    return _mutate(fleet.body("car0", 1, 1.0), change)


def _wrong_model(fleet: Fleet) -> bytes:
    return fleet.body("car0", 1, 1.0, model="tiny:0123abcd")


def _huge_grid(fleet: Fleet) -> bytes:
    """A few hundred bytes declaring a 4096 x 4096 BEV grid (0.5 GB once to_map() runs)."""
    payload = SpatialPayload(
        cells=np.array([[4095, 4095]]),
        features=np.ones((1, 16), np.float32),
        channels=np.arange(16),
        grid=(4096, 4096),
        num_channels=16,
    )
    pose = (0.0,) * 6
    return encode(WireFrame("car0", 1, 1.0, pose, fleet.loaded.model_id, payload))  # type: ignore[arg-type]


def _zstd_bomb(fleet: Fleet) -> bytes:
    return zstandard.ZstdCompressor().compress(bytes(100_000_000))  # 100 MB in 3 kB


def _kind_not_taken(fleet: Fleet) -> bytes:
    return fleet.body("car0", 1, 1.0, kind="boxes")  # this edge takes voxel and spatial


def _other_seq_inside(fleet: Fleet) -> bytes:
    return fleet.body("car0", 7, 1.0)


@pytest.mark.parametrize(
    ("make", "status", "code", "word"),
    [
        pytest.param(_random_bytes, 400, "codec", "zstd", id="random bytes"),
        pytest.param(_truncated_msgpack, 400, "codec", "msgpack", id="truncated msgpack"),
        pytest.param(_wrong_type, 400, "codec", "n", id="wrong type"),
        pytest.param(_nan_feature, 400, "codec", "NaN", id="NaN"),
        pytest.param(_inf_pose, 400, "codec", "pose", id="Inf"),
        pytest.param(_outside_the_grid, 400, "codec", "coords", id="outside the grid"),
        pytest.param(_wrong_model, 409, "model", "model", id="wrong model"),
        pytest.param(_huge_grid, 400, "codec", "grid", id="declared 4096 x 4096 grid"),
        pytest.param(_zstd_bomb, 400, "codec", "limit", id="zip bomb"),
        pytest.param(_kind_not_taken, 400, "input", "kind", id="kind not taken"),
        pytest.param(_other_seq_inside, 400, "header", "Seq", id="headers disagree"),
    ],
)
async def test_a_bad_body_is_refused_and_the_next_frame_served(
    edge: EdgeFactory,
    fleet: Fleet,
    make: Callable[[Fleet], bytes],
    status: int,
    code: str,
    word: str,
) -> None:
    async with edge(kinds="voxel,spatial") as client:
        bad = await _post(client, fleet, "car0", 1, make(fleet))
        good = await client.post("/v1/frames", **fleet.upload("car0", 2, 2.0))
    assert bad.status_code == status, bad.text
    assert bad.json()["error"] == code and word in bad.json()["detail"], bad.json()
    assert "Traceback" not in bad.text
    assert good.status_code == 200, good.text


async def test_a_gzip_bomb_is_refused_while_inflating(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as client:
        bomb = gzip.compress(bytes(50_000_000), compresslevel=9)
        response = await _post(client, fleet, "car0", 1, bomb, **{"Content-Encoding": "gzip"})
        gzipped = fleet.body("car0", 2, 2.0)
        body = gzip.compress(zstandard.ZstdDecompressor().decompress(gzipped))
        good = await _post(client, fleet, "car0", 2, body, **{"Content-Encoding": "gzip"})
    assert response.status_code == 400 and "limit" in response.json()["detail"]
    assert good.status_code == 200, good.text


async def test_the_body_cap_holds_before_and_while_reading(edge: EdgeFactory, fleet: Fleet) -> None:
    body = fleet.body("car0", 1, 1.0)
    async with edge(max_body_bytes=len(body) - 1) as client:
        announced = await _post(client, fleet, "car0", 1, body)

        async def chunks() -> Any:  # no Content-Length: a chunked upload
            for i in range(0, len(body), 4096):
                yield body[i : i + 4096]

        headers = fleet.headers("car0", 1, 1.0, body)
        streamed = await client.post("/v1/frames", content=chunks(), headers=headers)
        small = await client.post("/v1/frames", **fleet.upload("car0", 2, 2.0, kind="boxes"))
    assert announced.status_code == streamed.status_code == 413
    assert announced.json()["field"] == "Content-Length" and streamed.json()["field"] == "body"
    assert "limit" in announced.json()["detail"]
    assert small.status_code == 200, small.text


@pytest.mark.parametrize(
    ("change", "status", "code"),
    [
        ({HEADERS.signature: None}, 401, "unsigned"),
        ({HEADERS.vehicle: None}, 401, "unsigned"),
        ({"signer": "car1"}, 403, "forged"),  # car0's frame signed with car1's key
        ({"vehicle": "mallory"}, 403, "forged"),  # not enrolled: the answer of a forgery
        ({HEADERS.signature: "AAAA"}, 403, "forged"),
        ({"tamper": True}, 403, "forged"),  # the body changed after signing
        ({HEADERS.seq: "-1"}, 400, "header"),
        ({HEADERS.seq: str(1 << 63)}, 400, "header"),  # past the wire's range
        ({HEADERS.time: "nan"}, 400, "header"),
        ({"Content-Encoding": "br"}, 415, "encoding"),
        ({"Content-Encoding": None}, 415, "encoding"),
    ],
)
async def test_bad_headers_are_refused_before_decoding(
    edge: EdgeFactory, fleet: Fleet, change: dict[str, Any], status: int, code: str
) -> None:
    vid = change.pop("vehicle", "car0")
    body = fleet.body(vid, 1, 1.0)
    headers = fleet.headers(vid, 1, 1.0, body, signer=change.pop("signer", None))
    if change.pop("tamper", False):
        body = body[:-1] + bytes([body[-1] ^ 1])
    for name, value in change.items():
        if value is None:
            headers.pop(name)
        else:
            headers[name] = value
    async with edge() as client:
        bad = await client.post("/v1/frames", content=body, headers=headers)
        good = await client.post("/v1/frames", **fleet.upload("car0", 2, 2.0))
    assert bad.status_code == status and bad.json()["error"] == code, bad.text
    assert good.status_code == 200, good.text


async def test_replays_are_refused(edge: EdgeFactory, fleet: Fleet) -> None:
    first = fleet.upload("car0", 3, 3.0)
    async with edge() as client:
        assert (await client.post("/v1/frames", **first)).status_code == 200
        again = await client.post("/v1/frames", **first)
        older = await client.post("/v1/frames", **fleet.upload("car0", 2, 4.0))
        back_in_time = await client.post("/v1/frames", **fleet.upload("car0", 4, 2.0))
        good = await client.post("/v1/frames", **fleet.upload("car0", 5, 5.0))
    for refused, field in ((again, "Seq"), (older, "Seq"), (back_in_time, "Time")):
        assert refused.status_code == 409 and refused.json()["error"] == "replay", refused.text
        assert field in refused.json()["field"]
    assert good.status_code == 200


async def test_a_frame_replayed_after_eviction_is_still_refused(
    edge: EdgeFactory, fleet: Fleet
) -> None:
    import asyncio

    first = fleet.upload("car0", 1, 1.0)
    async with edge(ttl=0.05) as client:
        await client.post("/v1/frames", **first)
        for _ in range(100):  # until the sweeper has evicted it, however loaded the machine
            await asyncio.sleep(0.05)
            if (await client.get("/v1/vehicles")).json() == []:
                break
        assert (await client.get("/v1/vehicles")).json() == []
        again = await client.post("/v1/frames", **first)
    assert again.status_code == 409


async def test_unsigned_mode_checks_order_but_not_signatures(
    edge: EdgeFactory, fleet: Fleet
) -> None:
    body = fleet.body("car0", 1, 1.0)
    headers = fleet.headers("car0", 1, 1.0, body)
    del headers[HEADERS.signature]
    async with edge(allow_unsigned=True, keys_dir=None) as client:
        served = await client.post("/v1/frames", content=body, headers=headers)
        replayed = await client.post("/v1/frames", content=body, headers=headers)
        info = (await client.get("/v1/info")).json()
    assert served.status_code == 200 and replayed.status_code == 409
    assert info["auth"]["mode"] == "unsigned" and "OFF" in info["auth"]["warning"]


async def test_an_unexpected_error_is_a_500_without_its_traceback(
    settings: Any, fleet: Fleet, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("secret internals")

    app = create_app(settings)
    async with running(app) as client:
        monkeypatch.setattr("edge_server.pipeline.fuse_and_detect", broken)
        response = await client.post("/v1/frames", **fleet.upload("car0", 1, 1.0))
        monkeypatch.undo()
        good = await client.post("/v1/frames", **fleet.upload("car0", 2, 2.0))
    assert response.status_code == 500
    assert response.json() == {"error": "internal", "detail": "internal error (logged by the edge)"}
    assert "secret" not in response.text and good.status_code == 200


async def test_a_signature_names_the_vehicle(fleet: Fleet) -> None:
    # The helper signs what the headers say: a sanity check of the fixtures themselves.
    body = fleet.body("car0", 1, 1.0)
    headers = fleet.headers("car0", 1, 1.0, body)
    assert headers[HEADERS.signature] == sign_frame(fleet.private["car0"], "car0", 1, 1.0, body)
