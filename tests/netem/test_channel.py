"""SharedChannel in real time: two senders take twice as long each; schedule, not sleeps."""

from __future__ import annotations

import asyncio
import random
import time

import numpy as np
import pytest

from netem import SharedChannel, Transfer, get_profile, predict
from netem.errors import LinkError, QueueFullError

DSRC27 = get_profile("dsrc-27")


@pytest.mark.asyncio
async def test_one_transfer_takes_the_modelled_time() -> None:
    channel = SharedChannel(DSRC27, random.Random(0))
    start = time.monotonic()
    t = await channel.transmit(100_000, sender="car0", direction="up")
    wall = time.monotonic() - start
    model = predict(DSRC27, 100_000).total_s
    assert isinstance(t, Transfer) and t.nbytes == 100_000 and t.frames == 69
    assert t.total_s == pytest.approx(model, rel=0.03)
    assert t.total_s == pytest.approx(t.queue_s + t.airtime_s + t.latency_s)
    assert wall == pytest.approx(t.total_s, abs=0.005)  # really waited, no more


@pytest.mark.asyncio
async def test_two_senders_share_the_medium() -> None:
    channel = SharedChannel(DSRC27, np.random.default_rng(1))  # numpy generators work too
    alone = (await channel.transmit(150_000, sender="car0")).total_s
    start = time.monotonic()
    both = await asyncio.gather(
        channel.transmit(150_000, sender="car0", direction="up"),
        channel.transmit(150_000, sender="car1", direction="up"),
    )
    wall = time.monotonic() - start
    for t in both:
        assert 1.8 < t.total_s / alone < 2.3
        assert t.queue_s > 0.35 * t.total_s  # waiting for the other one
    assert wall == pytest.approx(max(t.total_s for t in both), abs=0.005)


@pytest.mark.asyncio
async def test_uplink_and_downlink_share_one_half_duplex_medium() -> None:
    channel = SharedChannel(DSRC27, 2)
    alone = (await channel.transmit(150_000, sender="car0")).total_s
    up, down = await asyncio.gather(
        channel.transmit(150_000, sender="car0", direction="up"),
        channel.transmit(150_000, sender="car0", direction="down"),
    )
    assert up.total_s > 1.7 * alone and down.total_s > 1.7 * alone


@pytest.mark.asyncio
async def test_late_wakeups_do_not_accumulate() -> None:
    """Many small transfers in a row take the modelled sum, not sum + n x sleep overshoot."""
    channel = SharedChannel(get_profile("nr-v2x"), 3)
    # Each await resumes after the delivery timer: the wall time can only exceed the sum of
    # the transfers by the event loop's wake-up latency, which is small per transfer. A busy
    # moment of the box can add one late wake-up (52 ms once, in a clean-clone CI run):
    # accumulation fails every try, a busy moment one, so this too gets three.
    overshoots = []
    for _ in range(3):
        start = time.monotonic()
        ts = [await channel.transmit(1_000, sender="car0") for _ in range(20)]
        overshoots.append(abs(time.monotonic() - start - sum(t.total_s for t in ts)))
        if overshoots[-1] <= 0.03:
            break
    assert min(overshoots) <= 0.03, overshoots
    # 1000 deliveries, each a wake-up: accumulated overshoot would be 1000 x 0.1-1 ms, far past
    # the margin, which leaves room for one late wake-up on a busy 2-core box (13 ms seen: the
    # 10 ms margin failed 1 run in 13). A burst while the box is busy with something else can
    # still run late (0.55 s once, in the full suite): accumulation fails every try, a busy
    # moment one, so the burst gets three.
    gaps = []
    for _ in range(3):
        t0 = time.monotonic()
        futures = [
            channel.submit(1_000, sender="car1", stream=f"s{len(gaps)}") for _ in range(1_000)
        ]
        done = await asyncio.gather(*futures)
        gaps.append(abs(max(t.total_s for t in done) - (time.monotonic() - t0)))
        if gaps[-1] <= 0.05:
            break
    assert min(gaps) <= 0.05, gaps


@pytest.mark.asyncio
async def test_bad_calls() -> None:
    channel = SharedChannel(get_profile("dsrc-6"), 0)
    with pytest.raises(LinkError, match="direction"):
        await channel.transmit(10, sender="car0", direction="sideways")  # type: ignore[arg-type]
    with pytest.raises(QueueFullError):
        await channel.transmit(10**9, sender="car0")
    with pytest.raises(LinkError, match="nbytes"):
        await channel.transmit(-1, sender="car0")
