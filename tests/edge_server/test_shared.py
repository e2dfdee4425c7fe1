"""Several edges on one real Redis (edge_server.shared): replay order, rate limit, frames and
answers shared; Redis away or slow.

Every test starts its own ``redis-server`` on loopback (tests/conftest.py ``redis_server``);
the edges are in-process apps with their lifespan run (one event loop), their Redis traffic
real.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable
from contextlib import AsyncExitStack, asynccontextmanager
from typing import Any

import httpx
import pytest
from redis.asyncio import Redis

from edge_server.auth import Claim
from edge_server.errors import RateLimitedError, ReplayError
from edge_server.shared import Cells, Published, SharedState
from fcooper.lab.services import RedisServer

from .conftest import EdgeFactory, Fleet


def _state(url: str, origin: str, *, rate: float = 0.0, burst: int = 3, **kw: Any) -> SharedState:
    cells = kw.pop("cells", Cells(250.0))
    return SharedState.connect(
        url, 0.5, prefix="t", cells=cells, ttl=5.0, rate=rate, burst=burst, origin=origin, **kw
    )


def _claim(vid: str, seq: int, t: float) -> Claim:
    return Claim(vid, seq, t, None)


@pytest.mark.asyncio
async def test_a_frame_one_edge_took_is_refused_by_every_other(
    redis_server: RedisServer, fleet: Fleet
) -> None:
    a, b = _state(redis_server.url, "a"), _state(redis_server.url, "b")
    frame = fleet.frame("car0", 5, 1.0)
    try:
        await a.take(_claim("car0", 5, 1.0), frame, b"body", "zstd")
        for seq, t, field in ((5, 1.0, "seq"), (4, 2.0, "seq"), (6, 0.5, "time")):
            with pytest.raises(ReplayError) as refused:
                await b.take(_claim("car0", seq, t), frame, b"body", "zstd")
            assert (refused.value.field or "").lower().endswith(field)
        await b.take(_claim("car0", 6, 1.0), frame, b"body", "zstd")  # the next frame: taken
        # Seqs past 2**53 (a Lua number's precision) compare exactly, as text.
        top = 2**63 - 1
        await a.take(_claim("car1", top - 1, 1.0), frame, b"body", "zstd")
        with pytest.raises(ReplayError):
            await b.take(_claim("car1", top - 1, 1.0), frame, b"body", "zstd")
        await b.take(_claim("car1", top, 1.0), frame, b"body", "zstd")
    finally:
        await a.close()
        await b.close()


@pytest.mark.asyncio
async def test_the_rate_limit_is_shared(redis_server: RedisServer, fleet: Fleet) -> None:
    a = _state(redis_server.url, "a", rate=1.0, burst=2)
    b = _state(redis_server.url, "b", rate=1.0, burst=2)
    frame = fleet.frame("car0", 1, 0.0)
    try:
        await a.take(_claim("car0", 1, 0.0), frame, b"x", "zstd")
        await b.take(_claim("car0", 2, 0.0), frame, b"x", "zstd")
        with pytest.raises(RateLimitedError) as limited:
            await a.take(_claim("car0", 3, 0.0), frame, b"x", "zstd")
        assert 0 < limited.value.retry_after <= 1.0
        # Refused for its rate, the frame recorded nothing: its seq is still free.
        await asyncio.sleep(limited.value.retry_after + 0.05)
        await b.take(_claim("car0", 3, 0.0), frame, b"x", "zstd")
    finally:
        await a.close()
        await b.close()


@pytest.mark.asyncio
async def test_followers_get_what_others_took_as_uploaded(
    redis_server: RedisServer, fleet: Fleet
) -> None:
    """A follower reads the live frames first, then each new one; never its own."""
    a, b = _state(redis_server.url, "a"), _state(redis_server.url, "b")
    got: list[Published] = []

    async def receive(published: Published) -> None:
        got.append(published)

    try:
        await a.take(_claim("car0", 1, 0.0), fleet.frame("car0", 1, 0.0), b"first", "zstd")
        follower = asyncio.create_task(b.follow(receive))
        await _until(lambda: b.connected and len(got) == 1)
        await a.take(_claim("car1", 1, 0.0), fleet.frame("car1", 1, 0.0), b"\x00\nbin", "gzip")
        await b.take(_claim("car2", 1, 0.0), fleet.frame("car2", 1, 0.0), b"mine", "zstd")
        await _until(lambda: len(got) == 2)
        await asyncio.sleep(0.2)  # b's own frame does not come back to it
        assert [(p.vehicle_id, p.origin, p.body, p.compression) for p in got] == [
            ("car0", "a", b"first", "zstd"),
            ("car1", "a", b"\x00\nbin", "gzip"),
        ]
        follower.cancel()
    finally:
        await a.close()
        await b.close()


def test_an_edge_follows_the_cells_its_coverage_reaches() -> None:
    cells = Cells(100.0, origin=(50.0, 50.0), radius=60.0)
    assert cells.of(-0.1, 99.9) == (-1, 0)
    assert cells.covered() == {(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)}
    assert Cells(100.0).covered() is None  # no coverage: every cell


@pytest.mark.asyncio
async def test_a_frame_outside_the_coverage_is_not_followed(
    redis_server: RedisServer, fleet: Fleet
) -> None:
    a = _state(redis_server.url, "a")
    b = _state(redis_server.url, "b", cells=Cells(250.0, origin=(0.0, 0.0), radius=100.0))
    got: list[str] = []

    async def receive(published: Published) -> None:
        got.append(published.vehicle_id)

    try:
        follower = asyncio.create_task(b.follow(receive))
        await _until(lambda: b.connected)
        await a.take(_claim("far", 1, 0.0), fleet.frame("far", 1, 0.0, x=900.0), b"f", "zstd")
        await a.take(_claim("near", 1, 0.0), fleet.frame("near", 1, 0.0, x=20.0), b"n", "zstd")
        await _until(lambda: got == ["near"])
        follower.cancel()
    finally:
        await a.close()
        await b.close()


async def _until(done: Callable[[], bool], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, "not within the time"
        await asyncio.sleep(0.01)


@asynccontextmanager
async def _edges(
    edge: EdgeFactory, url: str, n: int, **overrides: Any
) -> AsyncIterator[list[httpx.AsyncClient]]:
    """``n`` edges sharing the Redis at ``url``, each following it before it is handed out."""
    async with AsyncExitStack() as stack:
        clients = [
            await stack.enter_async_context(edge(redis_url=url, redis_prefix="t", **overrides))
            for _ in range(n)
        ]
        for client in clients:
            await _until(lambda c=client: _ready(c))
        yield clients


def _ready(client: httpx.AsyncClient) -> bool:
    app = client._transport.app  # type: ignore[attr-defined]
    shared = app.state.edge.pipeline.shared
    return bool(shared.connected)


async def _post(
    client: httpx.AsyncClient, fleet: Fleet, vid: str, seq: int, t: float, **kw: Any
) -> httpx.Response:
    return await client.post("/v1/frames", **fleet.upload(vid, seq, t, **kw))


@pytest.mark.asyncio
async def test_replicas_fuse_each_others_uploads_and_refuse_their_replays(
    edge: EdgeFactory, fleet: Fleet, redis_server: RedisServer
) -> None:
    """car0 uploads to one replica, car1 to the other: car1's answer fuses car0; car0's frame
    replayed to the second is refused; car0's detections read on either."""
    async with _edges(edge, redis_server.url, 2) as (one, two):
        upload = fleet.upload("car0", 1, 0.0)
        first = await one.post("/v1/frames", **upload)
        assert first.status_code == 200, first.text
        await _until(lambda: _stored(two, "car0"))
        second = await _post(two, fleet, "car1", 1, 0.0, x=5.0)
        assert second.status_code == 200, second.text
        assert second.json()["fused"] == ["car0"]
        replayed = await two.post("/v1/frames", **upload)
        assert replayed.status_code == 409, replayed.text
        assert replayed.json()["error"] == "replay"
        for client in (one, two):
            read = await client.get("/v1/vehicles/car0/detections")
            assert read.status_code == 200, read.text
            assert read.json()["seq"] == 1 and read.json()["boxes"] == first.json()["boxes"]
        listed = {v["vehicle_id"] for v in (await two.get("/v1/vehicles")).json()}
        assert listed == {"car0", "car1"}


