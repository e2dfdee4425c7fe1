"""Content-Encoding, the body cap and the inflated size the metrics count."""

from __future__ import annotations

import gzip

import pytest
import zstandard

from edge_server.body import check_length, content_encoding, inflated_size
from edge_server.errors import BodyTooLargeError, EncodingError, HeaderError


def test_content_encoding() -> None:
    assert content_encoding({"content-encoding": " ZSTD "}, ("zstd", "gzip")) == "zstd"
    with pytest.raises(EncodingError, match="br"):
        content_encoding({"content-encoding": "br"}, ("zstd",))
    with pytest.raises(EncodingError, match="required"):
        content_encoding({}, ("zstd",))
    with pytest.raises(EncodingError):
        content_encoding({"content-encoding": "gzip"}, ("zstd",))  # not among those accepted


def test_check_length() -> None:
    check_length({}, 10)
    check_length({"content-length": "10"}, 10)
    with pytest.raises(BodyTooLargeError, match="11 bytes"):
        check_length({"content-length": "11"}, 10)
    with pytest.raises(HeaderError):
        check_length({"content-length": "ten"}, 10)


def test_inflated_size() -> None:
    data = bytes(range(256)) * 40
    assert inflated_size(zstandard.ZstdCompressor().compress(data), "zstd") == len(data)
    assert inflated_size(gzip.compress(data), "gzip") == len(data)
    streamed = zstandard.ZstdCompressor(write_content_size=False).compress(data)
    assert inflated_size(streamed, "zstd") is None
    assert inflated_size(b"junk", "zstd") is None and inflated_size(b"x", "gzip") is None
