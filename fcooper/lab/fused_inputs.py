"""Training inputs for one receiver sample under a fusion mode (paper's "same model" assumption).

Fused training lets one set of weights serve every mode: each sample draws a mode and a random
subset of 1..K neighbours, and its ground truth is re-derived for exactly that fleet (own truth
for ``none``; cooperative truth over the chosen neighbours otherwise). Augmentation is a random
rotation about z of the receiver frame (plus a mirror and scale for the point-level modes, whose
features are all computed after the augmentation); for ``vff``/``sff`` the neighbours'
features are computed in their own frames and the rotation goes into their ``T_r_s``.

Pose-noise augmentation perturbs every vehicle's *believed* pose the way GPS/IMU drift does in
the simulator (N(0, sigma) per axis and per angle, sigma drawn uniformly up to the configured
maximum for each sample), so the links the fusion uses are slightly wrong while the targets stay
in the receiver's true frame: the model learns to tolerate misaligned neighbours.

Intensity augmentation (``intensity_aug``: the probability, per vehicle cloud of a sample)
replaces a cloud's intensity column the ways another sensor, another material model or
another dataset would (:func:`vary_intensity`): a constant, uniform noise, an affine change
with noise, or zeros. Our simulator's reflectance is a signature the detector can learn as a
shortcut (issue #16: a constant or random intensity multiplies its false positives), which
real LiDARs do not share.

Height augmentation (``height_aug``: the largest shift, metres) moves the receiver's sensor up
or down by ``dz ~ U(-h, h)`` per sample: its points and its targets move by ``-dz`` in z and
the neighbours' links with them, as a LiDAR mounted ``dz`` higher (another car, another rig)
would see the same street. The simulator mounts every sensor at 1.73 m; real rigs sit from
about 1.5 m (a low roof) to 2 m and more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from fcooper.edge import SentMap, fuse
from fcooper.geometry import (
    perturb_pose,
    pose_to_matrix,
    relative_transform,
    transform_boxes,
    transform_points,
)
from fcooper.lab.samples import GroundTruth, Sample, receiver_truth
from fcooper.model import Detector

__all__ = ["TrainInput", "make_train_input", "vary_intensity"]

Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrainInput:
    """spatial: (S, H, W) map the RPN sees; gt / ignore: (G, 7) / (I, 7) in the same frame."""

    spatial: torch.Tensor
    gt: torch.Tensor
    ignore: torch.Tensor


def _boxes(
    boxes: npt.NDArray[np.float64], T: Matrix, scale: float, mirror: bool, dz: float
) -> torch.Tensor:
    b = boxes.copy()
    if mirror:
        b[:, 1] *= -1
        b[:, 6] *= -1
    b = transform_boxes(b, T)
    b[:, :6] *= scale
    b[:, 2] += dz
    return torch.from_numpy(b).float()


def _augmentation(yaw: float, scale: float, mirror: bool, dz: float = 0.0) -> Matrix:
    """``(4, 4)``: mirror in y (if asked), then rotate by ``yaw`` about z, then scale xyz, then
    shift z by ``dz`` — the point augmentation as one matrix, so a sender's cloud can take it
    with its ``T_r_s``."""
    M = np.diag([1.0, -1.0 if mirror else 1.0, 1.0, 1.0])
    S = np.diag([scale, scale, scale, 1.0])
    S[2, 3] = dz
    return S @ pose_to_matrix([0.0, 0.0, 0.0, 0.0, 0.0, yaw]) @ M


def vary_intensity(
    points: npt.NDArray[np.float32], rng: np.random.Generator
) -> npt.NDArray[np.float32]:
    """``points (N, 4)`` with the intensity column replaced, one of four ways drawn evenly: a
    constant ~ U(0, 1); uniform noise U(0, 1) per point; ``clip(a * i + b + noise)`` with
    ``a`` log-uniform in [0.2, 5], ``b`` ~ U(-0.2, 0.2), Gaussian noise of sigma ~ U(0, 0.1);
    zeros. xyz is untouched; the result is a new array in [0, 1]."""
    out = points.copy()
    n, way = len(points), int(rng.integers(4))
    if way == 0:
        out[:, 3] = rng.uniform()
    elif way == 1:
        out[:, 3] = rng.uniform(0.0, 1.0, n)
    elif way == 2:
        a = math.exp(rng.uniform(math.log(0.2), math.log(5.0)))
        noisy = a * points[:, 3] + rng.uniform(-0.2, 0.2) + rng.normal(0.0, rng.uniform(0, 0.1), n)
        out[:, 3] = np.clip(noisy, 0.0, 1.0)
    else:
        out[:, 3] = 0.0
    return out


def make_train_input(
    detector: Detector,
    sample: Sample,
    mode: str,
    rng: np.random.Generator,
    generator: torch.Generator,
    min_points: int,
    pose_noise: tuple[float, float] = (0.0, 0.0),
    intensity_aug: float = 0.0,
    height_aug: float = 0.0,
) -> TrainInput:
    """The augmented spatial map and targets of ``sample`` under ``mode``; ``pose_noise`` is the
    largest (metres, degrees) sigma of the believed-pose perturbation (fused modes only);
    ``intensity_aug`` the probability that each vehicle's intensity is varied
    (:func:`vary_intensity`), ``height_aug`` the largest shift of the receiver's sensor height
    (metres); either at 0 draws nothing from ``rng``, so older runs replay exactly."""
    point_level = mode in ("none", "raw")
    yaw = rng.uniform(-math.pi / 4, math.pi / 4)
    scale = float(rng.uniform(0.95, 1.05)) if point_level else 1.0
    mirror = point_level and bool(rng.random() < 0.5)
    peers = list(sample.neighbours) if mode != "none" else []
    if peers:
        k = int(rng.integers(1, len(peers) + 1))
        peers = [peers[i] for i in sorted(rng.choice(len(peers), size=k, replace=False))]
    receiver = sample.receiver
    clouds_in = [receiver.points, *(f.points for f in peers)]
    if intensity_aug > 0:
        clouds_in = [
            vary_intensity(c, rng) if rng.random() < intensity_aug else c for c in clouds_in
        ]
    own_points, peer_points = clouds_in[0], clouds_in[1:]
    rule = GroundTruth.OWN if not peers else GroundTruth.COOPERATIVE
    gt, ignore = receiver_truth(
        receiver,
        sample.labels,
        detector.config.grid,
        min_points,
        rule,
        tuple(f.vehicle_id for f in peers),
    )
    poses = [np.asarray(f.pose, dtype=np.float64) for f in [receiver, *peers]]
    if peers and (pose_noise[0] > 0 or pose_noise[1] > 0):
        u = rng.uniform()  # this sample's share of the largest sigma
        sigma_m, sigma_rad = pose_noise[0] * u, math.radians(pose_noise[1]) * u
        poses = [perturb_pose(p, sigma_m, sigma_rad, rng) for p in poses]
    T_world_r = pose_to_matrix(poses[0])
    links = [relative_transform(T_world_r, pose_to_matrix(p)) for p in poses[1:]]
    # The RPN's input through the edge's own fusion (fcooper.edge.fuse), with gradients on.
    dz = float(rng.uniform(-height_aug, height_aug)) if height_aug > 0 else 0.0
    M = _augmentation(yaw, scale, mirror, dz)
    moved = [M @ T for T in links]
    if point_level:
        own = transform_points(own_points, M)
        clouds = list(zip(peer_points, moved, strict=True))
        spatial = fuse(detector, "points", own, clouds, generator=generator)[0]
    else:
        own_table = detector.voxel_features(
            detector.voxelize(torch.from_numpy(transform_points(own_points, M)), generator)
        )
        others = [
            detector.voxel_features(detector.voxelize(torch.from_numpy(p), generator))
            for p in peer_points
        ]
        if mode == "vff":
            tables = list(zip(others, moved, strict=True))
            spatial = fuse(detector, "voxel", own_table, tables, tol=0.1)[0]
        else:  # one batch through the middle layers, as BatchNorm saw it in training
            maps = detector.spatial_features([own_table, *others])
            sent = [(SentMap(m), L) for m, L in zip(maps[1:], moved, strict=True)]
            spatial = fuse(detector, "spatial", maps[0], sent)[0]
    A = pose_to_matrix([0.0, 0.0, 0.0, 0.0, 0.0, yaw])
    return TrainInput(
        spatial, _boxes(gt, A, scale, mirror, dz), _boxes(ignore, A, scale, mirror, dz)
    )
