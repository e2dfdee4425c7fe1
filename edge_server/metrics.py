"""Prometheus metrics of one edge (DESIGN.md §8): ``fcooper_`` prefix, base units in names.

Each app has its own :class:`~prometheus_client.CollectorRegistry`, so several apps live in one
process (the tests) without clashing. Series labelled by vehicle are removed when the store
evicts the vehicle: their number stays bounded by ``max_vehicles`` however many ids come and go.

- ``fcooper_stage_seconds{stage}``: receive (the body over the network), decode, slot_wait,
  queue, fuse, middle, rpn, nms, refine (voxelize, vfe for raw fusion) and total, per frame
  served;
- ``fcooper_wire_bytes_total`` / ``fcooper_decompressed_bytes_total{kind, vehicle}`` and
  ``fcooper_frame_wire_bytes{kind}``: payload sizes on the wire and inflated;
- ``fcooper_frame_elements{kind}``: voxels, BEV cells, points or boxes per frame;
- ``fcooper_frames_total{mode}``, ``fcooper_neighbours_fused_total``,
  ``fcooper_neighbours_skipped_total{reason}``, ``fcooper_refusions_total{outcome}``;
- ``fcooper_rejections_total{reason, field}``: refused requests (reason: the error code);
- gauges ``fcooper_active_vehicles``, ``fcooper_queue_depth``, ``fcooper_in_flight_requests``,
  ``fcooper_store_bytes`` and the bounds ``fcooper_store_max_bytes``,
  ``fcooper_store_max_vehicles``, ``fcooper_memory_budget_bytes``.

Beside the registry, ``recent`` (:class:`~edge_server.dashboard.FrameLog`) keeps the last
minutes of frames served, bounded, for the built-in dashboard (``GET /v1/dashboard``).
"""

from __future__ import annotations

import contextlib

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from edge_server.dashboard import FrameLog

__all__ = ["EdgeMetrics"]

# 1 ms .. 2.5 s: the stages run from under a millisecond (decode) to a slot deadline plus queue.
_SECONDS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0, 2.5)
# 1 kB .. 8 MB: box lists (1 kB), SFF with channel selection (40 kB), VFF (120 kB), raw points.
_BYTES = tuple(float(1000 * 2**k) for k in range(14))
_ELEMENTS = tuple(float(10 * 2**k) for k in range(16))


class EdgeMetrics:
    """The metric objects of one app, in their own registry."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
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
            "fcooper_in_flight_requests", "Frame requests being handled.", registry=r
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

    def forget_vehicle(self, vehicle_id: str) -> None:
        """Drop the evicted vehicle's series (every kind it may have sent)."""
        for counter in (self.wire_bytes, self.decompressed_bytes):
            for kind in ("voxel", "spatial", "points", "boxes"):
                with contextlib.suppress(KeyError):  # never sent that kind
                    counter.remove(kind, vehicle_id)
