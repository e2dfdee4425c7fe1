"""The DAIR-V2X cooperative layout (fcooper.frames.dair): vehicle + roadside unit."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pypcd4 import PointCloud

from fcooper.errors import FrameError
from fcooper.frames import DairSource, open_frames
from fcooper.geometry import box_corners, pose_to_matrix, transform_points

VEH_POSE = [100.0, 200.0, 10.0, 0.0, 0.0, math.radians(30)]  # T_world_vehicle-lidar
INF_POSE = [130.0, 190.0, 15.0, 0.0, 0.0, math.radians(-120)]  # before the offset
OFFSET = {"delta_x": 0.5, "delta_y": -0.25}
CAR_WORLD = np.array([[115.0, 210.0, 9.0, 4.5, 1.9, 1.6, 0.3]])


def _calib(T: np.ndarray) -> dict[str, object]:
    return {"rotation": T[:3, :3].tolist(), "translation": T[:3, 3:4].tolist()}


def _dump(path: Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _pcd(path: Path, points: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    PointCloud.from_xyzi_points(points.astype(np.float32)).save(path)


def _write_dair(root: Path, i2v: bool = False) -> np.ndarray:
    """One capture: vehicle frame 015344, infrastructure frame 000009; returns the car's
    points in the world frame (20 seen by the vehicle, 10 by the roadside unit)."""
    rng = np.random.default_rng(2)
    car = CAR_WORLD[0]
    local = rng.uniform(-0.45, 0.45, (30, 3)) * car[3:6]
    c, s = math.cos(car[6]), math.sin(car[6])
    world = local @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + car[:3]
    T_veh = pose_to_matrix(VEH_POSE)
    T_inf = pose_to_matrix(INF_POSE)
    T_inf_true = T_inf.copy()
    T_inf_true[:2, 3] += [OFFSET["delta_x"], OFFSET["delta_y"]]
    veh = transform_points(world[:20], np.linalg.inv(T_veh))
    inf = transform_points(world[20:], np.linalg.inv(T_inf_true))
    _pcd(root / "vehicle-side/velodyne/015344.pcd", np.hstack([veh, np.full((20, 1), 0.3)]))
    _pcd(root / "infrastructure-side/velodyne/000009.pcd", np.hstack([inf, np.full((10, 1), 51)]))
    # lidar_to_novatel: the LiDAR 1 m ahead of the NovAtel; novatel_to_world the rest.
    T_l2n = pose_to_matrix([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    _dump(root / "vehicle-side/calib/lidar_to_novatel/015344.json", {"transform": _calib(T_l2n)})
    _dump(
        root / "vehicle-side/calib/novatel_to_world/015344.json",
        _calib(T_veh @ np.linalg.inv(T_l2n)),
    )
    _dump(root / "infrastructure-side/calib/virtuallidar_to_world/000009.json", _calib(T_inf))
    if i2v:
        _dump(
            root / "cooperative/calib/lidar_i2v/015344.json",
            _calib(np.linalg.inv(T_veh) @ T_inf_true),
        )
    _dump(
        root / "cooperative/data_info.json",
        [
            {
                "infrastructure_image_path": "infrastructure-side/image/000009.jpg",
                "infrastructure_pointcloud_path": "infrastructure-side/velodyne/000009.pcd",
                "vehicle_image_path": "vehicle-side/image/015344.jpg",
                "vehicle_pointcloud_path": "vehicle-side/velodyne/015344.pcd",
                "cooperative_label_path": "cooperative/label_world/015344.json",
                "system_error_offset": {} if i2v else OFFSET,
            }
        ],
    )
    side = [{"pointcloud_path": "velodyne/015344.pcd", "pointcloud_timestamp": "1626155123775011"}]
    _dump(root / "vehicle-side/data_info.json", side)
    corners = box_corners(CAR_WORLD)[0][[4, 0, 1, 5, 7, 3, 2, 6]]  # an order of DAIR's own
    label = {
        "type": "Car",
        "3d_dimensions": {"h": 1.6, "w": 1.9, "l": 4.5},
        "world_8_points": corners.tolist(),
    }
    _dump(root / "cooperative/label_world/015344.json", [label, {**label, "type": "Van"}])
    return world


@pytest.mark.parametrize("i2v", [False, True])
def test_vehicle_and_roadside_unit(tmp_path: Path, i2v: bool) -> None:
    world = _write_dair(tmp_path, i2v)
    source = open_frames(tmp_path)
    assert isinstance(source, DairSource) and source.labels_own_cars is False
    assert source.vehicle_ids == ("infra", "vehicle") and source.indices() == (15344,)
    frames = source.frames_at(15344)
    np.testing.assert_allclose(frames["vehicle"].pose, VEH_POSE, atol=1e-9)
    assert frames["vehicle"].t == pytest.approx(1626155123.775011)
    assert frames["infra"].t == pytest.approx(1534.4)  # no timestamp listed: index / 10
    # Both clouds land on the same car in the world: the roadside unit fuses like a vehicle.
    for vid, rows in (("vehicle", slice(0, 20)), ("infra", slice(20, 30))):
        moved = transform_points(frames[vid].points, pose_to_matrix(frames[vid].pose))
        np.testing.assert_allclose(moved[:, :3], world[rows], atol=1e-4)
    assert frames["vehicle"].points[:, 3] == pytest.approx(0.3)
    assert frames["infra"].points[:, 3] == pytest.approx(0.2)  # 0-255 reflectance / 255
    labels = source.labels(15344)
    assert labels is not None and [label.cls for label in labels] == ["car", "van"]
    box = labels[0].box
    np.testing.assert_allclose(box[:6], CAR_WORLD[0, :6], atol=1e-9)
    assert math.cos(2 * (box[6] - CAR_WORLD[0, 6])) == pytest.approx(1.0)  # modulo 180 deg
    assert labels[0].points == {"infra": 10, "vehicle": 20}
    assert source.view(15344) is None  # no camera calibration written


def test_vehicle_camera_is_the_labelled_view(tmp_path: Path) -> None:
    _write_dair(tmp_path)
    calib = tmp_path / "vehicle-side/calib"
    # LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward).
    axes = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)
    _dump(calib / "lidar_to_camera/015344.json", _calib(axes))
    _dump(calib / "camera_intrinsic/015344.json", {"cam_K": [1000, 0, 960, 0, 1000, 540, 0, 0, 1]})
    view = open_frames(tmp_path).view(15344)
    assert view is not None and (view.width, view.height) == (1920.0, 1080.0)
    ahead = transform_points(np.array([[20.0, 0.0, 0.0]]), pose_to_matrix(VEH_POSE))
    behind = transform_points(np.array([[-20.0, 0.0, 0.0]]), pose_to_matrix(VEH_POSE))
    assert view.sees(np.vstack([ahead, behind])).tolist() == [True, False]


def test_malformed_files_name_themselves(tmp_path: Path) -> None:
    _write_dair(tmp_path)
    novatel = tmp_path / "vehicle-side/calib/novatel_to_world/015344.json"
    novatel.write_text(json.dumps({"rotation": [[1, 0, 0]], "translation": [0, 0, 0]}))
    with pytest.raises(FrameError, match="rotation must be 3 x 3") as info:
        open_frames(tmp_path).read("vehicle", 15344)
    assert str(novatel) in str(info.value)
    label = tmp_path / "cooperative/label_world/015344.json"
    label.write_text(json.dumps([{"type": "Car", "world_8_points": [[0, 0, 0]] * 7}]))
    with pytest.raises(FrameError, match="world_8_points must be 8") as info:
        open_frames(tmp_path).labels(15344)
    assert str(label) in str(info.value)
    info_path = tmp_path / "cooperative/data_info.json"
    info_path.write_text(json.dumps([{"vehicle_pointcloud_path": "x/015344.pcd"}]))
    with pytest.raises(FrameError, match="missing key 'infrastructure_pointcloud_path'"):
        open_frames(tmp_path)
