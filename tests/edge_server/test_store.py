"""The per-vehicle store: latest frame per vehicle, TTL eviction, the two bounds."""

from __future__ import annotations

import asyncio

import pytest

from edge_server.errors import StoreFullError
from edge_server.schemas import FrameResult
from edge_server.store import MemoryStore, payload_bytes

from .conftest import EdgeFactory, Fleet


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _result(vid: str, seq: int) -> FrameResult:
    return FrameResult(
        vehicle_id=vid,
        seq=seq,
        t=0.0,
        mode="vff",
        boxes=[],
        world_boxes=[],
        scores=[],
        fused=[],
        skipped=[],
        times_ms={},
    )


def test_latest_frame_per_vehicle_and_ttl(fleet: Fleet) -> None:
    clock, evicted = Clock(), []
    store = MemoryStore(
        ttl=2.0, max_vehicles=8, max_bytes=10**9, clock=clock, on_evict=evicted.append
    )
    store.put(fleet.frame("car0", 0, 0.0), 100)
    clock.now += 1.5
    store.put(fleet.frame("car1", 0, 1.0), 100)
    store.put(fleet.frame("car0", 1, 1.0), 120)  # replaces car0's frame, renews its TTL
    assert [e.frame.seq for e in store.all()] == [0, 1]
    clock.now += 1.0
    assert {e.vehicle_id for e in store.all()} == {"car0", "car1"}
    clock.now += 1.5  # car1 silent for 2.5 s, car0 for 2.5 s too
    assert store.all() == [] and evicted == ["car1", "car0"]
    assert store.stats().bytes == 0 and store.stats().vehicles == 0


def test_a_new_frame_keeps_the_previous_detections_until_it_is_answered(fleet: Fleet) -> None:
    store = MemoryStore(ttl=10.0, max_vehicles=4, max_bytes=10**9)
    store.put(fleet.frame("car0", 0, 0.0), 100)
    assert store.get("car0").latest_detections() is None  # type: ignore[union-attr]
    assert store.set_detections("car0", _result("car0", 0))
    assert store.set_detections("car0", _result("car0", 0))  # a re-fusion: revision 1
    store.put(fleet.frame("car0", 1, 1.0), 100)  # not answered yet
    entry = store.get("car0")
    assert entry is not None and entry.detections is None
    assert entry.latest_detections() == (_result("car0", 0), 1)
    assert not store.set_detections("car0", _result("car0", 0))  # an old answer: not kept
    assert store.set_detections("car0", _result("car0", 1))
    assert store.get("car0").latest_detections() == (_result("car0", 1), 0)  # type: ignore[union-attr]


def test_bounds_refuse_rather_than_evict_a_driving_vehicle(fleet: Fleet) -> None:
    frame = fleet.frame("car0", 0, 0.0)
    size = payload_bytes(frame.payload)
    store = MemoryStore(ttl=10.0, max_vehicles=2, max_bytes=2 * size)
    store.put(frame, 10)
    store.put(fleet.frame("car1", 0, 0.0), 10)
    with pytest.raises(StoreFullError, match="2 vehicles") as info:
        store.put(fleet.frame("car2", 0, 0.0), 10)
    assert info.value.retry_after == 10.0
    store.put(fleet.frame("car0", 1, 1.0), 10)  # a stored vehicle may always replace its frame
    bigger = MemoryStore(ttl=10.0, max_vehicles=4, max_bytes=size + 1)
    bigger.put(frame, 10)
    with pytest.raises(StoreFullError, match="bytes"):
        bigger.put(fleet.frame("car1", 0, 0.0), 10)
    assert store.stats().bytes == 2 * size


def test_detections_only_for_the_frame_they_were_computed_for(fleet: Fleet) -> None:
    store = MemoryStore(ttl=10.0, max_vehicles=4, max_bytes=10**9)
    store.put(fleet.frame("car0", 3, 0.0), 10)
    assert store.set_detections("car0", _result("car0", 3))
    assert store.set_detections("car0", _result("car0", 3))
    entry = store.get("car0")
    assert entry is not None and entry.revision == 1
    store.put(fleet.frame("car0", 4, 1.0), 10)
    assert not store.set_detections("car0", _result("car0", 3))  # a re-fusion come too late
    assert not store.set_detections("car9", _result("car9", 0))


@pytest.mark.asyncio
async def test_silent_vehicles_leave_the_api_and_the_metrics(
    edge: EdgeFactory, fleet: Fleet
) -> None:
    # A TTL well above one request's time on a loaded 2-core box, so the listing right after
    # the upload is never raced by the sweeper; then wait for the sweeper, without a request.
    # The vehicle's metric series outlive the store (--metrics-ttl) and then go too.
    async with edge(ttl=1.5, metrics_ttl=3.0) as client:
        await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        listed = (await client.get("/v1/vehicles")).json()
        before = (await client.get("/metrics")).text
        for _ in range(100):
            await asyncio.sleep(0.1)
            after = (await client.get("/metrics")).text
            if "fcooper_active_vehicles 0.0" in after:
                break
        gone = await client.get("/v1/vehicles")
        detections = await client.get("/v1/vehicles/car0/detections")
        for _ in range(100):
            await asyncio.sleep(0.1)
            later = (await client.get("/metrics")).text
            if 'vehicle="car0"' not in later:
                break
    assert [v["vehicle_id"] for v in listed] == ["car0"]
    assert "fcooper_active_vehicles 1.0" in before and 'vehicle="car0"' in before
    assert "fcooper_active_vehicles 0.0" in after and 'vehicle="car0"' in after  # kept a while
    assert 'vehicle="car0"' not in later
    assert gone.json() == [] and detections.status_code == 404
