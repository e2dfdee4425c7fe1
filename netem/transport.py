"""``LinkTransport``: an httpx transport that sends each request and its answer over a
:class:`~netem.channel.SharedChannel`, for in-process emulation (one transport per vehicle,
one channel per cell)::

    channel = SharedChannel(get_profile("dsrc-6"), random.Random(0))
    async with httpx.AsyncClient(transport=LinkTransport(channel, sender="car0")) as client:
        response = await client.post(url, content=body)
    up, down = response.extensions["netem"]["uplink"], response.extensions["netem"]["downlink"]

The uplink carries the request line, headers and body (bytes as sent, compressed bodies
compressed) before the request is forwarded to ``inner``; the downlink carries the status
line, headers and raw body of the answer before the client sees it. Both are ``Transfer``
records (queue, airtime, latency, retransmissions, total; s). A transfer the sender's radio
queue cannot take is raised as ``httpx.WriteError`` (a transport error: the client may retry);
other lower-level errors pass through as httpx raises them.
"""

from __future__ import annotations

import httpx

from netem.channel import Direction, SharedChannel, Transfer
from netem.errors import QueueFullError

__all__ = ["LinkTransport", "request_wire_bytes", "response_wire_bytes"]


def request_wire_bytes(request: httpx.Request, body: bytes) -> int:
    """HTTP/1.1 bytes of ``request``: request line, headers, blank line, ``body``."""
    target = request.url.raw_path.decode("ascii", "replace")
    head = len(request.method) + 1 + len(target) + len(" HTTP/1.1\r\n")
    head += sum(len(k) + len(v) + 4 for k, v in request.headers.raw)
    return head + 2 + len(body)


def response_wire_bytes(response: httpx.Response, body: bytes) -> int:
    """HTTP/1.1 bytes of ``response``: status line, headers, blank line, raw ``body``."""
    head = len("HTTP/1.1 200 ") + len(response.reason_phrase) + 2
    head += sum(len(k) + len(v) + 4 for k, v in response.headers.raw)
    return head + 2 + len(body)


class LinkTransport(httpx.AsyncBaseTransport):
    """Shape every request (uplink) and response (downlink) of one sender over ``channel``.

    ``sender``: the vehicle's name on the channel (its radio station); ``inner``: where the
    request really goes (default ``httpx.AsyncHTTPTransport()``, closed with this one).
    """

    def __init__(
        self,
        channel: SharedChannel,
        *,
        sender: str,
        inner: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.channel = channel
        self.sender = sender
        self.inner = inner if inner is not None else httpx.AsyncHTTPTransport()

    async def _send(self, nbytes: int, direction: Direction, request: httpx.Request) -> Transfer:
        try:
            return await self.channel.transmit(nbytes, sender=self.sender, direction=direction)
        except QueueFullError as exc:
            raise httpx.WriteError(f"netem: {exc}", request=request) from exc

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        """Uplink the request, forward it, downlink the answer; timings in
        ``response.extensions["netem"]``."""
        body = await request.aread()  # the body as a ByteStream: ``inner`` can send it again
        uplink = await self._send(request_wire_bytes(request, body), "up", request)
        response = await self.inner.handle_async_request(request)
        try:
            stream = response.stream
            assert isinstance(stream, httpx.AsyncByteStream), "an async transport's stream"
            raw = b"".join([chunk async for chunk in stream])  # raw: still content-encoded
        finally:
            await response.aclose()
        downlink = await self._send(response_wire_bytes(response, raw), "down", request)
        return httpx.Response(
            status_code=response.status_code,
            headers=response.headers,
            stream=httpx.ByteStream(raw),
            request=request,
            extensions={**response.extensions, "netem": {"uplink": uplink, "downlink": downlink}},
        )

    async def aclose(self) -> None:
        """Close the inner transport."""
        await self.inner.aclose()
