"""``GET /healthz`` (the process answers: never waits on inference) and ``GET /readyz`` (the
model is loaded and frames are taken; with a shared Redis, whether its subscription is up:
uploads are refused 503 ``shared_state`` while Redis is away, on every replica alike, so a
balancer keeps routing to them)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

__all__ = ["router"]

router = APIRouter(tags=["health"])


@router.get("/healthz")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", responses={503: {"description": "still loading, or stopping"}})
async def readyz(request: Request) -> JSONResponse:
    state = getattr(request.app.state, "edge", None)
    if state is None:
        return JSONResponse({"status": "loading"}, status_code=503)
    ready = {"status": "ready", "model": state.model.model_id}
    shared = state.pipeline.shared
    if shared is not None:  # a flag the subscription keeps: readiness never waits on Redis
        ready["shared"] = "connected" if shared.connected else "reconnecting"
    return JSONResponse(ready)
