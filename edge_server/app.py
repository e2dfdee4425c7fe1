"""``create_app(settings)``: the FastAPI application of one edge server.

Nothing heavy happens at import or in :func:`create_app`: the lifespan hook loads the model
once (in a thread, so the loop stays free), builds the store, the checks and the pools, and
starts the TTL sweeper (and, with a shared Redis, the subscription to the other edges'
frames: :mod:`edge_server.shared`); shutdown stops them. A caller that has already loaded the
model (the CLI, so that a bad weights file or an unaffordable memory budget is one readable
line before uvicorn starts) passes it as ``model``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline

from edge_server import __version__
from edge_server.auth import UNSIGNED_WARNING, Authenticator, KeyRing, ReplayGuard
from edge_server.dependencies import EdgeState
from edge_server.errors import install_error_handlers
from edge_server.inference import InferencePool
from edge_server.metrics import EdgeMetrics
from edge_server.model import EdgeModel, load_model
from edge_server.pipeline import FramePipeline
from edge_server.ratelimit import RateLimiter
from edge_server.routers import dashboard, frames, health, info, metrics, vehicles
from edge_server.settings import EdgeSettings, get_settings
from edge_server.shared import Cells, SharedState
from edge_server.store import MemoryStore
from fcooper.heap import retain_freed_memory

__all__ = ["create_app"]

log = logging.getLogger(__name__)


def _build_state(settings: EdgeSettings, model: EdgeModel, metrics: EdgeMetrics) -> EdgeState:
    store = MemoryStore(settings.ttl, settings.max_vehicles, settings.max_store_bytes)
    # Signed, only enrolled vehicles ever reach the replay table; unsigned, any id can: then
    # remember a generous multiple of the vehicles stored at once.
    replay_entries = 16 * settings.max_vehicles if settings.allow_unsigned else None
    auth = Authenticator(
        KeyRing(None if settings.allow_unsigned else settings.keys_dir),
        ReplayGuard(max_entries=replay_entries, path=settings.replay_file),
        allow_unsigned=settings.allow_unsigned,
        clock_window=settings.clock_window or None,
    )
    rate = RateLimiter(settings.rate_limit_hz, settings.rate_burst)
    pool = InferencePool(
        settings.inference_workers, settings.queue_size, max_wait=settings.max_queue_wait
    )
    pipeline = FramePipeline(settings, model, store, auth, rate, pool, metrics, _shared(settings))
    metrics.store_max_bytes.set(settings.max_store_bytes)
    metrics.store_max_vehicles.set(settings.max_vehicles)
    metrics.memory_budget.set(settings.memory_budget_bytes)
    # Read when scraped, so they are right between requests too.
    metrics.active.set_function(lambda: store.stats().vehicles)
    metrics.store_bytes.set_function(lambda: store.stats().bytes)
    metrics.queue_depth.set_function(lambda: pool.depth)
    metrics.in_flight.set_function(lambda: pipeline.in_flight)
    return EdgeState(settings, model, store, auth, pipeline, metrics)


def _shared(settings: EdgeSettings) -> SharedState | None:
    """The edge's side of the shared Redis, if one is configured (no round trip yet)."""
    if settings.redis_url is None:
        return None
    reach = None if settings.coverage is None else settings.coverage + settings.comm_range
    return SharedState.connect(
        settings.redis_url.get_secret_value(),
        settings.redis_timeout,
        prefix=settings.redis_prefix,
        cells=Cells(settings.share_cell, settings.area_origin, reach),
        ttl=settings.ttl,
        rate=settings.rate_limit_hz,
        burst=settings.rate_burst,
    )


async def _sweep(state: EdgeState) -> None:
    """Evict silent vehicles (from the store, and later their metric series) even when no
    request comes to do it; keep the replay file."""
    period = min(1.0, state.settings.ttl / 2)
    while True:
        await asyncio.sleep(period)
        state.store.evict_expired()
        state.metrics.sweep()
        await asyncio.to_thread(state.auth.replay.save)


def create_app(settings: EdgeSettings | None = None, *, model: EdgeModel | None = None) -> FastAPI:
    """The edge's app for ``settings`` (default: :func:`get_settings`, the environment)."""
    config = settings or get_settings()
    edge_metrics = EdgeMetrics(config.metrics_ttl, 4 * config.max_vehicles)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        retain_freed_memory()  # no page faults on every fusion's dense maps (fcooper.heap)
        import torch

        torch.set_num_threads(config.threads)
        loaded = model if model is not None else await asyncio.to_thread(load_model, config)
        state = _build_state(config, loaded, edge_metrics)
        edge_metrics.build.info({"version": __version__, "model": loaded.model_id})
        if config.allow_unsigned:
            log.warning(UNSIGNED_WARNING)
        app.state.edge = state
        tasks = [asyncio.create_task(_sweep(state))]
        shared = state.pipeline.shared
        if shared is not None:
            tasks.append(asyncio.create_task(shared.follow(state.pipeline.receive)))
        log.info("edge ready: model %s, kinds %s", loaded.model_id, ",".join(config.kinds))
        try:
            yield
        finally:
            app.state.edge = None
            for task in tasks:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            if shared is not None:
                await state.pipeline.drain()
                await shared.close()
            await asyncio.to_thread(state.pipeline.close)
            await asyncio.to_thread(state.auth.replay.save)

    # /docs and /redoc from the package's own copies, not a CDN: a roadside unit may have no
    # internet.
    app = FastAPIOffline(
        title="F-Cooper edge",
        version=__version__,
        description="Feature-level cooperative perception: vehicles upload signed LiDAR "
        "features (VFF, SFF), raw points or boxes; the edge fuses each with its capture slot's "
        "neighbours and answers with 3D boxes (docs/edge.md in the repository).",
        lifespan=lifespan,
    )
    app.state.metrics = edge_metrics
    app.state.edge = None
    install_error_handlers(app)
    for module in (frames, vehicles, info, health, metrics, dashboard):
        app.include_router(module.router)
    return app
