"""The HTTP/1.1 protocol the edge serves: uvicorn's h11 with a deadline on request headers.

uvicorn (0.58) bounds what a request line and headers may buffer (``header_bytes``, h11's
incomplete-event cap) and closes connections idle between requests (keep-alive timeout), but a
client that opens a connection and sends its headers a byte at a time, or not at all, is
never timed out: a few hundred such connections hold every file descriptor. Here each
connection must complete a request's headers within ``header_timeout`` seconds of opening (or
of its previous response), else it is closed. Bodies have their own deadline, in the app
(:mod:`edge_server.body`).

The two answers uvicorn writes itself, outside the app, take the edge's error shape
(``{"error", "detail"}``, docs/edge.md) instead of plain text: 400 ``bad_request`` for a
request h11 cannot parse (a malformed request line or header, a bad Content-Length or chunk),
and 503 ``saturated`` with ``Retry-After`` when ``--max-connections`` are open.
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

import h11
from uvicorn.protocols.http import h11_impl
from uvicorn.protocols.http.h11_impl import H11Protocol

__all__ = ["guarded_h11"]


BAD_REQUEST = json.dumps({
    "error": "bad_request",
    "detail": "not a valid HTTP/1.1 request (request line, a header, Content-Length or chunked "
    "framing); the connection is closed",
}).encode()  # fmt: skip
SATURATED = json.dumps({
    "error": "saturated",
    "detail": "the edge holds its most connections (--max-connections); retry later",
}).encode()  # fmt: skip


async def _saturated(scope: Any, receive: Any, send: Any) -> None:
    """uvicorn's answer past ``limit_concurrency``, in the edge's error shape."""
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(SATURATED)).encode()),
        (b"retry-after", b"1"),
        (b"connection", b"close"),
    ]
    await send({"type": "http.response.start", "status": 503, "headers": headers})
    await send({"type": "http.response.body", "body": SATURATED, "more_body": False})


class _GuardedH11(H11Protocol):
    header_timeout: float = 5.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def handle_events(self) -> None:
        super().handle_events()
        if self.conn.their_state is not h11.IDLE:  # a request's headers are in
            self._disarm()

    def send_400_response(self, msg: str) -> None:
        """uvicorn's answer to what h11 cannot parse (``msg``, logged by uvicorn), as JSON."""
        headers = [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(BAD_REQUEST)).encode()),
            (b"connection", b"close"),
        ]
        event = h11.Response(status_code=400, headers=headers, reason=b"Bad Request")
        for part in (event, h11.Data(data=BAD_REQUEST), h11.EndOfMessage()):
            self.transport.write(self.conn.send(part) or b"")
        self.transport.close()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._arm()  # the next request's headers have the same deadline

    def _arm(self) -> None:
        self._disarm()
        self._header_timer = self.loop.call_later(self.header_timeout, self._expired)

    def _disarm(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _expired(self) -> None:
        self._header_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            self.transport.close()


def guarded_h11(header_timeout: float) -> type[H11Protocol]:
    """uvicorn's h11 protocol class with a ``header_timeout`` (s) on every request's headers
    and JSON answers of its own (for ``uvicorn.run(http=...)``). Installs :func:`_saturated` as
    h11's over-the-limit answer: uvicorn looks it up in its module at each refusal, and this
    process serves only the edge."""
    h11_impl.service_unavailable = _saturated
    return type("GuardedH11", (_GuardedH11,), {"header_timeout": header_timeout})
