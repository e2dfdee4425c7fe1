"""A KITTI ``velodyne/`` folder of ``<index>.bin`` clouds, read as one car, with KITTI's
``label_2`` + ``calib`` ground truth where they sit beside it.

KITTI ships no pose with the object-benchmark clouds, so the car sits at the world origin
(identity pose, zeros) in every frame: world frame = its LiDAR frame. Time is
``t = index / 10`` s: the HDL-64E spins at 10 Hz. Accepted: the ``velodyne`` folder itself, or
a folder that contains one (e.g. a KITTI ``training/`` or sequence folder); the scene is named
after that containing folder.

Labels (``label_2/<index>.txt``, one object per line: ``type truncated occluded alpha x1 y1 x2
y2 h w l x y z ry`` [``score``]) are in the rectified camera frame (x right, y down, z
forward): ``(x, y, z)`` is the **bottom** centre of the box, ``h w l`` its height, width and
length, ``ry`` the heading about the camera's y axis (0 = facing the camera's +x). Each needs
``calib/<index>.txt`` (``P2``, ``R0_rect``, ``Tr_velo_to_cam``; the raw-data names ``R_rect``
and ``Tr_velo_cam`` are accepted too). With ``T = R0_rect · Tr_velo_to_cam`` (LiDAR -> rectified
camera), a label becomes our LiDAR-frame box ``(x, y, z, l, w, h, yaw)``: centre
``T⁻¹ · (x, y - h/2, z)``, yaw the angle of ``T⁻¹``'s rotation of the heading ``(cos ry, 0,
-sin ry)``, sizes ``l, w, h`` (docs/formats.md).

Classes: ``Car`` -> ``car``; every other class keeps its KITTI name in lower case (``van``,
``truck``, ``pedestrian``, ``person_sitting``, ``cyclist``, ``tram``, ``misc``). Only ``car``
can be ground truth, so a ``Van`` is an ignore box — KITTI's own Car benchmark ignores vans the
same way (neither found nor missed). ``DontCare`` lines have no 3D box: they become the
DontCare regions of the frame's :class:`~fcooper.frames.camera.CameraView`.

Evaluated region: KITTI labels only what the left colour camera (``P2``) sees, so
:meth:`KittiSource.view` returns that camera's view: image size from ``image_2/<index>.png``
where it exists, else 1242 x 375 px (the size of most KITTI images). Hit counts: KITTI labels
carry none, so each label's ``points`` are the cloud's points inside its box. The sensor car is
not in KITTI's labels (no own label is expected).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fcooper.errors import FrameError
from fcooper.frames._hits import with_hits
from fcooper.frames._io import scan_numbered
from fcooper.frames.camera import CameraView
from fcooper.frames.points import read_points_bin
from fcooper.frames.records import Frame, Label, SceneInfo
from fcooper.frames.source import FrameSource

__all__ = [
    "KittiCalib",
    "KittiSource",
    "find_velodyne",
    "kitti_box_to_lidar",
    "read_calib",
    "read_label_file",
]

VEHICLE_ID = "ego"
RATE_HZ = 10.0  # KITTI's Velodyne HDL-64E rotation rate
IMAGE_SIZE = (1242.0, 375.0)  # most KITTI images; the rest are within a few pixels
_VELODYNE = "velodyne"
_LABELS = "label_2"
_CALIB = "calib"
_IMAGES = "image_2"
DONT_CARE = "DontCare"
_CLASS_MAP = {"Car": "car"}  # other classes: their KITTI name in lower case
_CALIB_KEYS = {
    "P2": ("P2",),
    "R0_rect": ("R0_rect", "R_rect"),
    "Tr_velo_to_cam": ("Tr_velo_to_cam", "Tr_velo_cam"),
}

Matrix = npt.NDArray[np.float64]


def find_velodyne(root: Path) -> Path | None:
    """The KITTI ``velodyne`` folder that ``root`` is or contains, if it holds ``*.bin`` files."""
    for folder in (root, root / _VELODYNE):
        if folder.name == _VELODYNE and folder.is_dir() and any(folder.glob("*.bin")):
            return folder
    return None


class KittiCalib:
    """One ``calib/<index>.txt``: ``P2`` (3, 4) rectified camera -> left colour image pixels,
    ``T_cam_velo`` (4, 4) LiDAR -> rectified camera (``R0_rect · Tr_velo_to_cam``)."""

    def __init__(self, P2: Matrix, T_cam_velo: Matrix) -> None:
        self.P2 = P2
        self.T_cam_velo = T_cam_velo
        self.T_velo_cam = np.linalg.inv(T_cam_velo)


def read_calib(path: Path) -> KittiCalib:
    """Parse a KITTI object-benchmark calibration file (``KEY: v1 v2 ...`` lines)."""
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError as exc:
        raise FrameError(path, "missing file (calibration needed beside the labels)") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise FrameError(path, f"cannot read: {exc}") from exc
    values: dict[str, list[float]] = {}
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise FrameError(path, f"line {n}: expected 'KEY: numbers', got {line[:40]!r}")
        try:
            numbers = [float(v) for v in rest.split()]
        except ValueError as exc:
            raise FrameError(path, f"line {n} ({key.strip()}): not a number ({exc})") from exc
        if not all(math.isfinite(v) for v in numbers):
            raise FrameError(path, f"line {n} ({key.strip()}): non-finite value")
        values[key.strip()] = numbers
    found: dict[str, list[float]] = {}
    for name, aliases in _CALIB_KEYS.items():
        hit = next((values[a] for a in aliases if a in values), None)
        if hit is None:
            raise FrameError(
                path, f"missing calibration {name} (have {', '.join(values) or 'none'})"
            )
        want = 9 if name == "R0_rect" else 12
        if len(hit) != want:
            raise FrameError(path, f"{name} must have {want} numbers, got {len(hit)}")
        found[name] = hit
    R0 = np.eye(4)
    R0[:3, :3] = np.reshape(found["R0_rect"], (3, 3))
    Tr = np.eye(4)
    Tr[:3, :] = np.reshape(found["Tr_velo_to_cam"], (3, 4))
    T = R0 @ Tr
    if abs(np.linalg.det(T[:3, :3])) < 1e-6:
        raise FrameError(path, "R0_rect * Tr_velo_to_cam is singular (not a rotation)")
    return KittiCalib(np.reshape(found["P2"], (3, 4)), T)


def kitti_box_to_lidar(
    hwl: npt.ArrayLike, location: npt.ArrayLike, ry: float, calib: KittiCalib
) -> npt.NDArray[np.float64]:
    """Our ``(7,)`` LiDAR-frame box from a KITTI camera-frame label (module docstring)."""
    h, w, length = (float(v) for v in np.asarray(hwl, dtype=np.float64))
    x, y, z = (float(v) for v in np.asarray(location, dtype=np.float64))
    centre = calib.T_velo_cam @ np.array([x, y - h / 2.0, z, 1.0])
    heading = calib.T_velo_cam[:3, :3] @ np.array([math.cos(ry), 0.0, -math.sin(ry)])
    yaw = math.atan2(heading[1], heading[0])
    return np.array([centre[0], centre[1], centre[2], length, w, h, yaw])


def read_label_file(
    path: Path, calib: KittiCalib
) -> tuple[list[tuple[str, npt.NDArray[np.float64]]], npt.NDArray[np.float64]]:
    """``([(class, box (7,)), ...], dont_care (K, 4))`` of a ``label_2`` file: boxes in the
    LiDAR frame, classes mapped (module docstring), DontCare pixel boxes ``x1, y1, x2, y2``."""
    try:
        text = path.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise FrameError(path, f"cannot read: {exc}") from exc
    objects: list[tuple[str, npt.NDArray[np.float64]]] = []
    dont_care: list[list[float]] = []
    for n, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (15, 16):
            raise FrameError(
                path, f"line {n}: {len(parts)} fields, expected 15 (type ... ry) or 16 (+ score)"
            )
        try:
            numbers = np.array([float(v) for v in parts[1:15]])
        except ValueError as exc:
            raise FrameError(path, f"line {n} ({parts[0]}): not a number ({exc})") from exc
        if not np.isfinite(numbers).all():
            raise FrameError(path, f"line {n} ({parts[0]}): non-finite value")
        box2d = numbers[3:7]
        if parts[0] == DONT_CARE:
            dont_care.append(box2d.tolist())
            continue
        hwl, location, ry = numbers[7:10], numbers[10:13], float(numbers[13])
        if (hwl <= 0).any():
            raise FrameError(
                path, f"line {n} ({parts[0]}): sizes h w l must be > 0, got {hwl.tolist()}"
            )
        cls = _CLASS_MAP.get(parts[0], parts[0].lower())
        objects.append((cls, kitti_box_to_lidar(hwl, location, ry, calib)))
    return objects, np.array(dont_care, dtype=np.float64).reshape(-1, 4)


def _png_size(path: Path) -> tuple[float, float] | None:
    """``(width, height)`` from a PNG's IHDR chunk, ``None`` if ``path`` is no PNG."""
    try:
        with path.open("rb") as fp:
            head = fp.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", head[16:24])
    return float(width), float(height)


