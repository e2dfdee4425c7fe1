"""Capture slots: which neighbours a receiver's frame should wait for, and waiting for them.

Vehicles capture at about the same instant and upload over a slow radio (docs/edge.md), so the
first uploader of a slot would otherwise be fused only with last second's neighbours, which
are outside the skew window, i.e. with nobody. The neighbours *expected* in a receiver's slot
are the stored vehicles (active within the TTL) that :func:`fcooper.edge.select_neighbours`
would fuse but for the capture time: same kind, same model, trusted pose, within
``comm_range``, and whose latest frame is older than the receiver's slot (not arrived yet).
A neighbour already past the slot (captured later than ``t + max_skew``) is not waited for:
its frame for this slot has come and gone.

:class:`SlotBoard` is the asyncio side: every stored frame wakes the waiting requests, which
re-check their expected neighbours; a request never waits past its deadline.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import replace

from fcooper.codec import WireFrame
from fcooper.edge import FusionSettings, select_neighbours
from fcooper.model import Detector

__all__ = ["SlotBoard", "fusable", "missing_neighbours"]


def missing_neighbours(
    detector: Detector,
    receiver: WireFrame,
    others: Sequence[WireFrame],
    settings: FusionSettings,
    model: str,
) -> list[str]:
    """Ids of the neighbours expected in ``receiver``'s slot whose frame has not come yet:
    those that only the capture time keeps out, and (with ``max_neighbours``) only if they
    would be among the nearest fused once arrived."""
    _, skipped = select_neighbours(detector, receiver, others, settings, model)
    times = {f.vehicle_id: f.t for f in others}
    late = [
        s.vehicle_id for s in skipped if s.reason == "skew" and times[s.vehicle_id] < receiver.t
    ]
    if not late or settings.max_neighbours is None:
        return late
    # Which would be fused were they here: select again as if they had come for this slot.
    waited = set(late)
    arrived = [replace(f, t=receiver.t) if f.vehicle_id in waited else f for f in others]
    kept, _ = select_neighbours(detector, receiver, arrived, settings, model)
    return [f.vehicle_id for f in kept if f.vehicle_id in waited]


def fusable(
    detector: Detector,
    receiver: WireFrame,
    others: Sequence[WireFrame],
    settings: FusionSettings,
    model: str,
) -> set[str]:
    """Ids of the frames in ``others`` that fusion would take in for ``receiver`` now."""
    kept, _ = select_neighbours(detector, receiver, others, settings, model)
    return {f.vehicle_id for f in kept}


class SlotBoard:
    """Wakes waiting requests whenever a frame is stored (one asyncio condition)."""

    def __init__(self) -> None:
        self._changed = asyncio.Condition()

    async def arrived(self) -> None:
        """A frame was stored: let every waiting request look again."""
        async with self._changed:
            self._changed.notify_all()

    async def wait(self, ready: Callable[[], bool], timeout: float) -> bool:
        """Until ``ready()`` (checked now and after each arrival) or ``timeout`` seconds pass;
        whether it became ready."""
        if ready():
            return True
        async with self._changed:
            try:
                await asyncio.wait_for(self._changed.wait_for(ready), timeout)
            except asyncio.TimeoutError:  # not the builtin before Python 3.11
                return ready()
        return True