def _stored(client: httpx.AsyncClient, vid: str) -> bool:
    app = client._transport.app  # type: ignore[attr-defined]
    return app.state.edge.store.get(vid) is not None


@pytest.mark.asyncio
async def test_a_replica_that_starts_late_reads_the_live_frames(
    edge: EdgeFactory, fleet: Fleet, redis_server: RedisServer
) -> None:
    async with _edges(edge, redis_server.url, 1) as (one,):
        assert (await _post(one, fleet, "car0", 1, 0.0)).status_code == 200
        async with _edges(edge, redis_server.url, 1) as (late,):
            await _until(lambda: _stored(late, "car0"))
            answer = await _post(late, fleet, "car1", 1, 0.0, x=5.0)
            assert answer.json()["fused"] == ["car0"]


@pytest.mark.asyncio
async def test_redis_away_or_slow_is_503_with_retry_after_and_the_edge_recovers(
    edge: EdgeFactory, fleet: Fleet, redis_server: RedisServer
) -> None:
    async with _edges(edge, redis_server.url, 1, redis_timeout=0.3) as (one,):
        assert (await _post(one, fleet, "car0", 1, 0.0)).status_code == 200
        redis_server.stop()
        away = await _post(one, fleet, "car0", 2, 1.0)
        assert away.status_code == 503, away.text
        assert away.json()["error"] == "shared_state" and away.headers["Retry-After"] == "1"
        assert (await one.get("/healthz")).status_code == 200
        await _until(lambda: not _ready(one))
        assert (await one.get("/readyz")).json()["shared"] == "reconnecting"
        redis_server.start()  # empty: no persistence
        await _until(lambda: _ready(one), timeout=10.0)
        # The refused frame recorded nothing: its seq is taken now.
        back = await _post(one, fleet, "car0", 2, 1.0)
        assert back.status_code == 200, back.text
        # Slow: Redis busy for 1 s; the upload gives up after redis_timeout, health stays fast.
        sleeper = Redis.from_url(redis_server.url)
        sleep = asyncio.create_task(sleeper.execute_command("DEBUG", "SLEEP", "1"))
        await asyncio.sleep(0.05)
        start = time.perf_counter()
        slow = await _post(one, fleet, "car0", 3, 2.0)
        took = time.perf_counter() - start
        health = await one.get("/healthz")
        assert slow.status_code == 503 and slow.json()["error"] == "shared_state"
        assert took < 0.9 and health.status_code == 200
        await sleep
        await sleeper.aclose()


