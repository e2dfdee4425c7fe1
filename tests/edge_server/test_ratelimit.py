"""Per-vehicle token buckets, and the 429 they give over HTTP."""

from __future__ import annotations

import pytest

from edge_server.errors import RateLimitedError
from edge_server.ratelimit import RateLimiter

from .conftest import EdgeFactory, Fleet


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_burst_then_the_rate() -> None:
    clock = Clock()
    limiter = RateLimiter(rate=2.0, burst=3, clock=clock)
    for _ in range(3):
        limiter.take("car0")
    with pytest.raises(RateLimitedError) as info:
        limiter.take("car0")
    assert info.value.retry_after == pytest.approx(0.5)
    limiter.take("car1")  # its own bucket
    clock.now = 0.5
    limiter.check("car0")
    limiter.take("car0")
    with pytest.raises(RateLimitedError):
        limiter.check("car0")


def test_rate_zero_is_no_limit() -> None:
    limiter = RateLimiter(rate=0.0, burst=1)
    for _ in range(100):
        limiter.take("car0")


@pytest.mark.asyncio
async def test_too_fast_a_vehicle_gets_429_with_retry_after(
    edge: EdgeFactory, fleet: Fleet
) -> None:
    async with edge(rate_limit_hz=0.5, rate_burst=1) as client:
        first = await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        second = await client.post("/v1/frames", **fleet.upload("car0", 1, 1.0))
        other = await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0))
    assert first.status_code == other.status_code == 200
    assert second.status_code == 429 and second.json()["error"] == "rate_limited"
    assert second.headers["Retry-After"] == "2"


@pytest.mark.asyncio
async def test_forged_frames_do_not_spend_a_vehicles_tokens(
    edge: EdgeFactory, fleet: Fleet
) -> None:
    async with edge(rate_limit_hz=0.5, rate_burst=1) as client:
        for seq in range(3):
            forged = fleet.upload("car1", seq, float(seq))
            body = forged["content"]
            forged["headers"] = fleet.headers("car1", seq, float(seq), body, signer="car2")
            assert (await client.post("/v1/frames", **forged)).status_code == 403
        genuine = await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0))
    assert genuine.status_code == 200
