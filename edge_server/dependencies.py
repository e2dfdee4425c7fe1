"""What request handlers receive: the running edge's state, through FastAPI dependencies.

:class:`EdgeState` is built once in the app's lifespan (:func:`edge_server.app.create_app`)
after the model has loaded; until then (and after shutdown) :func:`get_state` answers 503, so
no handler ever sees a half-built edge.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request

from edge_server.auth import Authenticator
from edge_server.errors import SaturatedError
from edge_server.metrics import EdgeMetrics
from edge_server.model import EdgeModel
from edge_server.pipeline import FramePipeline
from edge_server.settings import EdgeSettings
from edge_server.store import VehicleStore

__all__ = ["EdgeState", "MetricsDep", "StateDep", "get_metrics", "get_state"]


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
