"""Property: whatever a signed body holds, POST /v1/frames answers in time and never with a
5xx. Each example mutates a valid frame (its compressed bytes, its msgpack bytes, or one of its
fields) and signs the result correctly, so that it gets past the signature to the decoder."""

from __future__ import annotations

import asyncio
import itertools
from contextlib import AsyncExitStack
from typing import Any

import httpx
import msgpack
import pytest
import zstandard
from hypothesis import HealthCheck, given
from hypothesis import settings as hypothesis_settings
from hypothesis import strategies as st

from edge_server.app import create_app
from edge_server.settings import EdgeSettings

from ..conftest import Fleet, running

KEYS = (
    "v",
    "vehicle_id",
    "seq",
    "t",
    "pose",
    "pose_sigma",
    "kind",
    "model",
    "grid",
    "n",
    "coords",
    "channels",
    "num_channels",
    "dtype",
    "scales",
    "feats",
    "points",
    "boxes",
    "scores",
    "extra",
)

values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(1 << 63), max_value=(1 << 64) - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=64)
    | st.sampled_from(["voxel", "spatial", "points", "boxes", "f32", "f16", "u8"]),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=10,
)


@st.composite
def mutations(draw: st.DrawFn) -> tuple[str, Any]:
    """One way to spoil a frame: ``(where, what)``."""
    # Field edits reach furthest into the decoder: twice as likely as the others.
    where = draw(st.sampled_from(["field", "field", "drop", "msgpack", "compressed"]))
    if where == "field":
        return where, (draw(st.sampled_from(KEYS)), draw(values))
    if where == "drop":
        return where, draw(st.sampled_from(KEYS))
    edits = st.tuples(
        st.sampled_from(["flip", "insert", "delete", "truncate"]),
        st.floats(0, 1),
        st.integers(0, 255),
    )
    return where, draw(st.lists(edits, min_size=1, max_size=4))


def _edit(data: bytes, edits: list[tuple[str, float, int]]) -> bytes:
    out = bytearray(data)
    for op, at, byte in edits:
        i = min(int(at * len(out)), max(len(out) - 1, 0))
        if op == "flip" and out:
            out[i] ^= byte or 1
        elif op == "insert":
            out[i:i] = bytes([byte]) * (1 + byte % 8)
        elif op == "delete" and out:
            del out[i : i + 1 + byte % 16]
        elif op == "truncate":
            del out[i:]
    return bytes(out)


# Four kinds x 300 examples: about 20 s on 2 cores (benchmarks/fuzz.py runs 10,000 damaged
# frames against a real server; tests/edge_server/test_attacks.py a few hundred).
FUZZ = hypothesis_settings(
    max_examples=300,
    deadline=None,  # timing is asserted per request (10 s), not per example
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


class SyncEdge:
    """One in-process edge for all of hypothesis's examples, driven from a sync test."""

    def __init__(self, app_settings: EdgeSettings) -> None:
        self.loop = asyncio.new_event_loop()
        self._stack = AsyncExitStack()
        self.client: httpx.AsyncClient = self.loop.run_until_complete(
            self._stack.enter_async_context(running(create_app(app_settings)))
        )

    def post(self, body: bytes, headers: dict[str, str]) -> httpx.Response:
        call = self.client.post("/v1/frames", content=body, headers=headers)
        return self.loop.run_until_complete(asyncio.wait_for(call, timeout=10))

    def close(self) -> None:
        self.loop.run_until_complete(self._stack.aclose())
        self.loop.close()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["voxel", "spatial", "points", "boxes"])
def test_no_signed_body_gets_a_5xx_or_hangs(
    settings: EdgeSettings, fleet: Fleet, kind: str
) -> None:
    base = msgpack.unpackb(
        zstandard.ZstdDecompressor().decompress(fleet.body("car0", 0, 0.0, kind=kind)), raw=False
    )
    edge = SyncEdge(settings)
    seqs = itertools.count()
    statuses: set[int] = set()

    @FUZZ
    @given(mutation=mutations())
    def check(mutation: tuple[str, Any]) -> None:
        seq = next(seqs)
        fields = dict(base, seq=seq, t=float(seq))
        where, what = mutation
        if where == "field":
            fields[what[0]] = what[1]
        elif where == "drop":
            fields.pop(what, None)
        raw = msgpack.packb(fields, use_bin_type=True)
        if where == "msgpack":
            raw = _edit(raw, what)
        body = zstandard.ZstdCompressor().compress(raw)
        if where == "compressed":
            body = _edit(body, what)
        response = edge.post(body, fleet.headers("car0", seq, float(seq), body))
        assert response.status_code < 500, response.text
        assert response.status_code == 200 or response.json()["detail"]
        statuses.add(response.status_code)

    try:
        check()
    finally:
        edge.close()
    assert 400 in statuses  # the mutations do reach the decoder
