"""The shaping proxy on loopback with real sockets: delays and limits as modelled."""

from __future__ import annotations

import asyncio
import logging
import random
import time

import pytest

from netem import LinkProxy, SharedChannel, get_profile, predict

DSRC6 = get_profile("dsrc-6")
BODY = 200_000


async def _post(address: tuple[str, int], nbytes: int, reply: int = 2) -> tuple[float, bytes]:
    """POST ``nbytes`` over a fresh connection; (seconds until the whole answer, answer)."""
    reader, writer = await asyncio.open_connection(*address)
    head = (
        f"POST /v1/frames HTTP/1.1\r\nHost: edge\r\nContent-Length: {nbytes}\r\n"
        f"X-Reply-Bytes: {reply}\r\n\r\n"
    ).encode()
    start = time.monotonic()
    writer.write(head + bytes(nbytes))
    await writer.drain()
    answer = await reader.readuntil(b"\r\n\r\n")
    answer += await reader.readexactly(reply)
    took = time.monotonic() - start
    writer.close()
    return took, answer


def _model(nbytes: int, reply: int = 2, senders: int = 1) -> float:
    head_up = 80  # the request head above
    head_down = 110  # the tiny server's answer head
    up = predict(DSRC6, nbytes + head_up, senders)
    return up.total_s + predict(DSRC6, reply + head_down).total_s


@pytest.mark.asyncio
async def test_delays_and_limits_as_modelled(
    http_server: tuple[str, int], caplog: pytest.LogCaptureFixture
) -> None:
    direct, answer = await _post(http_server, BODY)
    assert b"X-Got: 200000" in answer
    caplog.set_level(logging.INFO, logger="netem.proxy")
    async with LinkProxy(SharedChannel(DSRC6, random.Random(0)), http_server) as proxy:
        shaped, answer = await _post(proxy.address, BODY)
        await asyncio.sleep(0.05)  # the connection's close is logged
    assert b"X-Got: 200000" in answer
    model = _model(BODY)  # 0.33 s: 4.87 Mbit/s of goodput
    assert shaped == pytest.approx(model, rel=0.15)
    assert shaped > 20 * direct  # loopback alone is far faster: the shaping did this
    lines = [r.getMessage() for r in caplog.records if "up 2000" in r.getMessage()]
    assert len(lines) == 1 and "down" in lines[0]


@pytest.mark.asyncio
async def test_connections_share_the_proxy_channel(http_server: tuple[str, int]) -> None:
    async with LinkProxy(SharedChannel(DSRC6, random.Random(1)), http_server) as proxy:
        alone, _ = await _post(proxy.address, 100_000)
        both = await asyncio.gather(*(_post(proxy.address, 100_000) for _ in range(2)))
    assert alone == pytest.approx(_model(100_000), rel=0.15)
    for took, _ in both:
        assert 1.7 < took / alone < 2.3


@pytest.mark.asyncio
async def test_big_answers_are_shaped_on_the_downlink(http_server: tuple[str, int]) -> None:
    async with LinkProxy(SharedChannel(get_profile("dsrc-27"), 2), http_server) as proxy:
        took, answer = await _post(proxy.address, 100, reply=300_000)
    assert len(answer) > 300_000
    model = predict(get_profile("dsrc-27"), 300_110).total_s
    assert took == pytest.approx(model, rel=0.15)


@pytest.mark.asyncio
async def test_upstream_down_closes_the_client(caplog: pytest.LogCaptureFixture) -> None:
    server = await asyncio.start_server(lambda r, w: None, "127.0.0.1", 0)
    dead = server.sockets[0].getsockname()[:2]
    server.close()
    await server.wait_closed()
    caplog.set_level(logging.INFO, logger="netem.proxy")
    async with LinkProxy(SharedChannel(DSRC6, 0), dead) as proxy:
        reader, writer = await asyncio.open_connection(*proxy.address)
        assert await asyncio.wait_for(reader.read(), 2.0) == b""  # closed, not hung
        writer.close()
        await asyncio.sleep(0.01)
    assert any("error" in r.getMessage() for r in caplog.records)


@pytest.mark.asyncio
async def test_close_ends_open_connections(http_server: tuple[str, int]) -> None:
    proxy = LinkProxy(SharedChannel(DSRC6, 0), http_server)
    address = await proxy.start()
    reader, writer = await asyncio.open_connection(*address)
    writer.write(b"POST / HTTP/1.1\r\nContent-Length: 5000000\r\n\r\n" + bytes(100_000))
    await asyncio.sleep(0.05)
    await asyncio.wait_for(proxy.aclose(), 2.0)
    assert await asyncio.wait_for(reader.read(), 2.0) == b""
    writer.close()
