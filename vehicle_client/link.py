"""The emulated radio between a vehicle and the edge: :mod:`netem` transports on one channel.

All vehicles of a fleet sit in one cell and contend for one medium (docs/link.md, issue 15),
so a run builds ONE :class:`netem.SharedChannel` and gives every vehicle its own
:class:`netem.LinkTransport` on it. The transport shapes both directions and reports what
each took in ``response.extensions["netem"]``; :func:`link_times` reads that. ``ideal`` sends
unshaped (plain httpx), which also works where netem is not installed.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

import httpx

from fcooper.errors import ConfigError

__all__ = ["IDEAL", "Link", "link_times", "make_link"]

IDEAL = "ideal"

TransportFactory = Callable[[str], httpx.AsyncBaseTransport]


class Link:
    """One cell's radio: ``transport(vehicle_id)`` gives that vehicle's shaped transport."""

    def __init__(self, profile: str, factory: TransportFactory, shaped: bool) -> None:
        self.profile = profile
        self.shaped = shaped
        self._factory = factory

    def transport(self, vehicle_id: str) -> httpx.AsyncBaseTransport:
        return self._factory(vehicle_id)


def make_link(profile: str, seed: int) -> Link:
    """The link of a run: ``ideal`` unshaped, any other netem preset on one shared channel.

    Raises :class:`ConfigError` for an unknown preset (naming the valid ones) or when the
    netem package cannot shape (not installed).
    """
    if profile == IDEAL:
        return Link(profile, lambda _vid: httpx.AsyncHTTPTransport(), shaped=False)
    try:
        import netem
    except ImportError as exc:  # pragma: no cover - netem ships with this project
        raise ConfigError(f"link: netem is not available ({exc}); use --link ideal") from exc
    if not hasattr(netem, "get_profile"):
        raise ConfigError("link: this netem cannot shape yet; use --link ideal")
    try:
        link_profile = netem.get_profile(profile)
    except netem.LinkError as exc:
        raise ConfigError(f"link: {exc}") from None
    channel = netem.SharedChannel(link_profile, random.Random(seed))

    def factory(vehicle_id: str) -> httpx.AsyncBaseTransport:
        return netem.LinkTransport(channel, sender=vehicle_id, inner=httpx.AsyncHTTPTransport())

    return Link(profile, factory, shaped=True)


def _ms(transfer: Any, name: str) -> float | None:
    value = getattr(transfer, name, None)
    return None if value is None else 1e3 * float(value)


def link_times(response: httpx.Response) -> dict[str, float]:
    """Milliseconds the emulated link reported for one exchange; ``{}`` when unshaped.

    Keys: ``uplink`` (total), ``uplink_queue``, ``uplink_airtime``, ``uplink_latency``,
    ``downlink`` and its three parts, and ``retransmissions`` (count, both directions).
    """
    shaped = response.extensions.get("netem")
    if not shaped:
        return {}
    out: dict[str, float] = {}
    retx = 0.0
    for direction in ("uplink", "downlink"):
        transfer = shaped.get(direction)
        if transfer is None:
            continue
        for part, attr in (("", "total_s"), ("_queue", "queue_s"), ("_airtime", "airtime_s")):
            value = _ms(transfer, attr)
            if value is not None:
                out[direction + part] = value
        latency = _ms(transfer, "latency_s")
        if latency is not None:
            out[f"{direction}_latency"] = latency
        retx += float(getattr(transfer, "retransmissions", 0) or 0)
    out["retransmissions"] = retx
    return out
