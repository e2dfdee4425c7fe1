"""The HTTP side of an upload: Content-Encoding, the body cap, and the body itself.

Everything here runs before a byte is decompressed. The cap is checked twice: from
Content-Length before reading (a client announcing 1 GB is refused without reading any of it)
and while reading (a chunked body, or one that lies about its length, is cut off just past the
cap), so the edge never holds more than ``max_body_bytes`` of one body. The body has a
deadline too (:meth:`edge_server.settings.EdgeSettings.body_deadline`: a grace plus its size
at a minimum rate): a sender that stalls, or trickles, gets 408 and its connection closed, so
a connection that never completes its frame holds nothing for long. A client that goes away
mid-body is :class:`DisconnectedError`, not an internal error.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping, Sequence

import zstandard
from starlette.requests import ClientDisconnect, Request

from edge_server.errors import (
    BodyTimeoutError,
    BodyTooLargeError,
    DisconnectedError,
    EncodingError,
    HeaderError,
)

__all__ = ["check_length", "content_encoding", "inflated_size", "read_body"]


def content_encoding(headers: Mapping[str, str], allowed: Sequence[str]) -> str:
    """The body's compression (HTTP codings are case-insensitive), or 415."""
    raw = headers.get("content-encoding")
    if raw is None:
        raise EncodingError(
            f"Content-Encoding is required: one of {list(allowed)}", "Content-Encoding"
        )
    name = raw.strip().lower()
    if name not in allowed:
        raise EncodingError(
            f"{raw[:32]!r} is not accepted, use one of {list(allowed)}", "Content-Encoding"
        )
    return name


def check_length(headers: Mapping[str, str], limit: int) -> int | None:
    """The announced Content-Length (None: chunked); 413 when it is more than ``limit``."""
    raw = headers.get("content-length")
    if raw is None:
        return None
    if not raw.isascii() or not raw.strip().isdigit():
        raise HeaderError("Content-Length", f"{raw[:32]!r} is not a byte count")
    if int(raw) > limit:
        raise BodyTooLargeError(f"body of {int(raw)} bytes, limit {limit}", "Content-Length")
    return int(raw)


async def read_body(request: Request, limit: int, deadline: Callable[[int], float]) -> bytes:
    """The whole body, refused (413) as soon as it passes ``limit`` bytes, and (408) when it
    is not complete within ``deadline(bytes so far)`` seconds of the call (the deadline grows
    with what arrives, for a chunked body of no announced size)."""
    loop = asyncio.get_running_loop()
    start = loop.time()
    chunks: list[bytes] = []
    size = 0
    stream = request.stream().__aiter__()
    while True:
        left = start + deadline(size) - loop.time()
        try:
            chunk = await asyncio.wait_for(stream.__anext__(), max(left, 0.0))
        except StopAsyncIteration:
            break
        except TimeoutError:
            raise BodyTimeoutError(
                f"{size} bytes of the body in {loop.time() - start:.1f} s: slower than the "
                "edge's minimum rate",
                "body",
            ) from None
        except ClientDisconnect:
            raise DisconnectedError(f"the client went away after {size} bytes", "body") from None
        size += len(chunk)
        if size > limit:
            raise BodyTooLargeError(f"body passes the limit of {limit} bytes", "body")
        chunks.append(chunk)
    return b"".join(chunks)


def inflated_size(body: bytes, compression: str) -> int | None:
    """What ``body`` says it inflates to (zstd: the frame header's content size; gzip: ISIZE,
    the trailer's size mod 2**32), for the metrics once decoding has verified it; None when
    the body does not say."""
    try:
        if compression == "zstd":
            size = zstandard.frame_content_size(body)
            return int(size) if size >= 0 else None
    except zstandard.ZstdError:
        return None
    if compression == "gzip" and len(body) >= 18:
        return int.from_bytes(body[-4:], "little")
    return None
