"""One upload, from verified bytes to the fused boxes, and the re-fusions it triggers.

The steps of :meth:`FramePipeline.handle`, each timed where it costs (``receive``, before
them, is the body coming in over the network: on a radio link, most of the uplink):

1. before the request may take a place (:meth:`FramePipeline.verify`, from the router once
   the body is in): the signature over the body and its encoding (off the event loop:
   SHA-256 of the body), the clock window and the replay order (:mod:`edge_server.auth`);
   then a place in flight and a rate token (:meth:`FramePipeline.admit`,
   :mod:`edge_server.ratelimit`), and the seq is recorded (taken back if the frame is not);
2. ``decode`` in the decode pool, with the limits derived from the detector
   (:mod:`edge_server.model`); the frame must agree with its headers and be of an accepted
   kind, and :func:`fcooper.edge.check_model` refuses another model, grid or channel count
   (409) before it is stored, and :mod:`edge_server.plausibility` refuses claims no honest
   vehicle could make (400 ``implausible``: a pose out of reach, features out of the model's
   range, impossible late boxes); with a shared Redis (:mod:`edge_server.shared`), ``share``:
   the replay order and rate limit of every edge, and the frame published to them (one round
   trip; 409, 429 or 503 ``shared_state`` and nothing recorded otherwise);
3. the store keeps it as its vehicle's latest; earlier vehicles of the same slot that missed
   it are queued for a re-fusion;
4. ``slot_wait``: the request waits (asyncio) for the neighbours expected in its slot
   (:mod:`edge_server.slots`) or the deadline;
5. ``queue`` + fusion, in the inference pool (:mod:`edge_server.inference`): with
   ``fusion = "area"`` (the default) one :func:`fcooper.area.fuse_area` pass over the slot's
   stored frames answers every upload it took in (:mod:`edge_server.area`); with
   ``"receiver"`` :func:`fcooper.edge.fuse_and_detect` of this upload with the store's latest
   frames. ``total`` is the request's edge time.

Re-fusion (a neighbour of the slot came after the receiver was answered): per receiver, the
receiver is queued once (a dict keyed by vehicle, so at most ``max_vehicles`` wait), runs on
the pool's spare thread when no upload waits for a worker, and at most ``max_refusions`` times
per frame; in area mode the late upload's own pass of the slot brings every earlier vehicle
the newcomer. Either way its stored detections (``GET /v1/vehicles/{id}/detections``) then
carry the neighbour, with ``revision`` counting up.

Shared (:meth:`FramePipeline.receive`): what other edges take is decoded into the store as a
mirrored entry, wakes the slot waits, and is fused as a neighbour; it is never answered for
nor re-fused here, and its detections are the ones its own edge published. Every answer given
here is published in turn. In area fusion the edges run one pass per slot and group between
them (:mod:`edge_server.passes`): an upload whose pass another edge holds is answered from it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from functools import partial
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import torch
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from edge_server.area import AreaSlots
from edge_server.area_process import AreaProcess
from edge_server.auth import Authenticator, Claim
from edge_server.body import inflated_size
from edge_server.errors import HeaderError, SaturatedError
from edge_server.inference import InferencePool
from edge_server.metrics import EdgeMetrics
from edge_server.model import EdgeModel
from edge_server.passes import SharedPasses
from edge_server.plausibility import Plausibility
from edge_server.ratelimit import RateLimiter
from edge_server.schemas import FrameResult, Mode, SkippedNeighbour
from edge_server.settings import EdgeSettings
from edge_server.shared import Published, SharedState
from edge_server.slots import SlotBoard, fusable, missing_neighbours
from edge_server.store import StoredFrame, VehicleStore
from fcooper.area import Area, AreaAnswer, AreaResult
from fcooper.codec import (
    WireFrame,
    decode,
)
from fcooper.edge import EdgeResult, FusionSettings, check_model, fuse_and_detect
from fcooper.errors import FCooperError, InputError
from fcooper.signing import HEADERS

__all__ = ["FramePipeline", "Upload", "fusion_settings"]

log = logging.getLogger(__name__)

_DECIMALS = 4


@dataclass
class Upload:
    """One request as the router read it, nothing verified yet but the key's enrolment: the
    claim from its headers, the sender's key (None when unsigned), the body as received (let
    go once its frame is stored in area fusion: ``size`` keeps its length), its compression,
    when the request began and when its body was in (``time.perf_counter``: between the two
    the body came over the network, radio included)."""

    claim: Claim
    key: Ed25519PublicKey | None
    body: bytes
    compression: str
    started: float
    received: float
    size: int = field(init=False)

    def __post_init__(self) -> None:
        self.size = len(self.body)


def fusion_settings(settings: EdgeSettings) -> FusionSettings:
    return FusionSettings(
        settings.tol,
        settings.comm_range,
        settings.max_skew,
        settings.pose_gate,
        settings.max_neighbours,
    )


def _rounded(values: npt.NDArray[np.floating] | torch.Tensor) -> list[Any]:
    """Numbers for JSON at 0.1 mm / 1e-4 rad: float32 digits beyond that are noise, and a
    hundred boxes' answer stays a few kB."""
    array = values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else values
    rounded: list[Any] = np.round(array.astype(np.float64), _DECIMALS).tolist()
    return rounded


