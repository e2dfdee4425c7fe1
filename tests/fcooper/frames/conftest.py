"""Fixtures for the frame-directory tests: small valid scenes written with the public writers."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fcooper.frames import (
    Frame,
    Label,
    PoseNoise,
    SceneInfo,
    write_frame,
    write_labels,
    write_scene,
)

MakeFrame = Callable[..., Frame]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


@pytest.fixture
def make_frame(rng: np.random.Generator) -> MakeFrame:
    """``make_frame(vehicle_id, index, n=50, noisy=False)``: random but valid frame."""

    def make(vehicle_id: str, index: int, n: int = 50, noisy: bool = False) -> Frame:
        xyz = rng.normal(0.0, 20.0, size=(n, 3))
        intensity = rng.uniform(0.0, 1.0, size=(n, 1))
        points = np.hstack([xyz, intensity]).astype(np.float32)
        pose = rng.normal(0.0, 50.0, size=6)
        noise = None
        if noisy:
            noise = PoseNoise(sigma_m=0.1, sigma_deg=0.5, true_pose=rng.normal(0.0, 50.0, size=6))
        return Frame(
            vehicle_id, index, t=index * 0.1 + 1e-3 / 3, points=points, pose=pose, pose_noise=noise
        )

    return make


@pytest.fixture
def scene() -> SceneInfo:
    return SceneInfo(
        name="road-0",
        lidar="vlp16",
        rate_hz=10.0,
        origin=(48.1, 11.5, 520.0),
        scenario="multi_lane",
        seed=3,
    )


@pytest.fixture
def labels() -> list[Label]:
    return [
        Label(
            "car0", np.array([1.0, 2.0, 0.8, 4.5, 1.9, 1.6, 0.3]), "car", {"car0": 0, "car1": 17}
        ),
        Label("obj7", np.array([-10.5, 3.25, 0.9, 4.2, 1.8, 1.5, -3.1]), "car", {}),
    ]


@pytest.fixture
def scene_dir(tmp_path: Path, scene: SceneInfo, make_frame: MakeFrame, labels: list[Label]) -> Path:
    """A valid two-car directory: car0 frames 0-2 (frame 1 noisy), car1 frames 1-2, labels 0-1."""
    root = tmp_path / "scene"
    write_scene(root, scene)
    for index in range(3):
        write_frame(root, make_frame("car0", index, noisy=index == 1))
    for index in (1, 2):
        write_frame(root, make_frame("car1", index))
    write_labels(root, 0, labels)
    write_labels(root, 1, [])
    return root


# ---- KITTI object-benchmark files, written the way the dataset writes them -------------------

# A made-up but realistic calibration: the LiDAR sits 0.27 m behind and 0.08 m above the camera
# (KITTI's rig), R0_rect turns by about half a degree. Written with 12 significant digits as
# KITTI does (``%e``-style numbers).
KITTI_P2 = np.array(
    [[721.5, 0.0, 609.6, 44.86], [0.0, 721.5, 172.9, 0.216], [0.0, 0.0, 1.0, 0.00275]]
)
_C, _S = np.cos(0.008), np.sin(0.008)
KITTI_R0 = np.array([[_C, 0.0, _S], [0.0, 1.0, 0.0], [-_S, 0.0, _C]])
# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward), plus the offset.
KITTI_TR = np.array([[0.0, -1.0, 0.0, -0.004], [0.0, 0.0, -1.0, -0.076], [1.0, 0.0, 0.0, -0.27]])


def _numbers(values: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in np.asarray(values, dtype=np.float64).ravel())


def write_kitti_calib(path: Path) -> None:
    lines = [
        f"P0: {_numbers(KITTI_P2)}",
        f"P1: {_numbers(KITTI_P2)}",
        f"P2: {_numbers(KITTI_P2)}",
        f"P3: {_numbers(KITTI_P2)}",
        f"R0_rect: {_numbers(KITTI_R0)}",
        f"Tr_velo_to_cam: {_numbers(KITTI_TR)}",
        f"Tr_imu_to_velo: {_numbers(np.hstack([np.eye(3), np.zeros((3, 1))]))}",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n\n")


def kitti_line(cls: str, box: np.ndarray) -> str:
    """The ``label_2`` line of a LiDAR-frame box ``(x, y, z, l, w, h, yaw)``, computed from
    KITTI's definition independently of the reader: bottom centre in the rectified camera,
    ``ry`` the heading about the camera's y axis."""
    x, y, z, length, w, h, yaw = box
    T = np.eye(4)
    T[:3, :3] = KITTI_R0
    T = T @ np.vstack([KITTI_TR, [0.0, 0.0, 0.0, 1.0]])
    bottom = T @ np.array([x, y, z - h / 2, 1.0])
    heading = T[:3, :3] @ np.array([np.cos(yaw), np.sin(yaw), 0.0])
    ry = np.arctan2(-heading[2], heading[0])
    alpha = ry - np.arctan2(bottom[0], bottom[2])
    return (
        f"{cls} 0.00 0 {alpha:.2f} 100.00 150.00 200.00 250.00 {h:.2f} {w:.2f} {length:.2f} "
        f"{bottom[0]:.2f} {bottom[1]:.2f} {bottom[2]:.2f} {ry:.2f}"
    )


def write_kitti(
    root: Path,
    index: int,
    points: np.ndarray,
    objects: list[tuple[str, np.ndarray]],
    dont_care: list[tuple[float, float, float, float]] = (),  # type: ignore[assignment]
) -> None:
    """``root/{velodyne,label_2,calib}/<index>`` as KITTI ships them."""
    name = f"{index:06d}"
    (root / "velodyne").mkdir(parents=True, exist_ok=True)
    np.asarray(points, dtype="<f4").tofile(root / "velodyne" / f"{name}.bin")
    write_kitti_calib(root / "calib" / f"{name}.txt")
    lines = [kitti_line(cls, box) for cls, box in objects]
    lines += [
        f"DontCare -1 -1 -10 {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} -1 -1 -1 -1000 -1000 -1000 -10"
        for x1, y1, x2, y2 in dont_care
    ]
    (root / "label_2").mkdir(parents=True, exist_ok=True)
    (root / "label_2" / f"{name}.txt").write_text("\n".join(lines) + "\n")


@pytest.fixture
def kitti_writer() -> Callable[..., None]:
    """:func:`write_kitti`, for tests (conftest modules cannot be imported by name)."""
    return write_kitti
