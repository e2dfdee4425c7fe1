"""The simulated medium (virtual time) against the model, and its queue and stream rules."""

from __future__ import annotations

import random
import statistics
from dataclasses import replace

import pytest

from netem import get_profile, predict
from netem.errors import QueueFullError
from netem.medium import EDGE_STATION, Medium, Message
from netem.profile import LinkProfile

DSRC6 = get_profile("dsrc-6")


def _run(
    profile: LinkProfile, nbytes: int, senders: int, seed: int = 0, t0: float = 0.0
) -> list[Message]:
    medium = Medium(profile, random.Random(seed))
    msgs = [medium.submit(t0, f"car{i}", nbytes)[0] for i in range(senders)]
    medium.advance(1e9)
    return msgs


def _took(msg: Message) -> float:
    assert msg.delivered_s is not None
    return msg.delivered_s - msg.submitted_s


def _at(msg: Message) -> float:
    assert msg.delivered_s is not None
    return msg.delivered_s


def test_one_sender_matches_the_model() -> None:
    (msg,) = _run(DSRC6, 250_000, 1)
    assert msg.delivered_s is not None and msg.frames == 172 and msg.retransmissions == 0
    # Only the backoff draws and the jitter differ from the mean.
    assert _took(msg) == pytest.approx(predict(DSRC6, 250_000).total_s, rel=0.01)


def test_two_senders_take_twice_as_long_each() -> None:
    one = _run(DSRC6, 250_000, 1)[0]
    both = _run(DSRC6, 250_000, 2)
    t1 = _took(one)
    for msg in both:
        assert 1.85 < (_took(msg)) / t1 < 2.25
    assert sum(m.retransmissions for m in both) > 0  # equal backoff counters collide


@pytest.mark.parametrize("senders", [2, 5, 10])
def test_makespan_matches_bianchi(senders: int) -> None:
    """All bytes through the medium: within 5 % of the saturated model."""
    ends = [max(_at(m) for m in _run(DSRC6, 200_000, senders, s)) for s in range(3)]
    model = predict(DSRC6, 200_000, senders).makespan_s
    assert statistics.mean(ends) == pytest.approx(model, rel=0.05)


def test_loss_costs_retransmissions_as_modelled() -> None:
    lossy = replace(DSRC6, loss=0.2)
    msgs = _run(lossy, 1_000_000, 1, seed=3)
    assert msgs[0].retransmissions / msgs[0].frames == pytest.approx(0.25, rel=0.15)
    took = _took(msgs[0])
    assert took == pytest.approx(predict(lossy, 1_000_000).total_s, rel=0.05)


def test_seeded_runs_repeat_exactly() -> None:
    a = [_at(m) for m in _run(DSRC6, 50_000, 3, seed=7)]
    b = [_at(m) for m in _run(DSRC6, 50_000, 3, seed=7)]
    c = [_at(m) for m in _run(DSRC6, 50_000, 3, seed=8)]
    assert a == b and a != c


def test_a_late_sender_waits_for_the_frame_on_the_air() -> None:
    medium = Medium(DSRC6, random.Random(0))
    first, _ = medium.submit(0.0, "car0", 1460)
    second, done = medium.submit(1e-4, "car1", 1460)  # during car0's round
    assert done == [first]  # car0's round started before: committed, ends in the future
    assert first.done_s is not None and first.done_s > 1e-4
    medium.advance(1.0)
    assert first.done_s is not None and second.done_s is not None
    assert second.done_s - first.done_s == pytest.approx(2302e-6, abs=16 * 13e-6)


def test_downlinks_share_the_edge_station_and_the_medium() -> None:
    medium = Medium(DSRC6, random.Random(0))
    up, _ = medium.submit(0.0, "car0", 100_000)
    down, _ = medium.submit(0.0, EDGE_STATION, 100_000)
    medium.advance(10.0)
    alone = predict(DSRC6, 100_000).total_s
    assert _at(up) > 1.8 * alone and _at(down) > 1.8 * alone


def test_queue_is_bounded() -> None:
    small = replace(DSRC6, queue_bytes=10_000)
    medium = Medium(small, random.Random(0))
    medium.submit(0.0, "car0", 8_000)
    with pytest.raises(QueueFullError, match="car0"):
        medium.submit(0.0, "car0", 4_000)
    medium.submit(0.0, "car1", 8_000)  # another radio, another queue
    medium.advance(1.0)
    medium.submit(1.0, "car0", 10_000)  # delivered bytes free the queue


def test_a_stream_fills_frames_across_messages() -> None:
    medium = Medium(DSRC6, random.Random(0))
    parts = [medium.submit(0.0, "car0", 1000, stream="s")[0] for _ in range(3)]
    loose = [medium.submit(0.0, "car1", 1000)[0] for _ in range(3)]
    medium.advance(1.0)
    # 3000 B in three frames: 1000 + 460 | 540 + 920 | 80 (the frames each message rides in)
    assert [m.frames for m in parts] == [1, 2, 2]
    assert [m.frames for m in loose] == [1, 1, 1]  # separate messages: one frame each
    delivered = [_at(m) for m in parts]
    assert delivered == sorted(delivered)  # a stream is never reordered by jitter


def test_ideal_and_empty_transfers_are_immediate() -> None:
    medium = Medium(get_profile("ideal"), random.Random(0))
    msg, done = medium.submit(5.0, "car0", 10**8)
    assert done == [msg] and msg.delivered_s == 5.0
    medium = Medium(DSRC6, random.Random(0))
    msg, done = medium.submit(5.0, "car0", 0)
    assert done == [msg] and msg.airtime_s == 0.0
