"""Capture slots end to end in process: a receiver waits for its slot's neighbours (up to the
deadline), and a neighbour arriving after the answer updates the receiver's detections, a
bounded number of times."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx
import pytest

from .conftest import EdgeFactory, Fleet

pytestmark = pytest.mark.asyncio


async def _later(delay: float, call: Any) -> httpx.Response:
    await asyncio.sleep(delay)
    response: httpx.Response = await call
    return response


async def _settled(client: httpx.AsyncClient, vid: str, revision: int) -> dict[str, Any]:
    """The vehicle's detections once they reach ``revision`` (re-fusion runs in the
    background), or as they are after 5 s."""
    for _ in range(100):
        latest: dict[str, Any] = (await client.get(f"/v1/vehicles/{vid}/detections")).json()
        if latest.get("revision", -1) >= revision:
            break
        await asyncio.sleep(0.05)
    return latest


async def test_a_receiver_uploading_first_gets_its_slots_neighbour(
    edge: EdgeFactory, fleet: Fleet
) -> None:
    async with edge(slot_wait=3.0) as client:
        # Slot 0 makes both vehicles known (car0 waits for nobody: car1 is not stored yet).
        await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=5.0, seed=1))
        start = time.perf_counter()
        first, second = await asyncio.gather(
            client.post("/v1/frames", **fleet.upload("car0", 1, 1.0)),
            _later(0.5, client.post("/v1/frames", **fleet.upload("car1", 1, 1.0, x=5.0, seed=1))),
        )
        elapsed = time.perf_counter() - start
    assert first.json()["fused"] == ["car1"], first.json()
    assert second.json()["fused"] == ["car0"]
    waited = first.json()["times_ms"]["slot_wait"] / 1e3
    assert 0.1 <= waited < 1.5 and elapsed < 2.5  # woken by car1's arrival, not the deadline


async def test_the_deadline_ends_the_wait(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(slot_wait=0.3) as client:
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=5.0))
        answer = (await client.post("/v1/frames", **fleet.upload("car0", 1, 1.0))).json()
    assert answer["fused"] == [] and answer["skipped"][0]["reason"] == "skew"
    assert 300 <= answer["times_ms"]["slot_wait"] < 1000


async def test_no_wait_for_vehicles_it_would_not_fuse(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(slot_wait=2.0) as client:
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=500.0))  # out of range
        await client.post("/v1/frames", **fleet.upload("car2", 0, 0.0, kind="spatial"))
        await client.post("/v1/frames", **fleet.upload("car3", 0, 5.0))  # already past slot 1
        answer = (await client.post("/v1/frames", **fleet.upload("car0", 1, 1.0))).json()
    assert answer["times_ms"]["slot_wait"] < 100
    assert {s["reason"] for s in answer["skipped"]} == {"range", "kind", "skew"}


async def test_a_late_neighbour_updates_the_earlier_answer(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as client:  # no slot wait: car0 is answered alone
        alone = (await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))).json()
        assert alone["fused"] == []
        assert (await client.get("/v1/vehicles/car0/detections")).json()["revision"] == 0
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=4.0, seed=1))
        latest = await _settled(client, "car0", 1)
        metrics = (await client.get("/metrics")).text
    assert latest["revision"] == 1 and latest["fused"] == ["car1"] and latest["seq"] == 0
    assert latest["boxes"] != alone["boxes"]
    assert 'fcooper_refusions_total{outcome="updated"} 1.0' in metrics


async def test_re_fusion_is_bounded(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(max_refusions=1) as client:
        await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        for i, vid in enumerate(("car1", "car2", "car3")):
            await client.post("/v1/frames", **fleet.upload(vid, 0, 0.0, x=3.0 + i, seed=i + 1))
        await _settled(client, "car0", 1)
        await asyncio.sleep(0.3)  # time for a second one, which must not come
        latest = (await client.get("/v1/vehicles/car0/detections")).json()
    assert latest["revision"] == 1 and latest["fused"]  # one re-fusion, whatever it had then


async def test_no_re_fusion_without_a_limit(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(max_refusions=0) as client:
        await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=4.0, seed=1))
        await asyncio.sleep(0.3)
        latest = (await client.get("/v1/vehicles/car0/detections")).json()
    assert latest["revision"] == 0 and latest["fused"] == []
