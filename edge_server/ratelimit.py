"""Per-vehicle rate limit: a token bucket of ``burst`` frames refilled at ``rate`` per second.

A vehicle shares features once a second (paper §4); one that sends much faster is broken or
hostile, and each frame it sends costs a decode and a fusion. The bucket is looked at before
the body is read (:meth:`RateLimiter.check`) and a token taken only once the frame's signature
has verified and it is no replay (:meth:`RateLimiter.take`), so frames forged or replayed in a
vehicle's name cannot use up its tokens. Buckets full again are dropped now and then, so the
table stays about as small as the set of vehicles sending right now.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from edge_server.errors import RateLimitedError

__all__ = ["RateLimiter"]

_PRUNE_AT = 1024  # buckets kept before the full ones are dropped


class RateLimiter:
    """Token buckets per vehicle id; ``rate`` 0 turns the limit off."""

    def __init__(
        self, rate: float, burst: int, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.rate = rate
        self.burst = burst
        self._clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}  # id -> (tokens, when counted)

    def check(self, vehicle_id: str) -> None:
        """Raise :class:`RateLimitedError` if the vehicle has no token now (takes none)."""
        self._tokens(vehicle_id, self._clock())

    def take(self, vehicle_id: str) -> None:
        """Take one token, or raise :class:`RateLimitedError` with the seconds to wait."""
        if self.rate <= 0:
            return
        now = self._clock()
        self._buckets[vehicle_id] = (self._tokens(vehicle_id, now) - 1, now)
        if len(self._buckets) > _PRUNE_AT:
            self._buckets = {
                vid: (tokens, at)
                for vid, (tokens, at) in self._buckets.items()
                if tokens + (now - at) * self.rate < self.burst
            }

    def _tokens(self, vehicle_id: str, now: float) -> float:
        """The vehicle's tokens at ``now``; :class:`RateLimitedError` when under one."""
        if self.rate <= 0:
            return float(self.burst)
        tokens, at = self._buckets.get(vehicle_id, (float(self.burst), now))
        tokens = min(float(self.burst), tokens + (now - at) * self.rate)
        if tokens < 1:
            raise RateLimitedError(
                f"vehicle {vehicle_id} sends faster than {self.rate:g} frames/s "
                f"(burst {self.burst})",
                (1 - tokens) / self.rate,
            )
        return tokens
