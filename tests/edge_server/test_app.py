"""create_app: nothing loaded until the lifespan runs; the unsigned mode is loud about itself."""

from __future__ import annotations

import logging

import pytest

from edge_server.app import create_app
from edge_server.auth import UNSIGNED_WARNING
from edge_server.settings import EdgeSettings

from .conftest import EdgeFactory


@pytest.mark.asyncio
async def test_unsigned_mode_warns_in_the_log(
    edge: EdgeFactory, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="edge_server"):
        async with edge(allow_unsigned=True, keys_dir=None) as client:
            assert (await client.get("/readyz")).status_code == 200
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert [r.getMessage() for r in warnings] == [UNSIGNED_WARNING]


@pytest.mark.asyncio
async def test_signed_mode_is_quiet(edge: EdgeFactory, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="edge_server"):
        async with edge() as client:
            await client.get("/readyz")
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_creating_an_app_loads_nothing(settings: EdgeSettings) -> None:
    app = create_app(settings)
    assert app.state.edge is None and app.state.metrics is not None