@pytest.mark.asyncio
async def test_neighbouring_units_fuse_across_their_border_and_hand_over(
    edge: EdgeFactory, fleet: Fleet, redis_server: RedisServer
) -> None:
    """Two roadside units 200 m apart, each covering 100 m about its origin: a car on one
    side of the border is fused with one that uploaded to the other unit, and a car that
    drives across keeps its replay order."""
    async with AsyncExitStack() as stack:
        units = [
            await stack.enter_async_context(
                _edges(edge, redis_server.url, 1, area_origin=origin, coverage=100.0)
            )
            for origin in ((0.0, 0.0), (200.0, 0.0))
        ]
        (west,), (east,) = units
        assert (await _post(west, fleet, "car0", 1, 0.0, x=95.0)).status_code == 200
        await _until(lambda: _stored(east, "car0"))
        across = await _post(east, fleet, "car1", 1, 0.0, x=103.0)
        assert across.status_code == 200 and across.json()["fused"] == ["car0"]
        # car0 drives on into the east unit's cell: its next frame is taken there, a copy of
        # its last one is not.
        assert (await _post(east, fleet, "car0", 2, 1.0, x=105.0)).status_code == 200
        again = await west.post("/v1/frames", **fleet.upload("car0", 2, 1.0, x=105.0))
        assert again.status_code == 409 and again.json()["error"] == "replay"


def _passes_run(client: httpx.AsyncClient) -> int:
    app = client._transport.app  # type: ignore[attr-defined]
    return sum(len(slot.jobs) for slot in app.state.edge.pipeline.area._slots)


@pytest.mark.asyncio
async def test_replicas_run_one_area_pass_per_slot_between_them(
    edge: EdgeFactory, fleet: Fleet, redis_server: RedisServer
) -> None:
    """Area fusion: two cars of one slot upload to two replicas; one pass answers both (the
    lease's holder runs it, the other replica answers with its result), slot after slot. In
    the first slot neither replica knows the other car yet (nothing to wait for): two."""
    async with _edges(edge, redis_server.url, 2, fusion="area", slot_wait=1.0) as (one, two):
        for seq in (1, 2, 3, 4):
            t = float(seq)
            a, b = await asyncio.gather(
                _post(one, fleet, "car0", seq, t), _post(two, fleet, "car1", seq, t, x=5.0)
            )
            assert a.status_code == b.status_code == 200, (a.text, b.text)
            if seq == 1:
                continue
            # One pass: both answers carry its very stage times, and each fused the other car.
            assert a.json()["times_ms"]["rpn"] == b.json()["times_ms"]["rpn"]
            assert a.json()["fused"] == ["car1"] and b.json()["fused"] == ["car0"]
        assert _passes_run(one) + _passes_run(two) <= 2 + 3
        # The answers are each vehicle's latest detections on either replica.
        read = await one.get("/v1/vehicles/car1/detections")
        assert read.json()["seq"] == 4 and read.json()["world_boxes"] == b.json()["world_boxes"]