class KittiSource(FrameSource):
    """One vehicle ``"ego"``; frame ``i`` is ``velodyne/<i>.bin``, pose zeros, ``t = i / 10``.

    Labels: from ``label_2/<i>.txt`` + ``calib/<i>.txt`` beside ``velodyne/`` (module
    docstring); ``None`` for a frame without a label file (e.g. KITTI's testing split).
    """

    labels_own_cars = False  # the sensor car is never in KITTI's labels

    def __init__(self, root: Path, velodyne: Path) -> None:
        self._bins = scan_numbered(velodyne, (".bin",))[".bin"]
        if not self._bins:
            raise FrameError(velodyne, "no frame files <digits>.bin")
        base = velodyne.parent
        self._label_files: dict[int, Path] = {}
        if (base / _LABELS).is_dir():
            self._label_files = scan_numbered(base / _LABELS, (".txt",))[".txt"]
        self._calib_dir = base / _CALIB
        self._image_dir = base / _IMAGES
        sequence = velodyne.resolve().parent
        scene = SceneInfo(name=sequence.name, lidar="hdl64", rate_hz=RATE_HZ)
        super().__init__(root, scene, {VEHICLE_ID: self._bins.keys()})

    def _read(self, vehicle_id: str, index: int) -> Frame:
        points = read_points_bin(self._bins[index])
        return Frame(vehicle_id, index, index / RATE_HZ, points, np.zeros(6))

    def calib(self, index: int) -> KittiCalib:
        """The calibration of frame ``index`` (``calib/<index>.txt``, any run of digits)."""
        for name in (f"{index:06d}.txt", f"{index}.txt"):
            if (self._calib_dir / name).is_file():
                return read_calib(self._calib_dir / name)
        raise FrameError(
            self._calib_dir / f"{index:06d}.txt",
            "missing file (calibration needed beside the labels)",
        )

    def _parsed(
        self, index: int
    ) -> tuple[list[tuple[str, npt.NDArray[np.float64]]], npt.NDArray[np.float64]] | None:
        path = self._label_files.get(index)
        if path is None:
            return None
        return read_label_file(path, self.calib(index))

    def labels(self, index: int) -> list[Label] | None:
        """KITTI's objects of frame ``index`` in the LiDAR (= world) frame, hit counts from the
        cloud; ``None`` without a label file. DontCare lines are in :meth:`view`."""
        parsed = self._parsed(index)
        if parsed is None:
            return None
        objects, _ = parsed
        labels = [Label(f"{k}", box, cls) for k, (cls, box) in enumerate(objects)]
        if index in self._bins:
            labels = with_hits(labels, {VEHICLE_ID: self._read(VEHICLE_ID, index)})
        return labels

    def has_labels(self, index: int) -> bool:
        return index in self._label_files

    def view(self, index: int) -> CameraView | None:
        """The left colour camera's view with the frame's DontCare boxes; ``None`` without a
        label file (no ground truth to restrict)."""
        parsed = self._parsed(index)
        if parsed is None:
            return None
        calib = self.calib(index)
        size = None
        for name in (f"{index:06d}.png", f"{index}.png"):
            size = size or _png_size(self._image_dir / name)
        width, height = size or IMAGE_SIZE
        # World = LiDAR frame here (identity pose), so T_cam_world is T_cam_velo.
        return CameraView(calib.T_cam_velo, calib.P2, width, height, parsed[1])