def _result(frame: WireFrame, result: EdgeResult, seconds: dict[str, float]) -> FrameResult:
    det = result.detections
    seen_by = [list(s) for s in result.seen_by] if isinstance(result, AreaAnswer) else None
    return FrameResult(
        vehicle_id=frame.vehicle_id,
        seq=frame.seq,
        t=frame.t,
        mode=cast(Mode, result.mode),  # fcooper.edge.MODES' values
        boxes=_rounded(det.boxes),
        world_boxes=_rounded(result.world_boxes),
        scores=_rounded(det.scores),
        fused=list(result.fused),
        skipped=[SkippedNeighbour(**vars(s)) for s in result.skipped],
        times_ms={stage: round(s * 1e3, 3) for stage, s in seconds.items()},
        seen_by=seen_by,
    )


# Area fusion: refuse a frame while the passes of this many earlier slots are still pending.
_BEHIND = 2


class FramePipeline:
    """The steps of the module docstring over one store, pool and set of checks."""

    def __init__(
        self,
        settings: EdgeSettings,
        model: EdgeModel,
        store: VehicleStore,
        auth: Authenticator,
        rate: RateLimiter,
        pool: InferencePool,
        metrics: EdgeMetrics,
        shared: SharedState | None = None,
    ) -> None:
        self.settings = settings
        self.shared = shared
        self.model = model
        self.store = store
        self.auth = auth
        self.rate = rate
        self.pool = pool
        self.metrics = metrics
        self.fusion = fusion_settings(settings)
        self.plausible = Plausibility.of_manifest(
            model.loaded.manifest,
            model.loaded.detector.config.max_detections,
            settings.area_origin,
            settings.coverage,
        )
        self.board = SlotBoard()
        self._decoder = ThreadPoolExecutor(settings.decode_workers, "fcooper-decode")
        self.in_flight = 0
        # Vehicle id -> capture time of its upload whose body is in and not yet stored or refused.
        self._inside: dict[str, float] = {}
        self._updates: dict[str, asyncio.Event] = {}  # readers waiting for new detections
        self._publishing: set[asyncio.Task[None]] = set()  # answers on their way to Redis
        self._mirroring: dict[str, asyncio.Task[None]] = {}  # per vehicle, its latest message
        self.area: AreaSlots | None = None
        self.process: AreaProcess | None = None
        if settings.fusion == "area":
            area = Area(settings.area_origin, float(np.radians(settings.area_yaw)))
            compute = None
            if settings.inference_process:
                self.process = AreaProcess(
                    model.weights,
                    model.loaded.detector.rpn.precision,
                    settings.threads,
                    settings.inference_workers,
                )
                process = self.process

                def compute(frames: list[WireFrame], focus: set[str] | None) -> AreaResult:
                    return process.run(frames, area, self.fusion, model.model_id, focus)

            self.area = AreaSlots(
                model.loaded.detector,
                area,
                self.fusion,
                model.model_id,
                pool.run,
                lambda: [e.frame for e in store.all()],
                self._stored_area,
                compute,
            )
        self.passes: SharedPasses | None = None
        if self.area is not None and shared is not None:
            self.passes = SharedPasses(shared, self.area, self.fusion.max_skew, self._others)

    async def drain(self) -> None:
        """Let the answers on their way to the other edges go out (before Redis is closed)."""
        await asyncio.gather(*self._publishing, return_exceptions=True)

    def close(self) -> None:
        self._decoder.shutdown(wait=True, cancel_futures=True)
        self.pool.shutdown()
        if self.process is not None:
            self.process.close()

    def precheck(self, claim: Claim) -> None:
        """Before the body is read: 503 when the edge could not take a verified frame now, so
        that a vehicle's frame is refused before it is sent in full and may be sent again.
        Only verified frames count here (:meth:`admit`), so connections that never prove who
        they are cannot make the edge refuse anyone. Per receiver: places in flight, the
        queue, and the fusions already admitted against ``max_queue_wait``. Per area a frame
        joins its slot's pass (or waits for the one running), costing no fusion of its own:
        it is refused when passes of :data:`_BEHIND` earlier slots are still pending, the
        edge falling behind the captures."""
        if self.in_flight >= self.settings.max_in_flight:
            raise SaturatedError(f"{self.in_flight} requests in flight", 1.0)
        self.pool.check()
        if self.area is None:
            self.pool.check_backlog(self.in_flight)
            return
        behind = self.area.behind(claim.t)
        if behind >= _BEHIND:
            wait = behind * (self.pool.job_seconds or 1.0)
            raise SaturatedError(f"passes of {behind} earlier slots still pending", wait)

    async def verify(self, upload: Upload) -> None:
        """The signature over the body and its encoding (403), off the event loop (SHA-256 of
        the body), then the clock window and the replay order (409): nothing is recorded."""
        await asyncio.get_running_loop().run_in_executor(
            self._decoder,
            self.auth.verify_signature,
            upload.key,
            upload.claim,
            upload.body,
            upload.compression,
        )
        self.auth.check(upload.claim)

    @asynccontextmanager
    async def inside(self, claim: Claim) -> AsyncIterator[None]:
        """While an upload whose body is in is verified, decoded and stored (then answered):
        past ``slot_wait``, its slot's requests wait for it a while longer
        (:meth:`_wait_for_slot`), since it has reached the edge and only the edge's own work
        holds it. Refused, it wakes them at once."""
        self._inside[claim.vehicle_id] = claim.t
        try:
            yield
        except BaseException:
            self._left(claim)
            with contextlib.suppress(asyncio.CancelledError):
                await self.board.arrived()
            raise
        self._left(claim)

    def _left(self, claim: Claim) -> None:
        if self._inside.get(claim.vehicle_id) == claim.t:  # not its next upload's
            del self._inside[claim.vehicle_id]

    @asynccontextmanager
    async def admit(self, claim: Claim) -> AsyncIterator[Callable[[], None]]:
        """For a verified frame: hold one of ``max_in_flight`` places, refusing at once when
        none is free, the inference queue is full, the requests already in flight are more
        fusions than ``max_queue_wait`` seconds of work (:meth:`precheck`), or the vehicle
        has no rate token. Yields what gives the place up before the end (:meth:`handle`)."""
        self.precheck(claim)
        self.rate.check(claim.vehicle_id)
        self.in_flight += 1
        held = True

        def release() -> None:
            nonlocal held
            if held:
                held = False
                self.in_flight -= 1

        try:
            yield release
        finally:
            release()

    async def handle(
        self, upload: Upload, release: Callable[[], None] | None = None
    ) -> FrameResult:
        """Steps 1-5 of the module docstring for a frame :meth:`verify` passed; raises the
        errors that :mod:`edge_server.errors` maps to statuses. In area fusion, once the frame
        is stored the request lets its body go and gives its place in flight up (``release``,
        from :meth:`admit`): waiting for its slot's pass, shared with the slot's other
        uploads, it holds neither memory nor compute of its own, and a slot of more vehicles
        than ``max_in_flight`` is taken whole."""
        claim = upload.claim
        self.auth.check(claim)  # again: another copy may have been taken while this one waited
        # A token only for a frame that is neither forged nor replayed: nobody else can spend
        # a vehicle's tokens. The seq is used up only if the frame is taken.
        self.rate.take(claim.vehicle_id)
        before = self.auth.commit(claim)
        try:
            frame, seconds = await self._take(upload)
        except BaseException:
            self.auth.rollback(claim, before)
            raise
        self._count_frame(frame, upload)
        if self.area is not None:
            self.area.offer(frame)
            if release is not None:
                upload.body = b""
                release()
        await self.board.arrived()
        if self.area is None:
            for entry in self.store.all():  # the earlier vehicles of this slot that missed it
                if entry.vehicle_id != frame.vehicle_id and self._missed(entry, [frame]):
                    self._queue_refusion(entry.vehicle_id)
        start = time.perf_counter()
        await self._wait_for_slot(frame)
        seconds["slot_wait"] = time.perf_counter() - start
        result: EdgeResult
        if self.passes is not None and (elsewhere := await self.passes.elsewhere(frame)):
            return self._answered_elsewhere(frame, upload, elsewhere, seconds)
        if self.area is not None:
            result, slot, seconds["queue"] = await self.area.answer(frame)
            # Answered in the slot's pass: its stages, shared by every upload in it; answered
            # per receiver (apart from everyone, or another kind): its own fusion's.
            seconds.update(result.times or slot.times)
        else:
            result, seconds["queue"] = await self.pool.run(self._fusion_job(frame))
            seconds.update(result.times)
        seconds["total"] = time.perf_counter() - upload.started
        answer = _result(frame, result, seconds)
        self._count_result(result, seconds)
        self.metrics.recent.record(answer, upload.size, frame.kind)
        if self.area is None and self._set_detections(frame.vehicle_id, answer):
            self._refresh(frame.vehicle_id)  # a neighbour came while this one was queued
        return answer

    def _answered_elsewhere(
        self, frame: WireFrame, upload: Upload, answer: FrameResult, seconds: dict[str, float]
    ) -> FrameResult:
        """The answer another edge's pass of the slot gave this upload (:mod:`edge_server.passes`),
        with this request's own stages before it."""
        seconds["total"] = time.perf_counter() - upload.started
        mine = {stage: round(s * 1e3, 3) for stage, s in seconds.items()}
        answer = answer.model_copy(update={"times_ms": {**answer.times_ms, **mine}})
        self.metrics.frames.labels(answer.mode).inc()
        self.metrics.observe_times(seconds)
        self.metrics.recent.record(answer, upload.size, frame.kind)
        self._set_detections(frame.vehicle_id, answer)
        return answer

    async def _take(self, upload: Upload) -> tuple[WireFrame, dict[str, float]]:
        """Decode (in the decode pool), check against the headers and the edge, store."""
        seconds = {"receive": upload.received - upload.started}
        start = time.perf_counter()
        frame = await asyncio.get_running_loop().run_in_executor(
            self._decoder, decode, upload.body, upload.compression, self.model.limits
        )
        seconds["decode"] = time.perf_counter() - start
        self._check(frame, upload.claim)
        if self.shared is not None:
            start = time.perf_counter()
            await self.shared.take(upload.claim, frame, upload.body, upload.compression)
            seconds["share"] = time.perf_counter() - start
        self.store.put(frame, upload.size)
        return frame, seconds

    def _check(self, frame: WireFrame, claim: Claim) -> None:
        """The decoded frame agrees with its headers, is of a kind this edge takes, and was
        made by this edge's model on its grid with its channels (else 409)."""
        for name, header, value in (
            (HEADERS.vehicle, claim.vehicle_id, frame.vehicle_id),
            (HEADERS.seq, claim.seq, frame.seq),
            (HEADERS.time, claim.t, frame.t),
        ):
            if header != value:
                raise HeaderError(name, f"says {header!r}, the frame {value!r}")
        if frame.kind not in self.settings.kinds:
            raise InputError(
                "kind", f"{frame.kind} frames are not accepted here ({list(self.settings.kinds)})"
            )
        check_model(self.model.loaded.detector, frame, self.model.model_id)
        previous = self.store.get(frame.vehicle_id)
        self.plausible.check(frame, None if previous is None else previous.frame)

    def _others(self, vehicle_id: str) -> list[WireFrame]:
        return [e.frame for e in self.store.all() if e.vehicle_id != vehicle_id]

    async def _wait_for_slot(self, frame: WireFrame) -> None:
        """Until every neighbour expected in ``frame``'s slot has a frame of this slot or
        later (or is gone), or ``slot_wait`` passes. Expected: per receiver, the neighbours
        fusion would take; per area, every stored vehicle linked to this one (the group its
        slot's pass covers), so that the group's uploads share one pass. Who is expected is
        decided once; each arrival then costs a dict look-up per missing neighbour, not a
        selection over all."""
        if self.settings.slot_wait <= 0:
            return
        detector, model = self.model.loaded.detector, self.model.model_id
        others = self._others(frame.vehicle_id)
        if self.area is not None:  # the slot's pass is the group's: wait for the whole group
            missing = self.area.expected(frame, others)
        else:
            missing = missing_neighbours(detector, frame, others, self.fusion, model)
        horizon = frame.t - self.fusion.max_skew

        def arrived() -> bool:
            entries = (self.store.get(vid) for vid in missing)
            return all(e is None or e.frame.t >= horizon for e in entries)

        if not missing or await self.board.wait(arrived, self.settings.slot_wait):
            return

        # Past the deadline, the uploads of the slot already in (:meth:`inside`) are still
        # waited for, for at most another ``slot_wait``: a pass started without them would be
        # followed by another one with them, and on a busy edge (the pass of the slot before
        # holding the cores while they are decoded) that second pass makes the next slot late
        # in turn.
        def settled() -> bool:  # arrived, or not in the edge now
            return all(
                self._inside.get(vid, -math.inf) < horizon
                or ((e := self.store.get(vid)) is None or e.frame.t >= horizon)
                for vid in missing
            )

        await self.board.wait(settled, self.settings.slot_wait)

    def _fusion_job(self, frame: WireFrame) -> partial[EdgeResult]:
        """The fusion of ``frame`` with the store's latest frames as they are now."""
        return partial(
            fuse_and_detect,
            self.model.loaded.detector,
            frame,
            self._others(frame.vehicle_id),
            self.fusion,
            model=self.model.model_id,
        )

    def _stored_area(self, result: AreaResult, frames: list[WireFrame]) -> None:
        """A slot's pass is done: every vehicle in it gets its answer as latest detections
        (the store keeps it only while the vehicle's stored frame is the one answered)."""
        for frame in frames:
            mine = result.answers[frame.vehicle_id]
            answer = _result(frame, mine, mine.times or result.times)
            if not self._set_detections(frame.vehicle_id, answer) and self.passes is not None:
                entry = self.store.get(frame.vehicle_id)  # another edge's upload: its answer
                if entry is not None and entry.origin is not None and entry.frame is frame:
                    self._publish(frame, answer)
        if self.passes is not None:
            self._background(self.passes.publish(frames))

    def _set_detections(
        self, vehicle_id: str, answer: FrameResult, origin: str | None = None
    ) -> bool:
        """The store's latest detections of the vehicle, and its waiting readers woken; only
        the answers of the edge that took its frame (``origin``: another edge's, published).
        This edge's own answers are published to the others."""
        entry = self.store.get(vehicle_id)
        if entry is None or entry.origin != origin:
            return False
        updated = self.store.set_detections(vehicle_id, answer)
        if updated and (waiting := self._updates.pop(vehicle_id, None)) is not None:
            waiting.set()
        if updated and origin is None:
            self._publish(entry.frame, answer)
        return updated

    def _publish(self, frame: WireFrame, answer: FrameResult) -> None:
        """The answer to ``frame`` for the other edges (in the background)."""
        if self.shared is not None:
            self._background(self.shared.answered(frame, answer.model_dump_json().encode()))

    def _background(self, work: Coroutine[Any, Any, None]) -> None:
        task = asyncio.create_task(work)
        self._publishing.add(task)
        task.add_done_callback(self._publishing.discard)

    async def receive(self, published: Published) -> None:
        """What another edge sharing the Redis took (a frame: decoded and stored as mirrored,
        the slot waits woken), answered (the detections of a mirrored frame) or passed (a pass
        message). In order per vehicle, vehicles side by side: one frame's decode does not
        hold up the next vehicle's, so a slot's mirrored frames arrive within its slot wait."""
        if published.kind == "pass":
            if self.passes is not None:
                self.passes.passed(published)
            return
        vid = published.vehicle_id
        task = asyncio.create_task(self._mirror(published, self._mirroring.get(vid)))
        self._mirroring[vid] = task

        def done(finished: asyncio.Task[None]) -> None:
            if self._mirroring.get(vid) is finished:
                del self._mirroring[vid]

        task.add_done_callback(done)

    async def _mirror(self, published: Published, before: asyncio.Task[None] | None) -> None:
        if before is not None:  # the vehicle's earlier message first
            await asyncio.wait([before])
        vid, entry = published.vehicle_id, self.store.get(published.vehicle_id)
        if published.kind == "answer":
            if entry is not None and entry.frame.seq == published.seq:
                try:
                    answer = FrameResult.model_validate_json(published.body)
                except ValueError as exc:
                    log.warning("answer to %s from %s unreadable: %s", vid, published.origin, exc)
                    return
                if entry.origin is None:  # this edge's upload, answered by another's pass
                    if self.passes is not None:
                        self.passes.answer(published, answer)
                else:
                    self._set_detections(vid, answer, origin=published.origin)
            return
        if entry is not None and entry.frame.seq >= published.seq:
            return  # this edge has as new a frame already
        try:
            frame = await asyncio.get_running_loop().run_in_executor(
                self._decoder, decode, published.body, published.compression, self.model.limits
            )
            if (frame.vehicle_id, frame.seq) != (vid, published.seq):
                raise InputError("frame", f"is {frame.vehicle_id} {frame.seq}, not as published")
            self.store.put(frame, len(published.body), origin=published.origin)
        except FCooperError as exc:  # a bad frame in Redis, this store full: not fused here
            log.warning(
                "frame %s %d from %s not mirrored: %s", vid, published.seq, published.origin, exc
            )
            return
        self.auth.replay.advance(vid, frame.seq, frame.t)
        await self.board.arrived()

    async def updated(self, vehicle_id: str, timeout: float) -> None:
        """Return when the vehicle's detections change, or after ``timeout`` seconds (a long
        poll: ``GET /v1/vehicles/{id}/detections?wait=``). Event loop only."""
        event = self._updates.setdefault(vehicle_id, asyncio.Event())
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(event.wait(), timeout)

    # -- re-fusion -------------------------------------------------------------------------

    def _missed(self, entry: StoredFrame, candidates: list[WireFrame]) -> bool:
        """Whether fusion would now take in one of ``candidates`` that the entry's answered
        detections lack, and the entry may still be re-fused. No detections yet: its own
        request is still in flight and will see the candidates itself."""
        if (
            entry.origin is not None  # another edge's: it re-fuses its own
            or entry.detections is None
            or entry.revision >= self.settings.max_refusions
        ):
            return False
        # On the event loop for every stored vehicle at each upload: the capture time first,
        # which rules out all but the upload's own slot before any geometry is looked at.
        t, skew = entry.frame.t, self.fusion.max_skew
        candidates = [c for c in candidates if abs(c.t - t) <= skew]
        if not candidates:
            return False
        detector, model = self.model.loaded.detector, self.model.model_id
        now = fusable(detector, entry.frame, candidates, self.fusion, model)
        return bool(now - set(entry.detections.fused))

    def _refresh(self, vehicle_id: str) -> None:
        """Queue a re-fusion of the vehicle if a stored neighbour is missing from its latest
        detections."""
        entry = self.store.get(vehicle_id)
        if entry is not None and self._missed(entry, self._others(vehicle_id)):
            self._queue_refusion(vehicle_id)

    def _queue_refusion(self, vehicle_id: str) -> None:
        self.pool.background(
            vehicle_id,
            partial(self._start_refusion, vehicle_id),
            partial(self._refused, vehicle_id),
        )

    def _start_refusion(self, vehicle_id: str) -> Callable[[], tuple[WireFrame, EdgeResult]] | None:
        """The re-fusion job, if it is still needed now that a worker is free."""
        entry = self.store.get(vehicle_id)
        if entry is None or not self._missed(entry, self._others(vehicle_id)):
            return None
        frame, job = entry.frame, self._fusion_job(entry.frame)
        return lambda: (frame, job())

    def _refused(
        self,
        vehicle_id: str,
        outcome: tuple[tuple[WireFrame, EdgeResult], float] | BaseException,
    ) -> None:
        if isinstance(outcome, BaseException):
            log.error("re-fusion of %s failed: %r", vehicle_id, outcome)
            self.metrics.refusions.labels("failed").inc()
            return
        (frame, result), queued = outcome
        answer = _result(frame, result, {"queue": queued, **result.times})
        updated = self._set_detections(vehicle_id, answer)
        self.metrics.refusions.labels("updated" if updated else "superseded").inc()
        if updated:
            self._refresh(vehicle_id)

    # -- metrics ---------------------------------------------------------------------------

    def _count_frame(self, frame: WireFrame, upload: Upload) -> None:
        m, kind = self.metrics, frame.kind
        inflated = inflated_size(upload.body, upload.compression)
        m.count_frame(kind, frame.vehicle_id, upload.size, inflated)
        m.frame_bytes.labels(kind).observe(upload.size)
        m.elements.labels(kind).observe(frame.payload.elements)

    def _count_result(self, result: EdgeResult, seconds: dict[str, float]) -> None:
        m = self.metrics
        m.frames.labels(result.mode).inc()
        m.fused.inc(len(result.fused))
        for skipped in result.skipped:
            m.skipped.labels(skipped.reason).inc()
        m.observe_times(seconds)
