"""Rotated NMS against a slow, obviously correct loop."""

from __future__ import annotations

import numpy as np
import shapely
import torch
from shapely.geometry import Polygon

from fcooper.geometry import bev_corners
from fcooper.model import rotated_nms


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


def test_matches_slow_loop() -> None:
    rng = np.random.default_rng(3)
    n = 120
    boxes = np.column_stack(
        [
            rng.uniform(0, 15, (n, 2)),
            np.zeros(n),
            rng.uniform(2, 5, n),
            rng.uniform(1, 2, n),
            np.ones(n),
            rng.uniform(-3, 3, n),
        ]
    )
    scores = rng.uniform(0, 1, n).round(2)  # rounding creates ties
    for thr in (0.0, 0.1, 0.5):
        fast = rotated_nms(torch.from_numpy(boxes).float(), torch.from_numpy(scores).float(), thr)
        assert fast.tolist() == _slow_nms(boxes.astype(np.float32).astype(np.float64), scores, thr)


def test_empty_and_single() -> None:
    assert rotated_nms(torch.zeros((0, 7)), torch.zeros(0), 0.1).numel() == 0
    one = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0]])
    assert rotated_nms(one, torch.tensor([0.9]), 0.1).tolist() == [0]
