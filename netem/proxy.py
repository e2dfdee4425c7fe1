"""``LinkProxy``: an asyncio TCP proxy that carries both directions over one shared channel.

Any client (curl, a browser, ``vehicle-client``) connects to the proxy instead of the server;
the proxy opens one upstream connection per client connection and pumps bytes both ways.
Every connection is its own radio station on the uplink (the vehicle); the downlink of every
connection is sent by the edge's station (:data:`~netem.medium.EDGE_STATION`), and all of them
contend for the proxy's one :class:`~netem.channel.SharedChannel`, as the vehicles of one cell
do. A pump reads what the socket has (at most ``chunk_bytes``), submits it to the channel as
part of the connection's byte stream and writes it on when the channel delivers it; at most
``window_bytes`` per direction are in flight, so a fast sender meets TCP back-pressure rather
than filling the proxy's memory. An end of stream is passed on (half-close) after the bytes
before it.

One ``INFO`` log line per connection when it closes: peer, bytes, airtime, retransmissions
and duration each way.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import signal
import time
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from netem.channel import Direction, SharedChannel, Transfer
from netem.errors import QueueFullError

__all__ = ["LinkProxy", "PumpStats", "serve"]

log = logging.getLogger(__name__)

_QUEUE_RETRY_S = 0.005  # the station's radio queue is full: try again after this long


@dataclass
class PumpStats:
    """One direction of one connection: bytes moved, medium time, retransmissions, and the
    last delivery time (``time.monotonic()``)."""

    nbytes: int = 0
    airtime_s: float = 0.0
    retransmissions: int = 0
    last_s: float = 0.0

    def add(self, transfer: Transfer) -> None:
        self.nbytes += transfer.nbytes
        self.airtime_s += transfer.airtime_s
        self.retransmissions += transfer.retransmissions
        self.last_s = time.monotonic()


async def _pump(
    channel: SharedChannel,
    reader: asyncio.StreamReader,
    writer: asyncio.StreamWriter,
    *,
    sender: str,
    direction: Direction,
    stream: int,
    chunk_bytes: int,
    window_bytes: int,
    stats: PumpStats,
) -> None:
    """Move ``reader``'s bytes to ``writer`` through ``channel`` until end of stream."""
    pending: asyncio.Queue[tuple[asyncio.Future[Transfer], bytes] | None] = asyncio.Queue()
    room = asyncio.Condition()
    inflight = 0

    async def read_side() -> None:
        nonlocal inflight
        while data := await reader.read(chunk_bytes):
            async with room:
                while inflight and inflight + len(data) > window_bytes:
                    await room.wait()
                inflight += len(data)
            while True:
                try:
                    future = channel.submit(
                        len(data), sender=sender, direction=direction, stream=stream
                    )
                    break
                except QueueFullError:
                    await asyncio.sleep(_QUEUE_RETRY_S)
            pending.put_nowait((future, data))
        pending.put_nowait(None)

    async def write_side() -> None:
        nonlocal inflight
        while (item := await pending.get()) is not None:
            future, data = item
            stats.add(await future)
            writer.write(data)
            await writer.drain()
            async with room:
                inflight -= len(data)
                room.notify_all()
        if writer.can_write_eof():
            with contextlib.suppress(OSError):
                writer.write_eof()

    await asyncio.gather(read_side(), write_side())


class LinkProxy:
    """Listen on ``host:port`` (0: any free port) and forward every connection to
    ``upstream`` ``(host, port)`` through ``channel``. Use ``async with`` or
    :meth:`start` / :meth:`aclose`."""

    def __init__(
        self,
        channel: SharedChannel,
        upstream: tuple[str, int],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        chunk_bytes: int = 64 * 1024,
        window_bytes: int = 256 * 1024,
    ) -> None:
        self.channel = channel
        self.upstream = upstream
        self.host, self.port = host, port
        self.chunk_bytes, self.window_bytes = chunk_bytes, window_bytes
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._ids = itertools.count()

    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)`` (after :meth:`start`)."""
        if self._server is None:
            raise RuntimeError("LinkProxy not started")
        host, port = self._server.sockets[0].getsockname()[:2]
        return str(host), int(port)

    async def start(self) -> tuple[str, int]:
        """Bind and start accepting; returns the bound address."""
        self._server = await asyncio.start_server(self._accept, self.host, self.port)
        return self.address

    async def aclose(self) -> None:
        """Stop accepting, end every open connection and wait for them."""
        if self._server is not None:
            self._server.close()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._server is not None:
            await self._server.wait_closed()
            self._server = None

    async def __aenter__(self) -> LinkProxy:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        try:
            await self._connection(reader, writer)
        finally:
            self._tasks.discard(task)

    async def _connection(
        self, creader: asyncio.StreamReader, cwriter: asyncio.StreamWriter
    ) -> None:
        peer = cwriter.get_extra_info("peername") or ("?", 0)
        sender = f"{peer[0]}:{peer[1]}"
        stream = next(self._ids)
        start = time.monotonic()
        up, down = PumpStats(), PumpStats()
        uwriter: asyncio.StreamWriter | None = None
        outcome = "closed"
        try:
            ureader, uwriter = await asyncio.open_connection(*self.upstream)
            routes: list[tuple[asyncio.StreamReader, asyncio.StreamWriter, Direction, PumpStats]]
            routes = [(creader, uwriter, "up", up), (ureader, cwriter, "down", down)]
            pumps = [
                asyncio.ensure_future(
                    _pump(
                        self.channel,
                        src,
                        dst,
                        sender=sender,
                        direction=direction,
                        stream=stream,
                        chunk_bytes=self.chunk_bytes,
                        window_bytes=self.window_bytes,
                        stats=stats,
                    )
                )
                for src, dst, direction, stats in routes
            ]
            try:
                done, _ = await asyncio.wait(pumps, return_when=asyncio.FIRST_EXCEPTION)
                for task in done:
                    task.result()  # a reset on one side ends both
                await asyncio.gather(*pumps)
            finally:
                for task in pumps:
                    task.cancel()
                await asyncio.gather(*pumps, return_exceptions=True)
        except OSError as exc:
            outcome = f"error: {exc}"
        except asyncio.CancelledError:
            outcome = "stopped"
        finally:
            self.channel.close_stream(stream)
            for w in (cwriter, uwriter):
                if w is not None:
                    w.close()
            log.info(
                "%s -> %s:%d %s: up %d B (airtime %.3f s, %d retx, %.3f s), down %d B "
                "(airtime %.3f s, %d retx, %.3f s), open %.3f s",
                sender, *self.upstream, outcome,
                up.nbytes, up.airtime_s, up.retransmissions, max(0.0, up.last_s - start),
                down.nbytes, down.airtime_s, down.retransmissions, max(0.0, down.last_s - start),
                time.monotonic() - start,
            )  # fmt: skip


async def serve(channel: SharedChannel, listen: tuple[str, int], upstream: tuple[str, int]) -> None:
    """Run a :class:`LinkProxy` until SIGINT or SIGTERM, then close it cleanly (the CLI)."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        async with LinkProxy(channel, upstream, host=listen[0], port=listen[1]) as proxy:
            host, port = proxy.address
            log.info(
                "netem proxy %s:%d -> %s:%d, profile %s",
                host, port, *upstream, channel.profile.name,
            )  # fmt: skip
            await stop.wait()
            log.info("stopping")
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
