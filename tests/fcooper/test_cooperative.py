"""Cooperative detection: every fusion mode runs through the real detector stages."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from fcooper.cooperative import FUSION_MODES, CooperativeDetector, FusionSettings
from fcooper.errors import ConfigError
from fcooper.frames import Frame, PoseNoise
from fcooper.model import Detector, get_preset


def _frame(vid: str, x: float, t: float = 0.0, seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed)
    pts = np.column_stack(
        [rng.uniform(-12, 12, (3000, 2)), rng.uniform(-2.5, 0.5, 3000), rng.uniform(0, 1, 3000)]
    ).astype(np.float32)
    return Frame(vid, 0, t, pts, np.array([x, 0.0, 1.7, 0.0, 0.0, 0.0]))


@pytest.fixture(scope="module")
def coop() -> CooperativeDetector:
    torch.manual_seed(0)
    # Untrained: no score threshold, so that every mode produces boxes to compare.
    return CooperativeDetector(Detector(replace(get_preset("tiny"), score_threshold=0.0)))


def test_without_neighbours_every_mode_equals_single_vehicle(coop: CooperativeDetector) -> None:
    me = _frame("car0", 0.0)
    alone = coop.detect(me, [], "none")
    assert len(alone) > 0
    for mode in FUSION_MODES:
        out = coop.detect(me, [], mode)
        torch.testing.assert_close(out.boxes, alone.boxes)
        torch.testing.assert_close(out.scores, alone.scores)


def test_neighbours_change_the_result(coop: CooperativeDetector) -> None:
    me, other = _frame("car0", 0.0), _frame("car1", 5.0, seed=1)
    alone = coop.detect(me, [other], "none")
    for mode in ("vff", "sff", "raw", "late"):
        out = coop.detect(me, [other], mode)
        assert out.boxes.shape[1] == 7
        assert not (len(out) == len(alone) and torch.equal(out.scores, alone.scores)), mode


def _skips(coop: CooperativeDetector, me: Frame, others: list[Frame]) -> dict[str, str]:
    result = coop.run(me, others, "vff")
    return {s.vehicle_id: s.reason for s in result.skipped} | dict.fromkeys(result.fused, "fused")


def test_neighbour_selection_by_range_and_skew() -> None:
    coop = CooperativeDetector(
        Detector(get_preset("tiny")), FusionSettings(comm_range=50, max_skew=0.05)
    )
    me = _frame("car0", 0.0)
    others = [
        _frame("car0", 0.0),
        _frame("near", 30.0),
        _frame("far", 80.0),
        _frame("late", 10.0, t=0.2),
    ]
    assert _skips(coop, me, others) == {
        "car0": "own_id",
        "near": "fused",
        "far": "range",
        "late": "skew",
    }


def test_pose_gate_skips_neighbours_whose_pose_is_not_trusted() -> None:
    def noisy(vid: str, sigma_m: float, sigma_deg: float) -> Frame:
        f = _frame(vid, 10.0)
        return replace(f, pose_noise=PoseNoise(sigma_m, sigma_deg, f.pose))

    gated = CooperativeDetector(Detector(get_preset("tiny")), FusionSettings(pose_gate=(0.3, 1.0)))
    me = _frame("car0", 0.0)
    others = [
        noisy("good", 0.1, 0.5),
        noisy("gps", 0.5, 0.5),
        noisy("imu", 0.1, 2.0),
        _frame("x", 5),
    ]
    assert _skips(gated, me, others) == {
        "good": "fused",
        "gps": "pose_gate",
        "imu": "pose_gate",
        "x": "fused",
    }
    ungated = CooperativeDetector(gated.detector)
    assert set(_skips(ungated, me, others).values()) == {"fused"}
    lost = replace(me, pose_noise=PoseNoise(1.0, 0.0, me.pose))  # the receiver itself is lost
    assert set(_skips(gated, lost, others).values()) == {"pose_gate"}


def test_codec_round_trip_changes_nothing_at_f32(coop: CooperativeDetector) -> None:
    me, other = _frame("car0", 0.0), _frame("car1", 5.0, seed=1)
    direct = CooperativeDetector(coop.detector, codec=False)
    for mode in FUSION_MODES:
        a, b = coop.detect(me, [other], mode), direct.detect(me, [other], mode)
        assert torch.equal(a.boxes, b.boxes) and torch.equal(a.scores, b.scores), mode


def test_channel_selection_reduces_the_neighbours_payload_only(coop: CooperativeDetector) -> None:
    me, other = _frame("car0", 0.0), _frame("car1", 5.0, seed=1)
    S = coop.detector.config.spatial_channels
    picky = CooperativeDetector(coop.detector, channels=[0, 1])
    assert len(picky.upload(other, "spatial").payload.channels) == 2  # type: ignore[union-attr]
    assert len(picky.upload(me, "spatial", whole=True).payload.channels) == S  # type: ignore[union-attr]
    assert not torch.equal(
        picky.detect(me, [other], "sff").scores, coop.detect(me, [other], "sff").scores
    )


def test_unknown_mode(coop: CooperativeDetector) -> None:
    with pytest.raises(ConfigError, match="unknown fusion mode"):
        coop.detect(_frame("car0", 0.0), [], "early")
