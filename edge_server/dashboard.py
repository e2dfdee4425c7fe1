"""The built-in dashboard's data: a bounded log of the frames served, read by ``GET /v1/dashboard``.

:class:`FrameLog` takes one small record per answered frame (:meth:`FrameLog.record`, called
where the pipeline counts its metrics) and keeps, whatever the traffic:

- fixed time windows (``window_s``, default 5 s) over the last ``horizon_s`` (5 min): per
  window the frames, how many were fused with at least one neighbour and how many alone, the
  boxes each kind of frame returned, neighbours fused and skipped by reason, payload bytes per
  vehicle and kind, and a uniform sample of at most ``samples`` frames' stage times from which
  the window's p50 / p95 per stage are computed once, when the window closes;
- running totals over the horizon, added to when a window closes and subtracted from when it
  leaves, so a snapshot never walks the history;
- the last ``recent`` frames' arrival, total time and wire size, for the at-a-glance figures
  over the last ``glance_s`` seconds (frames/s, p50 total, bytes per frame).

Memory is bounded by ``horizon_s / window_s`` windows of at most ``samples`` stage records and
``max_keys`` payload rows each; a snapshot costs the open window's percentiles (at most
``samples`` values per stage) and a copy of the closed windows' cached summaries. Times are the
edge's monotonic clock, given as seconds since the log was made (``now_s``, ``start_s``).
"""

from __future__ import annotations

import math
import random
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pydantic import BaseModel, Field

from edge_server.schemas import FrameResult

__all__ = [
    "STAGES",
    "BevVehicle",
    "Dashboard",
    "FrameLog",
    "FusionCounts",
    "Glance",
    "LatencyWindow",
    "PayloadRow",
]

# The pipeline's stages in the order a frame goes through them (edge_server.pipeline); a stage
# not listed (none today) is shown after these.
STAGES = (
    "receive",
    "decode",
    "slot_wait",
    "queue",
    "voxelize",
    "vfe",
    "fuse",
    "middle",
    "rpn",
    "nms",
    "refine",
    "total",
)
_ORDER = {stage: i for i, stage in enumerate(STAGES)}
_OTHER = "(other)"  # payload rows past max_keys in one window


class LatencyWindow(BaseModel):
    """One time window of frames served."""

    start_s: float = Field(description="Window start, seconds since the edge started.")
    frames: int
    fused_frames: int = Field(description="Frames fused with at least one neighbour.")
    alone_frames: int = Field(description="Frames answered with no neighbour fused.")
    p50_ms: dict[str, float] = Field(description="Median milliseconds per stage.")
    p95_ms: dict[str, float] = Field(description="95th percentile milliseconds per stage.")


class PayloadRow(BaseModel):
    """Payload bytes on the wire of one vehicle and kind over the horizon."""

    vehicle_id: str
    kind: str = Field(description="voxel (VFF), spatial (SFF), points (raw) or boxes (late).")
    frames: int
    bytes: int
    bytes_per_frame: float


class FusionCounts(BaseModel):
    """Fused versus single over the horizon: frames, the boxes they returned, neighbours."""

    frames: int
    fused_frames: int = Field(description="Frames fused with at least one neighbour.")
    alone_frames: int = Field(description="Frames answered alone (the single-vehicle case).")
    boxes_fused: int = Field(description="Boxes returned for the fused frames.")
    boxes_alone: int = Field(description="Boxes returned for the frames answered alone.")
    neighbours_fused: int
    skipped: dict[str, int] = Field(description="Neighbours not fused, by reason.")
    modes: dict[str, int] = Field(description="Frames per fusion mode (vff, sff, raw, late).")


class Glance(BaseModel):
    """The figures read at a glance, over the last ``over_s`` seconds."""

    vehicles: int = Field(description="Vehicles in the store now.")
    frames_total: int = Field(description="Frames answered since the edge started.")
    over_s: float
    frames_per_s: float
    total_p50_ms: float | None = Field(description="None: no frame in the period.")
    total_p95_ms: float | None
    bytes_per_frame: float | None = Field(description="Mean wire bytes per frame.")


class BevVehicle(BaseModel):
    """A stored vehicle's pose and its latest fused detections, world frame."""

    vehicle_id: str
    kind: str
    seq: int = Field(description="Of the stored frame (the pose's).")
    pose: list[float] = Field(description="x, y, z, roll, pitch, yaw (m, rad), world frame.")
    detections_seq: int | None = Field(description="Frame the boxes are of; None: none yet.")
    mode: str | None
    revision: int | None
    fused: list[str]
    world_boxes: list[list[float]] = Field(description="(N, 7) x, y, z, l, w, h, yaw, world.")
    scores: list[float]


