"""A radio link's parameters: ``LinkProfile`` (frozen) and its Gilbert-Elliott loss channel.

Units: seconds, bits per second, bytes. The defaults are IEEE 802.11p (OFDM, 10 MHz channel,
``dot11OCBActivated``) for best-effort traffic (AC_BE) with TCP/IPv4 over LLC/SNAP:

=====================  ==========  ==========================================================
field                  default     source
=====================  ==========  ==========================================================
preamble_s + signal_s  32 + 8 µs   802.11-2016 Table 17-5 (10 MHz: twice the 20 MHz times)
symbol_s               8 µs        OFDM symbol incl. guard interval at 10 MHz
service / tail bits    16 / 6      PPDU SERVICE field and convolutional tail
mac_header + fcs       26 + 4 B    QoS data frame header, CRC-32
llc_bytes              8 B         LLC/SNAP header (IEEE 802.2) carrying IPv4
ip_tcp_header_bytes    40 B        IPv4 + TCP without options (MSS = 1460 for MTU 1500)
slot_s / sifs_s        13 / 32 µs  802.11-2016 Table 17-21 (10 MHz)
aifsn, cw_min, cw_max  6, 15, 1023 AC_BE of the OCB EDCA parameter set (Table 9-156)
ack_bytes              14 B        ACK control frame, sent at ``basic_rate_bps``
retry_limit            7           dot11ShortRetryLimit
=====================  ==========  ==========================================================

``access`` chooses the medium access model: ``"csma"`` (802.11p EDCA: AIFS, random backoff,
MAC ACK, collisions between senders) or ``"scheduled"`` (LTE-V2X / NR-V2X sidelink: a
scheduler hands out resources, so no backoff, no ACK frame and no collisions; the PHY fields
then hold the L2 per-packet overhead). ``phy_rate_bps = inf`` is the ideal link: no shaping.

IEEE 1609.4 alternating channel access: a radio switching between the control channel (CCH)
and a service channel (SCH) every 50 ms, with a 4 ms guard at the start of each interval, can
send on the SCH only ``service_fraction`` = 46 ms / 100 ms of every ``sync_interval_s``; the
service window is the last ``service_fraction * sync_interval_s`` of each sync interval, and
a frame exchange that would not end inside a window waits for the next one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["Access", "GilbertElliott", "LinkProfile"]

Access = Literal["csma", "scheduled"]


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state Markov loss (Gilbert 1960, Elliott 1963), stepped once per frame attempt.

    ``p_gb``: P(good -> bad) per attempt, ``p_bg``: P(bad -> good); a frame is lost with
    probability ``loss_good`` in the good state and ``loss_bad`` in the bad one. Mean burst
    length ``1 / p_bg`` attempts; stationary P(bad) = ``p_gb / (p_gb + p_bg)``.
    """

    p_gb: float
    p_bg: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_gb", "p_bg", "loss_good", "loss_bad"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"GilbertElliott.{name} must be in [0, 1], got {value}")
        if self.p_gb + self.p_bg <= 0.0:
            raise ValueError("GilbertElliott: p_gb + p_bg must be > 0")

    @property
    def p_bad(self) -> float:
        """Stationary probability of the bad state."""
        return self.p_gb / (self.p_gb + self.p_bg)

    @property
    def mean_loss(self) -> float:
        """Long-run fraction of attempts lost."""
        return self.p_bad * self.loss_bad + (1.0 - self.p_bad) * self.loss_good


