"""Channel ranking by zeroing, selections, and storing the ranking in the manifest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from fcooper.frames import Frame
from fcooper.lab.channels import rank_channels
from fcooper.lab.samples import Sample
from fcooper.model import Detector, get_preset
from fcooper.model.weights import load_detector, save_weights, update_manifest
from fcooper.reducers import channel_range, top_k


def _sample(seed: int) -> Sample:
    rng = np.random.default_rng(seed)
    pts = np.column_stack(
        [rng.uniform(-12, 12, (2000, 2)), rng.uniform(-2.5, 0.5, 2000), rng.uniform(0, 1, 2000)]
    ).astype(np.float32)
    frame = Frame("car0", 0, 0.0, pts, np.zeros(6))
    gt = np.array([[5.0, 2.0, -0.9, 3.9, 1.6, 1.5, 0.0]])
    return Sample(frame, gt, np.zeros((0, 7)), (), "s", "x", "vlp16")


def test_rank_channels_is_a_permutation(tmp_path: Path) -> None:
    torch.manual_seed(0)
    det = Detector(get_preset("tiny"))
    order, increase = rank_channels(det, [_sample(0), _sample(1)])
    assert sorted(order) == list(range(det.config.spatial_channels))
    assert increase == sorted(increase, reverse=True)
    path = tmp_path / "tiny.pt"
    save_weights(det, path, {})
    update_manifest(path, {"channel_ranking": order})
    assert load_detector(path).manifest["channel_ranking"] == order


def test_selections() -> None:
    assert channel_range(55, 58) == (55, 56, 57, 58)
    assert top_k([7, 3, 9, 1], 3) == (3, 7, 9)
