"""Prometheus metrics of one edge (docs/edge.md): ``fcooper_`` prefix, base units in names.

Each app has its own :class:`~prometheus_client.CollectorRegistry`, so several apps live in one
process (the tests) without clashing. Series labelled by vehicle outlive the store's short TTL
(a vehicle that pauses between drives keeps its counters): they are removed once the vehicle
has sent nothing for ``series_ttl`` seconds (``--metrics-ttl``, 300), and beyond
``max_series`` vehicles the longest silent go first, so their number stays bounded however many
ids come and go.

- ``fcooper_stage_seconds{stage}``: receive (the body over the network), decode, slot_wait,
  queue, fuse, middle, rpn, nms, refine (voxelize, vfe for raw fusion) and total, per frame
  served;
- ``fcooper_vehicle_frames_total``, ``fcooper_wire_bytes_total`` and
  ``fcooper_decompressed_bytes_total{kind, vehicle}`` (bytes per frame of a vehicle: their
  ratio) and ``fcooper_frame_wire_bytes{kind}``: payload sizes on the wire and inflated;
- ``fcooper_frame_elements{kind}``: voxels, BEV cells, points or boxes per frame;
- ``fcooper_frames_total{mode}``, ``fcooper_neighbours_fused_total``,
  ``fcooper_neighbours_skipped_total{reason}``, ``fcooper_refusions_total{outcome}``;
- ``fcooper_rejections_total{reason, field}``: refused requests (reason: the error code);
- gauges ``fcooper_active_vehicles``, ``fcooper_queue_depth``, ``fcooper_in_flight_requests``,
  ``fcooper_store_bytes`` and the bounds ``fcooper_store_max_bytes``,
  ``fcooper_store_max_vehicles``, ``fcooper_memory_budget_bytes``;
- ``fcooper_build_info{version, model}``, and the process's ``process_*`` (CPU, resident
  memory, open files) and ``python_info``.

Beside the registry, ``recent`` (:class:`~edge_server.dashboard.FrameLog`) keeps the last
minutes of frames served, bounded, for the built-in dashboard (``GET /v1/dashboard``).
"""

from __future__ import annotations

import contextlib
import time

from prometheus_client import (
    PLATFORM_COLLECTOR,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    Info,
    ProcessCollector,
)
from prometheus_client.registry import Collector

from edge_server.dashboard import FrameLog

__all__ = ["EdgeMetrics"]

# 1 ms .. 5 s: the stages run from under a millisecond (decode) to a slot deadline plus queue;
# an area pass's total sits at 0.3-1 s, hence the finer steps there.
_SECONDS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4,
            0.5, 0.6, 0.75, 1.0, 1.5, 2.5, 5.0)  # fmt: skip
_KINDS = ("voxel", "spatial", "points", "boxes")
_SWEEP_S = 10.0  # how often silent vehicles' series are looked for
# 1 kB .. 8 MB: box lists (1 kB), SFF with channel selection (40 kB), VFF (120 kB), raw points.
_BYTES = tuple(float(1000 * 2**k) for k in range(14))
_ELEMENTS = tuple(float(10 * 2**k) for k in range(16))


