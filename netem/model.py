"""The link model, pure: how long N bytes take over a :class:`~netem.profile.LinkProfile`.

Nothing here sleeps, opens a socket or draws a random number; :mod:`netem.medium` samples the
same equations frame by frame, and the tests check both against hand computations.

Packetisation. N bytes of a TCP stream travel as ``ceil(N / MSS)`` segments, MSS = MTU - 40
(1460 B); every segment is one MAC frame.

Airtime of one frame carrying L payload bytes (802.11-2016 §17.4.3, 10 MHz OFDM)::

    PSDU   = L + 40 (IPv4 + TCP) + 8 (LLC/SNAP) + 26 (QoS MAC header) + 4 (FCS)     bytes
    T_data = T_preamble + T_SIGNAL + T_sym * ceil((16 + 8 * PSDU + 6) / N_DBPS)
             = 32 µs + 8 µs + 8 µs * ceil(...),   N_DBPS = rate * T_sym (48 at 6 Mbit/s)
    T_ack  = SIFS + T_preamble + T_SIGNAL + T_sym * ceil((16 + 8 * 14 + 6) / N_DBPS(basic))
    T_s    = AIFS + T_data + T_ack,   AIFS = SIFS + AIFSN * slot = 32 + 6 * 13 = 110 µs

so a 1460 B segment at 6 Mbit/s costs 110 + 2096 + 96 = 2302 µs plus the backoff, and a lone
sender's mean backoff is CWmin / 2 = 7.5 slots = 97.5 µs: 2399.5 µs per 1460 B, a goodput of
4.87 Mbit/s, and 250 kB take 172 frames = 0.413 s.

Contention: Bianchi's saturated DCF model (G. Bianchi, "Performance analysis of the IEEE
802.11 distributed coordination function", IEEE JSAC 18(3), 2000, eqs. 7, 9, 13), with the
channel's frame loss folded into the failure probability as in the usual extension
(a failed attempt, by collision or by loss, doubles the window the same way)::

    tau = 2 / (W + 1 + p W sum_{i<m} (2p)^i),   W = CWmin + 1,  m = log2((CWmax + 1) / W)
    p   = 1 - (1 - tau)^(n - 1) (1 - p_e)                     (solved by bisection on tau)
    P_tr = 1 - (1 - tau)^n,   P_s = n tau (1 - tau)^(n - 1) / P_tr

The medium time spent per attempt that does not collide, besides its own T_s, is the idle
slots and collisions around it, ``((1 - P_tr) slot + P_tr (1 - P_s) T_c) / (P_tr P_s)``
(T_c = T_s of a full-size frame: the sender waits out its ACK timeout); a frame is delivered
after ``1 / (1 - p_e)`` such attempts on average. For one sender (p_e = 0) this is exactly
the mean backoff above. k senders with equal transfers share the medium round-robin (CSMA
gives each station the same chance per contention round), so each one's transfer takes about
k times as long, a little more for the collisions.

Scheduled access (LTE-V2X, NR-V2X sidelink) has no AIFS, backoff, ACK or collisions: the
medium is still shared (airtime serialised across senders), a lost transport block is resent
(HARQ) at the same cost.

IEEE 1609.4 alternating access: frame exchanges are placed into the service windows
(:mod:`netem.profile`); ``predict`` walks them, from a given phase of the sync interval or
averaged over phases.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

from netem.profile import LinkProfile

__all__ = [
    "Contention",
    "Prediction",
    "contention",
    "frame_cost_s",
    "frame_s",
    "goodput_bps",
    "latency_only",
    "mean_latency_s",
    "predict",
    "segments",
    "service_window",
    "vehicles_per_channel",
]

_PHASES = 16  # phases of the sync interval averaged over when predict gets no phase


def segments(profile: LinkProfile, nbytes: int) -> list[int]:
    """TCP payload bytes of each MAC frame that carries ``nbytes`` (all MSS but the last)."""
    if nbytes < 0:
        raise ValueError(f"nbytes must be >= 0, got {nbytes}")
    full, last = divmod(nbytes, profile.mss_bytes)
    return [profile.mss_bytes] * full + ([last] if last else [])


def frame_s(profile: LinkProfile, payload_bytes: int) -> float:
    """PHY duration (s) of the data frame carrying ``payload_bytes`` of TCP payload: preamble,
    SIGNAL and whole OFDM symbols (csma), or the bits at the PHY rate (scheduled)."""
    if profile.ideal:
        return 0.0
    psdu = payload_bytes + profile.frame_overhead_bytes
    return profile._ppdu_s(
        profile.service_bits + 8 * psdu + profile.tail_bits, profile.phy_rate_bps
    )


def exchange_s(profile: LinkProfile, payload_bytes: int) -> float:
    """One attempt's medium time without backoff: AIFS + data frame + SIFS + ACK (T_s)."""
    if profile.ideal:
        return 0.0
    return profile.aifs_s + frame_s(profile, payload_bytes) + profile.ack_s


