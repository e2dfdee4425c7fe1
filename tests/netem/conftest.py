"""A tiny real HTTP/1.1 server on 127.0.0.1:0 for the transport and proxy tests.

It reads a request (``Content-Length`` body), answers ``200`` with ``X-Reply-Bytes`` bytes
(default 2) and the request body's length in ``X-Got``, and keeps the connection alive.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest_asyncio


async def _handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while True:
            try:
                head = await reader.readuntil(b"\r\n\r\n")
            except (asyncio.IncompleteReadError, ConnectionError):
                return
            headers = {}
            for line in head.decode("latin-1").split("\r\n")[1:]:
                if ":" in line:
                    key, value = line.split(":", 1)
                    headers[key.strip().lower()] = value.strip()
            body = await reader.readexactly(int(headers.get("content-length", "0")))
            reply = b"x" * int(headers.get("x-reply-bytes", "2"))
            writer.write(
                b"HTTP/1.1 200 OK\r\nContent-Type: application/octet-stream\r\n"
                + f"Content-Length: {len(reply)}\r\nX-Got: {len(body)}\r\n\r\n".encode()
                + reply
            )
            await writer.drain()
    finally:
        writer.close()


@pytest_asyncio.fixture
async def http_server() -> AsyncIterator[tuple[str, int]]:
    """``(host, port)`` of a running tiny HTTP server."""
    server = await asyncio.start_server(_handle, "127.0.0.1", 0)
    host, port = server.sockets[0].getsockname()[:2]
    try:
        yield host, port
    finally:
        server.close()
        await server.wait_closed()
