"""The edge's own errors and the one place where every error becomes an HTTP answer.

The core's tree (:mod:`fcooper.errors`) plus what only a service can refuse::

    FCooperError
     ├── InputError                400 input   data at the seam is invalid
     │    ├── CodecError           400 codec   the body breaks the wire format or the limits
     │    ├── HeaderError          400 header  an X-FCooper-* header is malformed or disagrees
     │    │                                    with the decoded frame
     │    └── ImplausibleError     400 implausible  a claim no honest vehicle could make: a
     │                                         pose out of reach, features out of the model's
     │                                         range, impossible boxes (plausibility.py)
     ├── ModelMismatchError        409 model   another model id, grid or channel count
     ├── SignatureError            403 forged  a signature that does not verify (a forgery,
     │    │                                    or a frame signed with another vehicle's key)
     │    ├── UnsignedError        401 unsigned        no signature (or its headers) at all
     │    └── UnknownVehicleError  403 forged  no key enrolled for the vehicle: answered as a
     │                                         forgery, so that answers do not tell which ids
     │                                         are enrolled
     └── EdgeError
          ├── ReplayError          409 replay  seq not increasing or capture time going back
          ├── StaleError           409 stale   capture time outside the wall-clock window
          ├── BodyTimeoutError     408 body_timeout  the body came slower than the edge's
          │                                          minimum rate (or not at all)
          ├── DisconnectedError    400 disconnected  the client went away mid-body (nobody
          │                                          reads the answer; counted, not logged
          │                                          as an internal error)
          ├── ReadAccessError      401 read_access   positions and detections need the read
          │                                          token or a client from read_from
          ├── BodyTooLargeError    413 too_large
          ├── EncodingError        415 encoding  Content-Encoding not accepted
          ├── RateLimitedError     429 rate_limited  (Retry-After)
          ├── SaturatedError       503 saturated     inference queue or in-flight cap full
          ├── StoreFullError       503 store_full    max vehicles or stored bytes reached
          └── SharedStateError     503 shared_state  the Redis that several edges share is
                                                     unreachable or too slow (shared.py)

Malformed frames are 400, not 422: the body cannot be read as a frame at all, or carries values
no frame may hold; FastAPI's own 422 stays for malformed query and path parameters, in the same
JSON shape. Every answer is ``{"error": code, "detail": message, "field": name?}``; an
unexpected exception is answered 500 ``internal`` without its traceback, which the server logs.
"""

from __future__ import annotations

import logging
import math

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from fcooper.errors import (
    CodecError,
    FCooperError,
    InputError,
    ModelMismatchError,
    SignatureError,
)

__all__ = [
    "BodyTimeoutError",
    "BodyTooLargeError",
    "DisconnectedError",
    "EdgeError",
    "EncodingError",
    "HeaderError",
    "ImplausibleError",
    "RateLimitedError",
    "ReadAccessError",
    "ReplayError",
    "SaturatedError",
    "SharedStateError",
    "StaleError",
    "StoreFullError",
    "UnknownVehicleError",
    "UnsignedError",
    "error_code",
    "install_error_handlers",
]

log = logging.getLogger(__name__)


class HeaderError(InputError):
    """An ``X-FCooper-*`` header is malformed, or disagrees with the decoded frame."""


class ImplausibleError(InputError):
    """A verified frame claims what no honest vehicle running this model could
    (:mod:`edge_server.plausibility`); ``field`` names the claim."""

    def __init__(self, detail: str, field: str) -> None:
        super().__init__(field, detail)


class UnsignedError(SignatureError):
    """The frame carries no signature (or not the headers it signs) and signing is required."""


class UnknownVehicleError(SignatureError):
    """No public key is enrolled for the vehicle the frame claims to come from."""


class EdgeError(FCooperError):
    """A refusal that only the service makes; ``field`` names the header or setting at fault."""

    def __init__(self, detail: str, field: str | None = None) -> None:
        super().__init__(detail)
        self.field = field


class ReplayError(EdgeError):
    """The frame's seq does not increase, or its capture time goes back, for its vehicle."""


class StaleError(EdgeError):
    """The capture time is outside the configured window around the edge's wall clock."""


class BodyTimeoutError(EdgeError):
    """The body did not arrive within the time its size allows (a slow or stalled sender)."""


class DisconnectedError(EdgeError):
    """The client closed the connection before its body was complete."""


