"""Area fusion in the service: the capture slot, not the upload, is the unit of work.

A capture slot is the uploads captured within ``max_skew`` of its first one. Each upload still
waits for the neighbours expected in its slot (:mod:`edge_server.slots`); then:

1. if the slot has a fusion job that took this upload in (queued or running), the request
   waits for it; if it has one that has not started yet and holds a vehicle linked to this
   one, the upload joins it, as soon as it is stored (:meth:`AreaSlots.offer`, before its own
   slot wait is over) or when it asks (a job takes its frames when a worker starts it:
   uploads that come while the pass before runs share the next one, so a slot costs at most
   one pass running and one waiting per group, however the uploads spread over the second);
   otherwise it submits one: :func:`fcooper.area.fuse_area` over the stored frames of the
   slot *as they are now* that are linked to it (reported positions within :func:`link_m` of
   each other, transitively: vehicles that far apart share no feature), on the inference
   pool. The first request of a group to wake once its slot is complete submits it, and the
   others find themselves inside it; groups far apart (other streets of the RSU's area) are
   separate jobs, answered each as soon as its own pass is done;
2. the job's area result answers every request it took in (``queue``: the seconds from the
   submission to a worker taking it, the slot's stage times);
3. on completion every vehicle of the slot gets its answer stored as its latest detections
   (``GET /v1/vehicles/{id}/detections``); for a vehicle already answered by an earlier job
   of the slot (an upload that came late) that is a new ``revision``.

A late upload thus costs one more area pass of its slot and brings every earlier vehicle the
late neighbour; on a busy edge (another pass pending when it is submitted) that pass is
focused instead (``fuse_area(focus=...)``): it covers only the detection ranges of the uploads
no earlier pass of the slot took (plus the receptive radius), answers them and the vehicles
whose range lies inside, and leaves the others their answer (at 100 corridor cars a quarter
of a full pass). Slots are forgotten :data:`_KEEP_S` seconds of capture time after a newer
one starts, so memory is bounded by the slots of the last few seconds.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fcooper.area import Area, AreaAnswer, AreaResult, fuse_area, receptive_radius
from fcooper.codec import WireFrame
from fcooper.edge import FusionSettings
from fcooper.model import Detector

__all__ = ["AreaSlots", "SlotJob"]

_KEEP_S = 5.0  # capture seconds a slot is kept after a newer one began


def link_m(detector: Detector) -> float:
    """Metres between two vehicles' reported positions beyond which their data cannot meet in
    one crop: both detection ranges (half the grid's BEV diagonal each) and the receptive
    radius between them (:func:`fcooper.area.receptive_radius`)."""
    grid = detector.config.grid
    half = math.hypot(*(max(abs(grid.range_min[a]), abs(grid.range_max[a])) for a in range(2)))
    return 2 * half + receptive_radius(detector) * grid.voxel_size[0]


def _linked(frame: WireFrame, frames: list[WireFrame], reach: float) -> list[WireFrame]:
    """``frames`` connected to ``frame`` by steps of at most ``reach`` metres (reported
    positions, ground plane): its group on the road, in their order."""
    if all(f is not frame for f in frames):
        frames = [frame, *frames]
    xy = np.array([f.pose[:2] for f in frames])
    group = {next(i for i, f in enumerate(frames) if f is frame)}
    frontier = list(group)
    while frontier:
        steps = np.linalg.norm(xy[None, :, :] - xy[frontier][:, None, :], axis=2)  # (F, N)
        found = set(np.flatnonzero((steps <= reach).any(axis=0)).tolist()) - group
        group |= found
        frontier = list(found)
    return [frames[i] for i in sorted(group)]


@dataclass(eq=False)  # a job is itself, whatever it holds: kept in sets by identity
class SlotJob:
    """One area pass of a slot: the frames it holds and its outcome. Until a worker starts it
    (:meth:`take`), frames may join it (:meth:`join`, from the event loop); the lock orders the
    two threads."""

    frames: list[WireFrame]
    focus: set[str] | None = None  # a focused pass (fuse_area(focus=...)): whom it is for
    task: asyncio.Future[tuple[AreaResult, float]] = field(init=False)
    started: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)

    def join(self, frame: WireFrame) -> bool:
        """Add ``frame`` (in place of its vehicle's older one) if the pass has not started."""
        with self.lock:
            if self.started:
                return False
            self.frames = [f for f in self.frames if f.vehicle_id != frame.vehicle_id]
            self.frames.append(frame)
            if self.focus is not None:
                self.focus.add(frame.vehicle_id)
            return True

    def holds(self, frame: WireFrame) -> bool:
        """Whether the pass took (or will take) this very frame of its vehicle and answers it
        (a focused pass holds its neighbours' frames too, for their features only)."""
        if self.focus is not None and frame.vehicle_id not in self.focus:
            return False
        return any(f.vehicle_id == frame.vehicle_id and f.seq == frame.seq for f in self.frames)

    def take(self) -> tuple[list[WireFrame], set[str] | None]:
        """The frames the pass runs on and its focus (from the worker, as it starts): none
        join after."""
        with self.lock:
            self.started = True
            return list(self.frames), None if self.focus is None else set(self.focus)


@dataclass
class _Slot:
    anchor: float  # capture time of the slot's first upload
    jobs: list[SlotJob] = field(default_factory=list)  # in submission order
    pending: set[SlotJob] = field(default_factory=set)


class AreaSlots:
    """The slots of the last few seconds and their fusion jobs; used from the event loop.

    run:    submits a job to the inference pool (``InferencePool.run``).
    frames: the stored frames now (the store's latest per vehicle).
    stored: called with each job's result and the frames it took in when it is done, before
            any request sees it.
    compute: runs a pass on a worker, ``(frames, focus) -> AreaResult``
             (:class:`~edge_server.area_process.AreaProcess`); None: :func:`fuse_area` in the
             worker's thread.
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
        compute: Callable[[list[WireFrame], set[str] | None], AreaResult] | None = None,
    ) -> None:
        self.detector = detector
        self.area = area
        self.settings = settings
        self.model = model
        self._run = run
        self._frames = frames
        self._stored = stored
        self._compute = compute or self._fuse
        self._slots: list[_Slot] = []
        self.link_m = link_m(detector)

    @property
    def backlog(self) -> int:
        """Jobs submitted and not yet done."""
        return sum(len(s.pending) for s in self._slots)

    def expected(self, frame: WireFrame, others: list[WireFrame]) -> list[str]:
        """The vehicles whose uploads ``frame``'s slot pass should wait for: the stored ones
        linked to it (:func:`_linked`), whatever slot their stored frame is of."""
        return [f.vehicle_id for f in _linked(frame, others, self.link_m) if f is not frame]

    def behind(self, t: float) -> int:
        """Slots captured before ``t``'s slot whose passes are still pending."""
        skew = self.settings.max_skew
        return sum(1 for s in self._slots if s.pending and s.anchor < t - skew)

    def offer(self, frame: WireFrame) -> None:
        """A frame just stored joins a pass of its slot that waits for a worker and holds a
        vehicle linked to it, if there is one: otherwise it would join only once its own slot
        wait is over, and on a busy edge the pass has often started by then (one more pass of
        the slot for it, then)."""
        slot = self._find(frame.t)
        if slot is not None:
            self._join(slot, frame)

    def _fuse(self, frames: list[WireFrame], focus: set[str] | None) -> AreaResult:
        return fuse_area(
            self.detector, frames, self.area, self.settings, model=self.model, focus=focus
        )

    def _find(self, t: float) -> _Slot | None:
        return next((s for s in self._slots if abs(s.anchor - t) <= self.settings.max_skew), None)

    def _slot(self, t: float) -> _Slot:
        if (found := self._find(t)) is not None:
            return found
        slot = _Slot(t)
        self._slots.append(slot)
        newest = max(s.anchor for s in self._slots)
        self._slots = [s for s in self._slots if s.anchor >= newest - _KEEP_S or s.pending]
        return slot

    async def answer(self, frame: WireFrame) -> tuple[AreaAnswer, AreaResult, float]:
        """``frame``'s answer from an area pass of its slot that took it in, the pass, and the
        seconds the pass waited for a worker."""
        slot = self._slot(frame.t)
        mine = (j for j in reversed(slot.jobs) if j.holds(frame))
        job = next(mine, None) or self._join(slot, frame) or self._submit(slot, frame)
        result, queued = await asyncio.shield(job.task)
        return result.answers[frame.vehicle_id], result, queued

    def _join(self, slot: _Slot, frame: WireFrame) -> SlotJob | None:
        """A job of the slot not yet started with a vehicle linked to ``frame``, joined."""
        xy = np.array(frame.pose[:2])
        for job in slot.pending:
            near = any(np.linalg.norm(np.array(f.pose[:2]) - xy) <= self.link_m for f in job.frames)
            if near and job.join(frame):
                return job
        return None

    def _submit(self, slot: _Slot, frame: WireFrame) -> SlotJob:
        skew = self.settings.max_skew
        stored = [f for f in self._frames() if abs(f.t - slot.anchor) <= skew]
        members = _linked(frame, stored, self.link_m)
        focus = None
        if slot.jobs and self.backlog:
            # A late upload on a busy edge (another pass pending): its pass covers the window
            # of the uploads no earlier pass of the slot took, not the whole area again.
            focus = {f.vehicle_id for f in members if not any(j.holds(f) for j in slot.jobs)}
        job = SlotJob(members, focus)
        taken: list[WireFrame] = []

        def work() -> AreaResult:
            frames, focus = job.take()
            taken[:] = frames
            return self._compute(frames, focus)

        job.task = asyncio.ensure_future(self._run(work))
        slot.jobs.append(job)
        slot.pending.add(job)

        def finished(done: asyncio.Future[tuple[AreaResult, float]]) -> None:
            slot.pending.discard(job)
            if not done.cancelled() and done.exception() is None:
                result = done.result()[0]
                self._stored(result, [f for f in taken if f.vehicle_id in result.answers])

        job.task.add_done_callback(finished)
        return job
