"""Fused training inputs: pose-noise augmentation moves the neighbours, never the targets."""

from __future__ import annotations

import numpy as np
import torch

from fcooper.frames import Frame, Label
from fcooper.lab.fused_inputs import TrainInput, make_train_input, vary_intensity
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


def _input(
    mode: str, noise: tuple[float, float], intensity_aug: float = 0.0, height_aug: float = 0.0
) -> TrainInput:
    torch.manual_seed(0)
    det = Detector(get_preset("tiny")).eval()
    rng = np.random.default_rng(0)
    with torch.no_grad():
        return make_train_input(
            det, _sample(), mode, rng, torch.Generator(), 5, noise, intensity_aug, height_aug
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


def test_vary_intensity_changes_only_intensity_within_0_1_every_way() -> None:
    points = _car_points(8.0, 2.0, 0)
    seen = set()
    for seed in range(40):
        varied = vary_intensity(points, np.random.default_rng(seed))
        np.testing.assert_array_equal(varied[:, :3], points[:, :3])
        assert varied.dtype == np.float32 and 0.0 <= varied[:, 3].min() <= varied[:, 3].max() <= 1
        i = varied[:, 3]
        seen.add("zeros" if not i.any() else "constant" if np.ptp(i) == 0 else "varied")
        assert not np.array_equal(i, points[:, 3])
    assert seen == {"zeros", "constant", "varied"}


def test_intensity_augmentation_moves_the_features_not_the_targets_and_0_is_off() -> None:
    clean, off = _input("none", (0.0, 0.0)), _input("none", (0.0, 0.0), 0.0)
    torch.testing.assert_close(clean.spatial, off.spatial)  # 0 draws nothing: runs replay
    varied = _input("none", (0.0, 0.0), 1.0)
    assert not torch.equal(varied.spatial, clean.spatial)
    torch.testing.assert_close(varied.gt, clean.gt)


def test_height_augmentation_moves_points_and_targets_together() -> None:
    clean = _input("none", (0.0, 0.0))
    for mode in ("none", "vff", "raw"):
        base, moved = _input(mode, (0.0, 0.0)), _input(mode, (0.0, 0.0), height_aug=0.3)
        dz = float(moved.gt[0, 2] - base.gt[0, 2])
        assert 0.0 < abs(dz) <= 0.3  # the car moved in z, nowhere else
        torch.testing.assert_close(moved.gt[:, [0, 1, 3, 4, 5, 6]], base.gt[:, [0, 1, 3, 4, 5, 6]])
        assert not torch.equal(moved.spatial, base.spatial)  # the points moved with it
    torch.testing.assert_close(_input("none", (0.0, 0.0), height_aug=0.0).spatial, clean.spatial)
