"""Area fusion in the service (the default): the capture slot is the unit of work."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import numpy as np
import pytest

from edge_server.area import AreaSlots
from edge_server.inference import InferencePool
from edge_server.settings import EdgeSettings
from fcooper.area import Area, fuse_area
from fcooper.codec import WireFrame, decode
from fcooper.edge import FusionSettings

from .conftest import EdgeFactory, Fleet


def test_area_is_the_default(tiny_weights: Any) -> None:
    settings = EdgeSettings(weights=tiny_weights, allow_unsigned=True)
    assert settings.fusion == "area" and settings.area_origin == (0.0, 0.0)
    turned = EdgeSettings(weights=tiny_weights, allow_unsigned=True, area_origin="10,-5")
    assert turned.area_origin == (10.0, -5.0)


@pytest.mark.asyncio
async def test_one_pass_answers_the_whole_slot(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(fusion="area", slot_wait=2.0) as client:
        # Slot 0 makes both vehicles known; slot 1 is uploaded together.
        await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=5.0, seed=1))
        first, second = await asyncio.gather(
            client.post("/v1/frames", **fleet.upload("car0", 1, 1.0)),
            client.post("/v1/frames", **fleet.upload("car1", 1, 1.0, x=5.0, seed=1)),
        )
    a, b = first.json(), second.json()
    assert first.status_code == second.status_code == 200, a
    assert a["fused"] == ["car1"] and b["fused"] == ["car0"]
    # One pass of the slot: both answers carry its very stage times.
    assert a["times_ms"]["rpn"] == b["times_ms"]["rpn"] and "place" in a["times_ms"]
    seen = {vid for under in a["seen_by"] for vid in under}
    assert len(a["seen_by"]) == len(a["boxes"]) and seen <= {"car0", "car1"} and seen
    # The same boxes an in-process pass over the two frames gives, in each vehicle's frame.
    bodies = [fleet.body("car0", 1, 1.0), fleet.body("car1", 1, 1.0, x=5.0, seed=1)]
    frames = [decode(body, "zstd") for body in bodies]
    expected = fuse_area(fleet.loaded.detector, frames, Area(), model=fleet.loaded.model_id)
    for answer in (a, b):
        boxes = expected.answers[answer["vehicle_id"]].detections.boxes.double().numpy()
        np.testing.assert_allclose(np.array(answer["boxes"]).reshape(-1, 7), boxes, atol=2e-4)


@pytest.mark.asyncio
async def test_a_late_upload_brings_the_earlier_vehicle_its_features(
    edge: EdgeFactory, fleet: Fleet
) -> None:
    async with edge(fusion="area") as client:  # no slot wait: car0 is answered alone
        alone = (await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))).json()
        assert alone["fused"] == []
        late = await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=4.0, seed=1))
        assert late.json()["fused"] == ["car0"]
        latest = (await client.get("/v1/vehicles/car0/detections")).json()
    assert latest["revision"] == 1 and latest["fused"] == ["car1"] and latest["seq"] == 0


@pytest.mark.asyncio
async def test_kinds_and_far_vehicles_in_one_slot(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(fusion="area") as client:
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, kind="spatial"))
        await client.post("/v1/frames", **fleet.upload("car2", 0, 0.0, x=500.0, seed=2))
        answer = await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        spatial = (await client.get("/v1/vehicles/car1/detections")).json()
    assert answer.status_code == 200 and answer.json()["fused"] == [], answer.json()
    assert answer.json()["mode"] == "vff" and spatial["mode"] == "sff"


@pytest.mark.asyncio
async def test_groups_far_apart_are_passes_of_their_own(edge: EdgeFactory, fleet: Fleet) -> None:
    async with edge(fusion="area", slot_wait=2.0) as client:
        for vid, x in (("car0", 0.0), ("car1", 5.0), ("car2", 500.0), ("car3", 505.0)):
            await client.post("/v1/frames", **fleet.upload(vid, 0, 0.0, x=x, seed=int(x) % 7))
        answers = await asyncio.gather(
            *(
                client.post("/v1/frames", **fleet.upload(vid, 1, 1.0, x=x, seed=int(x) % 7))
                for vid, x in (("car0", 0.0), ("car1", 5.0), ("car2", 500.0), ("car3", 505.0))
            )
        )
    a, b, c, d = (r.json() for r in answers)
    assert a["fused"] == ["car1"] and c["fused"] == ["car3"]
    assert a["times_ms"]["rpn"] == b["times_ms"]["rpn"]  # one pass per group
    assert c["times_ms"]["rpn"] == d["times_ms"]["rpn"]
    assert a["times_ms"]["rpn"] != c["times_ms"]["rpn"]  # ... and two passes in the slot


@pytest.mark.asyncio
async def test_uploads_that_come_while_a_pass_waits_join_it(fleet: Fleet) -> None:
    """A job takes its frames when a worker starts it: uploads of the slot that come while
    the worker is busy share the waiting pass (one pass, not one each); a vehicle 500 m away
    gets a pass of its own."""
    pool = InferencePool(workers=1, queue_size=8)
    stored: list[WireFrame] = []
    slots = AreaSlots(
        fleet.loaded.detector,
        Area(),
        FusionSettings(),
        fleet.loaded.model_id,
        pool.run,
        lambda: list(stored),
        lambda result, frames: None,
    )
    release = threading.Event()
    busy = asyncio.ensure_future(pool.run(release.wait))  # the worker runs something else
    car0, car1, far = (
        decode(fleet.body(vid, 0, 0.0, x=x, seed=k), "zstd")
        for k, (vid, x) in enumerate((("car0", 0.0), ("car1", 5.0), ("car2", 500.0)))
    )
    stored.append(car0)
    first = asyncio.ensure_future(slots.answer(car0))
    await asyncio.sleep(0.05)  # car0's pass is submitted and waits for the worker
    stored += [car1, far]
    later = [asyncio.ensure_future(slots.answer(f)) for f in (car1, far)]
    await asyncio.sleep(0.05)
    assert slots.backlog == 2  # car0 and car1 share one waiting pass; car2 has its own
    assert slots.behind(0.0) == 0 and slots.behind(1.0) == 1  # slot 0 pending, seen from 1
    release.set()
    try:
        (a, pass_a, _), (b, pass_b, _), (_, pass_far, _) = await asyncio.gather(first, *later)
    finally:
        await busy
        pool.shutdown()
    assert pass_a is pass_b and pass_far is not pass_a
    assert a.fused == ("car1",) and b.fused == ("car0",)
