"""LinkTransport end to end against a real HTTP server on loopback."""

from __future__ import annotations

import asyncio
import random
import time

import httpx
import pytest

from netem import LinkTransport, SharedChannel, Transfer, get_profile, predict
from netem.transport import request_wire_bytes

DSRC27 = get_profile("dsrc-27")


@pytest.mark.asyncio
async def test_shapes_both_directions_and_records_them(http_server: tuple[str, int]) -> None:
    host, port = http_server
    channel = SharedChannel(DSRC27, random.Random(0))
    body = bytes(120_000)
    async with httpx.AsyncClient(transport=LinkTransport(channel, sender="car0")) as client:
        await client.get(f"http://{host}:{port}/warm")  # connection set-up out of the timing
        start = time.monotonic()
        response = await client.post(
            f"http://{host}:{port}/v1/frames", content=body, headers={"X-Reply-Bytes": "30000"}
        )
        wall = time.monotonic() - start
    assert response.status_code == 200 and response.headers["x-got"] == "120000"
    assert response.content == b"x" * 30000
    up, down = response.extensions["netem"]["uplink"], response.extensions["netem"]["downlink"]
    assert isinstance(up, Transfer) and isinstance(down, Transfer)
    assert up.nbytes > 120_000 and down.nbytes > 30_000  # + the HTTP head
    assert up.total_s == pytest.approx(predict(DSRC27, up.nbytes).total_s, rel=0.05)
    assert down.total_s == pytest.approx(predict(DSRC27, down.nbytes).total_s, rel=0.05)
    assert wall > up.total_s + down.total_s  # really waited, and the server's time on top
    assert wall < up.total_s + down.total_s + 0.05


@pytest.mark.asyncio
async def test_vehicles_sharing_a_channel_take_twice_as_long(http_server: tuple[str, int]) -> None:
    host, port = http_server
    channel = SharedChannel(DSRC27, random.Random(1))
    clients = [
        httpx.AsyncClient(transport=LinkTransport(channel, sender=f"car{i}")) for i in range(2)
    ]
    url = f"http://{host}:{port}/v1/frames"
    try:
        alone = await clients[0].post(url, content=bytes(150_000))
        both = await asyncio.gather(*(c.post(url, content=bytes(150_000)) for c in clients))
    finally:
        await asyncio.gather(*(c.aclose() for c in clients))
    t1 = alone.extensions["netem"]["uplink"].total_s
    for r in both:
        assert 1.8 < r.extensions["netem"]["uplink"].total_s / t1 < 2.3


@pytest.mark.asyncio
async def test_compressed_answers_pass_through_raw() -> None:
    import gzip

    raw = gzip.compress(b"boxes" * 1000)

    def answer(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, content=raw, headers={"Content-Encoding": "gzip"})

    channel = SharedChannel(get_profile("ideal"), 0)
    transport = LinkTransport(channel, sender="car0", inner=httpx.MockTransport(answer))
    async with httpx.AsyncClient(transport=transport) as client:
        response = await client.get("http://edge/v1/info")
    assert response.content == b"boxes" * 1000  # decoded once, by the client
    assert response.extensions["netem"]["downlink"].nbytes > len(raw)


@pytest.mark.asyncio
async def test_a_full_queue_is_a_transport_error() -> None:
    from dataclasses import replace

    channel = SharedChannel(replace(DSRC27, queue_bytes=1000), 0)
    transport = LinkTransport(
        channel, sender="car0", inner=httpx.MockTransport(lambda r: httpx.Response(200))
    )
    async with httpx.AsyncClient(transport=transport) as client:
        with pytest.raises(httpx.WriteError, match="queue full"):
            await client.post("http://edge/v1/frames", content=bytes(5000))


def test_request_wire_bytes_counts_the_head() -> None:
    request = httpx.Request("POST", "http://edge/v1/frames", content=b"abc")
    head = b"POST /v1/frames HTTP/1.1\r\n" + b"".join(
        k + b": " + v + b"\r\n" for k, v in request.headers.raw
    )
    assert request_wire_bytes(request, b"abc") == len(head) + 2 + 3
