"""The fleet on the wall clock: every vehicle folder a car, all of them captured together.

Capture ``k`` of the replayed indices is due at ``start + k / rate``; each vehicle is one
asyncio task that, at each capture, extracts its payload (:func:`fcooper.vehicle.extract` in a
worker thread, so the loop keeps time), signs, encodes and uploads it through its link and
reads the fused boxes back. A vehicle's uploads are sequential (seq and capture time must
increase at the edge); a capture that is due while the vehicle is still more than one period
behind is dropped, as a car sends its newest capture rather than a queue of old ones.

What becomes of every capture is a :class:`FrameRecord`; :class:`VehicleProgress` is what the
live table shows. A refusal that stops the fleet (another model, 415) raises
:class:`~vehicle_client.errors.RefusedError` out of :meth:`Fleet.run` after the records are
kept; one that stops a vehicle ends that vehicle's task only.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import httpx
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from fcooper.frames import Frame, FrameSource
from fcooper.model.weights import LoadedWeights
from fcooper.vehicle import Extraction, extract
from vehicle_client.config import ClientConfig
from vehicle_client.errors import Action, RefusedError, UnreachableError
from vehicle_client.link import Link
from vehicle_client.upload import Pose, Sent, Uploader, seq_counter

__all__ = ["Fleet", "FrameRecord", "Prepared", "VehicleProgress", "extract_frame", "pose_sigma"]

# The first capture is due this long after the run starts: connections and the worker thread
# are up by then, so capture 0 is not late for reasons of the emulation.
_LEAD_S = 0.3


@dataclass
class Prepared:
    """A frame extracted (before the clock or at its capture): payload, own boxes, times."""

    frame: Frame
    extraction: Extraction
    extract_s: float
    read_s: float


def extract_frame(
    loaded: LoadedWeights, source: FrameSource, config: ClientConfig, vehicle_id: str, index: int
) -> Prepared:
    """Read one frame and extract what ``config.mode`` uploads (mode ``none``: own boxes)."""
    start = time.perf_counter()
    frame = source.read(vehicle_id, index)
    read = time.perf_counter()
    kind = config.kind or "boxes"
    ex = extract(
        loaded.detector,
        frame.points,
        kind,
        channels=config.channels,
        foreground=bool(config.foreground),  # resolved by ClientConfig: never None here
    )
    return Prepared(frame, ex, time.perf_counter() - read, read - start)


@dataclass
class FrameRecord:
    """One capture of one vehicle, and what became of it.

    status: ``pending`` (not finished), ``ok`` (answered), ``local`` (mode none: detected
    alone), ``dropped`` (the vehicle was still behind), ``timeout``, ``retry`` (transient
    failures to the last attempt), ``unreachable`` (connection refused: lost while the edge was
    down), ``skip_frame`` / ``stop_vehicle`` / ``stop_fleet`` (refused, see ``message``),
    ``interrupted`` (Ctrl-C while it was under way).
    Boxes ``(N, 7)`` x, y, z, l, w, h, yaw: ``*_boxes`` in the vehicle's LiDAR frame, ``*_world``
    in the world frame (reported pose).
    """

    vehicle_id: str
    index: int
    t: float
    due_s: float  # capture instant, seconds after the replay's start
    status: str = "pending"
    seq: int | None = None
    attempts: int = 0
    http_status: int | None = None
    message: str = ""
    elements: int | None = None
    wire_bytes: int | None = None
    down_bytes: int | None = None
    times_ms: dict[str, float] = field(default_factory=dict)
    extract_stages_ms: dict[str, float] = field(default_factory=dict)
    server_ms: dict[str, float] = field(default_factory=dict)
    edge_mode: str | None = None
    fused: list[str] = field(default_factory=list)
    skipped: list[dict[str, Any]] = field(default_factory=list)
    fused_boxes: list[list[float]] | None = None
    fused_world: list[list[float]] | None = None
    fused_scores: list[float] | None = None
    alone_boxes: list[list[float]] | None = None
    alone_scores: list[float] | None = None


@dataclass
class VehicleProgress:
    """Counts and the latest answered frame of one vehicle (the live table's row)."""

    vehicle_id: str
    planned: int
    done: int = 0
    ok: int = 0
    failed: int = 0
    state: str = "waiting"
    last: FrameRecord | None = None


def _pose(frame: Frame) -> Pose:
    x, y, z, roll, pitch, yaw = (float(v) for v in frame.pose)
    return (x, y, z, roll, pitch, yaw)


def pose_sigma(frame: Frame, configured: tuple[float, float] | None) -> tuple[float, float] | None:
    """The GPS/IMU accuracy sent with ``frame``'s pose (metres, degrees): ``configured``
    (``--pose-sigma``) if given, else the sigmas the directory recorded with the frame's pose
    noise (simulated scenes), else None (not reported: the edge's pose gate passes it)."""
    if configured is not None:
        return configured
    noise = frame.pose_noise
    return None if noise is None else (float(noise.sigma_m), float(noise.sigma_deg))


class Fleet:
    """One replay of ``vehicles`` of ``source`` against the edge at ``config.server``."""

    def __init__(
        self,
        config: ClientConfig,
        loaded: LoadedWeights,
        source: FrameSource,
        vehicles: Sequence[str],
        indices: Sequence[int],
        rate_hz: float,
        keys: Mapping[str, Ed25519PrivateKey],
        link: Link,
        *,
        prepared: Mapping[tuple[str, int], Prepared] | None = None,
        on_message: Callable[[str], None] | None = None,
        on_frame: Callable[[FrameRecord], None] | None = None,
    ) -> None:
        self.config = config
        self.loaded = loaded
        self.source = source
        self.vehicles = tuple(vehicles)
        self.indices = tuple(indices)
        self.rate_hz = rate_hz
        self.keys = keys
        self.link = link
        self.prepared = prepared or {}
        self.records: list[FrameRecord] = []
        self.progress = {
            vid: VehicleProgress(vid, sum(ix in source.indices(vid) for ix in self.indices))
            for vid in self.vehicles
        }
        self._say = on_message or (lambda _text: None)
        self._on_frame = on_frame or (lambda _record: None)
        self._t0 = 0.0  # capture time of capture 0 (s, the run's clock)
        self._start = 0.0  # loop time of capture 0
        self._down_since: float | None = None  # loop time of the outage's first refusal

    def capture_time(self, k: int) -> float:
        """Wall-clock capture time of replayed capture ``k`` (s since the epoch, ms steps)."""
        return round(self._t0 + k / self.rate_hz, 3)

    async def run(self, stop: asyncio.Event) -> bool:
        """Replay until every vehicle is done or ``stop`` is set; whether it was stopped.

        Raises :class:`UnreachableError` / :class:`RefusedError` (after cancelling the other
        vehicles) when the run cannot go on.
        """
        loop = asyncio.get_running_loop()
        self._start = loop.time() + _LEAD_S
        self._t0 = round(time.time() + _LEAD_S, 3)
        timeout = httpx.Timeout(self.config.timeout_s, connect=min(5.0, self.config.timeout_s))
        executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="extract")
        clients = {
            vid: httpx.AsyncClient(
                base_url=self.config.base_url, transport=self.link.transport(vid), timeout=timeout
            )
            for vid in self.vehicles
        }
        tasks = {
            asyncio.create_task(self._vehicle(vid, clients[vid], executor), name=vid)
            for vid in self.vehicles
        }
        stopper = asyncio.create_task(stop.wait())
        interrupted = False
        fatal: BaseException | None = None
        pending = set(tasks)
        try:
            while pending and fatal is None:
                done, _ = await asyncio.wait(
                    pending | {stopper}, return_when=asyncio.FIRST_COMPLETED
                )
                if stopper in done:
                    interrupted = True
                    break
                for task in done:
                    pending.discard(task)
                    if not task.cancelled() and task.exception() is not None:
                        fatal = task.exception()
        finally:
            for task in pending:
                task.cancel()
            await asyncio.gather(*pending, return_exceptions=True)
            stopper.cancel()
            for client in clients.values():
                await client.aclose()
            executor.shutdown(wait=True)
        if fatal is not None:
            raise fatal
        return interrupted

    async def _vehicle(
        self, vid: str, client: httpx.AsyncClient, executor: ThreadPoolExecutor
    ) -> None:
        loop = asyncio.get_running_loop()
        progress = self.progress[vid]
        uploader = Uploader(
            client,
            vid,
            self.loaded.model_id,
            key=self.keys.get(vid),
            compression=self.config.compression,
            dtype=self.config.dtype,
            retries=self.config.retries,
            max_retry_after_s=self.config.max_retry_after_s,
            seqs=seq_counter(),
        )
        period = 1.0 / self.rate_hz
        mine = set(self.source.indices(vid))
        for k, index in enumerate(self.indices):
            if index not in mine:
                continue
            due = self._start + k * period
            now = loop.time()
            if now < due:
                progress.state = "waiting"
                await asyncio.sleep(due - now)
            # Recorded once captured: a run stopped earlier leaves later captures out.
            record = FrameRecord(vid, index, self.capture_time(k), due - self._start)
            self.records.append(record)
            if now - due > period:
                record.status = "dropped"
                record.message = f"{now - due:.2f} s behind the clock"
                progress.done += 1
                progress.failed += 1
                continue
            try:
                stop = await self._frame(vid, record, uploader, executor, due)
            except asyncio.CancelledError:
                if record.status == "pending":
                    record.status = "interrupted"
                raise
            finally:
                progress.done += record.status != "pending"
            self._on_frame(record)
            if record.status in ("ok", "local"):
                progress.ok += 1
                progress.last = record
            else:
                progress.failed += 1
            if stop:
                progress.state = "stopped"
                return
        progress.state = "done"

    async def _frame(
        self,
        vid: str,
        record: FrameRecord,
        uploader: Uploader,
        executor: ThreadPoolExecutor,
        due: float,
    ) -> bool:
        """One capture; whether the vehicle stops after it."""
        loop = asyncio.get_running_loop()
        progress = self.progress[vid]
        began = loop.time()
        record.times_ms["lag"] = 1e3 * max(0.0, began - due)
        progress.state = "extract"
        prepared = self.prepared.get((vid, record.index))
        if prepared is None:
            prepared = await loop.run_in_executor(
                executor, extract_frame, self.loaded, self.source, self.config, vid, record.index
            )
        ex = prepared.extraction
        if self.config.clock == "scene":
            record.t = float(prepared.frame.t)
        record.times_ms["read"] = 1e3 * prepared.read_s
        record.times_ms["extract"] = 1e3 * prepared.extract_s
        record.extract_stages_ms = {k: 1e3 * v for k, v in ex.times.items()}
        if self.config.kind is None:  # mode none: the vehicle's own boxes are the result
            assert ex.detections is not None
            record.alone_boxes = ex.detections.boxes.double().tolist()
            record.alone_scores = ex.detections.scores.double().tolist()
            record.status = "local"
            record.times_ms["total"] = record.times_ms["extract"]
            return False
        if ex.detections is not None:  # late fusion: own boxes come with the payload
            record.alone_boxes = ex.detections.boxes.double().tolist()
            record.alone_scores = ex.detections.scores.double().tolist()
        record.elements = ex.payload.elements
        progress.state = "upload"
        sending = time.perf_counter()
        frame = prepared.frame
        sigma = pose_sigma(frame, self.config.pose_sigma)
        sent = await uploader.send(ex.payload, record.t, _pose(frame), sigma)
        self._keep(record, sent, sending)
        progress.state = "waiting"
        self._outage(sent)
        if sent.status in ("ok", "unreachable"):
            return False
        self._say(f"{vid} frame {record.index}: {sent.message}")
        if sent.status == Action.STOP_FLEET.value:
            error = str(sent.answer.get("error", "http"))
            detail = str(sent.answer.get("detail", ""))
            raise RefusedError(vid, sent.http_status or 0, error, detail)
        if sent.status == Action.STOP_VEHICLE.value:
            self._say(f"{vid}: stopped (the edge will not take its frames)")
            return True
        return False

    def _outage(self, sent: Sent) -> None:
        """Ride through an edge that stops listening (a restart): its frames are lost as
        ``unreachable`` and every capture tries again, for up to ``config.outage_s`` seconds
        from the first refusal; then :class:`UnreachableError` stops the run. Any answer
        ends the outage."""
        now = asyncio.get_running_loop().time()
        if sent.status != "unreachable":
            if self._down_since is not None and sent.http_status is not None:
                self._say(f"the edge answers again after {now - self._down_since:.1f} s")
                self._down_since = None
            return
        if self._down_since is None:
            self._down_since = now
            self._say(
                f"{sent.message}: every capture tries again, for up to "
                f"{self.config.outage_s:g} s (--outage)"
            )
        elif now - self._down_since > self.config.outage_s:
            raise UnreachableError(
                self.config.base_url,
                f"unreachable for {now - self._down_since:.0f} s, longer than --outage "
                f"{self.config.outage_s:g} s",
            )

    @staticmethod
    def _keep(record: FrameRecord, sent: Sent, sending: float) -> None:
        record.status = sent.status
        record.seq = sent.seq
        record.attempts = sent.attempts
        record.http_status = sent.http_status
        record.message = sent.message
        record.wire_bytes = sent.wire_bytes
        record.down_bytes = sent.down_bytes if sent.http_status is not None else None
        record.times_ms.update(sent.times_ms)
        if sent.status != "ok":
            return
        answer = sent.answer
        server = {k: float(v) for k, v in (answer.get("times_ms") or {}).items()}
        record.server_ms = server
        t = record.times_ms
        if "total" in server and "round_trip" in t:
            # What the link (and HTTP) cost: the round trip less the edge's own time (its
            # total less ``receive``, the body coming in: that part is the uplink).
            own = server["total"] - server.get("receive", 0.0)
            t["network"] = max(0.0, t["round_trip"] - own)
        t["total"] = t["extract"] + 1e3 * (time.perf_counter() - sending)
        record.edge_mode = answer.get("mode")
        record.fused = list(answer.get("fused", []))
        record.skipped = list(answer.get("skipped", []))
        record.fused_boxes = answer.get("boxes", [])
        record.fused_world = answer.get("world_boxes", [])
        record.fused_scores = answer.get("scores", [])
