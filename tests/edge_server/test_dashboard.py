"""The dashboard: :class:`edge_server.dashboard.FrameLog` (windows, percentiles, bounds) on a
fake clock, and ``GET /v1/dashboard`` / ``GET /dashboard`` on an in-process edge."""

from __future__ import annotations

import re

import httpx
import pytest

from edge_server.app import create_app
from edge_server.dashboard import Dashboard, FrameLog
from edge_server.schemas import FrameResult, SkippedNeighbour
from edge_server.settings import EdgeSettings

from .conftest import EdgeFactory, Fleet


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _result(
    vid: str = "car0",
    total: float = 10.0,
    fused: tuple[str, ...] = (),
    boxes: int = 2,
    skipped: tuple[str, ...] = (),
) -> FrameResult:
    return FrameResult(
        vehicle_id=vid,
        seq=0,
        t=0.0,
        mode="vff",
        boxes=[[0.0] * 7] * boxes,
        world_boxes=[[0.0] * 7] * boxes,
        scores=[0.9] * boxes,
        fused=list(fused),
        skipped=[SkippedNeighbour(vehicle_id="far", reason=r, detail="") for r in skipped],
        times_ms={"decode": total / 10, "total": total},
    )


def _snapshot(log: FrameLog) -> Dashboard:
    return log.snapshot(vehicles=0, model="m")


def test_windows_give_percentiles_and_fused_versus_alone() -> None:
    clock = Clock()
    log = FrameLog(window_s=5.0, horizon_s=60.0, clock=clock)
    for total in (1.0, 2.0, 3.0, 4.0, 5.0):
        log.record(_result(total=total), 1000, "voxel")
    clock.now += 5.0  # the next window
    log.record(_result("car1", 40.0, fused=("car0",), boxes=5, skipped=("range",)), 3000, "voxel")
    snap = _snapshot(log)
    first, second = snap.windows
    assert (first.start_s, second.start_s) == (0.0, 5.0) and snap.now_s == 5.0
    assert first.frames == 5 and first.alone_frames == 5 and first.fused_frames == 0
    assert first.p50_ms == {"decode": 0.3, "total": 3.0}
    assert first.p95_ms["total"] == pytest.approx(4.8)  # numpy's linear interpolation
    assert second.fused_frames == 1 and second.p50_ms["total"] == 40.0
    assert snap.stages == ["decode", "total"]
    f = snap.fusion
    assert (f.frames, f.fused_frames, f.alone_frames) == (6, 1, 5)
    assert (f.boxes_fused, f.boxes_alone, f.neighbours_fused) == (5, 10, 1)
    assert f.skipped == {"range": 1} and f.modes == {"vff": 6}
    rows = {(p.vehicle_id, p.kind): (p.frames, p.bytes, p.bytes_per_frame) for p in snap.payload}
    assert rows == {("car0", "voxel"): (5, 5000, 1000.0), ("car1", "voxel"): (1, 3000, 3000.0)}
    glance = snap.summary
    assert glance.frames_total == 6 and glance.total_p50_ms == 3.5
    assert glance.frames_per_s == pytest.approx(6 / 5)  # the edge is 5 s old
    assert glance.bytes_per_frame == pytest.approx(8000 / 6, abs=0.1)


def test_history_leaves_the_horizon_and_the_totals() -> None:
    clock = Clock()
    log = FrameLog(window_s=5.0, horizon_s=20.0, glance_s=10.0, clock=clock)
    log.record(_result(skipped=("skew",)), 500, "spatial")
    clock.now += 12.0
    assert _snapshot(log).fusion.frames == 1 and _snapshot(log).summary.frames_per_s == 0
    clock.now += 20.0
    snap = _snapshot(log)
    assert snap.windows == [] and snap.payload == [] and snap.stages == []
    assert snap.fusion.frames == 0 and snap.fusion.skipped == {} and snap.fusion.modes == {}
    assert snap.summary.frames_total == 1 and snap.summary.total_p50_ms is None
    assert snap.summary.bytes_per_frame is None


def test_memory_stays_bounded_however_many_frames_and_vehicles() -> None:
    clock = Clock()
    log = FrameLog(window_s=5.0, horizon_s=30.0, samples=8, max_keys=4, recent=16, clock=clock)
    for i in range(3000):  # 300 s at 10 frames/s, a new vehicle id every frame
        clock.now += 0.1
        log.record(_result(f"v{i}", total=float(i % 7)), 100, "voxel")
    assert len(log._closed) <= 6 and len(log._recent) == 16
    assert log._open is not None and len(log._open.samples) == 8
    assert all(w.samples == [] for w in log._closed)  # closed windows keep their summary only
    assert all(len(w.counts.payload) <= 5 for w in [*log._closed, log._open])
    snap = _snapshot(log)
    assert len(snap.windows) <= 7 and sum(w.frames for w in snap.windows) == snap.fusion.frames
    assert snap.fusion.frames <= 350 and snap.summary.frames_total == 3000
    assert sum(p.frames for p in snap.payload) == snap.fusion.frames
    assert any(p.vehicle_id == "(other)" for p in snap.payload)
    assert snap.summary.frames_per_s == pytest.approx(10, rel=0.1)  # over what the ring holds


