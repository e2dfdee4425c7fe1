"""``SharedChannel``: one cell's radio medium in real time, for asyncio code; ``Transfer``.

Every transport and proxy connection of a cell holds the same ``SharedChannel``; its
:class:`~netem.medium.Medium` serialises the airtime of all of them (DSRC is half-duplex:
uplinks and the edge's downlinks share the medium). Virtual time *is* the event loop's
monotonic clock (``loop.time()``): the medium is advanced to "now" whenever something is
submitted and by one timer per contention round, and each transfer is resolved by a timer at
its scheduled delivery time. Waiting is therefore schedule-based: a timer that fires late
delays nothing that comes after it.

    channel = SharedChannel(get_profile("dsrc-6"), random.Random(0))
    t = await channel.transmit(29_000, sender="car0", direction="up")
    t.queue_s, t.airtime_s, t.latency_s, t.retransmissions, t.total_s
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from netem.errors import LinkError
from netem.medium import EDGE_STATION, Medium, Message
from netem.profile import LinkProfile

__all__ = ["Direction", "SharedChannel", "Transfer", "as_random"]

Direction = Literal["up", "down"]


@dataclass(frozen=True)
class Transfer:
    """How one transfer crossed the link (s): ``total_s = queue_s + airtime_s + latency_s``.

    ``queue_s``: waiting for the medium (its own station's earlier transfers, the other
    stations' frames, 1609.4 control-channel intervals); ``airtime_s``: medium time of its own
    frames (AIFS, backoff, data, ACK, retransmissions); ``latency_s``: base latency + jitter
    after the last byte; ``retransmissions``: failed attempts (collisions and losses).
    """

    queue_s: float
    airtime_s: float
    latency_s: float
    retransmissions: int
    total_s: float
    nbytes: int = 0
    frames: int = 0

    @classmethod
    def from_message(cls, msg: Message) -> Transfer:
        """The record of a delivered :class:`~netem.medium.Message`."""
        assert msg.delivered_s is not None, "message not delivered yet"
        total = msg.delivered_s - msg.submitted_s
        airtime = min(msg.airtime_s, total - msg.latency_s)
        return cls(
            queue_s=max(0.0, total - airtime - msg.latency_s),
            airtime_s=airtime,
            latency_s=msg.latency_s,
            retransmissions=msg.retransmissions,
            total_s=total,
            nbytes=msg.nbytes,
            frames=msg.frames,
        )


def as_random(rng: random.Random | np.random.Generator | int | None) -> random.Random:
    """The medium's ``random.Random``: ``rng`` itself, one seeded from a numpy Generator or an
    int seed, or (``None``) one seeded from the OS."""
    if isinstance(rng, random.Random):
        return rng
    if isinstance(rng, np.random.Generator):
        return random.Random(int(rng.integers(2**63)))
    return random.Random(rng)


class SharedChannel:
    """The radio medium of one cell, shared by every sender that holds it (asyncio).

    ``profile``: the link; ``rng``: the seeded source of backoff, loss and jitter (see
    :func:`as_random`). Use it from one event loop at a time.
    """

    def __init__(
        self, profile: LinkProfile, rng: random.Random | np.random.Generator | int | None = None
    ) -> None:
        self.profile = profile
        self.medium = Medium(profile, as_random(rng))
        self._loop: asyncio.AbstractEventLoop | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at = 0.0
        self._waiters: dict[Message, asyncio.Future[Transfer]] = {}

    def __repr__(self) -> str:
        return f"SharedChannel({self.profile.name!r})"

    @staticmethod
    def station(sender: str, direction: Direction) -> str:
        """The radio that sends: the vehicle on the uplink, the edge's on the downlink."""
        if direction == "up":
            return sender
        if direction == "down":
            return EDGE_STATION
        raise LinkError(f"direction must be 'up' or 'down', got {direction!r}")

    def submit(
        self,
        nbytes: int,
        *,
        sender: str,
        direction: Direction = "up",
        stream: Hashable | None = None,
    ) -> asyncio.Future[Transfer]:
        """Queue ``nbytes`` now and return a future resolved when the last byte is delivered.

        ``stream``: messages of one byte stream (one TCP connection and direction) share MAC
        frames across their boundaries and are delivered in order. Raises
        :class:`~netem.errors.QueueFullError` when the sending station's queue is full.
        Must be called from a running event loop.
        """
        if nbytes < 0:
            raise LinkError(f"nbytes must be >= 0, got {nbytes}")
        loop = asyncio.get_running_loop()
        if loop is not self._loop:  # a new loop (tests run one per test): old timers are gone
            self._loop, self._timer = loop, None
        key = (direction, stream) if stream is not None else None
        msg, done = self.medium.submit(loop.time(), self.station(sender, direction), nbytes, key)
        future: asyncio.Future[Transfer] = loop.create_future()
        self._waiters[msg] = future
        self._deliver(done)
        self._reschedule()
        return future

    async def transmit(self, nbytes: int, *, sender: str, direction: Direction = "up") -> Transfer:
        """Send ``nbytes`` from ``sender`` (``"up"``: the vehicle to the edge; ``"down"``: the
        edge to it) and wait, in real time, until they have arrived."""
        return await self.submit(nbytes, sender=sender, direction=direction)

    def close_stream(self, stream: Hashable) -> None:
        """Forget a finished stream (a proxied connection that closed)."""
        for direction in ("up", "down"):
            self.medium.close_stream((direction, stream))

    def _deliver(self, done: list[Message]) -> None:
        assert self._loop is not None
        for msg in done:
            future = self._waiters.pop(msg, None)
            if future is None:
                continue
            assert msg.delivered_s is not None
            self._loop.call_at(msg.delivered_s, _resolve, future, Transfer.from_message(msg))

    def _reschedule(self) -> None:
        assert self._loop is not None
        at = self.medium.next_round_s()
        if at is None:
            return
        if self._timer is not None and not self._timer.cancelled() and self._timer_at <= at:
            return
        if self._timer is not None:
            self._timer.cancel()
        self._timer_at = at
        self._timer = self._loop.call_at(at, self._tick)

    def _tick(self) -> None:
        assert self._loop is not None
        self._timer = None
        # Commit the rounds that have started by now (the one on the air included).
        self._deliver(self.medium.advance(self._loop.time() + 1e-9))
        self._reschedule()


def _resolve(future: asyncio.Future[Any], transfer: Transfer) -> None:
    if not future.done():
        future.set_result(transfer)
