"""Frame signatures: a vehicle's key signs, only its public key verifies, nothing else does."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from fcooper.errors import SignatureError
from fcooper.signing import (
    HEADERS,
    generate_keys,
    load_private_key,
    load_public_key,
    sign_frame,
    signed_message,
    upload_headers,
    verify_frame,
)


def test_sign_and_verify(tmp_path: Path) -> None:
    pair = generate_keys(tmp_path / "car0.key")
    assert stat.S_IMODE(pair.private.stat().st_mode) == 0o600
    key, public = load_private_key(pair.private), load_public_key(pair.public)
    body = b"\x28\xb5\x2f\xfd frame"
    signature = sign_frame(key, "car0", 7, 12.5, body)
    verify_frame(public, signature, "car0", 7, 12.5, body)
    for changed in (
        ("car1", 7, 12.5, body),
        ("car0", 8, 12.5, body),
        ("car0", 7, 12.25, body),
        ("car0", 7, 12.5, body + b"x"),
    ):
        with pytest.raises(SignatureError, match="does not verify"):
            verify_frame(public, signature, *changed)
    other = load_public_key(generate_keys(tmp_path / "car1.key").public)
    with pytest.raises(SignatureError, match="does not verify"):
        verify_frame(other, signature, "car0", 7, 12.5, body)


def test_malformed_signatures_and_keys(tmp_path: Path) -> None:
    pair = generate_keys(tmp_path / "car0.key")
    public = load_public_key(pair.public)
    for bad, problem in (("not base64!", "base64"), ("AAAA", "3 bytes"), ("é", "base64")):
        with pytest.raises(SignatureError, match=problem):
            verify_frame(public, bad, "car0", 0, 0.0, b"")
    with pytest.raises(SignatureError, match="already there"):
        generate_keys(tmp_path / "car0.key")
    (tmp_path / "junk.pub").write_text("hello")
    with pytest.raises(SignatureError, match=r"junk\.pub: not a PEM key"):
        load_public_key(tmp_path / "junk.pub")
    with pytest.raises(SignatureError, match=r"car0\.key: not a PEM key"):
        load_public_key(pair.private)  # a private key where a public one belongs
    with pytest.raises(SignatureError, match="cannot read key"):
        load_private_key(tmp_path / "missing.key")


def test_the_message_layout_is_fixed() -> None:
    message = signed_message("ab", 1, 0.5, b"", "gzip")
    domain = b"fcooper-frame-v2\x00POST /v1/frames\x00"
    assert message.startswith(domain + b"\x02ab\x00\x00\x00\x00\x00\x00\x00\x01")
    assert message[len(domain) + 1 + 2 + 8 + 8 :][:5] == b"\x04gzip"
    assert len(message) == len(domain) + 1 + 2 + 8 + 8 + 1 + 4 + 32
    assert signed_message("ab", 1, 0.5, b"") != signed_message("ab", 1, 0.5, b"", "gzip")
    signed_message("ab", (1 << 63) - 1, 0.5, b"")  # the wire's largest seq
    for seq in (-1, 1 << 63):
        with pytest.raises(SignatureError):
            signed_message("ab", seq, 0.5, b"")
    with pytest.raises(SignatureError):
        signed_message("ab", 1, float("nan"), b"")


def test_upload_headers_carry_the_claim_and_a_signature_that_verifies(tmp_path: Path) -> None:
    pair = generate_keys(tmp_path / "car0.key")
    key, public = load_private_key(pair.private), load_public_key(pair.public)
    body, t = b"\x28\xb5\x2f\xfd frame", 0.1 + 0.2  # a float that needs every digit
    headers = upload_headers(key, "car0", 7, t, body, "gzip")
    assert headers["Content-Encoding"] == "gzip"
    assert (headers[HEADERS.vehicle], int(headers[HEADERS.seq])) == ("car0", 7)
    assert float(headers[HEADERS.time]) == t
    verify_frame(public, headers[HEADERS.signature], "car0", 7, t, body, "gzip")
    with pytest.raises(SignatureError):  # the encoding is signed: another one is a forgery
        verify_frame(public, headers[HEADERS.signature], "car0", 7, t, body, "zstd")
    assert HEADERS.signature not in upload_headers(None, "car0", 7, t, body)