@dataclass(frozen=True)
class Contention:
    """Bianchi's fixed point for ``senders`` saturated stations.

    ``tau``: P(a station transmits in a slot); ``p_fail``: P(an attempt fails, collision or
    loss); ``overhead_s``: idle slots and collisions per non-colliding attempt (s).
    """

    senders: int
    tau: float
    p_fail: float
    overhead_s: float

    @property
    def attempts(self) -> float:
        """Mean attempts per delivered frame (1 + retransmissions)."""
        return 1.0 / (1.0 - self.p_fail)


def _tau(p: float, w: int, m: int) -> float:
    """Bianchi eq. 7 in the form without the 0/0 at p = 1/2."""
    return 2.0 / (w + 1 + p * w * sum((2 * p) ** i for i in range(m)))


@functools.lru_cache(maxsize=1024)
def contention(profile: LinkProfile, senders: int = 1) -> Contention:
    """Solve Bianchi's model for ``senders`` (>= 1) active stations (see the module doc)."""
    if senders < 1:
        raise ValueError(f"senders must be >= 1, got {senders}")
    pe = profile.frame_loss
    if profile.access != "csma" or profile.ideal:
        return Contention(senders, 1.0, pe, 0.0)
    w = profile.cw_min + 1
    m = max(0, round(math.log2((profile.cw_max + 1) / w)))

    def fail(tau: float) -> float:
        return 1.0 - (1.0 - tau) ** (senders - 1) * (1.0 - pe)

    lo, hi = 0.0, 1.0  # tau - _tau(fail(tau)) is increasing in tau: bisection
    for _ in range(100):
        mid = (lo + hi) / 2
        if mid - _tau(fail(mid), w, m) > 0:
            hi = mid
        else:
            lo = mid
    tau = (lo + hi) / 2
    p_tr = 1.0 - (1.0 - tau) ** senders
    p_s = senders * tau * (1.0 - tau) ** (senders - 1) / p_tr
    t_c = exchange_s(profile, profile.mss_bytes)
    overhead = ((1.0 - p_tr) * profile.slot_s + p_tr * (1.0 - p_s) * t_c) / (p_tr * p_s)
    return Contention(senders, tau, fail(tau), overhead)


def frame_cost_s(profile: LinkProfile, payload_bytes: int, senders: int = 1) -> float:
    """Mean medium time (s) to deliver one frame of ``payload_bytes`` with ``senders`` active:
    (T_s + contention overhead) per attempt, 1 / (1 - p_e) attempts, plus the TCP RTO of the
    frames the MAC drops after ``retry_limit`` retries."""
    if profile.ideal:
        return 0.0
    c = contention(profile, senders)
    pe = profile.frame_loss
    per_attempt = exchange_s(profile, payload_bytes) + c.overhead_s
    dropped = pe ** (profile.retry_limit + 1)
    return per_attempt / (1.0 - pe) + dropped * profile.rto_s


def service_window(profile: LinkProfile, t: float) -> tuple[float, float]:
    """The service window ``(start, end)`` (s, same clock as ``t``) holding ``t``, or the next
    one when ``t`` falls in a CCH interval (IEEE 1609.4); ``(-inf, inf)`` when continuous."""
    if profile.service_fraction >= 1.0:
        return (-math.inf, math.inf)
    period = profile.sync_interval_s
    k = math.floor(t / period)
    start = (k + 1 - profile.service_fraction) * period
    end = (k + 1) * period
    if t < start:
        return (start, end)
    if t >= end:  # float rounding at a boundary
        return (start + period, end + period)
    return (start, end)


def _place(profile: LinkProfile, t: float, duration: float) -> float:
    """Start time of an exchange of ``duration`` s ready at ``t``: the first instant >= t from
    which it ends inside a service window."""
    start, end = service_window(profile, t)
    t = max(t, start)
    if t + duration <= end + 1e-12:
        return t
    start, _ = service_window(profile, end)
    return start


def mean_latency_s(profile: LinkProfile) -> float:
    """Mean one-way latency (s): base, with jitter uniform in ± jitter clamped at 0."""
    base, j = profile.base_latency_s, profile.jitter_s
    if j <= base:
        return base
    return (base + j) ** 2 / (4 * j)


@dataclass(frozen=True)
class Prediction:
    """Mean time for each of ``senders`` senders to move ``nbytes`` (s).

    ``airtime_s``: medium time of the sender's own frames (AIFS, backoff, data, ACK, their
    share of the collisions, and the retransmissions); ``queue_s``: waiting for the medium
    (the other senders' frames, 1609.4 control-channel intervals);
    ``total_s = queue_s + airtime_s + latency_s``, the mean over the senders under fair
    (round-robin) sharing; ``makespan_s``: until the last sender's last byte arrives, which
    is set by the medium time of all frames alone. CSMA shares fairly only on average: a
    station that just won draws from CWmin again and tends to win again (802.11's short-term
    unfairness), so with many senders some finish early and the measured mean lies below
    ``total_s`` (by 15 % at 10 senders); the makespan holds within a few per cent.
    """

    nbytes: int
    senders: int
    frames: int
    airtime_s: float
    queue_s: float
    latency_s: float
    total_s: float
    makespan_s: float

    @property
    def goodput_bps(self) -> float:
        """This sender's payload rate over the transfer (bit/s)."""
        return 8 * self.nbytes / self.total_s if self.total_s > 0 else math.inf


