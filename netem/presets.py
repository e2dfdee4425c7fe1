"""The link presets, ``PROFILES`` (name -> :class:`~netem.profile.LinkProfile`), and
``get_profile``.

=====================  ===================================================================
``dsrc-6``             IEEE 802.11p, 10 MHz, QPSK 1/2: 6 Mbit/s, ACK at 6 Mbit/s, AC_BE;
                       2 ms ± 0.5 ms stack latency (propagation over 300 m is 1 µs)
``dsrc-27``            802.11p, 64-QAM 3/4: 27 Mbit/s, ACK at 12 Mbit/s (highest
                       mandatory basic rate of 3/6/12 below the data rate)
``dsrc-6-alternating`` ``dsrc-6`` with IEEE 1609.4 alternating access: 46 ms of every
                       100 ms sync interval on the service channel (50 ms SCH interval
                       less its 4 ms guard)
``dsrc-6-lossy``       ``dsrc-6`` with Gilbert-Elliott loss (non-line-of-sight bursts:
                       P(g->b) 2 %, P(b->g) 25 %, loss 1 % / 60 %; 5.4 % of attempts lost)
``lte-v2x-20``         LTE-V2X PC5 sidelink, 20 MHz (100 RB, 16-QAM ~1/2: 20 Mbit/s),
                       scheduled access, 20 ms ± 10 ms (semi-persistent scheduling period)
``nr-v2x``             NR-V2X sidelink, 40 MHz at 30 kHz SCS, 64-QAM: 100 Mbit/s,
                       scheduled, 3 ms ± 1 ms
``ideal``              no shaping at all: infinite rate, no latency, no loss
=====================  ===================================================================

The cellular presets are coarse on purpose: no HARQ timing, no resource-pool geometry; they
place the 802.11p figures beside a scheduled medium of the same shape (shared, serialised).
"""

from __future__ import annotations

import math
from dataclasses import replace

from netem.errors import UnknownProfileError
from netem.profile import GilbertElliott, LinkProfile

__all__ = ["PROFILES", "get_profile"]

_DSRC6 = LinkProfile(
    name="dsrc-6",
    description="IEEE 802.11p 10 MHz, QPSK 1/2 (6 Mbit/s), AC_BE",
    phy_rate_bps=6e6,
    basic_rate_bps=6e6,
    base_latency_s=0.002,
    jitter_s=0.0005,
)


def _sidelink(
    name: str, description: str, rate_bps: float, latency_s: float, jitter_s: float
) -> LinkProfile:
    """A scheduled sidelink: L2 per packet is PDCP + RLC + MAC subheaders (~8 B) and the
    transport block's CRC-24; no preamble, backoff or ACK frame, no symbol rounding."""
    return LinkProfile(
        name=name,
        description=description,
        access="scheduled",
        phy_rate_bps=rate_bps,
        basic_rate_bps=rate_bps,
        preamble_s=0.0,
        signal_s=0.0,
        symbol_s=0.0,
        service_bits=0,
        tail_bits=0,
        mac_header_bytes=8,
        fcs_bytes=3,
        llc_bytes=0,
        ack_bytes=0,
        base_latency_s=latency_s,
        jitter_s=jitter_s,
    )


_ALL = (
    _DSRC6,
    replace(
        _DSRC6,
        name="dsrc-27",
        description="IEEE 802.11p 10 MHz, 64-QAM 3/4 (27 Mbit/s), AC_BE",
        phy_rate_bps=27e6,
        basic_rate_bps=12e6,
    ),
    replace(
        _DSRC6,
        name="dsrc-6-alternating",
        description="dsrc-6 with IEEE 1609.4 alternating CCH/SCH access (46 % service time)",
        service_fraction=0.46,
    ),
    replace(
        _DSRC6,
        name="dsrc-6-lossy",
        description="dsrc-6 with Gilbert-Elliott burst loss (non-line-of-sight)",
        gilbert_elliott=GilbertElliott(p_gb=0.02, p_bg=0.25, loss_good=0.01, loss_bad=0.6),
    ),
    _sidelink(
        "lte-v2x-20",
        "LTE-V2X PC5 sidelink 20 MHz (20 Mbit/s), scheduled access",
        20e6,
        0.020,
        0.010,
    ),
    _sidelink(
        "nr-v2x",
        "NR-V2X sidelink 40 MHz, 64-QAM (100 Mbit/s), scheduled access",
        100e6,
        0.003,
        0.001,
    ),
    LinkProfile(
        name="ideal",
        description="no shaping: infinite rate, no latency, no loss",
        phy_rate_bps=math.inf,
        basic_rate_bps=math.inf,
        base_latency_s=0.0,
    ),
)

PROFILES: dict[str, LinkProfile] = {p.name: p for p in _ALL}


def get_profile(name: str) -> LinkProfile:
    """The preset called ``name``; :class:`UnknownProfileError` naming the choices otherwise."""
    try:
        return PROFILES[name]
    except KeyError:
        raise UnknownProfileError(
            f"unknown link profile {name!r} (choose from: {', '.join(PROFILES)})"
        ) from None
