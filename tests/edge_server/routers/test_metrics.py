"""GET /metrics parses as Prometheus text and moves when frames arrive."""

from __future__ import annotations

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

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
    assert all(name.startswith("fcooper_") for name, _ in after)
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
    assert after["fcooper_queue_depth", ()] == 0 and after["fcooper_in_flight_requests", ()] == 0


async def test_two_apps_keep_their_own_metrics(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as one, edge() as two:
        await one.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        assert ("fcooper_frames_total", (("mode", "vff"),)) in await _samples(one)
        assert ("fcooper_frames_total", (("mode", "vff"),)) not in await _samples(two)
