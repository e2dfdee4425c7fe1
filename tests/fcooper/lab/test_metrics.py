"""AP and matching, checked against a slow, obviously correct reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcooper.lab.metrics import average_precision, match_frame


def _reference_ap(scores: np.ndarray, tp: np.ndarray, num_gt: int) -> float:
    """Area under the interpolated PR curve, computed point by point with plain loops."""
    ranked = sorted(zip(scores.tolist(), tp.tolist(), strict=True), key=lambda p: (-p[0], p[1]))
    precisions, recalls = [], []
    hits = 0
    for k, (_, hit) in enumerate(ranked, start=1):
        hits += hit
        precisions.append(hits / k)
        recalls.append(hits / num_gt)
    area, previous = 0.0, 0.0
    for i, r in enumerate(recalls):
        best = max(precisions[i:])  # interpolated precision at this recall
        area += (r - previous) * best
        previous = r
    return area


def test_perfect_and_empty_cases() -> None:
    assert average_precision([0.9, 0.8], [True, True], 2) == pytest.approx(1.0)
    assert average_precision([], [], 3) == 0.0  # no detections
    assert math.isnan(average_precision([0.9], [False], 0))  # no ground truth
    assert average_precision([0.9, 0.8], [False, False], 2) == 0.0
    # One of two cars found with precision 1: AP 0.5.
    assert average_precision([0.9], [True], 2) == pytest.approx(0.5)


def test_ties_are_ranked_pessimistically() -> None:
    # A TP and an FP with the same score: the FP counts first, whatever the input order.
    a = average_precision([0.5, 0.5], [True, False], 1)
    b = average_precision([0.5, 0.5], [False, True], 1)
    assert a == b == pytest.approx(0.5)


def test_matches_reference_on_random_rankings() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        d = int(rng.integers(1, 40))
        scores = rng.integers(0, 10, d) / 10.0  # many ties
        tp = rng.random(d) < 0.5
        num_gt = int(tp.sum() + rng.integers(0, 5)) or 1
        assert average_precision(scores, tp, num_gt) == pytest.approx(
            _reference_ap(scores, tp, num_gt)
        )


def _car(x: float, y: float, yaw: float = 0.0) -> list[float]:
    return [x, y, -1.0, 4.0, 1.8, 1.5, yaw]


def test_match_frame_greedy_by_score() -> None:
    gts = np.array([_car(0, 0), _car(10, 0)])
    dets = np.array([_car(0.3, 0), _car(0.1, 0), _car(10, 0.2), _car(30, 0)])
    m = match_frame(dets, [0.5, 0.9, 0.8, 0.7], gts, threshold=0.7)
    # Sorted by score: 0.9 (0.1 m off) takes car 0, 0.8 takes car 1, 0.7 is an FP, 0.5 duplicates.
    assert m.scores.tolist() == [0.9, 0.8, 0.7, 0.5]
    assert m.tp.tolist() == [True, True, False, False]
    assert m.matched.tolist() == [0, 1, -1, -1]


def test_match_frame_ignored_boxes_and_empties() -> None:
    truck = np.array([[20.0, 0, -0.5, 10.0, 2.5, 3.2, 0.0]])
    m = match_frame([_car(20, 0)], [0.9], np.zeros((0, 7)), 0.7, ignore_boxes=truck)
    assert m.ignored.tolist() == [True] and m.tp.tolist() == [False]
    empty = match_frame(np.zeros((0, 7)), [], [_car(0, 0)], 0.7)
    assert empty.tp.size == 0
