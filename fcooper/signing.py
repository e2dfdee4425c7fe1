"""Per-vehicle frame signatures (docs/edge.md, as IEEE 1609.2 signs every V2X message).

V2X radios broadcast: a bearer token sent in clear is heard by every car in range, so the
edge trusts a frame only if it carries its vehicle's Ed25519 signature over everything that
gives the request its meaning: the request it is (``POST /v1/frames``), the vehicle id, the
sequence number, the capture time, the body's Content-Encoding and the compressed body. These
ride in HTTP headers beside the body (:data:`HEADERS`), so the edge checks key, signature, seq
and time before it decompresses anything; the decoded frame must then agree with the headers.
(A listener who re-sends a captured frame under another Content-Encoding sends a forgery.)

The signed message is fixed-layout, so no two parsers can read it differently::

    b"fcooper-frame-v2\\0POST /v1/frames\\0" | u8 len(vehicle_id) | vehicle_id (ASCII)
        | >u64 seq | >f8 t | u8 len(encoding) | encoding (ASCII, lower case) | sha256(body)

``seq`` is in the wire's range, 0..2**63-1; ``t`` finite.

A vehicle may also read its own detections (``GET /v1/vehicles/{id}/detections``, e.g. to wait
for a revision) signing the request it makes at time ``t`` (:func:`read_headers`)::

    b"fcooper-read-v1\0GET " | path (ASCII) | b"\0" | u8 len(vehicle_id) | vehicle_id | >f8 t

Keys are PEM files: a vehicle's private key (PKCS#8, unencrypted, mode 0600) and its public
key (SubjectPublicKeyInfo), which the operator enrols at the edge.
"""

from __future__ import annotations

import base64
import hashlib
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from fcooper.errors import SignatureError

__all__ = [
    "HEADERS",
    "MAX_SEQ",
    "KeyPair",
    "SignatureError",
    "generate_keys",
    "load_private_key",
    "load_public_key",
    "read_headers",
    "read_message",
    "sign_frame",
    "signed_message",
    "upload_headers",
    "verify_frame",
    "verify_read",
]

_DOMAIN = b"fcooper-frame-v2\0POST /v1/frames\0"
_READ_DOMAIN = b"fcooper-read-v1\0GET "
MAX_SEQ = (1 << 63) - 1  # the wire's seq range (fcooper.codec)
SIGNATURE_BYTES = 64


@dataclass(frozen=True)
class _Headers:
    vehicle: str = "X-FCooper-Vehicle"
    seq: str = "X-FCooper-Seq"
    time: str = "X-FCooper-Time"
    signature: str = "X-FCooper-Signature"  # base64 of the 64-byte Ed25519 signature


HEADERS = _Headers()


def signed_message(
    vehicle_id: str, seq: int, t: float, body: bytes, compression: str = "zstd"
) -> bytes:
    """The exact bytes a vehicle signs for one frame (layout in the module docstring);
    ``compression`` is the body's Content-Encoding."""
    ident = vehicle_id.encode("ascii")
    if not 1 <= len(ident) <= 255:
        raise SignatureError(f"vehicle id of {len(ident)} bytes cannot be signed")
    if not 0 <= seq <= MAX_SEQ or not math.isfinite(t):
        raise SignatureError("seq must be in 0..2**63-1 and t finite")
    coding = compression.strip().lower().encode("ascii", "replace")
    if not 1 <= len(coding) <= 255:
        raise SignatureError(f"Content-Encoding of {len(coding)} bytes cannot be signed")
    digest = hashlib.sha256(body).digest()
    fields = bytes([len(ident)]) + ident + struct.pack(">Qd", seq, t)
    return _DOMAIN + fields + bytes([len(coding)]) + coding + digest


def sign_frame(
    key: Ed25519PrivateKey,
    vehicle_id: str,
    seq: int,
    t: float,
    body: bytes,
    compression: str = "zstd",
) -> str:
    """The base64 signature header value of one frame sent with Content-Encoding
    ``compression``."""
    signature = key.sign(signed_message(vehicle_id, seq, t, body, compression))
    return base64.b64encode(signature).decode("ascii")


def upload_headers(
    key: Ed25519PrivateKey | None,
    vehicle_id: str,
    seq: int,
    t: float,
    body: bytes,
    compression: str = "zstd",
) -> dict[str, str]:
    """The HTTP headers of one upload of the compressed ``body`` (docs/edge.md): its
    Content-Encoding and type, :data:`HEADERS` vehicle, seq and capture time (``repr``: reads
    back to the same float64) and, with ``key``, the signature (None: an unsigned frame, which
    only an edge run with signatures switched off takes)."""
    headers = {
        "Content-Encoding": compression,
        "Content-Type": "application/octet-stream",
        HEADERS.vehicle: vehicle_id,
        HEADERS.seq: str(seq),
        HEADERS.time: repr(t),
    }
    if key is not None:
        headers[HEADERS.signature] = sign_frame(key, vehicle_id, seq, t, body, compression)
    return headers


