"""GET /v1/vehicles and GET /v1/vehicles/{id}/detections."""

from __future__ import annotations

import asyncio
import time

import pytest

from fcooper.signing import read_headers

from ..conftest import EdgeFactory, Fleet

pytestmark = pytest.mark.asyncio


async def test_the_store_and_the_latest_detections(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge() as client:
        assert (await client.get("/v1/vehicles")).json() == []
        upload = fleet.upload("car0", 4, 2.0, x=1.5)
        posted = await client.post("/v1/frames", **upload)
        listed = (await client.get("/v1/vehicles")).json()
        latest = (await client.get("/v1/vehicles/car0/detections")).json()
        unknown = await client.get("/v1/vehicles/car9/detections")
        malformed = await client.get("/v1/vehicles/car%20nine/detections")
    (car0,) = listed
    assert car0["vehicle_id"] == "car0" and car0["kind"] == "voxel" and car0["seq"] == 4
    assert car0["pose"][0] == 1.5 and car0["pose_sigma"] is None and car0["revision"] == 0
    assert car0["body_bytes"] == len(upload["content"]) and car0["stored_bytes"] > 0
    assert latest == posted.json() | {"revision": 0}
    assert unknown.status_code == 404 and unknown.json()["error"] == "not_found"
    assert malformed.status_code == 422 and malformed.json()["error"] == "validation"


async def test_positions_are_for_readers_only(edge: EdgeFactory) -> None:
    """Where the vehicles are is not for anyone in radio range: a client outside ``read_from``
    (the test client is 127.0.0.1) needs the read token."""
    async with edge(read_from="10.0.0.0/8", read_token="s3cret") as client:
        paths = ("/v1/vehicles", "/v1/vehicles/car0/detections", "/v1/dashboard")
        refused = [await client.get(p) for p in paths]
        wrong = await client.get("/v1/vehicles", headers={"Authorization": "Bearer guess"})
        allowed = await client.get("/v1/vehicles", headers={"Authorization": "Bearer s3cret"})
        health, info = await client.get("/healthz"), await client.get("/v1/info")
    assert [r.status_code for r in refused] == [401] * 3
    assert {r.json()["error"] for r in refused} == {"read_access"}
    assert wrong.status_code == 401 and allowed.status_code == 200
    assert health.status_code == info.status_code == 200  # not positions: open
    async with edge() as client:  # the default: loopback reads without a token
        assert (await client.get("/v1/vehicles")).status_code == 200


async def test_a_vehicle_reads_its_own_detections_with_its_signature(
    edge: EdgeFactory, fleet: Fleet
) -> None:
    """Off the read networks, a vehicle signs its read: its own detections only."""
    path = "/v1/vehicles/car0/detections"
    now = time.time()
    async with edge(read_from="10.0.0.0/8", clock_window=30.0) as client:
        await client.post("/v1/frames", **fleet.upload("car0", 4, now))
        mine = await client.get(
            path, headers=read_headers(fleet.private["car0"], "car0", now, path)
        )
        other = await client.get(
            path, headers=read_headers(fleet.private["car1"], "car1", now, path)
        )
        forged = read_headers(fleet.private["car1"], "car0", now, path)  # car1's key, car0's id
        posing = await client.get(path, headers=forged)
        elsewhere = await client.get(
            "/v1/vehicles", headers=read_headers(fleet.private["car0"], "car0", now, path)
        )
        stale = await client.get(
            path, headers=read_headers(fleet.private["car0"], "car0", now - 3600, path)
        )
    assert mine.status_code == 200 and mine.json()["seq"] == 4
    assert other.status_code == posing.status_code == 403 and other.json()["error"] == "forged"
    assert elsewhere.status_code == 401  # a vehicle's signature is not a reader's token
    assert stale.status_code == 409 and stale.json()["error"] == "stale"


async def test_a_long_poll_answers_with_the_next_revision(edge: EdgeFactory, fleet: Fleet) -> None:
    """``?seq&revision&wait``: at once when newer detections are there, else when they come
    (here the next frame), else after ``wait`` with what there is."""
    path = "/v1/vehicles/car0/detections"
    async with edge() as client:
        await client.post("/v1/frames", **fleet.upload("car0", 4, 2.0))
        now = await client.get(path, params={"seq": 3, "wait": 5})
        start = time.perf_counter()
        same = await client.get(path, params={"seq": 4, "revision": 0, "wait": 0.3})
        waited = time.perf_counter() - start

        async def later() -> None:
            await asyncio.sleep(0.3)
            await client.post("/v1/frames", **fleet.upload("car0", 5, 3.0))

        poll = client.get(path, params={"seq": 4, "revision": 0, "wait": 20})
        start = time.perf_counter()
        woken, _ = await asyncio.gather(poll, later())
        took = time.perf_counter() - start
        too_long = await client.get(path, params={"wait": 31})
    assert now.json()["seq"] == 4 and same.json()["seq"] == 4 and waited >= 0.3
    assert woken.json()["seq"] == 5 and took < 10  # woken by the frame, not the deadline
    assert too_long.status_code == 422
