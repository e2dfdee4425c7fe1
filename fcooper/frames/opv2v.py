"""The OPV2V layout: one scenario folder, ``<cav_id>/<timestamp>.pcd`` + ``<timestamp>.yaml``.

OPV2V is recorded in CARLA, whose world is LEFT-handed (x forward/east, y right, z up) with
poses ``[x, y, z, roll, yaw, pitch]`` in degrees. This module is the one place (docs/formats.md)
where that is converted into our right-handed frames by mirroring y, ``M = diag(1, -1, 1)``:

- points, positions and box centres: ``y -> -y``;
- rotations: CARLA's matrix (OpenCOOD's ``x_to_world``) is ``R_L = Rz(yaw) Ry(-pitch) Rx(-roll)``
  in left-handed coordinates, and ``M R_L M = Rz(-yaw) Ry(-pitch) Rx(roll)``, because mirroring
  y flips the sign of rotations about z and x but not about y. Our pose is therefore
  ``(x, -y, z, roll, -pitch, -yaw)`` in radians.

Both sides of a transform are mirrored, so ``p_world = R p_lidar + t`` holds in either frame.

Time: frames of all CAVs with the same timestamp are one scene step. ``index`` is the position
of the timestamp in the sorted union of the scenario's timestamps and ``t = index / 10`` s.
OPV2V is published at 10 Hz but its file numbers are CARLA ticks (they step by 2 at 20 Hz
simulation), so the position rather than the number is what advances 100 ms per frame — the
same convention OpenCOOD's time-delay code uses.

Points: PCD fields ``x y z intensity``, or ``x y z rgb`` as OPV2V and V2XSet ship them (CARLA's
intensity packed into the colour, as Open3D writes it): intensity is then the red byte / 255,
exactly what OpenCOOD's ``pcd_utils.pcd_to_np`` reads (``np.asarray(pcd.colors)[:, 0]``). The
vehicle's own body is masked as OpenCOOD's ``mask_ego_points`` does: points with
-1.95 <= x <= 2.95 and -1.1 <= y <= 1.1 m in the LiDAR frame are dropped (every height).

Labels: every vehicle in the CAVs' ``vehicles`` tables at that timestamp (one label per actor
id; the CAVs list each other), class ``"car"``, box in our world frame. OPV2V labels carry no
hit counts, so ``points`` are counted in every CAV's (masked) cloud at that step. A CAV's own
car is the label with its actor id (its folder name), as in our layout; a CAV alone in its
scenario has none (no other CAV lists it), and a warning is logged when one of several lacks it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import yaml
from pypcd4 import PointCloud

from fcooper.errors import FrameError
from fcooper.frames import _fields as fields
from fcooper.frames._hits import with_hits
from fcooper.frames._io import pair_files
from fcooper.frames.points import check_points
from fcooper.frames.records import Frame, Label, SceneInfo
from fcooper.frames.source import FrameSource
from fcooper.geometry import rotation_matrix

__all__ = ["EGO_BOX", "Opv2vSource", "carla_pose_to_ours", "find_cavs", "is_opv2v", "mask_ego"]

RATE_HZ = 10.0  # OPV2V's published frame rate
_PCD_FIELDS = ("x", "y", "z", "intensity")
_RGB_FIELDS = ("x", "y", "z", "rgb")
#: The vehicle's own body in its LiDAR frame, ``(x_min, x_max, y_min, y_max)`` metres: OpenCOOD's
#: ``mask_ego_points`` (opencood/utils/pcd_utils.py); symmetric in y, so either handedness.
EGO_BOX = (-1.95, 2.95, -1.1, 1.1)
_MIRROR_Y = np.array([1.0, -1.0, 1.0])

# Faster C loader when PyYAML was built with libyaml (OPV2V yamls carry large camera blocks).
_YamlLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def carla_pose_to_ours(carla: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """CARLA ``(..., 6)`` ``[x, y, z, roll, yaw, pitch]`` (m, degrees, left-handed world) to our
    pose ``(..., 6)`` ``(x, y, z, roll, pitch, yaw)`` (m, radians, right-handed world)."""
    c = np.asarray(carla, dtype=np.float64)
    roll, yaw, pitch = np.radians(c[..., 3]), np.radians(c[..., 4]), np.radians(c[..., 5])
    return np.stack([c[..., 0], -c[..., 1], c[..., 2], roll, -pitch, -yaw], axis=-1)


def find_cavs(root: Path) -> list[Path]:
    """Sub-folders of ``root`` (not hidden) that hold ``*.pcd`` files: the CAVs of a scenario."""
    return [
        p
        for p in sorted(root.iterdir())
        if p.is_dir() and not p.name.startswith(".") and any(p.glob("*.pcd"))
    ]


def is_opv2v(root: Path) -> bool:
    """Whether ``root`` looks like one OPV2V scenario folder."""
    return bool(find_cavs(root))


def _load_yaml(path: Path) -> dict[str, object]:
    try:
        with path.open("rb") as fp:
            data = yaml.load(fp, Loader=_YamlLoader)
    except OSError as exc:
        raise FrameError(path, f"cannot read: {exc}") from exc
    except yaml.YAMLError as exc:
        raise FrameError(path, f"invalid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise FrameError(path, f"YAML must be a mapping, got {type(data).__name__}")
    return data


def mask_ego(points: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """``points (N, >=3)`` without those on the vehicle's own body (:data:`EGO_BOX`)."""
    x0, x1, y0, y1 = EGO_BOX
    x, y = points[:, 0], points[:, 1]
    return points[~((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1))]


