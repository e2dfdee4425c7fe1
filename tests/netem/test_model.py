"""The link model against hand computations (802.11p, 10 MHz; docs/link.md)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from netem import PROFILES, get_profile, predict, vehicles_per_channel
from netem.errors import UnknownProfileError
from netem.model import (
    contention,
    exchange_s,
    frame_cost_s,
    frame_s,
    goodput_bps,
    latency_only,
    mean_latency_s,
    segments,
    service_window,
)
from netem.profile import GilbertElliott, LinkProfile

DSRC6 = get_profile("dsrc-6")


def test_frame_airtime_by_hand() -> None:
    # 1460 B payload + 40 IP/TCP + 8 LLC + 26 MAC + 4 FCS = 1538 B PSDU;
    # 16 + 8 * 1538 + 6 = 12326 bits / 48 per symbol -> 257 symbols of 8 µs, + 40 µs.
    assert frame_s(DSRC6, 1460) == pytest.approx(40e-6 + 257 * 8e-6)
    # ACK: 16 + 112 + 6 = 134 bits -> 3 symbols; SIFS 32 µs before it.
    assert DSRC6.ack_s == pytest.approx(32e-6 + 40e-6 + 3 * 8e-6)
    assert DSRC6.aifs_s == pytest.approx(32e-6 + 6 * 13e-6)
    assert exchange_s(DSRC6, 1460) == pytest.approx(110e-6 + 2096e-6 + 96e-6)
    # One sender: + CWmin / 2 = 7.5 slots of backoff.
    assert frame_cost_s(DSRC6, 1460) == pytest.approx(2399.5e-6)
    # 27 Mbit/s: 216 bits per symbol -> 58 symbols; ACK at 12 Mbit/s: 96 bits, 2 symbols.
    dsrc27 = get_profile("dsrc-27")
    assert frame_s(dsrc27, 1460) == pytest.approx(40e-6 + 58 * 8e-6)
    assert dsrc27.ack_s == pytest.approx(32e-6 + 40e-6 + 2 * 8e-6)


def test_packetisation() -> None:
    assert segments(DSRC6, 0) == []
    assert segments(DSRC6, 1460) == [1460]
    assert segments(DSRC6, 3000) == [1460, 1460, 80]
    with pytest.raises(ValueError, match="nbytes"):
        segments(DSRC6, -1)


def test_250_kb_at_dsrc6_takes_0_41_s() -> None:
    p = predict(DSRC6, 250_000)
    assert p.frames == 172  # 171 full frames + 340 B (418 B PSDU: 3366 bits, 71 symbols)
    hand = 171 * 2399.5e-6 + (110e-6 + 40e-6 + 71 * 8e-6 + 96e-6 + 97.5e-6) + 0.002
    assert p.total_s == pytest.approx(hand)
    assert 0.40 < p.total_s < 0.42
    assert p.queue_s == pytest.approx(0.0)
    assert p.total_s == pytest.approx(p.queue_s + p.airtime_s + p.latency_s)
    assert goodput_bps(DSRC6) == pytest.approx(8 * 1460 / 2399.5e-6)  # 4.87 Mbit/s


def test_two_senders_take_about_twice_as_long_each() -> None:
    one, two = predict(DSRC6, 250_000), predict(DSRC6, 250_000, senders=2)
    ratio = (two.total_s - two.latency_s) / (one.total_s - one.latency_s)
    assert 2.0 < ratio < 2.15  # twice the airtime, plus some collisions
    assert two.makespan_s >= two.total_s
    assert two.queue_s > 0.4  # half of the time, the other sender is on the air


def test_bianchi_fixed_point() -> None:
    one = contention(DSRC6, 1)
    assert one.tau == pytest.approx(2 / 17) and one.p_fail == 0.0
    assert one.overhead_s == pytest.approx(7.5 * 13e-6)
    ten = contention(DSRC6, 10)
    # The fixed point: p = 1 - (1 - tau)^(n-1), tau = 2 / (W + 1 + p W sum (2p)^i).
    assert ten.p_fail == pytest.approx(1 - (1 - ten.tau) ** 9)
    tau = 2 / (17 + ten.p_fail * 16 * sum((2 * ten.p_fail) ** i for i in range(6)))
    assert ten.tau == pytest.approx(tau, rel=1e-9)
    costs = [frame_cost_s(DSRC6, 1460, n) for n in (1, 2, 5, 10, 20, 50)]
    assert costs == sorted(costs)  # contention grows with the senders


def test_loss_costs_retransmissions() -> None:
    lossy = replace(DSRC6, loss=0.1)
    # n = 1: tau from p = p_e; a frame takes 1 / (1 - p_e) attempts.
    c = contention(lossy, 1)
    per_attempt = exchange_s(lossy, 1460) + (1 - c.tau) / c.tau * 13e-6
    assert frame_cost_s(lossy, 1460) == pytest.approx(per_attempt / 0.9, rel=1e-6)
    ge = GilbertElliott(p_gb=0.1, p_bg=0.4, loss_good=0.0, loss_bad=0.5)
    assert ge.p_bad == pytest.approx(0.2) and ge.mean_loss == pytest.approx(0.1)
    assert replace(DSRC6, gilbert_elliott=ge).frame_loss == pytest.approx(0.1)
    with pytest.raises(ValueError, match="p_gb"):
        GilbertElliott(p_gb=1.5, p_bg=0.1)


def test_alternating_access_waits_for_the_service_channel() -> None:
    alt = get_profile("dsrc-6-alternating")
    assert alt.service_fraction == pytest.approx(0.46)
    assert service_window(alt, 0.01) == pytest.approx((0.054, 0.1))
    assert service_window(alt, 0.07) == pytest.approx((0.054, 0.1))
    # Started at the beginning of a sync interval: 54 ms of CCH first.
    small = predict(alt, 1460, phase_s=0.0)
    assert small.total_s == pytest.approx(0.054 + 2399.5e-6 + 0.002)
    # Bulk: the rate falls to about 46 %.
    bulk, plain = predict(alt, 2_000_000), predict(DSRC6, 2_000_000)
    assert bulk.total_s / plain.total_s == pytest.approx(1 / 0.46, rel=0.03)
    assert goodput_bps(alt) == pytest.approx(0.46 * goodput_bps(DSRC6))


def test_scheduled_and_ideal_presets() -> None:
    lte = get_profile("lte-v2x-20")
    assert lte.aifs_s == 0 and lte.ack_s == 0 and contention(lte, 10).overhead_s == 0
    assert frame_s(lte, 1460) == pytest.approx(8 * (1460 + 40 + 11) / 20e6)
    assert predict(lte, 100_000, 4).total_s == pytest.approx(
        4 * predict(lte, 100_000).total_s - 3 * 0.020, rel=0.01
    )  # airtime x 4, latency once
    ideal = PROFILES["ideal"]
    assert predict(ideal, 10**7, 10).total_s == 0.0 and math.isinf(goodput_bps(ideal))
    only = latency_only(DSRC6)
    assert predict(only, 10**6).total_s == pytest.approx(mean_latency_s(DSRC6))


def test_vehicles_per_channel() -> None:
    # Airtime alone: 29 kB = 20 frames of 2.4 ms = 48 ms, ~20 vehicles; contention lowers it.
    n = vehicles_per_channel(DSRC6, 28_900)
    assert 12 <= n <= 20
    assert vehicles_per_channel(DSRC6, 8_000) > n > vehicles_per_channel(DSRC6, 97_200)
    assert vehicles_per_channel(DSRC6, 3_000_000) == 0
    assert vehicles_per_channel(get_profile("dsrc-27"), 28_900) > n


def test_presets_and_unknown_names() -> None:
    assert {"dsrc-6", "dsrc-27", "dsrc-6-alternating", "lte-v2x-20", "nr-v2x", "ideal"} <= set(
        PROFILES
    )
    assert all(isinstance(p, LinkProfile) and p.name == name for name, p in PROFILES.items())
    with pytest.raises(UnknownProfileError, match="dsrc-6, dsrc-27") as info:
        get_profile("dsrc-9")
    assert isinstance(info.value, ValueError)


def test_profile_checks_its_fields() -> None:
    with pytest.raises(ValueError, match="loss"):
        LinkProfile("x", loss=1.0)
    with pytest.raises(ValueError, match="service_fraction"):
        LinkProfile("x", service_fraction=0.0)
