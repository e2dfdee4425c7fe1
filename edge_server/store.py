"""The per-vehicle store: each vehicle's latest decoded frame and latest detections.

The edge keeps one hash table per vehicle (the paper's "per-vehicle hash table"): its latest
payload (voxel table, spatial map, points or boxes) with pose, pose sigma, capture time and
seq, and the detections last computed for it. :class:`VehicleStore` is the narrow interface;
:class:`MemoryStore` is the in-process one, used from the event loop only. Several edges (replicas,
neighbouring roadside units) each keep their own and share through Redis
(:mod:`edge_server.shared`): what another edge took is stored here too, *mirrored* (its
``origin`` names that edge), so that fusion reads every neighbour at memory speed.

Bounds: a vehicle not heard from for ``ttl`` seconds (the edge's monotonic clock, not capture
time: simulated scenes run on a scenario clock) is evicted; a new vehicle beyond
``max_vehicles``, or a frame that would take the decoded bytes past ``max_bytes``, is refused
(:class:`~edge_server.errors.StoreFullError`) rather than evicting a vehicle that is still
driving: its neighbours' fusion depends on it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from edge_server.errors import StoreFullError
from edge_server.schemas import FrameResult
from fcooper.codec import Payload, WireFrame

__all__ = ["MemoryStore", "StoreStats", "StoredFrame", "VehicleStore", "payload_bytes"]


def payload_bytes(payload: Payload) -> int:
    """Bytes of a decoded payload's arrays (what the store's byte bound counts)."""
    arrays = [v for v in vars(payload).values() if isinstance(v, np.ndarray)]
    return sum(a.nbytes for a in arrays)


@dataclass(frozen=True)
class StoredFrame:
    """One vehicle's latest frame: the decoded frame, when it arrived (edge monotonic seconds),
    its body size on the wire, what it takes decoded, and the detections last computed for it
    (``revision`` 0: as answered to the upload; n: after n re-fusions with late neighbours).
    ``origin``: None for a frame this edge took, else the edge that took it (mirrored)."""

    frame: WireFrame
    received: float
    body_bytes: int
    stored_bytes: int
    detections: FrameResult | None = None
    revision: int = 0
    # The vehicle's last detections of an earlier frame and their revision, until this frame's
    # answer is there: a reader (a dashboard) keeps boxes, with their seq and t, meanwhile.
    previous: tuple[FrameResult, int] | None = None
    origin: str | None = None

    def latest_detections(self) -> tuple[FrameResult, int] | None:
        """This frame's detections and revision, else the previous frame's, else None."""
        if self.detections is not None:
            return self.detections, self.revision
        return self.previous

    @property
    def vehicle_id(self) -> str:
        return self.frame.vehicle_id


@dataclass(frozen=True)
class StoreStats:
    """How full the store is, and its bounds."""

    vehicles: int
    bytes: int
    max_vehicles: int
    max_bytes: int
    ttl: float


class VehicleStore(Protocol):
    """The latest frame per vehicle, TTL-evicted and bounded."""

    def put(self, frame: WireFrame, body_bytes: int, origin: str | None = None) -> StoredFrame:
        """Store ``frame`` as its vehicle's latest (its detections start empty); ``origin``:
        the edge that took it, if another (:class:`StoredFrame`)."""
        ...

    def get(self, vehicle_id: str) -> StoredFrame | None: ...

    def all(self) -> list[StoredFrame]:
        """Every vehicle heard from within the TTL."""
        ...

    def set_detections(self, vehicle_id: str, result: FrameResult) -> bool:
        """Record ``result`` for the vehicle's stored frame if it is still that frame (same seq);
        False when a newer frame replaced it or the vehicle was evicted."""
        ...

    def evict_expired(self) -> list[str]:
        """Drop the vehicles silent for the TTL; their ids. Every method evicts first, so
        nothing expired is ever returned; calling this too keeps memory (and the per-vehicle
        metric series) from waiting for the next request."""
        ...

    def stats(self) -> StoreStats: ...


class MemoryStore:
    """:class:`VehicleStore` in a dict, insertion-ordered by last arrival."""

    def __init__(
        self,
        ttl: float,
        max_vehicles: int,
        max_bytes: int,
        clock: Callable[[], float] = time.monotonic,
        on_evict: Callable[[str], None] | None = None,
    ) -> None:
        self._ttl = ttl
        self._max_vehicles = max_vehicles
        self._max_bytes = max_bytes
        self._clock = clock
        self._on_evict = on_evict
        self._entries: dict[str, StoredFrame] = {}
        self._bytes = 0

    def put(self, frame: WireFrame, body_bytes: int, origin: str | None = None) -> StoredFrame:
        self.evict_expired()
        size = payload_bytes(frame.payload)
        old = self._entries.get(frame.vehicle_id)
        if old is None and len(self._entries) >= self._max_vehicles:
            raise StoreFullError(f"{self._max_vehicles} vehicles stored", self._ttl, "vehicles")
        total = self._bytes + size - (old.stored_bytes if old else 0)
        if total > self._max_bytes:
            raise StoreFullError(
                f"{size} bytes would take the store past {self._max_bytes}", self._ttl, "bytes"
            )
        previous = old.latest_detections() if old is not None else None
        entry = StoredFrame(
            frame, self._clock(), body_bytes, size, previous=previous, origin=origin
        )
        self._entries.pop(frame.vehicle_id, None)  # re-insert: the dict stays ordered by arrival
        self._entries[frame.vehicle_id] = entry
        self._bytes = total
        return entry

    def get(self, vehicle_id: str) -> StoredFrame | None:
        self.evict_expired()
        return self._entries.get(vehicle_id)

    def all(self) -> list[StoredFrame]:
        self.evict_expired()
        return list(self._entries.values())

    def set_detections(self, vehicle_id: str, result: FrameResult) -> bool:
        entry = self._entries.get(vehicle_id)
        if entry is None or entry.frame.seq != result.seq:
            return False
        revision = 0 if entry.detections is None else entry.revision + 1
        self._entries[vehicle_id] = replace(entry, detections=result, revision=revision)
        return True

    def evict_expired(self) -> list[str]:
        horizon = self._clock() - self._ttl
        gone = []
        for vid, entry in self._entries.items():  # oldest arrival first
            if entry.received > horizon:
                break
            gone.append(vid)
        for vid in gone:
            self._bytes -= self._entries.pop(vid).stored_bytes
            if self._on_evict is not None:
                self._on_evict(vid)
        return gone

    def stats(self) -> StoreStats:
        return StoreStats(
            len(self._entries), self._bytes, self._max_vehicles, self._max_bytes, self._ttl
        )
