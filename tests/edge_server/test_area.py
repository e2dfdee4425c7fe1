"""Area fusion in the service (the default): the capture slot is the unit of work."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import numpy as np
import pytest

from edge_server.app import create_app
from edge_server.area import AreaSlots
from edge_server.inference import InferencePool
from edge_server.settings import EdgeSettings
from fcooper.area import Area, fuse_area
from fcooper.codec import WireFrame, decode
from fcooper.edge import FusionSettings

from .conftest import EdgeFactory, Fleet, running


def test_area_is_the_default(tiny_weights: Any) -> None:
    settings = EdgeSettings(weights=tiny_weights, allow_unsigned=True)
    assert settings.fusion == "area" and settings.area_origin == (0.0, 0.0)
    assert settings.precision == "auto"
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


def _slots_on_a_busy_worker(
    fleet: Fleet,
) -> tuple[InferencePool, list[WireFrame], AreaSlots, threading.Event, list[WireFrame]]:
    """Area slots over a one-worker pool and a store (a list the test fills), the worker kept
    busy until ``release`` is set, and slot 0's frames of car0, car1 5 m on, car2 500 m away."""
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
    frames = [
        decode(fleet.body(vid, 0, 0.0, x=x, seed=k), "zstd")
        for k, (vid, x) in enumerate((("car0", 0.0), ("car1", 5.0), ("car2", 500.0)))
    ]
    return pool, stored, slots, threading.Event(), frames


@pytest.mark.asyncio
async def test_uploads_that_come_while_a_pass_waits_join_it(fleet: Fleet) -> None:
    """A job takes its frames when a worker starts it: uploads of the slot that come while
    the worker is busy share the waiting pass (one pass, not one each); a vehicle 500 m away
    gets a pass of its own."""
    pool, stored, slots, release, (car0, car1, far) = _slots_on_a_busy_worker(fleet)
    busy = asyncio.ensure_future(pool.run(release.wait))  # the worker runs something else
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


@pytest.mark.asyncio
async def test_a_frame_stored_joins_the_waiting_pass_before_its_own_wait_ends(
    fleet: Fleet,
) -> None:
    """``offer``: a frame joins its slot's pass waiting for the worker as soon as it is
    stored, not once its own slot wait is over (by then the pass has often started)."""
    pool, stored, slots, release, (car0, car1, far) = _slots_on_a_busy_worker(fleet)
    busy = asyncio.ensure_future(pool.run(release.wait))
    stored.append(car0)
    first = asyncio.ensure_future(slots.answer(car0))
    await asyncio.sleep(0.05)
    stored += [car1, far]
    for frame in (car1, far):
        slots.offer(frame)  # stored; car1 still in its slot wait
    release.set()
    try:
        _, taken, _ = await first
        # car1 comes out of its wait after the pass has run: the pass holds it already.
        b, pass_b, _ = await slots.answer(car1)
    finally:
        await busy
        pool.shutdown()
    assert pass_b is taken and b.fused == ("car0",) and "car2" not in taken.answers


@pytest.mark.asyncio
async def test_a_late_upload_on_a_busy_edge_gets_a_pass_over_its_own_window(
    fleet: Fleet,
) -> None:
    """Another pass pending: the late upload's pass covers its own range (plus the receptive
    radius), answers it, and leaves the vehicle answered before with its answer."""
    pool, stored, slots, release, (car0, car1, far) = _slots_on_a_busy_worker(fleet)
    stored.append(car0)
    first, pass_a, _ = await slots.answer(car0)  # the slot's pass, done
    busy = asyncio.ensure_future(pool.run(release.wait))
    stored += [car1, far]
    elsewhere = asyncio.ensure_future(slots.answer(far))  # its own pass, waiting: a backlog
    late = asyncio.ensure_future(slots.answer(car1))
    await asyncio.sleep(0.05)
    # car0's frame again (a request still in its slot wait, say): the focused pass holds it for
    # its features only, the answer is the first pass's
    again = asyncio.ensure_future(slots.answer(car0))
    release.set()
    try:
        (b, pass_b, _), _, (a, pass_again, _) = await asyncio.gather(late, elsewhere, again)
    finally:
        await busy
        pool.shutdown()
    assert first.fused == () and set(pass_a.answers) == {"car0"}
    assert set(pass_b.answers) == {"car1"} and b.fused == ("car0",)  # car0's features, its window
    assert pass_again is pass_a and a is first