def test_a_frame_log_needs_a_window_inside_its_horizon() -> None:
    with pytest.raises(ValueError, match="window_s"):
        FrameLog(window_s=10.0, horizon_s=5.0)


@pytest.mark.asyncio
async def test_the_json_moves_when_frames_arrive(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(comm_range=20.0) as client:
        empty = (await client.get("/v1/dashboard")).json()
        car1 = fleet.upload("car1", 0, 0.0, x=3.0, seed=1)
        assert (await client.post("/v1/frames", **car1)).status_code == 200
        await client.post("/v1/frames", **fleet.upload("car2", 0, 0.0, x=50.0, seed=2))
        car0 = fleet.upload("car0", 0, 0.0)
        answer = (await client.post("/v1/frames", **car0)).json()
        full = await client.get("/v1/dashboard")
    assert empty["summary"]["frames_total"] == 0 and empty["windows"] == [] and empty["bev"] == []
    assert full.headers["content-type"] == "application/json"
    snap = Dashboard.model_validate(full.json())
    assert answer["fused"] == ["car1"] and [s["reason"] for s in answer["skipped"]] == ["range"]
    assert snap.summary.vehicles == 3 and snap.summary.frames_total == 3
    assert snap.summary.frames_per_s > 0 and (snap.summary.total_p50_ms or 0) > 0
    assert snap.fusion.fused_frames >= 1 and snap.fusion.alone_frames >= 1
    assert snap.fusion.neighbours_fused >= 1 and snap.fusion.skipped.get("range", 0) >= 1
    assert snap.fusion.boxes_fused >= len(answer["boxes"]) > 0
    assert {"decode", "fuse", "rpn", "total"} <= set(snap.stages)
    assert snap.stages.index("decode") < snap.stages.index("rpn") < snap.stages.index("total")
    (window,) = snap.windows
    assert window.frames == 3 and window.p50_ms["total"] > 0
    rows = {p.vehicle_id: p for p in snap.payload}
    assert rows["car0"].kind == "voxel" and rows["car0"].bytes == len(car0["content"])
    assert rows["car1"].bytes_per_frame == len(car1["content"])
    bev = {v.vehicle_id: v for v in snap.bev}
    assert set(bev) == {"car0", "car1", "car2"} and bev["car1"].pose[0] == 3.0
    assert bev["car0"].world_boxes == answer["world_boxes"] and bev["car0"].world_boxes
    assert bev["car0"].fused == ["car1"] and bev["car0"].mode == "vff"
    assert bev["car0"].detections_seq == 0 and bev["car0"].revision == 0


@pytest.mark.asyncio
async def test_the_page_is_self_contained_and_polls_the_json(edge: EdgeFactory) -> None:
    async with edge() as client:
        page = await client.get("/dashboard")
        schema = (await client.get("/openapi.json")).json()
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    html = page.text
    assert "v1/dashboard" in html and "<svg" in html
    # Nothing from elsewhere: no external script, style sheet, font, image or import.
    assert not re.search(r"<(script|img|link|iframe)[^>]*\b(src|href)=\"(?!data:)", html)
    assert "@import" not in html and "url(" not in html and "https://" not in html
    assert set(re.findall(r"http://[^\"' ]+", html)) <= {"http://www.w3.org/2000/svg"}
    ref = schema["paths"]["/v1/dashboard"]["get"]["responses"]["200"]["content"]
    assert ref["application/json"]["schema"]["$ref"].endswith("/Dashboard")
    assert {"summary", "windows", "payload", "fusion", "bev"} <= set(
        schema["components"]["schemas"]["Dashboard"]["properties"]
    )
    assert "/dashboard" in schema["paths"]


@pytest.mark.asyncio
async def test_the_page_loads_before_the_model_and_the_json_waits(settings: EdgeSettings) -> None:
    app = create_app(settings)  # no lifespan run: the model is not loaded
    transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
    async with httpx.AsyncClient(transport=transport, base_url="http://edge") as client:
        page = await client.get("/dashboard")
        data = await client.get("/v1/dashboard")
    assert page.status_code == 200 and data.status_code == 503