class EdgeMetrics:
    """The metric objects of one app, in their own registry."""

    def __init__(self, series_ttl: float = 300.0, max_series: int = 1024) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.series_ttl, self.max_series = series_ttl, max_series
        self._heard: dict[str, float] = {}  # vehicle -> when it last sent (monotonic s)
        self._swept = time.monotonic()
        process: Collector = ProcessCollector(registry=None)
        for collector in (process, PLATFORM_COLLECTOR):
            r.register(collector)
        self.build = Info("fcooper_build", "The edge's version and model.", registry=r)
        self.vehicle_frames = Counter(
            "fcooper_vehicle_frames",
            "Frames received per vehicle.",
            ["kind", "vehicle"],
            registry=r,
        )
        self.stage = Histogram(
            "fcooper_stage_seconds",
            "Edge time per stage of one frame.",
            ["stage"],
            buckets=_SECONDS,
            registry=r,
        )
        self.wire_bytes = Counter(
            "fcooper_wire_bytes",
            "Frame bytes received (compressed).",
            ["kind", "vehicle"],
            registry=r,
        )
        self.decompressed_bytes = Counter(
            "fcooper_decompressed_bytes",
            "Frame bytes after decompression.",
            ["kind", "vehicle"],
            registry=r,
        )
        self.frame_bytes = Histogram(
            "fcooper_frame_wire_bytes",
            "Compressed size of one frame.",
            ["kind"],
            buckets=_BYTES,
            registry=r,
        )
        self.elements = Histogram(
            "fcooper_frame_elements",
            "Voxels, BEV cells, points or boxes in one frame.",
            ["kind"],
            buckets=_ELEMENTS,
            registry=r,
        )
        self.frames = Counter("fcooper_frames", "Frames fused and answered.", ["mode"], registry=r)
        self.fused = Counter("fcooper_neighbours_fused", "Neighbour frames fused.", registry=r)
        self.skipped = Counter(
            "fcooper_neighbours_skipped", "Stored neighbours not fused.", ["reason"], registry=r
        )
        self.refusions = Counter(
            "fcooper_refusions",
            "Re-fusions for a slot's late neighbour.",
            ["outcome"],
            registry=r,
        )
        self.rejections = Counter(
            "fcooper_rejections", "Requests refused.", ["reason", "field"], registry=r
        )
        self.active = Gauge("fcooper_active_vehicles", "Vehicles in the store.", registry=r)
        self.queue_depth = Gauge("fcooper_queue_depth", "Fusions waiting for a worker.", registry=r)
        self.in_flight = Gauge(
            "fcooper_in_flight_requests",
            "Verified frames being decoded and stored (per receiver: until answered).",
            registry=r,
        )
        self.store_bytes = Gauge("fcooper_store_bytes", "Decoded bytes stored.", registry=r)
        self.store_max_bytes = Gauge(
            "fcooper_store_max_bytes", "Bound on the decoded bytes stored.", registry=r
        )
        self.store_max_vehicles = Gauge(
            "fcooper_store_max_vehicles", "Bound on the vehicles stored.", registry=r
        )
        self.memory_budget = Gauge(
            "fcooper_memory_budget_bytes", "Configured memory budget of the edge.", registry=r
        )
        self.recent = FrameLog()

    def observe_times(self, seconds: dict[str, float]) -> None:
        for stage, value in seconds.items():
            self.stage.labels(stage).observe(value)

    def reject(self, reason: str, field: str | None) -> None:
        self.rejections.labels(reason, field or "").inc()

    def count_frame(self, kind: str, vehicle_id: str, wire: int, inflated: int | None) -> None:
        """One frame of ``vehicle_id``: its per-vehicle series, and the sweep of silent ones."""
        now = time.monotonic()
        self._heard.pop(vehicle_id, None)  # re-inserted last: the dict runs oldest first
        self._heard[vehicle_id] = now
        self.vehicle_frames.labels(kind, vehicle_id).inc()
        self.wire_bytes.labels(kind, vehicle_id).inc(wire)
        if inflated is not None:
            self.decompressed_bytes.labels(kind, vehicle_id).inc(inflated)
        if now - self._swept >= _SWEEP_S or len(self._heard) > self.max_series:
            self._sweep(now)

    def sweep(self) -> None:
        """Drop the series of vehicles silent past ``series_ttl`` (the app calls it every
        second, so that they go even when no frame comes)."""
        self._sweep(time.monotonic())

    def _sweep(self, now: float) -> None:
        self._swept = now
        while self._heard:
            vehicle_id, heard = next(iter(self._heard.items()))
            if now - heard <= self.series_ttl and len(self._heard) <= self.max_series:
                break
            del self._heard[vehicle_id]
            self._forget(vehicle_id)

    def _forget(self, vehicle_id: str) -> None:
        for counter in (self.vehicle_frames, self.wire_bytes, self.decompressed_bytes):
            for kind in _KINDS:
                with contextlib.suppress(KeyError):  # never sent that kind
                    counter.remove(kind, vehicle_id)