async def _stored(state: Any, vid: str, seq: int) -> None:
    while (entry := state.store.get(vid)) is None or entry.frame.seq != seq:
        await asyncio.sleep(0.01)


@pytest.mark.asyncio
async def test_waiting_for_the_slots_pass_holds_no_place_in_flight(
    settings: EdgeSettings, fleet: Fleet
) -> None:
    """Once its frame is stored, a request waits for its slot's pass holding no place in
    flight: with a single place, three vehicles' uploads of one slot are all taken, each while
    the earlier ones wait, and one pass answers them."""
    ids = ("car0", "car1", "car2")
    app = create_app(
        EdgeSettings(
            **{**settings.model_dump(), "fusion": "area", "slot_wait": 5.0, "max_in_flight": 1}
        )
    )
    async with running(app) as client:
        for k, vid in enumerate(ids):  # slot 0 makes the vehicles known
            known = await client.post("/v1/frames", **fleet.upload(vid, 0, 0.0, x=5.0 * k, seed=k))
            assert known.status_code == 200, known.json()
        pending = []
        for k, vid in enumerate(ids):
            upload = fleet.upload(vid, 1, 1.0, x=5.0 * k, seed=k)
            pending.append(asyncio.ensure_future(client.post("/v1/frames", **upload)))
            await asyncio.wait_for(_stored(app.state.edge, vid, 1), 10.0)
        responses = await asyncio.gather(*pending)
        assert app.state.edge.pipeline.in_flight == 0
    answers = [r.json() for r in responses]
    assert [r.status_code for r in responses] == [200] * 3, answers
    assert [sorted(a["fused"]) for a in answers] == [[v for v in ids if v != a] for a in ids]
    assert len({a["times_ms"]["rpn"] for a in answers}) == 1  # one pass


@pytest.mark.asyncio
async def test_past_the_deadline_an_upload_already_in_is_waited_for(
    settings: EdgeSettings, fleet: Fleet, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An upload whose body is in but which the edge is still verifying when its neighbour's
    slot wait ends is waited for a while longer (at most another slot wait): it has come, only
    the edge's own work holds it, and a pass without it would be followed by one with it."""
    app = create_app(EdgeSettings(**{**settings.model_dump(), "fusion": "area", "slot_wait": 0.5}))
    async with running(app) as client:
        for k, vid in enumerate(("car0", "car1")):
            await client.post("/v1/frames", **fleet.upload(vid, 0, 0.0, x=5.0 * k, seed=k))
        pipeline = app.state.edge.pipeline
        verify = pipeline.verify

        async def busy_edge(upload: Any) -> None:  # car1's checks wait for a busy decode pool
            if upload.claim.vehicle_id == "car1":
                await asyncio.sleep(upload.claim.t - 0.2 if upload.claim.t > 2 else 0.8)
            await verify(upload)

        monkeypatch.setattr(pipeline, "verify", busy_edge)
        for seq, t in ((1, 1.0), (2, 3.0)):  # car1 in 0.8 s after the deadline, then in 2.8
            slow = asyncio.ensure_future(
                client.post("/v1/frames", **fleet.upload("car1", seq, t, x=5.0, seed=1))
            )
            await asyncio.sleep(0.05)  # car1's body is in
            started = asyncio.get_running_loop().time()
            first = (await client.post("/v1/frames", **fleet.upload("car0", seq, t))).json()
            waited = asyncio.get_running_loop().time() - started
            await slow
            if seq == 1:  # came 0.3 s after the deadline: fused
                assert first["fused"] == ["car1"] and 0.7 < waited < 1.0, (first, waited)
            else:  # still not through after twice the slot wait: not waited for longer
                assert first["fused"] == [] and 0.95 < waited < 1.5, (first, waited)
