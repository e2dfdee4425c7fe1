"""KITTI velodyne folders, labels and calibration (fcooper.frames.kitti, fcooper.frames.camera)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fcooper.errors import FrameError
from fcooper.frames import CameraView, KittiSource, SceneInfo, open_frames, write_points_bin
from fcooper.geometry import points_in_boxes


def _velodyne(root: Path, indices: tuple[int, ...]) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(1)
    clouds = {}
    for i in indices:
        cloud = np.hstack([rng.normal(0, 10, (20 + i, 3)), rng.uniform(0, 1, (20 + i, 1))])
        clouds[i] = cloud.astype(np.float32)
        write_points_bin(root / "velodyne" / f"{i:06d}.bin", clouds[i])
    return clouds


@pytest.mark.parametrize("open_velodyne_itself", [False, True])
def test_reads_velodyne_folder(tmp_path: Path, open_velodyne_itself: bool) -> None:
    seq = tmp_path / "seq05"
    clouds = _velodyne(seq, (0, 1, 3))
    (seq / "velodyne" / "README.txt").write_text("ignored")
    (seq / "calib.txt").write_text("ignored")
    root = seq / "velodyne" if open_velodyne_itself else seq

    source = open_frames(root)
    assert isinstance(source, KittiSource)
    assert source.root == root
    assert source.scene == SceneInfo(name="seq05", lidar="hdl64", rate_hz=10.0)
    assert source.vehicle_ids == ("ego",)
    assert source.indices() == source.indices("ego") == (0, 1, 3)
    frame = source.read("ego", 3)
    assert frame.vehicle_id == "ego" and frame.index == 3
    assert frame.t == pytest.approx(0.3)
    assert np.array_equal(frame.pose, np.zeros(6)) and frame.pose_noise is None
    assert frame.points.tobytes() == clouds[3].tobytes()
    assert list(source.frames_at(1)) == ["ego"]
    assert source.frames_at(2) == {}
    assert source.labels(0) is None


def test_bad_bin_names_the_file(tmp_path: Path) -> None:
    _velodyne(tmp_path, (0,))
    bad = tmp_path / "velodyne" / "000001.bin"
    bad.write_bytes(b"\x00" * 17)
    source = open_frames(tmp_path)
    with pytest.raises(FrameError, match="17 bytes is not a multiple of 16") as info:
        source.read("ego", 1)
    assert str(bad) in str(info.value)


def test_non_numeric_bin_name(tmp_path: Path) -> None:
    _velodyne(tmp_path, (0,))
    (tmp_path / "velodyne" / "scan.bin").write_bytes(b"")
    with pytest.raises(FrameError, match="not a frame file name"):
        open_frames(tmp_path)


def test_empty_velodyne_folder_is_not_kitti(tmp_path: Path) -> None:
    (tmp_path / "velodyne").mkdir()
    with pytest.raises(FrameError, match="no recognisable frame layout"):
        open_frames(tmp_path)


# ---- label_2 + calib ---------------------------------------------------------------------------

CAR = np.array([12.0, 2.5, -0.9, 4.2, 1.8, 1.5, 0.4])
VAN = np.array([20.0, -6.0, -0.7, 5.0, 2.0, 2.0, -2.0])


def _car_points(box: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    local = rng.uniform(-0.45, 0.45, size=(n, 3)) * box[3:6]
    c, s = np.cos(box[6]), np.sin(box[6])
    xy = local[:, :2] @ np.array([[c, s], [-s, c]]) + box[:2]
    return np.hstack([xy, local[:, 2:3] + box[2], rng.uniform(0, 1, (n, 1))])


@pytest.fixture
def kitti_dir(tmp_path: Path, kitti_writer: Any) -> Path:
    rng = np.random.default_rng(3)
    cloud = np.vstack(
        [
            _car_points(CAR, 40, rng),
            _car_points(VAN, 12, rng),
            np.hstack([rng.uniform(-30, 30, (200, 2)), np.full((200, 1), -1.7), np.ones((200, 1))]),
        ]
    )
    root = tmp_path / "training"
    kitti_writer(root, 7, cloud, [("Car", CAR), ("Van", VAN)], [(500.0, 160.0, 560.0, 200.0)])
    return root


def test_labels_are_converted_to_lidar_boxes(kitti_dir: Path) -> None:
    source = open_frames(kitti_dir)
    assert isinstance(source, KittiSource) and source.labels_own_cars is False
    labels = source.labels(7)
    assert labels is not None and [label.cls for label in labels] == ["car", "van"]
    for label, truth in zip(labels, (CAR, VAN), strict=True):
        # The line is written with 2 decimals, as KITTI's are.
        assert label.box[:6] == pytest.approx(truth[:6], abs=0.02)
        assert np.cos(label.box[6] - truth[6]) == pytest.approx(1.0, abs=1e-3)
    # No hit counts in KITTI labels: they are counted in the cloud.
    assert labels[0].points == {"ego": 40} and labels[1].points == {"ego": 12}
    assert source.has_labels(7)


def test_view_is_the_camera_with_its_dont_care_boxes(kitti_dir: Path) -> None:
    source = open_frames(kitti_dir)
    view = source.view(7)
    assert isinstance(view, CameraView)
    assert (view.width, view.height) == (1242.0, 375.0)
    assert view.dont_care.tolist() == [[500.0, 160.0, 560.0, 200.0]]
    ahead, behind, beside = [15.0, 0.0, -0.8], [-15.0, 0.0, -0.8], [0.0, 15.0, -0.8]
    assert view.sees([ahead, behind, beside]).tolist() == [True, False, False]
    # A car straight ahead projects around u = 610; its image box must hit that pixel column.
    box = view.image_boxes([[15.0, 0.0, -0.8, 4.0, 1.8, 1.5, 0.0]])[0]
    assert box[0] < 610 < box[2] and box[1] < 173 < box[3]
    # A small distant box projecting into the DontCare region is excluded, the car is not.
    u, _ = view.project([[60.0, 6.0, -0.5]])
    assert 500 < u[0, 0] < 560
    far = [60.0, 6.0, -0.5, 1.0, 0.8, 0.8, 0.0]
    assert view.excludes([far, CAR, [-15.0, 0.0, -0.8, 4, 1.8, 1.5, 0]]).tolist() == [
        True,
        False,
        True,
    ]


def test_image_size_comes_from_the_png(kitti_dir: Path) -> None:
    png = b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\rIHDR" + (1224).to_bytes(4, "big")
    png += (370).to_bytes(4, "big") + b"\x08\x02\x00\x00\x00"
    (kitti_dir / "image_2").mkdir()
    (kitti_dir / "image_2" / "000007.png").write_bytes(png)
    view = open_frames(kitti_dir).view(7)
    assert view is not None and (view.width, view.height) == (1224.0, 370.0)


def test_frame_without_label_file_has_no_labels(kitti_dir: Path) -> None:
    write_points_bin(kitti_dir / "velodyne" / "000008.bin", np.zeros((3, 4), np.float32))
    source = open_frames(kitti_dir)
    assert source.indices() == (7, 8)
    assert source.labels(8) is None and source.view(8) is None and not source.has_labels(8)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda p: p.write_text("Car 0 0 0 1 2 3\n"), "line 1: 7 fields, expected 15"),
        (
            lambda p: p.write_text("Car 0 0 0 1 2 3 4 1.5 x 4 1 2 3 0\n"),
            "line 1 \\(Car\\): not a number",
        ),
        (lambda p: p.write_text("Car 0 0 0 1 2 3 4 0 1.8 4 1 2 3 0\n"), "sizes h w l must be > 0"),
    ],
)
def test_malformed_label_names_the_file(kitti_dir: Path, edit: Any, message: str) -> None:
    label = kitti_dir / "label_2" / "000007.txt"
    edit(label)
    with pytest.raises(FrameError, match=message) as info:
        open_frames(kitti_dir).labels(7)
    assert str(label) in str(info.value)


def test_missing_or_malformed_calib_names_the_file(kitti_dir: Path) -> None:
    calib = kitti_dir / "calib" / "000007.txt"
    calib.write_text(calib.read_text().replace("R0_rect", "R9_rect"))
    with pytest.raises(FrameError, match="missing calibration R0_rect") as info:
        open_frames(kitti_dir).labels(7)
    assert str(calib) in str(info.value)
    calib.write_text("P2: 1 2 3\n")
    with pytest.raises(FrameError, match="P2 must have 12 numbers"):
        open_frames(kitti_dir).view(7)
    calib.unlink()
    with pytest.raises(FrameError, match="missing file") as info:
        open_frames(kitti_dir).labels(7)
    assert str(calib) in str(info.value)


REALDATA = Path(
    os.environ.get("FCOOPER_REALDATA", Path(__file__).parents[3] / "../shared/realdata")
)


@pytest.mark.skipif(
    not (REALDATA / "kitti/training/label_2").is_dir(),
    reason=f"real KITTI frames not found at {REALDATA}/kitti/training (set FCOOPER_REALDATA)",
)
def test_real_kitti_cars_hold_their_points() -> None:
    """On the real frames, the points around each labelled car (0.3 m margin, ground cut off)
    fall inside its converted box; a box turned by 90 degrees would hold about a quarter.

    On the 14 frames 94 % do in all; in 000006 and 004139 82 % (cars beside a kerb, a hedge
    or another car: the margin takes in their points), 94-100 % in the others."""
    source = open_frames(REALDATA / "kitti/training")
    inside = around = 0
    for index in source.indices():
        points = source.read("ego", index).points
        frame_inside = frame_around = 0
        for label in source.labels(index) or []:
            if label.cls != "car":
                continue
            margin = label.box + np.array([0.0, 0.0, 0.05, 0.6, 0.6, -0.1, 0.0])
            near = points_in_boxes(points, margin[None])[0]
            frame_around += int(near.sum())
            frame_inside += int((near & points_in_boxes(points, label.box[None])[0]).sum())
            assert source.view(index).sees(label.box[None, :3])[0]  # type: ignore[union-attr]
        assert frame_around < 50 or frame_inside / frame_around > 0.75, index
        inside, around = inside + frame_inside, around + frame_around
    assert around > 500 and inside / around > 0.9