def verify_frame(
    key: Ed25519PublicKey,
    signature: str,
    vehicle_id: str,
    seq: int,
    t: float,
    body: bytes,
    compression: str = "zstd",
) -> None:
    """Raise :class:`SignatureError` unless ``signature`` (base64) is ``key``'s over the frame
    sent with Content-Encoding ``compression``."""
    _verify(key, signature, signed_message(vehicle_id, seq, t, body, compression))


def read_message(vehicle_id: str, t: float, path: str) -> bytes:
    """The exact bytes a vehicle signs to read ``path`` at time ``t`` (module docstring)."""
    ident = vehicle_id.encode("ascii")
    if not 1 <= len(ident) <= 255 or not math.isfinite(t) or not path.isascii():
        raise SignatureError("a read needs a vehicle id of 1-255 bytes, a finite t, an ASCII path")
    return _READ_DOMAIN + path.encode() + b"\0" + bytes([len(ident)]) + ident + struct.pack(">d", t)


def read_headers(key: Ed25519PrivateKey, vehicle_id: str, t: float, path: str) -> dict[str, str]:
    """The headers of a vehicle's signed ``GET path`` at time ``t``: :data:`HEADERS` vehicle,
    time and signature."""
    signature = base64.b64encode(key.sign(read_message(vehicle_id, t, path))).decode("ascii")
    return {HEADERS.vehicle: vehicle_id, HEADERS.time: repr(t), HEADERS.signature: signature}


def verify_read(
    key: Ed25519PublicKey, signature: str, vehicle_id: str, t: float, path: str
) -> None:
    """Raise :class:`SignatureError` unless ``signature`` is ``key``'s over the read."""
    _verify(key, signature, read_message(vehicle_id, t, path))


def _verify(key: Ed25519PublicKey, signature: str, message: bytes) -> None:
    try:
        raw = base64.b64decode(signature.encode("ascii"), validate=True)
    except (ValueError, UnicodeEncodeError) as exc:
        raise SignatureError("signature is not base64") from exc
    if len(raw) != SIGNATURE_BYTES:
        raise SignatureError(f"signature of {len(raw)} bytes, expected {SIGNATURE_BYTES}")
    try:
        key.verify(raw, message)
    except InvalidSignature:
        raise SignatureError("signature does not verify with this vehicle's key") from None


@dataclass(frozen=True)
class KeyPair:
    """Where :func:`generate_keys` wrote a vehicle's keys."""

    private: Path
    public: Path


def generate_keys(private_path: Path, *, overwrite: bool = False) -> KeyPair:
    """A new Ed25519 key pair: ``private_path`` (mode 0600) and ``<private_path>.pub``."""
    public_path = private_path.with_name(private_path.name + ".pub")
    if not overwrite and (private_path.exists() or public_path.exists()):
        raise SignatureError(
            f"{private_path}: a key is already there (overwrite it explicitly: --overwrite)"
        )
    key = Ed25519PrivateKey.generate()
    private_pem = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    public_pem = key.public_key().public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    private_path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(private_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(private_pem)
    public_path.write_bytes(public_pem)
    return KeyPair(private_path, public_path)


def load_private_key(path: Path) -> Ed25519PrivateKey:
    """A vehicle's private key from its PEM file; :class:`SignatureError` naming the file."""
    key = _load(path, private=True)
    if not isinstance(key, Ed25519PrivateKey):
        raise SignatureError(f"{path}: not an Ed25519 private key")
    return key


def load_public_key(path: Path) -> Ed25519PublicKey:
    """A vehicle's public key from its PEM file; :class:`SignatureError` naming the file."""
    key = _load(path, private=False)
    if not isinstance(key, Ed25519PublicKey):
        raise SignatureError(f"{path}: not an Ed25519 public key")
    return key


def _load(path: Path, *, private: bool) -> object:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SignatureError(f"{path}: cannot read key ({exc.strerror})") from exc
    try:
        if private:
            return serialization.load_pem_private_key(data, password=None)
        return serialization.load_pem_public_key(data)
    except (ValueError, TypeError) as exc:
        raise SignatureError(f"{path}: not a PEM key ({exc})") from exc
