"""The client's errors, and how each HTTP refusal of the edge is handled.

The core's tree (:mod:`fcooper.errors`) plus what only a client meets on the wire::

    FCooperError
     └── ClientError              a run cannot start or cannot go on (exit 1)
          ├── UnreachableError    the edge does not answer at its URL (connection refused,
          │                       no route, DNS): the run stops, it is never retried
          ├── NegotiationError    GET /v1/info disagrees with this vehicle: another model,
          │                       grid or channel count, a kind/codec/dtype the edge does not
          │                       take, signatures required but no key (or the reverse)
          └── RefusedError        the edge refused a frame with a status that stops the run
                                  (or the vehicle): ``status``, ``error``, ``detail``

What each refusal does (:func:`action_for`), by the edge's ``error`` code (docs/edge.md):

- **retry** after ``Retry-After`` (capped), with a fresh seq: 429 ``rate_limited``, 503
  ``saturated`` / ``store_full`` / ``shared_state``, and a balancer's 502 / 504 (the edge
  replica behind it failed or did not answer; another may); and, with exponential backoff,
  a connection reset or a broken response (the request may never have reached the edge);
- **stop the fleet**: 409 ``model`` (the paper's "same model" assumption is broken: every
  frame would be refused), 415 ``encoding`` (the codec chosen is not taken);
- **stop the vehicle**: 401 ``unsigned``, 403 ``forged`` (its key is wrong or not enrolled:
  the edge gives one answer for both; ``unknown_vehicle`` from edges before that); the
  others may be fine;
- **skip the frame**: every other 4xx (400 invalid frame, 408 ``body_timeout``, 409
  ``replay`` / ``stale``, 413 too large) and 5xx, and a timeout: the next capture is a new
  frame.

4xx are never retried: the same request would be refused again.
"""

from __future__ import annotations

import enum

from fcooper.errors import FCooperError

__all__ = [
    "Action",
    "ClientError",
    "NegotiationError",
    "RefusedError",
    "UnreachableError",
    "action_for",
]


class ClientError(FCooperError):
    """A vehicle-client run cannot start or cannot go on."""


class UnreachableError(ClientError):
    """The edge does not answer at ``url``."""

    def __init__(self, url: str, reason: str) -> None:
        self.url = url
        super().__init__(f"cannot reach the edge at {url}: {reason}")


class NegotiationError(ClientError):
    """The edge's ``GET /v1/info`` does not fit this vehicle's model or options."""


class RefusedError(ClientError):
    """The edge refused a frame and that stops the run (or the vehicle that sent it)."""

    def __init__(self, vehicle_id: str, status: int, error: str, detail: str) -> None:
        self.vehicle_id = vehicle_id
        self.status = status
        self.error = error
        self.detail = detail
        super().__init__(f"{vehicle_id}: the edge refused the frame: {status} {error}: {detail}")


class Action(enum.Enum):
    """What the client does after an answer that is not 200."""

    RETRY = "retry"
    SKIP_FRAME = "skip_frame"
    STOP_VEHICLE = "stop_vehicle"
    STOP_FLEET = "stop_fleet"


_RETRY = {429, 502, 503, 504}
_STOP_FLEET = {"model", "encoding"}
_STOP_VEHICLE = {"unsigned", "unknown_vehicle", "forged"}


def action_for(status: int, error: str) -> Action:
    """What to do with an answer ``status`` whose JSON ``error`` code is ``error``."""
    if status in _RETRY:
        return Action.RETRY
    if error in _STOP_FLEET or status == 415:
        return Action.STOP_FLEET
    if error in _STOP_VEHICLE or status in (401, 403):
        return Action.STOP_VEHICLE
    return Action.SKIP_FRAME