def _red(path: Path, rgb: npt.NDArray[np.generic]) -> npt.NDArray[np.float32]:
    """Intensity in [0, 1] from a packed ``rgb`` column (float32 bits or uint32): red / 255."""
    if rgb.dtype == np.float32:
        packed = np.ascontiguousarray(rgb).view(np.uint32)
    elif rgb.dtype in (np.uint32, np.int32):
        packed = rgb.astype(np.uint32)
    else:
        raise FrameError(path, f"PCD field rgb must be 4-byte F or U, got {rgb.dtype}")
    return (((packed >> 16) & 0xFF).astype(np.float32) / np.float32(255.0)).astype(np.float32)


def _read_pcd(path: Path) -> npt.NDArray[np.float32]:
    """``(N, 4)`` float32 x, y, z, intensity from a PCD file (fields ``x y z intensity`` or
    ``x y z rgb``, module docstring), still in CARLA's left-handed frame."""
    try:
        cloud = PointCloud.from_path(path)
    except Exception as exc:  # pypcd4 raises assorted ValueError/pydantic/struct errors
        raise FrameError(path, f"not a readable PCD file: {exc}") from exc
    wanted = _PCD_FIELDS if "intensity" in cloud.fields else _RGB_FIELDS
    missing = [name for name in wanted if name not in cloud.fields]
    if missing:
        raise FrameError(
            path,
            f"PCD lacks field(s) {', '.join(missing)} (has {cloud.fields}; needs x y z and"
            " intensity or rgb)",
        )
    data = cloud.pc_data
    xyz = [np.asarray(data[name], dtype=np.float32).reshape(-1) for name in ("x", "y", "z")]
    if wanted is _PCD_FIELDS:
        intensity = np.asarray(data["intensity"], dtype=np.float32).reshape(-1)
    else:
        intensity = _red(path, np.asarray(data["rgb"]).reshape(-1))
    points = np.stack([*xyz, intensity], axis=1).astype(np.float32).reshape(-1, 4)
    check_points(path, points)
    return mask_ego(points)


