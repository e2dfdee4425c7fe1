"""The area pass in a process of its own: the same answers, and a process that dies is a 503
and a new process, never a 500."""

from __future__ import annotations

import asyncio
import os
import signal

import numpy as np
import pytest

from edge_server.app import create_app
from edge_server.settings import EdgeSettings
from fcooper.area import Area, fuse_area
from fcooper.codec import decode

from .conftest import Fleet, running

pytestmark = pytest.mark.asyncio


async def test_a_pass_in_its_own_process_answers_as_one_in_the_service(
    settings: EdgeSettings, fleet: Fleet
) -> None:
    update = {"fusion": "area", "inference_process": True, "slot_wait": 2.0}
    app = create_app(settings.model_copy(update=update))
    async with running(app) as client:
        process = app.state.edge.pipeline.process
        assert process is not None and len(process.pids) == 1 and process.pids[0] != os.getpid()
        # Slot 0 makes both vehicles known; slot 1 is uploaded together: one pass of both.
        await client.post("/v1/frames", **fleet.upload("car0", 0, 0.0))
        await client.post("/v1/frames", **fleet.upload("car1", 0, 0.0, x=5.0, seed=1))
        first, second = await asyncio.gather(
            client.post("/v1/frames", **fleet.upload("car0", 1, 1.0)),
            client.post("/v1/frames", **fleet.upload("car1", 1, 1.0, x=5.0, seed=1)),
        )
        assert first.status_code == second.status_code == 200, first.json()
        # the process dies (killed, out of memory): that pass is a 503, the next one answers
        os.kill(process.pids[0], signal.SIGKILL)
        lost = await client.post("/v1/frames", **fleet.upload("car2", 2, 2.0, x=500.0))
        again = await client.post("/v1/frames", **fleet.upload("car2", 3, 3.0, x=500.0))
        assert len(process.pids) == 1
    assert lost.status_code == 503 and "restarted" in lost.json()["detail"]
    assert float(lost.headers["Retry-After"]) > 0
    assert again.status_code == 200, again.json()
    bodies = [fleet.body("car0", 1, 1.0), fleet.body("car1", 1, 1.0, x=5.0, seed=1)]
    frames = [decode(body, "zstd") for body in bodies]
    expected = fuse_area(fleet.loaded.detector, frames, Area(), model=fleet.loaded.model_id)
    for answer in (first.json(), second.json()):
        boxes = expected.answers[answer["vehicle_id"]].detections.boxes.double().numpy()
        np.testing.assert_allclose(np.array(answer["boxes"]).reshape(-1, 7), boxes, atol=2e-4)
