"""The body's compression (``Content-Encoding: zstd | gzip``), with a cap on its inflated size.

Inflating never holds much more than the limit, whatever the body claims:

- a zstd frame that declares its content size is refused from its header when that size is over
  the limit, else inflated in one call into a buffer of exactly that size (zstd checks that the
  content matches the header);
- a zstd frame without a declared size (a client compressing as it streams) is inflated
  incrementally, each call fed only as much input as can fill half the room left: zstd's densest
  block (RLE) turns 4 bytes into at most 128 KiB, so at most 2**15 output bytes per input byte;
- gzip is inflated 256 KiB at a time (``zlib.decompressobj().decompress(data, max_length)``).

A body must be exactly one zstd frame or one gzip member: trailing bytes, a truncated end and a
bad checksum are all errors."""

from __future__ import annotations

import zlib

import zstandard

from fcooper.codec._fields import describe
from fcooper.errors import CodecError
from fcooper.vocabulary import COMPRESSIONS

_GZIP_WBITS = 31  # zlib's gzip container (RFC 1952), the Content-Encoding: gzip format
_ZSTD_RATIO_BOUND = 1 << 15  # output bytes per input byte, see the module docstring
# RFC 8878 §3.1.1.1.2: decoders should accept windows of up to 8 MiB, which covers the zstd
# levels 1-19 a client would stream with; a larger limit allows a window as large as itself.
_ZSTD_MIN_WINDOW = 8 << 20
_CHUNK = 1 << 18
_LEVELS = {"zstd": range(1, 23), "gzip": range(1, 10)}


def check_compression(compression: str) -> str:
    """The canonical name of a content coding (HTTP names are case-insensitive)."""
    name = compression.strip().lower() if isinstance(compression, str) else compression
    if name not in COMPRESSIONS:
        raise CodecError(
            "compression", f"{describe(compression)} is not one of {list(COMPRESSIONS)}"
        )
    return name


def check_options(compression: str, level: int) -> str:
    """The canonical compression name, once ``level`` is known to suit it."""
    name = check_compression(compression)
    if not isinstance(level, int) or level not in _LEVELS[name]:
        raise CodecError("level", f"{describe(level)} is not a {name} level ({_LEVELS[name]})")
    return name


def compress(data: bytes, compression: str, level: int) -> bytes:
    """Compress ``data`` deterministically: same bytes and level give the same output.

    zstd frames carry their content size and a checksum; gzip members have mtime 0 and no name.
    """
    name = check_options(compression, level)
    if name == "zstd":
        cctx = zstandard.ZstdCompressor(level=level, write_content_size=True, write_checksum=True)
        return bytes(cctx.compress(data))
    gz = zlib.compressobj(level, zlib.DEFLATED, _GZIP_WBITS)
    return gz.compress(data) + gz.flush()


def decompress(body: bytes | memoryview, compression: str, limit: int) -> bytes | bytearray:
    """Inflate ``body``; refuse as soon as the output would pass ``limit`` bytes."""
    name = check_compression(compression)
    try:
        if name == "zstd":
            return _unzstd(body, limit)
        return _gunzip(body, limit)
    except (zstandard.ZstdError, zlib.error) as exc:
        raise CodecError("body", f"corrupt {name} data: {exc}") from exc


def _too_large(limit: int) -> CodecError:
    return CodecError("body", f"decompresses to more than the limit of {limit} bytes")


def _unzstd(body: bytes | memoryview, limit: int) -> bytes | bytearray:
    declared = zstandard.frame_content_size(body)  # -1: not declared; raises on a bad header
    if declared > limit:
        raise CodecError("body", f"zstd frame declares {declared} bytes, limit {limit}")
    window = max(_ZSTD_MIN_WINDOW, 1 << max(0, limit - 1).bit_length())
    dctx = zstandard.ZstdDecompressor(max_window_size=window)
    if declared >= 0:
        # One call into a buffer of the declared size; zstd refuses content of any other size.
        return bytes(dctx.decompress(body, allow_extra_data=False))
    stream = dctx.decompressobj()
    out = bytearray()
    pos = 0
    while pos < len(body) and not stream.eof:
        # Input for at most half the room left, so this chunk and the output so far together
        # stay within the limit (about 500 input bytes a call at the default 32 MB).
        step = max(64, (limit - len(out)) // (2 * _ZSTD_RATIO_BOUND))
        out += stream.decompress(body[pos : pos + step])
        pos += step
        if len(out) > limit:
            raise _too_large(limit)
    if not stream.eof:
        raise CodecError("body", "truncated zstd frame")
    if stream.unused_data or pos < len(body):
        raise CodecError("body", "trailing bytes after the zstd frame")
    return out


def _gunzip(body: bytes | memoryview, limit: int) -> bytearray:
    # Chunk by chunk: one decompress(body, limit + 1) call would build its output in blocks and
    # join them, holding twice the limit at its peak.
    stream = zlib.decompressobj(_GZIP_WBITS)
    out = bytearray()
    data = body
    while not stream.eof:
        chunk = stream.decompress(data, _CHUNK)
        data = stream.unconsumed_tail
        out += chunk
        if len(out) > limit:
            raise _too_large(limit)
        if not chunk and not data:
            raise CodecError("body", "truncated gzip member")
    if stream.unused_data or data:
        raise CodecError("body", "trailing bytes after the gzip member")
    return out