class Dashboard(BaseModel):
    """``GET /v1/dashboard``: everything the page at ``/dashboard`` draws."""

    now_s: float = Field(description="Seconds since the edge started (its monotonic clock).")
    window_s: float
    horizon_s: float
    model: str
    summary: Glance
    stages: list[str] = Field(description="Stages seen over the horizon, pipeline order.")
    windows: list[LatencyWindow] = Field(description="Oldest first; the last one still open.")
    payload: list[PayloadRow]
    fusion: FusionCounts
    bev: list[BevVehicle]


def _quantile(ordered: list[float], q: float) -> float:
    """Linear interpolation between order statistics (numpy's default) of a sorted list."""
    pos = q * (len(ordered) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


@dataclass
class _Counts:
    """What a window adds to the horizon's totals (and takes away when it leaves)."""

    frames: int = 0
    fused_frames: int = 0
    boxes_fused: int = 0
    boxes_alone: int = 0
    neighbours_fused: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    modes: Counter[str] = field(default_factory=Counter)
    payload: dict[tuple[str, str], list[int]] = field(default_factory=dict)  # [frames, bytes]

    def add(self, other: _Counts, sign: int = 1) -> None:
        self.frames += sign * other.frames
        self.fused_frames += sign * other.fused_frames
        self.boxes_fused += sign * other.boxes_fused
        self.boxes_alone += sign * other.boxes_alone
        self.neighbours_fused += sign * other.neighbours_fused
        for mine, theirs in ((self.skipped, other.skipped), (self.modes, other.modes)):
            for key, n in theirs.items():
                mine[key] += sign * n
                if mine[key] == 0:
                    del mine[key]
        for pair, (frames, size) in other.payload.items():
            row = self.payload.setdefault(pair, [0, 0])
            row[0] += sign * frames
            row[1] += sign * size
            if row[0] == 0:
                del self.payload[pair]


@dataclass
class _Window:
    start: float
    counts: _Counts = field(default_factory=_Counts)
    samples: list[dict[str, float]] = field(default_factory=list)  # ms per stage, per frame
    summary: LatencyWindow | None = None  # cached once closed

    def summarise(self, origin: float) -> LatencyWindow:
        c = self.counts
        p50, p95 = {}, {}
        stages: dict[str, list[float]] = {}
        for times in self.samples:
            for stage, ms in times.items():
                stages.setdefault(stage, []).append(ms)
        for stage, values in stages.items():
            values.sort()
            p50[stage] = round(_quantile(values, 0.5), 3)
            p95[stage] = round(_quantile(values, 0.95), 3)
        return LatencyWindow(
            start_s=round(self.start - origin, 3),
            frames=c.frames,
            fused_frames=c.fused_frames,
            alone_frames=c.frames - c.fused_frames,
            p50_ms=p50,
            p95_ms=p95,
        )


class FrameLog:
    """The bounded record of the frames an edge answered (module docstring)."""

    def __init__(
        self,
        *,
        window_s: float = 5.0,
        horizon_s: float = 300.0,
        samples: int = 256,
        max_keys: int = 128,
        recent: int = 1024,
        glance_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        seed: int = 0,
    ) -> None:
        if window_s <= 0 or horizon_s < window_s:
            raise ValueError(f"need 0 < window_s <= horizon_s, got {window_s}, {horizon_s}")
        self.window_s = window_s
        self.horizon_s = horizon_s
        self.samples = samples
        self.max_keys = max_keys
        self.glance_s = glance_s
        self._clock = clock
        self._origin = clock()
        self._rng = random.Random(seed)
        self._closed: deque[_Window] = deque(maxlen=math.ceil(horizon_s / window_s))
        self._open: _Window | None = None
        self._totals = _Counts()  # over the closed windows still in the horizon
        self._recent: deque[tuple[float, float | None, int]] = deque(maxlen=recent)
        self.frames_total = 0

    def record(self, result: FrameResult, wire_bytes: int, kind: str) -> None:
        """One answered frame: its answer, its body size on the wire and its payload kind."""
        now = self._clock()
        window = self._window(now)
        c = window.counts
        c.frames += 1
        fused = bool(result.fused)
        c.fused_frames += fused
        if fused:
            c.boxes_fused += len(result.boxes)
        else:
            c.boxes_alone += len(result.boxes)
        c.neighbours_fused += len(result.fused)
        c.modes[result.mode] += 1
        for skipped in result.skipped:
            c.skipped[skipped.reason] += 1
        key = (result.vehicle_id, kind)
        if key not in c.payload and len(c.payload) >= self.max_keys:
            key = (_OTHER, kind)
        row = c.payload.setdefault(key, [0, 0])
        row[0] += 1
        row[1] += wire_bytes
        # Reservoir sampling: every frame of the window equally likely to be among the kept.
        if len(window.samples) < self.samples:
            window.samples.append(result.times_ms)
        else:
            slot = self._rng.randrange(c.frames)
            if slot < self.samples:
                window.samples[slot] = result.times_ms
        self._recent.append((now, result.times_ms.get("total"), wire_bytes))
        self.frames_total += 1

    def _window(self, now: float) -> _Window:
        self._advance(now)
        if self._open is None:
            start = self._origin + (now - self._origin) // self.window_s * self.window_s
            self._open = _Window(start)
        return self._open

    def _advance(self, now: float) -> None:
        """Close the open window once its time is over; drop the windows past the horizon."""
        if self._open is not None and now >= self._open.start + self.window_s:
            window, self._open = self._open, None
            window.summary = window.summarise(self._origin)
            window.samples = []  # the summary holds what the page needs
            if len(self._closed) == self._closed.maxlen:
                self._totals.add(self._closed.popleft().counts, -1)
            self._closed.append(window)
            self._totals.add(window.counts)
        while self._closed and self._closed[0].start + self.window_s <= now - self.horizon_s:
            self._totals.add(self._closed.popleft().counts, -1)

    def snapshot(self, *, vehicles: int, model: str, bev: Iterable[BevVehicle] = ()) -> Dashboard:
        """The dashboard as of now: ``vehicles`` (the store's count), ``model`` and the
        bird's-eye view come from the caller, who owns the store."""
        now = self._clock()
        self._advance(now)
        totals = _Counts()
        totals.add(self._totals)
        windows = [w.summary for w in self._closed if w.summary is not None]
        if self._open is not None:
            totals.add(self._open.counts)
            windows.append(self._open.summarise(self._origin))
        stages = sorted({s for w in windows for s in w.p50_ms}, key=lambda s: _ORDER.get(s, 99))
        payload = [
            PayloadRow(
                vehicle_id=vid,
                kind=kind,
                frames=frames,
                bytes=size,
                bytes_per_frame=round(size / frames, 1),
            )
            for (vid, kind), (frames, size) in sorted(totals.payload.items())
        ]
        fusion = FusionCounts(
            frames=totals.frames,
            fused_frames=totals.fused_frames,
            alone_frames=totals.frames - totals.fused_frames,
            boxes_fused=totals.boxes_fused,
            boxes_alone=totals.boxes_alone,
            neighbours_fused=totals.neighbours_fused,
            skipped=dict(sorted(totals.skipped.items())),
            modes=dict(sorted(totals.modes.items())),
        )
        return Dashboard(
            now_s=round(now - self._origin, 3),
            window_s=self.window_s,
            horizon_s=self.horizon_s,
            model=model,
            summary=self._glance(now, vehicles),
            stages=stages,
            windows=windows,
            payload=payload,
            fusion=fusion,
            bev=list(bev),
        )

    def _glance(self, now: float, vehicles: int) -> Glance:
        since = now - self.glance_s
        recent = [r for r in self._recent if r[0] > since]
        # The ring may hold less than glance_s at a high rate: the rate is over what it holds.
        span = max(min(self.glance_s, now - self._origin), 1e-3)  # a young edge: since start
        if len(recent) == self._recent.maxlen:
            span = max(now - recent[0][0], 1e-3)
        totals = sorted(t for _, t, _ in recent if t is not None)
        return Glance(
            vehicles=vehicles,
            frames_total=self.frames_total,
            over_s=self.glance_s,
            frames_per_s=round(len(recent) / span, 2),
            total_p50_ms=round(_quantile(totals, 0.5), 3) if totals else None,
            total_p95_ms=round(_quantile(totals, 0.95), 3) if totals else None,
            bytes_per_frame=round(sum(b for *_, b in recent) / len(recent), 1) if recent else None,
        )