def _finish_times(profile: LinkProfile, sizes: list[int], senders: int, t0: float) -> list[float]:
    """When each sender's last frame ends (s after t0), frames sent round-robin."""
    if not sizes:
        return [0.0] * senders
    full = frame_cost_s(profile, sizes[0], senders)
    last = frame_cost_s(profile, sizes[-1], senders)
    head = senders * (len(sizes) - 1)  # every frame but each sender's last, all of cost `full`
    if profile.service_fraction >= 1.0:
        return [head * full + (j + 1) * last for j in range(senders)]
    t = t0
    while head:  # identical frames: fill each service window arithmetically
        t = _place(profile, t, full)
        _, end = service_window(profile, t)
        fit = min(head, max(1, math.floor((end - t) / full + 1e-9)))
        t += fit * full
        head -= fit
    ends = []
    for _ in range(senders):
        t = _place(profile, t, last) + last
        ends.append(t - t0)
    return ends


def predict(
    profile: LinkProfile, nbytes: int, senders: int = 1, *, phase_s: float | None = None
) -> Prediction:
    """Mean transfer time of ``nbytes`` for each of ``senders`` senders that start together
    on one shared medium, each moving ``nbytes`` (see the module doc for the equations).

    ``phase_s``: where in the 1609.4 sync interval the transfers start (alternating access
    only); ``None`` averages over the interval.
    """
    if senders < 1:
        raise ValueError(f"senders must be >= 1, got {senders}")
    sizes = segments(profile, nbytes)
    latency = mean_latency_s(profile)
    own = sum(frame_cost_s(profile, s, senders) for s in sizes)  # its fair share per frame
    if profile.service_fraction < 1.0 and phase_s is None:
        period = profile.sync_interval_s
        phases = [period * i / _PHASES for i in range(_PHASES)]
    else:
        phases = [phase_s or 0.0]
    runs = [_finish_times(profile, sizes, senders, p) for p in phases]
    finish = sum(sum(r) / senders for r in runs) / len(runs)
    last = sum(max(r) for r in runs) / len(runs)
    airtime = min(own, finish)
    return Prediction(
        nbytes=nbytes,
        senders=senders,
        frames=len(sizes),
        airtime_s=airtime,
        queue_s=finish - airtime,
        latency_s=latency,
        total_s=finish + latency,
        makespan_s=last + latency,
    )


def latency_only(profile: LinkProfile) -> LinkProfile:
    """``profile`` with an infinite rate: only its latency and jitter are left (to add them
    in userspace beside a kernel that shapes the rate but has no netem qdisc)."""
    return replace(
        profile,
        name=f"{profile.name}-latency",
        phy_rate_bps=math.inf,
        basic_rate_bps=math.inf,
        loss=0.0,
        gilbert_elliott=None,
        service_fraction=1.0,
    )


def goodput_bps(profile: LinkProfile, senders: int = 1) -> float:
    """Long-run TCP payload rate (bit/s) the whole medium carries with ``senders`` active
    (full-size frames; 1609.4 service fraction applied)."""
    if profile.ideal:
        return math.inf
    cost = frame_cost_s(profile, profile.mss_bytes, senders)
    return 8 * profile.mss_bytes / cost * profile.service_fraction


def vehicles_per_channel(
    profile: LinkProfile, uplink_bytes: int, downlink_bytes: int = 0, rate_hz: float = 1.0
) -> int:
    """Most vehicles one channel carries when each sends ``uplink_bytes`` and receives
    ``downlink_bytes`` ``rate_hz`` times a second: the largest n whose medium time
    n * rate * (frames of one upload + one answer, costed with n contenders) fits the service
    time. Returns a large sentinel (10**6) for the ideal link."""
    if profile.ideal:
        return 10**6

    def load(n: int) -> float:
        per_vehicle = sum(frame_cost_s(profile, s, n) for s in segments(profile, uplink_bytes))
        per_vehicle += sum(frame_cost_s(profile, s, n) for s in segments(profile, downlink_bytes))
        return n * rate_hz * per_vehicle

    if load(1) > profile.service_fraction:
        return 0
    lo, hi = 1, 2
    while load(hi) <= profile.service_fraction and hi < 10**6:
        lo, hi = hi, hi * 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if load(mid) <= profile.service_fraction else (lo, mid)
    return lo
