"""One cell's radio medium as a discrete-event simulation in virtual time: pure, no I/O.

Every sender of the cell is a *station* with a FIFO radio queue of messages; the vehicles
send the uplink, the edge's roadside unit is one more station (``EDGE_STATION``) that sends
every downlink, so the two directions contend for the same half-duplex medium as on DSRC.

Time advances in contention *rounds*, the slot-level DCF that Bianchi's model
(:mod:`netem.model`) summarises: every station with a frame draws a backoff counter in
``[0, CW]``; after AIFS the smallest counter wins after that many idle slots; the others keep
what is left of theirs (they freeze while the medium is busy); two equal smallest counters
collide. A failed attempt (collision, or loss drawn from the profile's i.i.d. and
Gilbert-Elliott channel) doubles the window up to CWmax; after ``retry_limit`` retries the MAC
drops the frame and TCP resends it after ``rto_s``. Scheduled access (LTE/NR sidelink) serves
the stations round-robin with no backoff and no collisions. IEEE 1609.4 alternating access
starts a round only where it ends inside a service window.

Frames are cut from a station's queue when its round starts: MSS bytes of the head message,
topped up from the next messages of the same ``stream`` (one TCP connection's bytes are one
stream: a frame never mixes two connections). A message is complete when the frame carrying
its last byte is acknowledged; it is delivered one latency (base ± jitter, never reordering a
stream) later.

:meth:`Medium.advance` commits every round that starts before ``t``, so a message submitted
at ``t`` contends from the first round that starts at or after ``t``: the simulation never
looks further ahead than the round on the air, and its outcome does not depend on when the
caller happens to advance it (only on the submission times).
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass, field

from netem.errors import QueueFullError
from netem.model import frame_s, service_window
from netem.profile import LinkProfile

__all__ = ["EDGE_STATION", "Medium", "Message"]

EDGE_STATION = "edge"  # the roadside unit: the station that sends every downlink


@dataclass(eq=False)
class Message:
    """One transfer through the medium (times in s on the caller's clock).

    Filled in as it goes: ``airtime_s`` (medium time of the rounds its frames took part in,
    split by bytes where a frame carries two messages of one stream), ``retransmissions``,
    ``frames``, then ``done_s`` (last byte acknowledged) and ``delivered_s`` (+ latency).
    """

    station: str
    stream: Hashable | None
    nbytes: int
    submitted_s: float
    unframed: int = 0
    undelivered: int = 0
    airtime_s: float = 0.0
    retransmissions: int = 0
    frames: int = 0
    done_s: float | None = None
    latency_s: float = 0.0
    delivered_s: float | None = None


@dataclass(eq=False)
class _Station:
    key: str
    cw: int
    queue: deque[Message] = field(default_factory=deque)  # messages with unframed bytes
    frame: list[tuple[Message, int]] | None = None  # the frame being attempted
    counter: int | None = None  # backoff slots left
    retries: int = 0
    ready_s: float = -math.inf  # not before (TCP retransmission timeout after a drop)
    backlog: int = 0  # bytes queued and not yet delivered
    bad: bool = False  # Gilbert-Elliott state
    served: int = 0  # rounds won (round-robin order for scheduled access)

    def has_frame(self) -> bool:
        return self.frame is not None or bool(self.queue)

    def take_frame(self, mss: int) -> list[tuple[Message, int]]:
        if self.frame is None:
            pieces: list[tuple[Message, int]] = []
            room = mss
            while self.queue and room:
                head = self.queue[0]
                if pieces and (head.stream is None or head.stream != pieces[-1][0].stream):
                    break
                n = min(room, head.unframed)
                head.unframed -= n
                room -= n
                pieces.append((head, n))
                if head.unframed == 0:
                    self.queue.popleft()
            self.frame = pieces
        return self.frame


class Medium:
    """The shared medium of one cell; see the module doc for the rules.

    ``rng`` draws backoff counters, losses and jitter; with the same rng seed and the same
    submissions (times, sizes, stations) a run is reproduced exactly.
    """

    def __init__(self, profile: LinkProfile, rng: random.Random) -> None:
        self.profile = profile
        self.rng = rng
        self.now = -math.inf  # the medium is free from here (end of the last round)
        self._stations: dict[str, _Station] = {}
        self._last_delivery: dict[Hashable, float] = {}

    def backlog(self, station: str) -> int:
        """Bytes ``station`` has queued and not yet delivered."""
        s = self._stations.get(station)
        return s.backlog if s else 0

    def submit(
        self, t: float, station: str, nbytes: int, stream: Hashable | None = None
    ) -> tuple[Message, list[Message]]:
        """Queue ``nbytes`` at time ``t`` for ``station``; returns the message and the messages
        that the rounds before ``t`` completed. Raises :class:`QueueFullError` when the
        station's backlog plus ``nbytes`` exceeds ``profile.queue_bytes``."""
        completed = self.advance(t)
        s = self._stations.get(station)
        if s is None:
            s = self._stations[station] = _Station(station, self.profile.cw_min)
        if s.backlog + nbytes > self.profile.queue_bytes and not self.profile.ideal:
            raise QueueFullError(
                f"{station}: radio queue full ({s.backlog} + {nbytes} B > "
                f"{self.profile.queue_bytes} B)"
            )
        msg = Message(station, stream, nbytes, t, unframed=nbytes, undelivered=nbytes)
        if nbytes == 0 or self.profile.ideal:
            self._complete(msg, t)
            completed.append(msg)
            return msg, completed
        if not s.has_frame():
            s.ready_s = max(s.ready_s, t)
        s.queue.append(msg)
        s.backlog += nbytes
        return msg, completed

    def close_stream(self, stream: Hashable) -> None:
        """Forget a finished stream's last delivery time (called when a connection closes)."""
        self._last_delivery.pop(stream, None)

    def next_round_s(self) -> float | None:
        """When the next round can start (s), or None when no station has anything to send."""
        ready = [s.ready_s for s in self._stations.values() if s.has_frame()]
        if not ready:
            return None
        return self._window_start(max(self.now, min(ready)))

    def advance(self, t: float) -> list[Message]:
        """Commit every round that starts before ``t``; returns the messages completed."""
        completed: list[Message] = []
        while True:
            start = self.next_round_s()
            if start is None or start >= t:
                return completed
            ready = [s for s in self._stations.values() if s.has_frame() and s.ready_s <= start]
            if self.profile.access == "csma":
                end = self._csma_round(start, ready, completed)
            else:
                end = self._scheduled_round(start, ready, completed)
            self.now = end

    def _window_start(self, t: float) -> float:
        start, _ = service_window(self.profile, t)
        return max(t, start)

    def _fits(self, start: float, duration: float) -> bool:
        _, end = service_window(self.profile, start)
        return start + duration <= end + 1e-12

    def _csma_round(self, start: float, ready: list[_Station], completed: list[Message]) -> float:
        p = self.profile
        for s in ready:
            s.take_frame(p.mss_bytes)
            if s.counter is None:
                s.counter = self.rng.randint(0, s.cw)
        idle = min(s.counter for s in ready if s.counter is not None)
        winners = [s for s in ready if s.counter == idle]
        longest = max(sum(n for _, n in s.take_frame(p.mss_bytes)) for s in winners)
        duration = p.aifs_s + idle * p.slot_s + frame_s(p, longest) + p.ack_s
        if not self._fits(start, duration):  # 1609.4: wait for the next service window
            _, window_end = service_window(p, start)
            return self._window_start(window_end)
        end = start + duration
        for s in ready:
            if s.counter is not None and s not in winners:
                s.counter -= idle + 1  # EDCA: the slot at AIFS end counts (Bianchi chain)
        collided = len(winners) > 1
        for s in winners:
            self._attempt(s, end, duration, collided, completed)
        return end

    def _scheduled_round(
        self, start: float, ready: list[_Station], completed: list[Message]
    ) -> float:
        p = self.profile
        s = min(ready, key=lambda r: r.served)
        duration = frame_s(p, sum(n for _, n in s.take_frame(p.mss_bytes)))
        if not self._fits(start, duration):
            _, window_end = service_window(p, start)
            return self._window_start(window_end)
        end = start + duration
        s.served += 1
        self._attempt(s, end, duration, False, completed)
        return end

    def _lost(self, s: _Station) -> bool:
        p, rng = self.profile, self.rng
        lost = p.loss > 0 and rng.random() < p.loss
        ge = p.gilbert_elliott
        if ge is not None:
            s.bad = (rng.random() >= ge.p_bg) if s.bad else (rng.random() < ge.p_gb)
            lost = rng.random() < (ge.loss_bad if s.bad else ge.loss_good) or lost
        return lost

    def _attempt(
        self, s: _Station, end: float, duration: float, collided: bool, done: list[Message]
    ) -> None:
        p = self.profile
        pieces = s.take_frame(p.mss_bytes)
        size = sum(n for _, n in pieces)
        for msg, n in pieces:
            msg.airtime_s += duration * n / size
        s.counter = None
        if collided or self._lost(s):
            pieces[0][0].retransmissions += 1
            s.retries += 1
            if s.retries > p.retry_limit:  # MAC drop: TCP resends the segment after its RTO
                s.retries, s.cw = 0, p.cw_min
                s.ready_s = end + p.rto_s
            else:
                s.cw = min(2 * (s.cw + 1) - 1, p.cw_max)
            return
        s.frame, s.retries, s.cw = None, 0, p.cw_min
        for msg, n in pieces:
            msg.frames += 1
            msg.undelivered -= n
            s.backlog -= n
            if msg.undelivered == 0:
                self._complete(msg, end)
                done.append(msg)
        if not s.has_frame() and s.backlog == 0:  # idle: forget it (a later frame starts anew)
            del self._stations[s.key]

    def _complete(self, msg: Message, t: float) -> None:
        p = self.profile
        msg.done_s = t
        jitter = self.rng.uniform(-p.jitter_s, p.jitter_s) if p.jitter_s else 0.0
        msg.latency_s = max(0.0, p.base_latency_s + jitter)
        delivered = t + msg.latency_s
        if msg.stream is not None:  # a byte stream is never reordered by jitter
            delivered = max(delivered, self._last_delivery.get(msg.stream, -math.inf))
            self._last_delivery[msg.stream] = delivered
        msg.latency_s = delivered - t
        msg.delivered_s = delivered
