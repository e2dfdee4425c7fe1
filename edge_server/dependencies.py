"""What request handlers receive: the running edge's state, through FastAPI dependencies.

:class:`EdgeState` is built once in the app's lifespan (:func:`edge_server.app.create_app`)
after the model has loaded; until then (and after shutdown) :func:`get_state` answers 503, so
no handler ever sees a half-built edge. :func:`check_reader` guards what tells where the
vehicles are (their poses, detections, the dashboard's data): a client from ``read_from``
(loopback by default), or one presenting ``read_token`` as a bearer token; a V2X radio is
broadcast, so the token is for the roadside network, never for the vehicles' link; a vehicle
reads its own detections with its signature instead (:func:`check_reader_or_vehicle`).
"""

from __future__ import annotations

import hmac
import ipaddress
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request

from edge_server.auth import Authenticator
from edge_server.errors import ReadAccessError, SaturatedError
from edge_server.metrics import EdgeMetrics
from edge_server.model import EdgeModel
from edge_server.pipeline import FramePipeline
from edge_server.settings import EdgeSettings
from edge_server.store import VehicleStore
from fcooper.signing import HEADERS

__all__ = [
    "EdgeState",
    "MetricsDep",
    "ReaderDep",
    "ReaderOrVehicleDep",
    "StateDep",
    "check_reader",
    "check_reader_or_vehicle",
    "get_metrics",
    "get_state",
]


@dataclass(frozen=True)
class EdgeState:
    """The parts of one running edge."""

    settings: EdgeSettings
    model: EdgeModel
    store: VehicleStore
    auth: Authenticator
    pipeline: FramePipeline
    metrics: EdgeMetrics


def get_state(request: Request) -> EdgeState:
    state: EdgeState | None = getattr(request.app.state, "edge", None)
    if state is None:
        raise SaturatedError("the edge is starting or stopping", 1.0)
    return state


def get_metrics(request: Request) -> EdgeMetrics:
    """The app's metrics, there from creation on (before the model has loaded)."""
    metrics: EdgeMetrics = request.app.state.metrics
    return metrics


StateDep = Annotated[EdgeState, Depends(get_state)]
MetricsDep = Annotated[EdgeMetrics, Depends(get_metrics)]


def check_reader(request: Request, state: StateDep) -> None:
    """401 ``read_access`` unless the client may read vehicle positions (module docstring)."""
    settings = state.settings
    token = settings.read_token
    if token is not None:
        given = request.headers.get("authorization", "")
        expected = f"Bearer {token.get_secret_value()}"
        if hmac.compare_digest(given.encode(), expected.encode()):
            return
    host = request.client.host if request.client is not None else ""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        address = None
    if address is not None and any(address in net for net in settings.read_from):
        return
    raise ReadAccessError(
        "vehicle positions and detections need the edge's read token (Authorization: Bearer) "
        "or a client from its read_from networks",
        "Authorization",
    )


ReaderDep = Depends(check_reader)


def check_reader_or_vehicle(request: Request, state: StateDep, vehicle_id: str) -> None:
    """:func:`check_reader`, or the vehicle ``vehicle_id`` itself reading with its signature
    (:func:`fcooper.signing.read_headers`; 403 for a signature that is not its)."""
    try:
        check_reader(request, state)
    except ReadAccessError:
        if not request.headers.get(HEADERS.signature):
            raise
        state.auth.check_read(vehicle_id, request.headers, request.url.path)


ReaderOrVehicleDep = Depends(check_reader_or_vehicle)
