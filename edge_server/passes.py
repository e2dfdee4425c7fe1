"""One area pass per capture slot and group across the edges that share a Redis.

Without this, every replica that took an upload of a slot would run the slot's area pass over
the whole group (every vehicle's frame is in every replica's store, mirrored), each paying for
all of it. With it, the edges agree on who runs it by a lease in Redis
(:meth:`edge_server.shared.SharedState.lease`), keyed by

- the slot's capture-time bin: ``round(t / (2 * max_skew))`` (captures within ``max_skew`` of
  the same multiple of ``2 * max_skew`` share it: vehicles triggered on the same GPS second
  do; a slot that straddles two bins gets two passes, correct, only paid twice), and
- the group's first vehicle id (the linked vehicles of :meth:`AreaSlots.expected`; after the
  slot wait every edge sees the same group).

One lease call per key and edge: the uploads of a key that come while it is asked await the
same answer, and all resume in one turn of the event loop, so that they still join one pass
(an await of its own between the slot wait and the pass would let the pass start without
them). The holder runs the pass as a lone edge would, publishes every vehicle's answer and then the
frames it answered (a *pass* message). Another edge's upload of the same key waits for its
answer; it runs a pass of its own (taking the lease to be free is not needed: its pass is
its own) when the pass message shows the pass did not take its frame, or when nothing comes
within :data:`WAIT_S`. Lease outcomes and pass messages are kept for the last
:data:`KEEP` keys.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections import OrderedDict
from collections.abc import Callable
from typing import TypeVar

from edge_server.area import AreaSlots
from edge_server.schemas import FrameResult
from edge_server.shared import Published, SharedState
from fcooper.codec import WireFrame

__all__ = ["KEEP", "LEASE_S", "WAIT_S", "SharedPasses"]

_V = TypeVar("_V")

LEASE_S = 5.0  # a pass's lease outlives any pass the edge would not refuse (max_queue_wait)
WAIT_S = 3.0  # how long an upload waits for another edge's pass before running its own
KEEP = 1024  # keys whose lease outcome and pass message are remembered


class SharedPasses:
    """The lease, the wait for another edge's answer, and the pass messages; event loop only.

    others: the stored frames of every other vehicle (for the group of a frame)."""

    def __init__(
        self,
        shared: SharedState,
        area: AreaSlots,
        max_skew: float,
        others: Callable[[str], list[WireFrame]],
    ) -> None:
        self._shared = shared
        self._area = area
        self._bin = 2 * max_skew if max_skew > 0 else 1e-3
        self._others = others
        # key -> whether this edge holds its lease (a future while Redis is asked)
        self._held: OrderedDict[str, asyncio.Future[bool]] = OrderedDict()
        self._done: OrderedDict[str, set[tuple[str, int]]] = OrderedDict()  # pass messages
        self._waiting: dict[tuple[str, int], tuple[str, asyncio.Future[FrameResult | None]]] = {}

    def key(self, frame: WireFrame) -> str:
        group = self._area.expected(frame, self._others(frame.vehicle_id))
        return f"{round(frame.t / self._bin)}:{min([frame.vehicle_id, *group])}"

    async def elsewhere(self, frame: WireFrame) -> FrameResult | None:
        """``frame``'s answer from another edge's pass of its slot and group, or None when
        this edge is to run the pass (it holds the lease, the other pass did not take the
        frame, or no answer came in time)."""
        key = self.key(frame)
        lease = self._held.get(key)
        if lease is None:  # one lease call per key: the uploads of the key share its outcome
            lease = asyncio.ensure_future(self._shared.lease(key, LEASE_S))
            _keep(self._held, key, lease)
        held = await asyncio.shield(lease)
        if held:
            return None
        me = (frame.vehicle_id, frame.seq)
        done = self._done.get(key)
        if done is not None and me not in done:
            return None
        future: asyncio.Future[FrameResult | None] = asyncio.get_running_loop().create_future()
        self._waiting[me] = (key, future)
        try:
            with contextlib.suppress(TimeoutError):
                return await asyncio.wait_for(future, WAIT_S)
            return None
        finally:
            self._waiting.pop(me, None)

    def answer(self, published: Published, answer: FrameResult) -> bool:
        """Hand another edge's answer to the upload waiting for it; whether one was."""
        waiting = self._waiting.get((published.vehicle_id, published.seq))
        if waiting is None or waiting[1].done():
            return False
        waiting[1].set_result(answer)
        return True

    def passed(self, published: Published) -> None:
        """Another edge's pass message: uploads of its key that it did not take run their own."""
        key = published.vehicle_id
        try:
            done = {(str(v), int(s)) for v, s in json.loads(published.body)}
        except (ValueError, TypeError):
            return
        _keep(self._done, key, done)
        for me, (waited, future) in list(self._waiting.items()):
            if waited == key and me not in done and not future.done():
                future.set_result(None)

    async def publish(self, frames: list[WireFrame]) -> None:
        """After this edge's pass over ``frames``: the pass message of each key they make up
        (the answers went out before it)."""
        if not frames:
            return
        keys: dict[str, list[tuple[str, int]]] = {}
        for frame in frames:
            keys.setdefault(self.key(frame), []).append((frame.vehicle_id, frame.seq))
        x, y = frames[0].pose[0], frames[0].pose[1]
        for key, answered in keys.items():
            await self._shared.passed(key, x, y, answered)


def _keep(table: OrderedDict[str, _V], key: str, value: _V) -> None:
    table[key] = value
    table.move_to_end(key)
    while len(table) > KEEP:
        table.popitem(last=False)