@dataclass(frozen=True)
class LinkProfile:
    """One radio channel: PHY, MAC, packetisation, latency, loss, queue and channel access.

    Times in seconds, rates in bit/s, sizes in bytes. Derived sizes and times are properties
    (``mss_bytes``, ``aifs_s``, ``mean_backoff_s``, ``ack_s``); the airtime equations are in
    :mod:`netem.model`.
    """

    name: str
    description: str = ""
    access: Access = "csma"
    phy_rate_bps: float = 6e6
    basic_rate_bps: float = 6e6  # MAC ACKs: the highest basic rate <= the data rate
    preamble_s: float = 32e-6
    signal_s: float = 8e-6
    symbol_s: float = 8e-6  # 0: no symbol rounding (bits / rate)
    service_bits: int = 16
    tail_bits: int = 6
    mac_header_bytes: int = 26
    fcs_bytes: int = 4
    llc_bytes: int = 8
    ip_tcp_header_bytes: int = 40
    mtu_bytes: int = 1500
    ack_bytes: int = 14
    slot_s: float = 13e-6
    sifs_s: float = 32e-6
    aifsn: int = 6
    cw_min: int = 15
    cw_max: int = 1023
    retry_limit: int = 7
    rto_s: float = 0.2  # a frame dropped after retry_limit: TCP resends it after its min RTO
    base_latency_s: float = 0.002
    jitter_s: float = 0.0  # latency uniform in base ± jitter (as netem's delay d j), >= 0
    loss: float = 0.0  # i.i.d. per-attempt frame loss
    gilbert_elliott: GilbertElliott | None = None
    queue_bytes: int = 4 * 1024 * 1024  # per sender: socket buffer + interface queue
    service_fraction: float = 1.0
    sync_interval_s: float = 0.1

    def __post_init__(self) -> None:
        if not self.phy_rate_bps > 0 or not self.basic_rate_bps > 0:
            raise ValueError(f"{self.name}: rates must be > 0")
        if self.mtu_bytes <= self.ip_tcp_header_bytes:
            raise ValueError(f"{self.name}: mtu_bytes must exceed ip_tcp_header_bytes")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"{self.name}: loss must be in [0, 1), got {self.loss}")
        if not 0.0 < self.service_fraction <= 1.0:
            raise ValueError(f"{self.name}: service_fraction must be in (0, 1]")
        if self.base_latency_s < 0 or self.jitter_s < 0 or self.queue_bytes <= 0:
            raise ValueError(f"{self.name}: latency, jitter must be >= 0 and queue_bytes > 0")
        if self.cw_min < 0 or self.cw_max < self.cw_min or self.retry_limit < 0:
            raise ValueError(f"{self.name}: need 0 <= cw_min <= cw_max and retry_limit >= 0")

    @property
    def ideal(self) -> bool:
        """No shaping at all (infinite rate): transfers take no time."""
        return math.isinf(self.phy_rate_bps)

    @property
    def mss_bytes(self) -> int:
        """TCP payload bytes per MTU-sized packet (1460 for 1500 - 40)."""
        return self.mtu_bytes - self.ip_tcp_header_bytes

    @property
    def frame_overhead_bytes(self) -> int:
        """Bytes added to a segment's payload on the air: IP/TCP, LLC, MAC header, FCS."""
        return self.ip_tcp_header_bytes + self.llc_bytes + self.mac_header_bytes + self.fcs_bytes

    @property
    def aifs_s(self) -> float:
        """AIFS = SIFS + AIFSN x slot (110 µs for AC_BE at 10 MHz); 0 when scheduled."""
        return self.sifs_s + self.aifsn * self.slot_s if self.access == "csma" else 0.0

    @property
    def mean_backoff_s(self) -> float:
        """Mean first-attempt backoff of a lone sender, CWmin / 2 slots (97.5 µs)."""
        return self.cw_min / 2 * self.slot_s if self.access == "csma" else 0.0

    @property
    def frame_loss(self) -> float:
        """Long-run probability that one attempt is lost on the channel (not by collision)."""
        ge = self.gilbert_elliott.mean_loss if self.gilbert_elliott else 0.0
        return 1.0 - (1.0 - self.loss) * (1.0 - ge)

    @property
    def ack_s(self) -> float:
        """SIFS + the MAC ACK at the basic rate (32 + 64 µs at 6 Mbit/s); 0 when scheduled."""
        if self.access != "csma":
            return 0.0
        bits = self.service_bits + 8 * self.ack_bytes + self.tail_bits
        return self.sifs_s + self._ppdu_s(bits, self.basic_rate_bps)

    def _ppdu_s(self, bits: int, rate_bps: float) -> float:
        """PHY duration of ``bits`` (SERVICE + PSDU + tail) at ``rate_bps``: preamble, SIGNAL
        and whole OFDM symbols (N_DBPS = rate x symbol time data bits per symbol)."""
        if self.symbol_s <= 0:
            return self.preamble_s + self.signal_s + bits / rate_bps
        per_symbol = rate_bps * self.symbol_s  # 48 bits at 6 Mbit/s, 8 µs
        symbols = math.ceil(bits / per_symbol - 1e-9)
        return self.preamble_s + self.signal_s + symbols * self.symbol_s
