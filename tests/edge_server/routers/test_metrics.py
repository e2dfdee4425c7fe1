"""GET /metrics parses as Prometheus text and moves when frames arrive."""

from __future__ import annotations

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from edge_server import __version__
from edge_server import metrics as metrics_module
from edge_server.metrics import EdgeMetrics

from ..conftest import EdgeFactory, Fleet

pytestmark = pytest.mark.asyncio


async def _samples(
    client: httpx.AsyncClient,
) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    text = (await client.get("/metrics")).text
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


async def test_metrics_move_with_frames(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as client:
        before = await _samples(client)
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=3.0, seed=1))
        body = fleet.body("car0", 0, 0.0)
        await client.post("/v1/frames", content=body, headers=fleet.headers("car0", 0, 0.0, body))
        await client.post("/v1/frames", content=body, headers=fleet.headers("car0", 0, 0.0, body))
        after = await _samples(client)
    assert all(name.startswith(("fcooper_", "process_", "python_")) for name, _ in after)
    assert after["process_resident_memory_bytes", ()] > 0
    build = [labels for name, labels in after if name == "fcooper_build_info"]
    assert build and dict(build[0])["version"] == __version__
    assert after["fcooper_vehicle_frames_total", (("kind", "voxel"), ("vehicle", "car0"))] == 1
    assert ("fcooper_frames_total", (("mode", "vff"),)) not in before
    assert after["fcooper_frames_total", (("mode", "vff"),)] == 2
    assert after["fcooper_neighbours_fused_total", ()] == 1  # car0 took car1 in
    assert after["fcooper_stage_seconds_count", (("stage", "rpn"),)] == 2
    assert after["fcooper_wire_bytes_total", (("kind", "voxel"), ("vehicle", "car0"))] == len(body)
    inflated = after["fcooper_decompressed_bytes_total", (("kind", "voxel"), ("vehicle", "car0"))]
    assert inflated > len(body)
    assert after["fcooper_frame_elements_count", (("kind", "voxel"),)] == 2
    assert (
        after["fcooper_rejections_total", (("field", "X-FCooper-Seq"), ("reason", "replay"))] == 1
    )
    assert after["fcooper_active_vehicles", ()] == 2 and after["fcooper_store_bytes", ()] > 0
    assert after["fcooper_store_max_vehicles", ()] == 256
    buckets = [dict(k)["le"] for n, k in after if n == "fcooper_stage_seconds_bucket"]
    assert {"0.3", "0.4", "0.6", "0.75"} <= set(buckets)  # where an area pass's total sits
    assert after["fcooper_queue_depth", ()] == 0 and after["fcooper_in_flight_requests", ()] == 0


async def test_two_apps_keep_their_own_metrics(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as one, edge() as two:
        await one.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        assert ("fcooper_frames_total", (("mode", "vff"),)) in await _samples(one)
        assert ("fcooper_frames_total", (("mode", "vff"),)) not in await _samples(two)


async def test_vehicle_series_outlive_the_store_but_not_the_metrics_ttl(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    now = [1000.0]
    monkeypatch.setattr(metrics_module.time, "monotonic", lambda: now[0])
    m = EdgeMetrics(series_ttl=60.0, max_series=3)

    def vehicles() -> set[str]:
        return {
            s.labels["vehicle"]
            for family in m.registry.collect()
            if family.name == "fcooper_vehicle_frames"
            for s in family.samples
        }

    m.count_frame("voxel", "a", 100, 300)
    now[0] += 30.0  # a pause between drives: longer than the store's TTL, shorter than 60 s
    m.count_frame("voxel", "b", 100, None)
    assert vehicles() == {"a", "b"}
    now[0] += 40.0  # a silent for 70 s, b for 40 s
    m.count_frame("spatial", "c", 100, None)
    assert vehicles() == {"b", "c"}
    for vid in ("d", "e"):  # past max_series: the longest silent goes first
        m.count_frame("voxel", vid, 100, None)
    assert vehicles() == {"c", "d", "e"}
