"""Fused training inputs: pose-noise augmentation moves the neighbours, never the targets."""

from __future__ import annotations

import numpy as np
import torch

from fcooper.frames import Frame, Label
from fcooper.lab.fused_inputs import TrainInput, make_train_input
from fcooper.lab.samples import Sample
from fcooper.model import Detector, get_preset


def _car_points(x: float, y: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-0.5, 0.5, (400, 3)) * [3.9, 1.6, 1.5] + [x, y, -0.9]
    return np.hstack([xyz, rng.uniform(0, 1, (400, 1))]).astype(np.float32)


def _sample() -> Sample:
    # Receiver at the origin, neighbour 6 m ahead; one car both see.
    label = Label("a", np.array([8.0, 2.0, 0.8, 3.9, 1.6, 1.5, 0.0]), "car", {"r": 50, "s": 50})
    receiver = Frame("r", 0, 0.0, _car_points(8.0, 2.0, 0), np.array([0, 0, 1.7, 0, 0, 0.0]))
    sender = Frame("s", 0, 0.0, _car_points(2.0, 2.0, 1), np.array([6, 0, 1.7, 0, 0, 0.0]))
    empty = np.zeros((0, 7))
    return Sample(receiver, empty, empty, (sender,), "hand", "hand", "vlp16", (label,))


def _input(mode: str, noise: tuple[float, float]) -> TrainInput:
    torch.manual_seed(0)
    det = Detector(get_preset("tiny")).eval()
    with torch.no_grad():
        return make_train_input(
            det, _sample(), mode, np.random.default_rng(0), torch.Generator(), 5, noise
        )


def test_pose_noise_perturbs_fused_features_but_not_targets() -> None:
    clean, again = _input("vff", (0.0, 0.0)), _input("vff", (0.0, 0.0))
    torch.testing.assert_close(clean.spatial, again.spatial)
    noisy = _input("vff", (0.5, 2.0))
    assert not torch.equal(clean.spatial, noisy.spatial)
    torch.testing.assert_close(clean.gt, noisy.gt)
    assert len(clean.gt) == 1  # the car both see is the one target, in the true frame
    # A single vehicle has no links to perturb: noise changes nothing.
    torch.testing.assert_close(
        _input("none", (0.0, 0.0)).spatial, _input("none", (0.5, 2.0)).spatial
    )
