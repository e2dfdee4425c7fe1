"""``GET /dashboard`` (the built-in page) and ``GET /v1/dashboard`` (the JSON it polls).

The page is one self-contained HTML file shipped with the package (``edge_server/dashboard.html``:
inline CSS, vanilla JS and SVG, nothing fetched from elsewhere), so ``edge-server serve`` alone
shows latency per stage, payload bytes, fused versus single frames and a bird's-eye view.
The JSON is :meth:`edge_server.dashboard.FrameLog.snapshot` plus the store's latest world-frame
detections; it is polled, so it is serialised straight from the models (no re-validation).
"""

from __future__ import annotations

from functools import cache
from importlib.resources import files

from fastapi import APIRouter
from fastapi.responses import HTMLResponse, Response

from edge_server.dashboard import BevVehicle, Dashboard
from edge_server.dependencies import EdgeState, MetricsDep, ReaderDep, StateDep

__all__ = ["router"]

router = APIRouter(tags=["dashboard"])

# Late fusion merges every vehicle's boxes: bound what one vehicle adds to the page.
MAX_BEV_BOXES = 256


@cache
def _page() -> str:
    return files("edge_server").joinpath("dashboard.html").read_text(encoding="utf-8")


def _bev(state: EdgeState) -> list[BevVehicle]:
    """Every stored vehicle's pose and latest detections (``model_construct``: the store's
    answers were validated when they were made)."""
    out = []
    for entry in state.store.all():
        latest = entry.latest_detections()
        result, revision = latest if latest is not None else (None, None)
        out.append(
            BevVehicle.model_construct(
                vehicle_id=entry.vehicle_id,
                kind=entry.frame.kind,
                seq=entry.frame.seq,
                pose=[float(v) for v in entry.frame.pose],
                detections_seq=None if result is None else result.seq,
                mode=None if result is None else result.mode,
                revision=revision,
                fused=[] if result is None else result.fused,
                world_boxes=[] if result is None else result.world_boxes[:MAX_BEV_BOXES],
                scores=[] if result is None else result.scores[:MAX_BEV_BOXES],
            )
        )
    return out


@router.get("/dashboard", response_class=HTMLResponse)
async def dashboard_page() -> HTMLResponse:
    """The dashboard page; it polls ``GET /v1/dashboard`` every 1.5 s."""
    return HTMLResponse(_page(), headers={"Cache-Control": "no-cache"})


@router.get(
    "/v1/dashboard",
    response_model=Dashboard,
    responses={503: {"description": "still loading, or stopping"}},
    dependencies=[ReaderDep],  # the vehicles' poses and detections
)
async def dashboard_data(state: StateDep, metrics: MetricsDep) -> Response:
    """The last minutes of frames served, in windows (latency p50/p95 per stage, fused versus
    alone), payload bytes per vehicle and kind, the at-a-glance figures, and each stored
    vehicle's pose with its latest fused detections in the world frame."""
    snapshot = metrics.recent.snapshot(
        vehicles=state.store.stats().vehicles, model=state.model.model_id, bev=_bev(state)
    )
    return Response(snapshot.model_dump_json(), media_type="application/json")
