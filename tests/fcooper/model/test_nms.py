"""Rotated NMS against a slow, obviously correct loop."""

from __future__ import annotations

import numpy as np
import shapely
import torch
from shapely.geometry import Polygon

from fcooper.geometry import bev_corners
from fcooper.model import nms_vote, rotated_nms, vote_boxes


def _slow_nms(boxes: np.ndarray, scores: np.ndarray, thr: float) -> list[int]:
    polys = [Polygon(c) for c in bev_corners(boxes)]
    remaining = sorted(range(len(boxes)), key=lambda i: (-scores[i], i))
    keep: list[int] = []
    for i in remaining:
        ok = True
        for j in keep:
            # Snapped overlay: GEOS's floating one can miss nested boxes with shared edges.
            inter = shapely.intersection(polys[i], polys[j], grid_size=1e-9).area
            if inter / (polys[i].area + polys[j].area - inter) > thr:
                ok = False
                break
        if ok:
            keep.append(i)
    return keep


def _random_boxes(
    rng: np.random.Generator,
    n: int,
    extent: float,
    length: tuple[float, float],
    width: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` overlapping boxes ``(n, 7)`` in an ``extent``-metre square and their scores, rounded
    to 0.01 so that ties occur."""
    boxes = np.column_stack(
        [
            rng.uniform(0, extent, (n, 2)),
            np.zeros(n),
            rng.uniform(*length, n),
            rng.uniform(*width, n),
            np.ones(n),
            rng.uniform(-3, 3, n),
        ]
    )
    return boxes, rng.uniform(0, 1, n).round(2)


def test_matches_slow_loop() -> None:
    boxes, scores = _random_boxes(np.random.default_rng(3), 120, 15.0, (2, 5), (1, 2))
    for thr in (0.0, 0.1, 0.5):
        fast = rotated_nms(torch.from_numpy(boxes).float(), torch.from_numpy(scores).float(), thr)
        assert fast.tolist() == _slow_nms(boxes.astype(np.float32).astype(np.float64), scores, thr)


def test_matches_slow_loop_on_a_street_of_candidate_clusters() -> None:
    """Candidates as a detector leaves them: a dozen around each car of a parked row, cars a
    bumper apart (the rounds of :func:`fcooper.model.nms._greedy` meet long chains)."""
    rng = np.random.default_rng(11)
    cars = np.column_stack([np.arange(40) * 5.2, np.zeros(40)])
    centre = np.repeat(cars, 12, axis=0) + rng.normal(0, 0.6, (480, 2))
    boxes = np.column_stack(
        [
            centre,
            np.zeros(480),
            rng.uniform(3.8, 5.0, 480),
            rng.uniform(1.6, 2.0, 480),
            np.ones(480),
            rng.normal(0, 0.2, 480),
        ]
    )
    scores = rng.uniform(0, 1, 480).round(3)
    for thr in (0.1, 0.5):
        fast = rotated_nms(torch.from_numpy(boxes).float(), torch.from_numpy(scores).float(), thr)
        slow = _slow_nms(boxes.astype(np.float32).astype(np.float64), scores, thr)
        assert fast.tolist() == slow and 30 < len(slow) < 300


def test_empty_and_single() -> None:
    assert rotated_nms(torch.zeros((0, 7)), torch.zeros(0), 0.1).numel() == 0
    one = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0]])
    assert rotated_nms(one, torch.tensor([0.9]), 0.1).tolist() == [0]


def test_box_voting_by_hand() -> None:
    # Two candidates on one car (IoU 0.6), one far away, and the second one turned by pi.
    boxes = torch.tensor(
        [
            [0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.1],
            [0.5, 0.0, 0.2, 4.0, 2.0, 1.5, 0.3 + np.pi],
            [20.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0],
        ]
    )
    scores = torch.tensor([0.75, 0.25, 0.5])
    keep = rotated_nms(boxes, scores, 0.1)
    assert keep.tolist() == [0, 2]
    voted = vote_boxes(boxes, scores, keep, 0.5)
    expected = torch.tensor(
        [[0.125, 0.0, 0.05, 4.0, 2.0, 1.5, 0.15], [20.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]]
    )
    assert torch.allclose(voted, expected, atol=1e-6)
    # Above the candidates' overlap only a box itself votes: NMS output unchanged.
    assert torch.equal(vote_boxes(boxes, scores, keep, 0.7), boxes[keep])
    assert vote_boxes(boxes[:0], scores[:0], keep[:0], 0.5).shape == (0, 7)


def test_nms_vote_is_nms_then_voting() -> None:
    array_boxes, array_scores = _random_boxes(np.random.default_rng(5), 80, 10.0, (3, 5), (1.5, 2))
    boxes, scores = torch.from_numpy(array_boxes).float(), torch.from_numpy(array_scores).float()
    keep = rotated_nms(boxes, scores, 0.1)[:5]
    got_boxes, got_scores = nms_vote(boxes, scores, 0.1, 0.5, limit=5)
    assert torch.equal(got_scores, scores[keep])
    assert torch.equal(got_boxes, vote_boxes(boxes, scores, keep, 0.5))
    assert torch.equal(nms_vote(boxes, scores, 0.1)[0], boxes[rotated_nms(boxes, scores, 0.1)])
    assert nms_vote(boxes[:0], scores[:0], 0.1, 0.5)[0].shape == (0, 7)