def _vehicle_labels(path: Path, data: dict[str, object]) -> list[Label]:
    """Labels (our world frame) from one yaml's ``vehicles`` table."""
    table = data.get("vehicles") or {}
    if not isinstance(table, dict):
        raise FrameError(path, "'vehicles' must be a mapping {actor_id: {...}}")
    labels = []
    for actor, entry in table.items():
        what = f"vehicles[{actor}]"
        if not isinstance(entry, dict):
            raise FrameError(path, f"{what} must be a mapping")
        for key in ("angle", "center", "extent", "location"):
            if key not in entry:
                raise FrameError(path, f"missing key {key!r} in {what}")
        roll, yaw, pitch = fields.vector(path, entry["angle"], f"{what}.angle", 3)
        centre = fields.vector(path, entry["center"], f"{what}.center", 3)
        extent = fields.vector(path, entry["extent"], f"{what}.extent", 3)
        location = fields.vector(path, entry["location"], f"{what}.location", 3)
        if (extent <= 0).any():
            raise FrameError(path, f"{what}.extent must be > 0, got {extent.tolist()}")
        # The box centre is `center` in the actor's frame: mirror both, rotate by our rotation.
        R = rotation_matrix(math.radians(roll), -math.radians(pitch), -math.radians(yaw))
        box_centre = location * _MIRROR_Y + R @ (centre * _MIRROR_Y)
        box = np.concatenate([box_centre, 2.0 * extent, [-math.radians(yaw)]])
        labels.append(Label(id=str(actor), box=box, cls="car"))
    return labels


class Opv2vSource(FrameSource):
    """Reader of one OPV2V scenario folder (module docstring: frames, time, labels).

    Vehicle ids are the CAV folder names (CARLA actor ids such as ``"641"``).
    """

    def __init__(self, root: Path) -> None:
        self._files: dict[str, dict[int, tuple[Path, Path]]] = {}
        by_stamp: dict[str, dict[int, tuple[Path, Path]]] = {}
        for folder in find_cavs(root):
            by_stamp[folder.name] = pair_files(folder, ".pcd", ".yaml")
        if not by_stamp:
            raise FrameError(root, "no CAV folder with <timestamp>.pcd files")
        stamps = sorted(set().union(*(pairs.keys() for pairs in by_stamp.values())))
        self._stamps = tuple(stamps)
        position = {stamp: i for i, stamp in enumerate(stamps)}
        for cav, pairs in by_stamp.items():
            self._files[cav] = {position[s]: files for s, files in pairs.items()}
        scene = SceneInfo(name=root.resolve().name, lidar="opv2v", rate_hz=RATE_HZ)
        super().__init__(root, scene, {cav: files.keys() for cav, files in self._files.items()})

    def timestamp(self, index: int) -> int:
        """The OPV2V file number (CARLA tick) of scene step ``index``."""
        return self._stamps[index]

    def _read(self, vehicle_id: str, index: int) -> Frame:
        pcd_path, yaml_path = self._files[vehicle_id][index]
        data = _load_yaml(yaml_path)
        if "lidar_pose" not in data:
            raise FrameError(yaml_path, "missing key 'lidar_pose'")
        carla_pose = fields.vector(yaml_path, data["lidar_pose"], "lidar_pose", 6)
        points = _read_pcd(pcd_path)
        points[:, 1] = -points[:, 1]  # left-handed LiDAR frame -> ours (module docstring)
        return Frame(vehicle_id, index, index / RATE_HZ, points, carla_pose_to_ours(carla_pose))

    def has_labels(self, index: int) -> bool:
        return 0 <= index < len(self._stamps)

    def labels(self, index: int) -> list[Label] | None:
        """All vehicles any CAV lists at step ``index`` (the first CAV, by sorted id, wins a
        tie), with their hits in every CAV's cloud of that step."""
        if not 0 <= index < len(self._stamps):
            return None
        merged: dict[str, Label] = {}
        for cav in self.vehicle_ids:
            files = self._files[cav].get(index)
            if files is None:
                continue
            yaml_path = files[1]
            for label in _vehicle_labels(yaml_path, _load_yaml(yaml_path)):
                merged.setdefault(label.id, label)
        frames = self.frames_at(index)
        labels = with_hits(list(merged.values()), frames)
        if len(frames) > 1:  # a lone CAV is listed by nobody (module docstring)
            self._check_own_labels(index, labels)
        return labels
