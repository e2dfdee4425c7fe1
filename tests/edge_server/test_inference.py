"""The bounded inference pool: jobs off the event loop, 503 at once when full, background
jobs only on an idle worker, once per key."""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import httpx
import pytest

from edge_server.errors import SaturatedError
from edge_server.inference import InferencePool

from .conftest import EdgeFactory, Fleet

pytestmark = pytest.mark.asyncio


async def test_jobs_run_off_the_loop_and_report_their_wait() -> None:
    pool = InferencePool(workers=1, queue_size=4)
    gate = threading.Event()
    first = asyncio.ensure_future(pool.run(lambda: gate.wait(5) and threading.get_ident()))
    second = asyncio.ensure_future(pool.run(lambda: 2))
    await asyncio.sleep(0.1)
    assert pool.depth == 1  # the loop is free while the worker is busy
    gate.set()
    (ident, _), (value, waited) = await first, await second
    assert ident != threading.get_ident() and value == 2 and waited >= 0.05
    pool.shutdown()


async def test_a_full_queue_refuses_at_once() -> None:
    pool = InferencePool(workers=1, queue_size=1)
    gate = threading.Event()
    running = [asyncio.ensure_future(pool.run(lambda: gate.wait(5))) for _ in range(2)]
    await asyncio.sleep(0.05)
    assert pool.full
    start = time.perf_counter()
    with pytest.raises(SaturatedError) as info:
        await pool.run(lambda: None)
    assert time.perf_counter() - start < 0.05 and info.value.retry_after > 0
    gate.set()
    await asyncio.gather(*running)
    assert not pool.full
    pool.shutdown()


async def test_background_jobs_yield_to_waiting_uploads_run_once_per_key_and_never_block() -> None:
    pool = InferencePool(workers=1, queue_size=4)
    gate, spare_gate = threading.Event(), threading.Event()
    done: list[Any] = []
    started: list[str] = []

    def start(name: str) -> Any:
        started.append(name)
        return lambda: spare_gate.wait(5) and name

    busy = asyncio.ensure_future(pool.run(lambda: gate.wait(5)))
    waiting = asyncio.ensure_future(pool.run(lambda: "fresh"))
    await asyncio.sleep(0.05)
    assert pool.depth == 1  # an upload waits for the worker: background jobs hold back
    for _ in range(3):  # asked three times meanwhile: queued once
        pool.background("car0", lambda: start("car0"), done.append)
    pool.background("car1", lambda: None, done.append)  # nothing to do by the time it starts
    assert started == []
    gate.set()
    await busy, await waiting
    await asyncio.sleep(0.05)
    assert started == ["car0"]  # on the spare thread now, still running
    begin = time.perf_counter()
    value, queued = await pool.run(lambda: "after")  # does not queue behind the re-fusion
    assert value == "after" and queued < 0.05 and time.perf_counter() - begin < 0.5
    spare_gate.set()
    for _ in range(20):
        if done:
            break
        await asyncio.sleep(0.02)
    assert [result for result, _ in done] == ["car0"] and 0 <= done[0][1] < 1
    pool.shutdown()


async def test_saturation_answers_503_quickly_not_timeouts(
    edge: EdgeFactory, fleet: Fleet, monkeypatch: pytest.MonkeyPatch
) -> None:
    import edge_server.pipeline

    real = edge_server.pipeline.fuse_and_detect

    def slow(*args: Any, **kwargs: Any) -> Any:
        time.sleep(0.5)
        return real(*args, **kwargs)

    monkeypatch.setattr(edge_server.pipeline, "fuse_and_detect", slow)
    async with edge(queue_size=1, inference_workers=1) as client:

        async def post(vid: str) -> tuple[httpx.Response, float]:
            start = time.perf_counter()
            response = await client.post("/v1/frames", **fleet.upload(vid, 0, 0.0))
            return response, time.perf_counter() - start

        posts = [asyncio.ensure_future(post(vid)) for vid in ("car0", "car1", "car2", "car3")]
        await asyncio.sleep(0.2)  # a fusion is running now, another one waiting
        health_start = time.perf_counter()
        health = await client.get("/healthz")
        health_time = time.perf_counter() - health_start
        results = await asyncio.gather(*posts)
    codes = sorted(r.status_code for r, _ in results)
    assert codes == [200, 200, 503, 503], codes
    for response, elapsed in results:
        if response.status_code == 503:
            assert elapsed < 0.3 and response.headers["Retry-After"] == "1"
            assert response.json()["error"] == "saturated"
    assert health.status_code == 200 and health_time < 0.2


async def test_the_backlog_in_time_refuses_what_would_wait_too_long() -> None:
    pool = InferencePool(workers=1, queue_size=32, max_wait=0.25)
    pool.check_backlog(100)  # nothing measured yet: only places bound the queue
    await pool.run(lambda: time.sleep(0.1))
    assert pool.job_seconds is not None and 0.09 < pool.job_seconds < 0.5
    pool.job_seconds = 0.1  # what the next checks assume, whatever this machine took
    pool.check_backlog(0)  # a worker is free
    pool.check_backlog(2)  # two jobs before it: 0.2 s
    with pytest.raises(SaturatedError) as info:
        pool.check_backlog(3)  # 0.3 s: over 0.25
    assert info.value.retry_after == pytest.approx(0.3)
    assert "3 frames ahead" in str(info.value) and "0.25" in str(info.value)
    unbounded = InferencePool(workers=2, queue_size=32, max_wait=0.0)
    unbounded.job_seconds = 10.0
    unbounded.check_backlog(50)
    assert unbounded.expected_wait(3) == pytest.approx(10.0)  # 2 workers: 2 of 3 start now
    pool.shutdown()
    unbounded.shutdown()


async def test_a_backlog_longer_than_max_queue_wait_answers_503_before_reading(
    edge: EdgeFactory, fleet: Fleet, monkeypatch: pytest.MonkeyPatch
) -> None:
    import edge_server.pipeline

    real = edge_server.pipeline.fuse_and_detect

    def slow(*args: Any, **kwargs: Any) -> Any:
        time.sleep(1.0)  # the sleep dominates: a fusion costs 1.0-1.5 s on a busy box too
        return real(*args, **kwargs)

    monkeypatch.setattr(edge_server.pipeline, "fuse_and_detect", slow)
    async with edge(queue_size=32, max_queue_wait=1.5) as client:
        first = await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        assert first.status_code == 200  # now one fusion is known to cost ~1 s
        uploads = [fleet.upload("car0", 1, 1.0)]
        uploads += [fleet.upload(vid, 0, 1.0) for vid in ("car1", "car2", "car3")]
        results = await asyncio.gather(*(client.post("/v1/frames", **u) for u in uploads))
        refused = [r for r in results if r.status_code == 503]
        # 0 and 1 fusions ahead: 0 and 1.0-1.5 s of waiting; 2 and 3 ahead: over 1.5 s
        assert sorted(r.status_code for r in results) == [200, 200, 503, 503]
        for response in refused:
            assert response.json()["error"] == "saturated"
            assert "frames ahead" in response.json()["detail"]
            assert int(response.headers["Retry-After"]) >= 1
        # refused before the body was read: the same signed frame is taken once there is room
        again = refused[0].request
        retry = await client.post("/v1/frames", content=again.content, headers=again.headers)
        assert retry.status_code == 200, retry.text
