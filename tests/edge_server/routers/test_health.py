"""GET /healthz answers at once; GET /readyz only once the model is loaded."""

from __future__ import annotations

import httpx
import pytest

from edge_server.app import create_app
from edge_server.settings import EdgeSettings

from ..conftest import EdgeFactory, Fleet, running

pytestmark = pytest.mark.asyncio


async def test_health_and_readiness(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as client:
        health = await client.get("/healthz")
        ready = await client.get("/readyz")
    assert health.json() == {"status": "ok"}
    assert ready.status_code == 200 and ready.json()["model"] == fleet.loaded.model_id


async def test_before_the_model_loads(settings: EdgeSettings) -> None:
    app = create_app(settings)  # lifespan not run: nothing loaded
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://edge") as client:
        health = await client.get("/healthz")
        ready = await client.get("/readyz")
        frames = await client.post("/v1/frames", content=b"")
    assert health.status_code == 200
    assert ready.status_code == 503 and frames.status_code == 503
    async with running(app) as client:
        assert (await client.get("/readyz")).status_code == 200
