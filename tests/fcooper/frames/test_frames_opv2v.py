"""OPV2V scenarios (fcooper.frames.opv2v): CARLA's left-handed frames into ours."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pypcd4 import PointCloud

from fcooper.errors import FrameError
from fcooper.frames import Opv2vSource, SceneInfo, open_frames
from fcooper.geometry import pose_to_matrix, rotation_matrix, transform_points

M = np.diag([1.0, -1.0, 1.0])


def _carla_matrix(pose: list[float]) -> np.ndarray:
    """CARLA's ``Transform.get_matrix`` (OpenCOOD ``x_to_world``), written out from its
    definition: ``[x, y, z, roll, yaw, pitch]`` in degrees, left-handed world."""
    x, y, z, roll, yaw, pitch = pose
    cy, sy = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    cr, sr = math.cos(math.radians(roll)), math.sin(math.radians(roll))
    cp, sp = math.cos(math.radians(pitch)), math.sin(math.radians(pitch))
    return np.array(
        [
            [cp * cy, cy * sp * sr - sy * cr, -cy * sp * cr - sy * sr, x],
            [sy * cp, sy * sp * sr + cy * cr, -sy * sp * cr + cy * sr, y],
            [sp, -cp * sr, cp * cr, z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _write_cav(
    root: Path,
    cav: str,
    stamp: str,
    lidar_pose: list[float],
    points: np.ndarray,
    vehicles: dict[int, dict[str, list[float]]] | None = None,
) -> None:
    folder = root / cav
    folder.mkdir(parents=True, exist_ok=True)
    PointCloud.from_xyzi_points(points.astype(np.float32)).save(folder / f"{stamp}.pcd")
    doc: dict[str, Any] = {
        # Keys an OPV2V yaml carries that the reader must ignore.
        "camera0": {"cords": [1.0, 2.0, 3.0, 0.0, 0.0, 0.0], "intrinsic": [[1, 0], [0, 1]]},
        "ego_speed": 12.3,
        "true_ego_pos": lidar_pose,
        "lidar_pose": lidar_pose,
        "vehicles": vehicles or {},
    }
    (folder / f"{stamp}.yaml").write_text(yaml.safe_dump(doc))


def _vehicle(
    location: list[float], angle: list[float], center: list[float], extent: list[float]
) -> dict[str, list[float]]:
    return {
        "angle": angle,
        "center": center,
        "extent": extent,
        "location": location,
        "speed": [3.0],
    }


def test_hand_made_cav_and_point(tmp_path: Path) -> None:
    # CAV at CARLA (10, 5, 1.8) with yaw 30 deg; a point 4 m ahead and 1 m to its right
    # (left-handed LiDAR frame: y points right, so (4, 1, 0)).
    _write_cav(
        tmp_path,
        "641",
        "000069",
        [10.0, 5.0, 1.8, 0.0, 30.0, 0.0],
        np.array([[4.0, 1.0, 0.0, 0.6]]),
    )
    source = open_frames(tmp_path)
    assert isinstance(source, Opv2vSource)
    frame = source.read("641", 0)
    # In our frames: the CAV is at (10, -5, 1.8) heading -30 deg (turning right is clockwise),
    # the point is at (4, -1, 0) in its LiDAR frame (y left). 4 m along the heading
    # (cos -30, sin -30) plus 1 m to the right (cos -120, sin -120):
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    expected = np.array([10.0 + 4 * c - s, -5.0 - 4 * s - c, 1.8])
    np.testing.assert_allclose(frame.pose, [10.0, -5.0, 1.8, 0.0, 0.0, -math.radians(30)])
    np.testing.assert_allclose(frame.points, [[4.0, -1.0, 0.0, 0.6]], rtol=1e-6)
    world = transform_points(frame.points, pose_to_matrix(frame.pose))
    np.testing.assert_allclose(world[0, :3], expected, atol=1e-5)
    assert expected == pytest.approx([12.964, -7.866, 1.8], abs=1e-3)


def test_roll_pitch_match_carla_matrix_mirrored(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    carla_pose = [35.0, -12.0, 2.1, 7.0, 141.0, -11.0]  # x, y, z, roll, yaw, pitch (deg)
    pts_l = np.hstack([rng.normal(0, 15, (30, 3)), rng.uniform(0, 1, (30, 1))])
    _write_cav(tmp_path, "650", "000101", carla_pose, pts_l)
    frame = open_frames(tmp_path).read("650", 0)

    T_l = _carla_matrix(carla_pose)
    world_l = pts_l[:, :3].astype(np.float32).astype(np.float64) @ T_l[:3, :3].T + T_l[:3, 3]
    world_ours = transform_points(frame.points.astype(np.float64), pose_to_matrix(frame.pose))
    np.testing.assert_allclose(world_ours[:, :3], world_l @ M, atol=1e-4)
    # The rotation identities behind the reader (module docstring of fcooper.frames.opv2v).
    r, y, p = (math.radians(v) for v in carla_pose[3:])
    np.testing.assert_allclose(T_l[:3, :3], rotation_matrix(-r, -p, y), atol=1e-12)
    np.testing.assert_allclose(M @ T_l[:3, :3] @ M, pose_to_matrix(frame.pose)[:3, :3], atol=1e-12)


def test_labels_hand_made(tmp_path: Path) -> None:
    # Facing CARLA yaw 90 deg (+y left-handed, i.e. -y / south in ours); the box centre is
    # offset (0.1, 0.2, 0.7) in the car's frame: rotated by 90 deg that is (-0.2, 0.1, 0.7).
    car = _vehicle([20.0, -3.0, 0.5], [0.0, 90.0, 0.0], [0.1, 0.2, 0.7], [2.4, 1.0, 0.8])
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, np.zeros((1, 4)), {77: car})
    labels = open_frames(tmp_path).labels(0)
    assert labels is not None and len(labels) == 1
    (label,) = labels
    assert (label.id, label.cls, label.points) == ("77", "car", {})
    np.testing.assert_allclose(label.box, [19.8, 2.9, 1.2, 4.8, 2.0, 1.6, -math.pi / 2], atol=1e-12)


def test_labels_tilted_vehicle_matches_carla_matrix(tmp_path: Path) -> None:
    location, angle, center = [5.0, 8.0, 0.3], [4.0, -60.0, 9.0], [0.4, -0.3, 0.75]
    car = _vehicle(location, angle, center, [2.0, 0.9, 0.7])
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, np.zeros((1, 4)), {5: car})
    labels = open_frames(tmp_path).labels(0)
    assert labels is not None
    T_l = _carla_matrix([*location, *angle])
    centre_l = T_l[:3, :3] @ center + T_l[:3, 3]
    np.testing.assert_allclose(labels[0].box[:3], M @ centre_l, atol=1e-12)
    assert labels[0].box[6] == pytest.approx(math.radians(60.0))


def test_timestamps_shared_across_cavs(tmp_path: Path) -> None:
    cloud = np.array([[1.0, 2.0, 3.0, 0.5]])
    a = _vehicle([1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.7], [2.0, 1.0, 0.8])
    b = _vehicle([9.0, 9.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 0.7], [2.0, 1.0, 0.8])
    b_seen_by_650 = _vehicle([9.5, 9.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 0.7], [2.0, 1.0, 0.8])
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, cloud, {650: a})
    _write_cav(tmp_path, "641", "000071", [1.0] * 6, cloud, {650: a, 900: b})
    _write_cav(tmp_path, "650", "000071", [2.0] * 6, cloud, {641: a, 900: b_seen_by_650})
    _write_cav(tmp_path, "650", "000073", [3.0] * 6, cloud)
    (tmp_path / "data_protocol.yaml").write_text("ignored: true\n")

    source = open_frames(tmp_path)
    assert source.scene == SceneInfo(name=tmp_path.name, lidar="opv2v", rate_hz=10.0)
    assert source.vehicle_ids == ("641", "650")
    assert source.indices() == (0, 1, 2)
    assert source.indices("641") == (0, 1)
    assert source.indices("650") == (1, 2)
    assert isinstance(source, Opv2vSource)
    assert [source.timestamp(i) for i in (0, 1, 2)] == [69, 71, 73]

    both = source.frames_at(1)
    assert list(both) == ["641", "650"]
    assert both["641"].t == both["650"].t == pytest.approx(0.1)
    assert source.read("650", 2).t == pytest.approx(0.2)
    assert both["650"].pose[0] == 2.0 and both["650"].pose[1] == -2.0

    labels = source.labels(1)
    assert labels is not None
    by_id = {label.id: label for label in labels}
    assert sorted(by_id) == ["641", "650", "900"]
    assert by_id["900"].box[0] == 9.0  # first CAV (sorted id) wins a disagreement
    assert source.labels(2) == []
    assert source.labels(7) is None


def test_pcd_without_yaml(tmp_path: Path) -> None:
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, np.zeros((1, 4)))
    missing = tmp_path / "641" / "000069.yaml"
    missing.unlink()
    with pytest.raises(FrameError, match="missing file") as info:
        open_frames(tmp_path)
    assert str(missing) in str(info.value)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("vehicles: {}\n", "missing key 'lidar_pose'"),
        ("lidar_pose: [0, 0, 0, 0, 0]\n", "length 6"),
        ("lidar_pose: [0, 0, 0, 0, 0, .nan]\n", "non-finite"),
        ("lidar_pose: [0, 0\n", "invalid YAML"),
        ("- 1\n- 2\n", "must be a mapping"),
    ],
)
def test_bad_yaml(tmp_path: Path, text: str, words: str) -> None:
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, np.zeros((1, 4)))
    path = tmp_path / "641" / "000069.yaml"
    path.write_text(text)
    with pytest.raises(FrameError, match=words) as info:
        open_frames(tmp_path).read("641", 0)
    assert str(path) in str(info.value)


def test_bad_vehicle_entry(tmp_path: Path) -> None:
    car = _vehicle([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.8])
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, np.zeros((1, 4)), {3: car})
    with pytest.raises(FrameError, match=r"vehicles\[3\].extent must be > 0"):
        open_frames(tmp_path).labels(0)


def test_bad_pcd(tmp_path: Path) -> None:
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, np.zeros((1, 4)))
    path = tmp_path / "641" / "000069.pcd"
    path.write_text("this is not a point cloud\n")
    with pytest.raises(FrameError, match="not a readable PCD file") as info:
        open_frames(tmp_path).read("641", 0)
    assert str(path) in str(info.value)


def test_pcd_without_intensity(tmp_path: Path) -> None:
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, np.zeros((1, 4)))
    path = tmp_path / "641" / "000069.pcd"
    PointCloud.from_xyz_points(np.zeros((2, 3), np.float32)).save(path)
    with pytest.raises(FrameError, match="lacks field"):
        open_frames(tmp_path).read("641", 0)


def test_pcd_with_nan(tmp_path: Path) -> None:
    _write_cav(tmp_path, "641", "000069", [0.0] * 6, np.array([[np.nan, 0.0, 0.0, 0.5]]))
    with pytest.raises(FrameError, match="non-finite"):
        open_frames(tmp_path).read("641", 0)


# ---- real OPV2V / V2XSet clouds: x y z rgb, the ego body, hit counts ---------------------------


def _write_rgb_pcd(path: Path, xyz: np.ndarray, intensity: np.ndarray, ascii: bool = False) -> None:
    """A PCD as Open3D writes OPV2V's clouds: fields ``x y z rgb``, the intensity in every
    colour byte, the packed colour stored as float32 bits (written by hand, not by pypcd4)."""
    byte = np.round(np.asarray(intensity) * 255).astype(np.uint32)
    packed = ((byte << 16) | (byte << 8) | byte).astype(np.uint32).view(np.float32)
    n = len(xyz)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\n"
        "SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
    )
    rows = np.hstack([np.asarray(xyz, dtype=np.float32), packed[:, None]]).astype("<f4")
    path.parent.mkdir(parents=True, exist_ok=True)
    if ascii:
        body = "\n".join(" ".join(f"{float(v):.9g}" for v in row) for row in rows)
        path.write_bytes((header + "DATA ascii\n" + body + "\n").encode())
    else:
        path.write_bytes((header + "DATA binary\n").encode() + rows.tobytes())


def _rgb_cav(root: Path, cav: str, xyz: np.ndarray, intensity: np.ndarray, vehicles: dict) -> None:
    _write_rgb_pcd(root / cav / "000068.pcd", xyz, intensity)
    doc = {"lidar_pose": [0.0] * 6, "true_ego_pos": [0.0] * 6, "vehicles": vehicles}
    (root / cav / "000068.yaml").write_text(yaml.safe_dump(doc))


@pytest.mark.parametrize("ascii", [False, True])
def test_rgb_intensity_is_the_red_byte(tmp_path: Path, ascii: bool) -> None:
    xyz = np.array([[10.0, 1.0, 0.0], [-20.0, 3.0, 1.0], [5.0, -4.0, -1.0]])
    intensity = np.array([0.2, 0.8, 1.0])
    _write_rgb_pcd(tmp_path / "641" / "000068.pcd", xyz, intensity, ascii=ascii)
    (tmp_path / "641" / "000068.yaml").write_text(yaml.safe_dump({"lidar_pose": [0.0] * 6}))
    frame = open_frames(tmp_path).read("641", 0)
    np.testing.assert_allclose(frame.points[:, 3], np.round(intensity * 255) / 255, atol=1e-6)
    np.testing.assert_allclose(frame.points[:, :3], xyz * [1, -1, 1], atol=1e-5)


def test_pcd_without_intensity_or_rgb_is_refused(tmp_path: Path) -> None:
    pcd = tmp_path / "641" / "000068.pcd"
    pcd.parent.mkdir()
    PointCloud.from_xyz_points(np.zeros((2, 3), np.float32)).save(pcd)
    (tmp_path / "641" / "000068.yaml").write_text(yaml.safe_dump({"lidar_pose": [0.0] * 6}))
    with pytest.raises(FrameError, match="needs x y z and intensity or rgb") as info:
        open_frames(tmp_path).read("641", 0)
    assert str(pcd) in str(info.value)


def test_ego_points_are_masked(tmp_path: Path) -> None:
    # OpenCOOD's box: -1.95 <= x <= 2.95, -1.1 <= y <= 1.1 (any height).
    xyz = np.array([[2.9, 1.0, 0.5], [-1.9, -1.05, -1.5], [3.0, 0.0, 0.0], [0.0, 1.2, 0.0]])
    _rgb_cav(tmp_path, "641", xyz, np.full(4, 0.5), {})
    frame = open_frames(tmp_path).read("641", 0)
    np.testing.assert_allclose(frame.points[:, :2], [[3.0, 0.0], [0.0, -1.2]], atol=1e-6)


def test_hit_counts_come_from_the_clouds(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(5)
    # Car 900 at CARLA (20, 5) seen by 641 (at the origin) with 30 points, by 650 with 7.
    car = _vehicle([20.0, 5.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.8], [2.2, 0.9, 0.7])
    on_car = rng.uniform(-0.5, 0.5, (30, 3)) * [4.0, 1.6, 1.2] + [20.0, 5.0, 0.8]
    ground = np.hstack([rng.uniform(-40, 40, (50, 2)), np.full((50, 1), -1.8)])
    _rgb_cav(tmp_path, "641", np.vstack([on_car, ground]), np.full(80, 0.4), {900: car})
    # 650 sits at CARLA (10, 0): the car is 10 m ahead of it.
    other = _vehicle([10.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.8], [2.2, 0.9, 0.7])
    doc = {"lidar_pose": [10.0, 0.0, 0.0, 0.0, 0.0, 0.0], "vehicles": {900: car, 641: other}}
    _write_rgb_pcd(tmp_path / "650" / "000068.pcd", on_car[:7] - [10.0, 0.0, 0.0], np.ones(7))
    (tmp_path / "650" / "000068.yaml").write_text(yaml.safe_dump(doc))
    source = open_frames(tmp_path)
    with caplog.at_level("WARNING"):
        labels = {label.id: label for label in source.labels(0) or []}
    assert labels["900"].points == {"641": 30, "650": 7}
    # 650's own car (actor 650) is listed by nobody: the reader says so, once.
    assert "vehicle '650'" in caplog.text and "vehicle '641'" not in caplog.text
    caplog.clear()
    source.labels(0)
    assert "vehicle '650'" not in caplog.text
