"""The DAIR-V2X cooperative layout (DAIR-V2X-C, ``cooperative-vehicle-infrastructure/``): one
vehicle and one roadside unit, read as two connected vehicles ``vehicle`` and ``infra``.

::

    ROOT/cooperative/data_info.json     [{"vehicle_pointcloud_path",
                                          "infrastructure_pointcloud_path",
                                          "cooperative_label_path", "system_error_offset"}, ...]
    ROOT/cooperative/label_world/<v>.json   [{"type", "world_8_points": 8 x [x, y, z]}, ...]
    ROOT/cooperative/calib/lidar_i2v/<v>.json   {"rotation": 3x3, "translation": 3x1} (optional)
    ROOT/vehicle-side/velodyne/<v>.pcd          x y z intensity
    ROOT/vehicle-side/calib/lidar_to_novatel/<v>.json   {"transform": {"rotation", "translation"}}
    ROOT/vehicle-side/calib/novatel_to_world/<v>.json   {"rotation", "translation"}
    ROOT/vehicle-side/calib/lidar_to_camera/<v>.json    {"rotation", "translation"}  (optional)
    ROOT/vehicle-side/calib/camera_intrinsic/<v>.json   {"cam_K": [9]}  (optional)
    ROOT/vehicle-side/data_info.json    [{"pointcloud_path", "pointcloud_timestamp" (us)}, ...]
    ROOT/infrastructure-side/velodyne/<i>.pcd   x y z intensity (its virtual LiDAR frame)
    ROOT/infrastructure-side/calib/virtuallidar_to_world/<i>.json   {"rotation", "translation"}
    ROOT/infrastructure-side/data_info.json     (as the vehicle side's)

A capture is one entry of ``cooperative/data_info.json``; its index is the vehicle frame's
number (``015344`` -> 15344) and both sides share it. ``t`` is each side's
``pointcloud_timestamp`` (microseconds, from the sides' ``data_info.json``) in seconds, so the
roadside unit's capture-time offset is what the edge's ``max_skew`` sees; ``index / 10`` where a
side lists no timestamp.

Poses (``T_world_lidar``, DAIR's world frame): the vehicle's is ``novatel_to_world ·
lidar_to_novatel``. The roadside unit's is ``T_world_vehicle · lidar_i2v`` where
``cooperative/calib/lidar_i2v/<v>.json`` exists (DAIR's own corrected infrastructure -> vehicle
calibration), else ``virtuallidar_to_world`` with the entry's ``system_error_offset``
(``delta_x``, ``delta_y``) added to its translation, as DAIR-V2X's and OpenCOOD's loaders do.
Rotations are projected onto the nearest rotation (SVD) before becoming poses.

Points: intensity as stored when every value lies in [0, 1], else divided by 255 (the sensors'
0-255 reflectance). Labels: ``cooperative/label_world/<v>.json``, world frame: the box is fitted
to ``world_8_points`` (centre = mean; l, w from the bottom face's edges, h from the faces'
heights; the heading is that of the long edge, so it is known modulo 180 degrees, which no IoU
sees), or taken from ``3d_location``/``3d_dimensions``/``rotation`` where the corners are
missing. Classes: ``Car`` -> ``car``, the rest in lower case (``van``, ``truck``, ``bus``,
``pedestrian``, ...). Hit counts are counted in both clouds. Neither side's own body is
labelled (no own label is expected).

Evaluated region: DAIR-V2X labels 3D boxes only inside the vehicle camera's view (CoAlign's
notes on DAIR-V2X-C), so :meth:`DairSource.view` is that camera's view where its calibration
(``lidar_to_camera``, ``camera_intrinsic``) exists, image 1920 x 1080 px unless given.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
from pypcd4 import PointCloud

from fcooper.errors import FrameError
from fcooper.frames import _fields as fields
from fcooper.frames._hits import with_hits
from fcooper.frames._io import load_json
from fcooper.frames.camera import CameraView
from fcooper.frames.points import check_points
from fcooper.frames.records import Frame, Label, SceneInfo
from fcooper.frames.source import FrameSource
from fcooper.geometry import matrix_to_pose, pose_to_matrix

__all__ = ["INFRA_ID", "VEHICLE_ID", "DairSource", "is_dair"]

VEHICLE_ID = "vehicle"
INFRA_ID = "infra"
RATE_HZ = 10.0  # both DAIR-V2X-C LiDARs run at 10 Hz
IMAGE_SIZE = (1920.0, 1080.0)  # the vehicle camera of DAIR-V2X-C
_COOP = "cooperative"
_VEH = "vehicle-side"
_INF = "infrastructure-side"
_PCD_FIELDS = ("x", "y", "z", "intensity")

Matrix = npt.NDArray[np.float64]


def is_dair(root: Path) -> bool:
    """Whether ``root`` is a DAIR-V2X cooperative folder (``cooperative/data_info.json``)."""
    return (root / _COOP / "data_info.json").is_file() and (root / _VEH).is_dir()


def _stem(path: Path, value: object, name: str) -> str:
    text = fields.string(path, value, name)
    return Path(text).stem


def _rigid(path: Path, obj: object, what: str) -> Matrix:
    """``(4, 4)`` from a DAIR calibration ``{"rotation": 3x3, "translation": 3 or 3x1}``."""
    d = obj.get("transform", obj) if isinstance(obj, dict) else obj
    if not isinstance(d, dict) or "rotation" not in d or "translation" not in d:
        raise FrameError(path, f"{what} must hold 'rotation' and 'translation'")
    try:
        R = np.asarray(d["rotation"], dtype=np.float64).reshape(3, 3)
        t = np.asarray(d["translation"], dtype=np.float64).reshape(3)
    except (TypeError, ValueError) as exc:
        raise FrameError(path, f"{what}: rotation must be 3 x 3 and translation 3 numbers") from exc
    if not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise FrameError(path, f"{what}: non-finite value")
    u, _, vt = np.linalg.svd(R)
    R = u @ vt  # the nearest rotation: published matrices are orthonormal to ~1e-6 only
    if np.linalg.det(R) < 0:
        raise FrameError(path, f"{what}: rotation is a reflection (determinant < 0)")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _read_pcd(path: Path) -> npt.NDArray[np.float32]:
    try:
        cloud = PointCloud.from_path(path)
    except FileNotFoundError as exc:
        raise FrameError(path, "missing file") from exc
    except Exception as exc:  # pypcd4 raises assorted ValueError/pydantic/struct errors
        raise FrameError(path, f"not a readable PCD file: {exc}") from exc
    missing = [name for name in _PCD_FIELDS if name not in cloud.fields]
    if missing:
        raise FrameError(path, f"PCD lacks field(s) {', '.join(missing)} (has {cloud.fields})")
    points = np.stack(
        [np.asarray(cloud.pc_data[n], dtype=np.float32).reshape(-1) for n in _PCD_FIELDS], axis=1
    ).reshape(-1, 4)
    finite = np.isfinite(points).all(axis=1)
    points = points[finite]  # DAIR clouds carry NaN returns (no echo); drop them as OpenCOOD does
    if len(points) and float(points[:, 3].max()) > 1.0:
        points[:, 3] = np.clip(points[:, 3] / 255.0, 0.0, 1.0)
    check_points(path, points)
    return points


def _box_from_corners(path: Path, corners: object, what: str) -> npt.NDArray[np.float64]:
    try:
        c = np.asarray(corners, dtype=np.float64).reshape(8, 3)
    except (TypeError, ValueError) as exc:
        raise FrameError(path, f"{what}.world_8_points must be 8 x [x, y, z]") from exc
    if not np.isfinite(c).all():
        raise FrameError(path, f"{what}.world_8_points: non-finite value")
    order = np.argsort(c[:, 2], kind="stable")
    bottom, top = c[order[:4]], c[order[4:]]
    edges = bottom[1:, :2] - bottom[0, :2]
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    k = np.argsort(lengths)  # shortest: width, middle: length, longest: the diagonal
    w, length = float(lengths[k[0]]), float(lengths[k[1]])
    h = float(top[:, 2].mean() - bottom[:, 2].mean())
    if min(w, length, h) <= 0:
        raise FrameError(
            path, f"{what}.world_8_points: a degenerate box (sizes {length}, {w}, {h})"
        )
    yaw = math.atan2(edges[k[1], 1], edges[k[1], 0])
    centre = c.mean(axis=0)
    return np.array([*centre, length, w, h, yaw])


def _box_from_fields(path: Path, item: dict[str, object], what: str) -> npt.NDArray[np.float64]:
    loc, dims = item.get("3d_location"), item.get("3d_dimensions")
    if not isinstance(loc, dict) or not isinstance(dims, dict) or "rotation" not in item:
        raise FrameError(
            path, f"{what}: needs world_8_points or 3d_location + 3d_dimensions + rotation"
        )
    try:
        x, y, z = (fields.number(path, loc[k], f"{what}.3d_location.{k}") for k in "xyz")
        h, w, length = (fields.number(path, dims[k], f"{what}.3d_dimensions.{k}") for k in "hwl")
    except KeyError as exc:
        raise FrameError(path, f"{what}: missing key {exc}") from exc
    yaw = fields.number(path, item["rotation"], f"{what}.rotation")
    if min(h, w, length) <= 0:
        raise FrameError(path, f"{what}.3d_dimensions must be > 0")
    return np.array([x, y, z, length, w, h, yaw])


class DairSource(FrameSource):
    """Reader of one DAIR-V2X-C cooperative folder (module docstring): vehicles ``vehicle`` and
    ``infra``, one capture per ``cooperative/data_info.json`` entry."""

    labels_own_cars = False  # DAIR labels neither the vehicle nor the roadside unit

    def __init__(self, root: Path) -> None:
        info_path = root / _COOP / "data_info.json"
        info = load_json(info_path)
        if not isinstance(info, list) or not info:
            raise FrameError(info_path, "must be a non-empty list of frame pairs")
        self._pairs: dict[int, dict[str, object]] = {}
        for k, entry in enumerate(info):
            what = f"entry {k}"
            if not isinstance(entry, dict):
                raise FrameError(info_path, f"{what} must be an object")
            for key in ("vehicle_pointcloud_path", "infrastructure_pointcloud_path"):
                if key not in entry:
                    raise FrameError(info_path, f"missing key {key!r} in {what}")
            veh = _stem(
                info_path, entry["vehicle_pointcloud_path"], f"{what}.vehicle_pointcloud_path"
            )
            if not (veh.isascii() and veh.isdigit()):
                raise FrameError(info_path, f"{what}: vehicle frame id {veh!r} is not a number")
            if int(veh) in self._pairs:
                raise FrameError(info_path, f"{what}: vehicle frame {veh} appears twice")
            self._pairs[int(veh)] = entry
        self._stamps = {
            side: self._timestamps(root / side / "data_info.json") for side in (_VEH, _INF)
        }
        scene = SceneInfo(name=root.resolve().name, lidar="dair-v2x", rate_hz=RATE_HZ)
        indices = list(self._pairs)
        super().__init__(root, scene, {VEHICLE_ID: indices, INFRA_ID: indices})

    @staticmethod
    def _timestamps(path: Path) -> dict[str, float]:
        """``{frame id: seconds}`` from a side's ``data_info.json`` (empty if it is absent)."""
        if not path.is_file():
            return {}
        data = load_json(path)
        if not isinstance(data, list):
            raise FrameError(path, "must be a list of frames")
        out = {}
        for k, item in enumerate(data):
            if not isinstance(item, dict) or "pointcloud_path" not in item:
                raise FrameError(path, f"entry {k} must be an object with 'pointcloud_path'")
            stamp = item.get("pointcloud_timestamp")
            if stamp is None:
                continue
            try:
                seconds = float(str(stamp)) / 1e6
            except ValueError as exc:
                raise FrameError(
                    path, f"entry {k}: pointcloud_timestamp {stamp!r} is not a number"
                ) from exc
            out[_stem(path, item["pointcloud_path"], f"entry {k}.pointcloud_path")] = seconds
        return out

    def _path(self, index: int, key: str) -> Path:
        return self.root / fields.string(
            self.root / _COOP / "data_info.json", self._pairs[index][key], key
        )

    def _vehicle_pose(self, index: int) -> Matrix:
        name = f"{index:06d}.json"
        calib = self.root / _VEH / "calib"
        to_novatel = _rigid(
            calib / "lidar_to_novatel" / name,
            load_json(calib / "lidar_to_novatel" / name),
            "lidar_to_novatel",
        )
        to_world = _rigid(
            calib / "novatel_to_world" / name,
            load_json(calib / "novatel_to_world" / name),
            "novatel_to_world",
        )
        return to_world @ to_novatel

    def _infra_pose(self, index: int) -> Matrix:
        i2v = self.root / _COOP / "calib" / "lidar_i2v" / f"{index:06d}.json"
        if i2v.is_file():
            return self._vehicle_pose(index) @ _rigid(i2v, load_json(i2v), "lidar_i2v")
        inf = self._path(index, "infrastructure_pointcloud_path").stem
        path = self.root / _INF / "calib" / "virtuallidar_to_world" / f"{inf}.json"
        T = _rigid(path, load_json(path), "virtuallidar_to_world")
        offset = self._pairs[index].get("system_error_offset") or {}
        if isinstance(offset, dict) and offset:
            info = self.root / _COOP / "data_info.json"
            T[0, 3] += fields.number(
                info, offset.get("delta_x", 0.0), "system_error_offset.delta_x"
            )
            T[1, 3] += fields.number(
                info, offset.get("delta_y", 0.0), "system_error_offset.delta_y"
            )
        return T

    def _read(self, vehicle_id: str, index: int) -> Frame:
        if vehicle_id == VEHICLE_ID:
            pcd, side, T = (
                self._path(index, "vehicle_pointcloud_path"),
                _VEH,
                self._vehicle_pose(index),
            )
        else:
            pcd, side, T = (
                self._path(index, "infrastructure_pointcloud_path"),
                _INF,
                self._infra_pose(index),
            )
        t = self._stamps[side].get(pcd.stem, index / RATE_HZ)
        return Frame(vehicle_id, index, t, _read_pcd(pcd), matrix_to_pose(T))

    def has_labels(self, index: int) -> bool:
        return index in self._pairs and self._label_path(index).is_file()

    def _label_path(self, index: int) -> Path:
        entry = self._pairs[index]
        if "cooperative_label_path" in entry:
            return self._path(index, "cooperative_label_path")
        return self.root / _COOP / "label_world" / f"{index:06d}.json"

    def labels(self, index: int) -> list[Label] | None:
        """The cooperative labels of capture ``index`` (world frame), hits from both clouds;
        ``None`` where its ``label_world`` file does not exist."""
        if not self.has_labels(index):
            return None
        path = self._label_path(index)
        data = load_json(path)
        if not isinstance(data, list):
            raise FrameError(path, f"labels must be a list, got {type(data).__name__}")
        labels = []
        for k, item in enumerate(data):
            what = f"label {k}"
            if not isinstance(item, dict) or "type" not in item:
                raise FrameError(path, f"{what} must be an object with a 'type'")
            cls = fields.string(path, item["type"], f"{what}.type").lower()
            if "world_8_points" in item:
                box = _box_from_corners(path, item["world_8_points"], what)
            else:
                box = _box_from_fields(path, item, what)
            labels.append(Label(str(k), box, cls))
        return with_hits(labels, self.frames_at(index))

    def view(self, index: int) -> CameraView | None:
        """The vehicle camera's view (module docstring); ``None`` without its calibration."""
        calib = self.root / _VEH / "calib"
        extrinsic = calib / "lidar_to_camera" / f"{index:06d}.json"
        intrinsic = calib / "camera_intrinsic" / f"{index:06d}.json"
        if not (self.has_labels(index) and extrinsic.is_file() and intrinsic.is_file()):
            return None
        T_cam_lidar = _rigid(extrinsic, load_json(extrinsic), "lidar_to_camera")
        data = load_json(intrinsic)
        if not isinstance(data, dict) or "cam_K" not in data:
            raise FrameError(intrinsic, "missing key 'cam_K'")
        K = fields.vector(intrinsic, data["cam_K"], "cam_K", 9).reshape(3, 3)
        width = fields.number(intrinsic, data.get("width", IMAGE_SIZE[0]), "width")
        height = fields.number(intrinsic, data.get("height", IMAGE_SIZE[1]), "height")
        P = np.hstack([K, np.zeros((3, 1))])
        T_world_lidar = pose_to_matrix(matrix_to_pose(self._vehicle_pose(index)))
        return CameraView(T_cam_lidar @ np.linalg.inv(T_world_lidar), P, width, height)
