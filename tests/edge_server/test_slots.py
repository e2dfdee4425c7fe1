"""Who a receiver's slot waits for, and the asyncio wait itself."""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace

import pytest

from edge_server.slots import SlotBoard, fusable, missing_neighbours
from fcooper.codec import WireFrame
from fcooper.edge import FusionSettings

from .conftest import Fleet


def test_expected_neighbours(fleet: Fleet) -> None:
    det, model = fleet.loaded.detector, fleet.loaded.model_id
    me = fleet.frame("car0", 1, 1.0)
    others = [
        fleet.frame("car1", 0, 0.0),  # last slot's frame: this slot's has not come yet
        fleet.frame("car2", 1, 1.02),  # here, within the skew
        fleet.frame("car3", 2, 2.0),  # already past this slot
        replace(fleet.frame("far", 0, 0.0), pose=(500.0, 0, 0, 0, 0, 0)),
        fleet.frame("sff", 0, 0.0, kind="spatial"),
    ]
    settings = FusionSettings(max_skew=0.05)
    assert missing_neighbours(det, me, others, settings, model) == ["car1"]
    assert fusable(det, me, others, settings, model) == {"car2"}


def test_only_neighbours_that_would_be_fused_are_waited_for(fleet: Fleet) -> None:
    det, model = fleet.loaded.detector, fleet.loaded.model_id
    me = fleet.frame("car0", 1, 1.0)

    def at(vid: str, x: float, t: float) -> WireFrame:
        return replace(fleet.frame(vid, 0, t), pose=(x, 0, 0, 0, 0, 0))

    others = [at("near-late", 5.0, 0.0), at("here", 10.0, 1.0), at("far-late", 40.0, 0.0)]
    two = FusionSettings(max_skew=0.05, max_neighbours=2)
    assert missing_neighbours(det, me, others, two, model) == ["near-late"]  # far-late: 3rd
    assert missing_neighbours(det, me, others, FusionSettings(max_skew=0.05), model) == [
        "near-late",
        "far-late",
    ]
    one = FusionSettings(max_skew=0.05, max_neighbours=1)
    assert missing_neighbours(det, me, others, one, model) == ["near-late"]  # nearer than "here"


@pytest.mark.asyncio
async def test_the_board_wakes_waiters_and_keeps_the_deadline() -> None:
    board = SlotBoard()
    state = {"here": False}
    waiter = asyncio.ensure_future(board.wait(lambda: state["here"], 5.0))
    await asyncio.sleep(0.05)
    state["here"] = True
    await board.arrived()
    assert await asyncio.wait_for(waiter, 1.0)
    start = time.perf_counter()
    assert not await board.wait(lambda: False, 0.1)
    assert 0.09 <= time.perf_counter() - start < 0.5
    assert await board.wait(lambda: True, 0.0)