class ReadAccessError(EdgeError):
    """The client may not read vehicle positions or detections."""


class BodyTooLargeError(EdgeError):
    """The body is (or announces itself) larger than ``max_body_bytes``."""


class EncodingError(EdgeError):
    """The Content-Encoding is missing or not one the edge accepts."""


class _RetryError(EdgeError):
    def __init__(self, detail: str, retry_after: float, field: str | None = None) -> None:
        super().__init__(detail, field)
        self.retry_after = retry_after


class RateLimitedError(_RetryError):
    """The vehicle sends faster than its rate limit; ``retry_after`` seconds until it may."""


class SaturatedError(_RetryError):
    """The inference queue (or the cap on requests in flight) is full."""


class StoreFullError(_RetryError):
    """The store holds ``max_vehicles`` vehicles or ``max_store_bytes``; one expires in at most
    ``retry_after`` seconds (the TTL)."""


class SharedStateError(_RetryError):
    """The Redis shared by several edges (:mod:`edge_server.shared`) did not answer in time;
    nothing was recorded, and the frame may be sent again."""


# Most specific first: the first class that matches decides.
_STATUS: tuple[tuple[type[Exception], int, str], ...] = (
    (HeaderError, 400, "header"),
    (ImplausibleError, 400, "implausible"),
    (CodecError, 400, "codec"),
    (InputError, 400, "input"),
    (ModelMismatchError, 409, "model"),
    (UnsignedError, 401, "unsigned"),
    (SignatureError, 403, "forged"),
    (ReplayError, 409, "replay"),
    (StaleError, 409, "stale"),
    (BodyTimeoutError, 408, "body_timeout"),
    (ReadAccessError, 401, "read_access"),
    (DisconnectedError, 400, "disconnected"),
    (BodyTooLargeError, 413, "too_large"),
    (EncodingError, 415, "encoding"),
    (RateLimitedError, 429, "rate_limited"),
    (SaturatedError, 503, "saturated"),
    (StoreFullError, 503, "store_full"),
    (SharedStateError, 503, "shared_state"),
)


def error_code(exc: Exception) -> tuple[int, str]:
    """HTTP status and the short code (also the rejection metric's reason) of ``exc``."""
    for cls, status, code in _STATUS:
        if isinstance(exc, cls):
            return status, code
    if isinstance(exc, FCooperError):
        return 400, "invalid"
    return 500, "internal"


def _body(code: str, detail: str, field: str | None) -> dict[str, str]:
    out = {"error": code, "detail": detail}
    if field is not None:
        out["field"] = field
    return out


def error_response(exc: FCooperError) -> JSONResponse:
    """The JSON answer to one of our errors (Retry-After in whole seconds, at least 1)."""
    status, code = error_code(exc)
    field = getattr(exc, "field", None)
    headers = {}
    if isinstance(exc, _RetryError):
        headers["Retry-After"] = str(max(1, math.ceil(exc.retry_after)))
    return JSONResponse(_body(code, str(exc), field), status_code=status, headers=headers)


def install_error_handlers(app: FastAPI) -> None:
    """Answer every failure in the shape above, from one place."""

    async def ours(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, FCooperError)
        metrics = getattr(request.app.state, "metrics", None)
        if metrics is not None:
            metrics.reject(error_code(exc)[1], getattr(exc, "field", None))
        return error_response(exc)

    async def http(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, HTTPException)
        code = "not_found" if exc.status_code == 404 else "http"
        return JSONResponse(
            _body(code, str(exc.detail), None), exc.status_code, headers=exc.headers
        )

    async def validation(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()))
        return JSONResponse(
            _body("validation", f"{where}: {first.get('msg', 'invalid')}", where or None), 422
        )

    async def internal(request: Request, exc: Exception) -> JSONResponse:
        # Starlette re-raises the exception after this answer, so the server (uvicorn) logs its
        # traceback; the client gets none of it.
        log.error("unexpected %r on %s %s", exc, request.method, request.url.path)
        metrics = getattr(request.app.state, "metrics", None)
        if metrics is not None:
            metrics.reject("internal", None)
        return JSONResponse(_body("internal", "internal error (logged by the edge)", None), 500)

    app.add_exception_handler(FCooperError, ours)
    app.add_exception_handler(HTTPException, http)
    app.add_exception_handler(RequestValidationError, validation)
    app.add_exception_handler(Exception, internal)
