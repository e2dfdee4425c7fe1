"""Every error maps to one status and code, in one place, in one JSON shape."""

from __future__ import annotations

import json

import pytest

from edge_server.errors import (
    BodyTooLargeError,
    EncodingError,
    HeaderError,
    RateLimitedError,
    ReplayError,
    SaturatedError,
    StaleError,
    StoreFullError,
    UnknownVehicleError,
    UnsignedError,
    error_code,
    error_response,
)
from fcooper.errors import (
    CodecError,
    ConfigError,
    FCooperError,
    InputError,
    ModelMismatchError,
    SignatureError,
)

CASES = [
    (CodecError("feats", "NaN value"), 400, "codec", "feats"),
    (InputError("kind", "not here"), 400, "input", "kind"),
    (HeaderError("X-FCooper-Seq", "bad"), 400, "header", "X-FCooper-Seq"),
    (ModelMismatchError("model", "a", "b"), 409, "model", "model"),
    (UnsignedError("no signature"), 401, "unsigned", None),
    (UnknownVehicleError("who?"), 403, "forged", None),  # no id oracle
    (SignatureError("does not verify"), 403, "forged", None),
    (ReplayError("old", "X-FCooper-Seq"), 409, "replay", "X-FCooper-Seq"),
    (StaleError("late", "X-FCooper-Time"), 409, "stale", "X-FCooper-Time"),
    (BodyTooLargeError("big", "body"), 413, "too_large", "body"),
    (EncodingError("br"), 415, "encoding", None),
    (RateLimitedError("fast", 0.2), 429, "rate_limited", None),
    (SaturatedError("full", 1.0), 503, "saturated", None),
    (StoreFullError("full", 3.0, "vehicles"), 503, "store_full", "vehicles"),
    (ConfigError("odd"), 400, "invalid", None),
]


@pytest.mark.parametrize(("exc", "status", "code", "field"), CASES)
def test_one_status_and_shape_per_error(
    exc: FCooperError, status: int, code: str, field: str | None
) -> None:
    assert error_code(exc) == (status, code)
    response = error_response(exc)
    body = json.loads(bytes(response.body))
    assert response.status_code == status
    assert body == {"error": code, "detail": str(exc), **({"field": field} if field else {})}
    if status in (429, 503):
        assert int(response.headers["Retry-After"]) >= 1


def test_anything_else_is_internal() -> None:
    assert error_code(RuntimeError("x")) == (500, "internal")
