"""Area fusion in the service: the capture slot, not the upload, is the unit of work.

A capture slot is the uploads captured within ``max_skew`` of its first one. Each upload still
waits for the neighbours expected in its slot (:mod:`edge_server.slots`); then:

1. if the slot has a fusion job that took this upload in (queued or running), the request
   waits for it; otherwise it submits one: :func:`fcooper.area.fuse_area` over every stored
   frame of the slot *as they are now*, on the inference pool. The first request to wake once
   its slot is complete submits it, and the others of the slot find themselves inside it;
2. the job's area result answers every request it took in (``queue``: the seconds from the
   submission to a worker taking it, the slot's stage times);
3. on completion every vehicle of the slot gets its answer stored as its latest detections
   (``GET /v1/vehicles/{id}/detections``); for a vehicle already answered by an earlier job
   of the slot (an upload that came late) that is a new ``revision``.

A late upload thus costs one more area pass of its slot and brings every earlier vehicle the
late neighbour. Slots are forgotten :data:`_KEEP_S` seconds of capture time after a newer
one starts, so memory is bounded by the slots of the last few seconds.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from fcooper.area import Area, AreaAnswer, AreaResult, fuse_area
from fcooper.codec import WireFrame
from fcooper.edge import FusionSettings
from fcooper.model import Detector

__all__ = ["AreaSlots", "SlotJob"]

_KEEP_S = 5.0  # capture seconds a slot is kept after a newer one began


@dataclass(eq=False)  # a job is itself, whatever it holds: kept in sets by identity
class SlotJob:
    """One area pass of a slot: the frames it took in (id -> seq) and its outcome."""

    included: dict[str, int]
    task: asyncio.Future[tuple[AreaResult, float]]


@dataclass
class _Slot:
    anchor: float  # capture time of the slot's first upload
    latest: SlotJob | None = None
    jobs: int = 0
    pending: set[SlotJob] = field(default_factory=set)


class AreaSlots:
    """The slots of the last few seconds and their fusion jobs; used from the event loop.

    run:    submits a job to the inference pool (``InferencePool.run``).
    frames: the stored frames now (the store's latest per vehicle).
    stored: called with each job's result and the frames it took in when it is done, before
            any request sees it.
    """

    def __init__(
        self,
        detector: Detector,
        area: Area,
        settings: FusionSettings,
        model: str,
        run: Callable[[Callable[[], AreaResult]], Coroutine[Any, Any, tuple[AreaResult, float]]],
        frames: Callable[[], list[WireFrame]],
        stored: Callable[[AreaResult, list[WireFrame]], None],
    ) -> None:
        self.detector = detector
        self.area = area
        self.settings = settings
        self.model = model
        self._run = run
        self._frames = frames
        self._stored = stored
        self._slots: list[_Slot] = []

    @property
    def backlog(self) -> int:
        """Jobs submitted and not yet done (what the pool's backlog check counts)."""
        return sum(len(s.pending) for s in self._slots)

    def _slot(self, t: float) -> _Slot:
        for slot in self._slots:
            if abs(slot.anchor - t) <= self.settings.max_skew:
                return slot
        slot = _Slot(t)
        self._slots.append(slot)
        newest = max(s.anchor for s in self._slots)
        self._slots = [s for s in self._slots if s.anchor >= newest - _KEEP_S or s.pending]
        return slot

    async def answer(self, frame: WireFrame) -> tuple[AreaAnswer, AreaResult, float]:
        """``frame``'s answer from an area pass of its slot that took it in, the pass, and the
        seconds the pass waited for a worker."""
        slot = self._slot(frame.t)
        job = slot.latest
        if job is None or job.included.get(frame.vehicle_id) != frame.seq:
            job = self._submit(slot)
        result, queued = await asyncio.shield(job.task)
        return result.answers[frame.vehicle_id], result, queued

    def _submit(self, slot: _Slot) -> SlotJob:
        skew = self.settings.max_skew
        members = [f for f in self._frames() if abs(f.t - slot.anchor) <= skew]
        work = partial(fuse_area, self.detector, members, self.area, self.settings)
        task = asyncio.ensure_future(self._run(partial(work, model=self.model)))
        job = SlotJob({f.vehicle_id: f.seq for f in members}, task)
        slot.latest, slot.jobs = job, slot.jobs + 1
        slot.pending.add(job)

        def finished(done: asyncio.Future[tuple[AreaResult, float]]) -> None:
            slot.pending.discard(job)
            if not done.cancelled() and done.exception() is None:
                self._stored(done.result()[0], members)

        task.add_done_callback(finished)
        return job
