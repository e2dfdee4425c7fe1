"""Our own frame directory (docs/formats.md): reader and the writers that produce it.

::

    DIR/scene.json              {"name", "lidar", "rate_hz", "origin", "scenario", "seed"}
    DIR/<vehicle_id>/<i>.bin    float32 little-endian N x 4, LiDAR frame (points.py)
    DIR/<vehicle_id>/<i>.json   {"t", "pose", "pose_noise"}
    DIR/labels/<i>.json         [{"id", "box", "class", "points"}, ...]   (optional)

``<i>`` is the frame index, written as 6 digits (``000042``); readers take any run of digits.
Every writer checks its record with the very parser the reader uses, so what is written is
always readable, and floats go through :func:`repr` (JSON), so poses round-trip exactly.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fcooper.errors import FrameError
from fcooper.frames import _fields as fields
from fcooper.frames._io import load_json, pair_files, scan_numbered, write_atomic
from fcooper.frames.points import read_points_bin, write_points_bin
from fcooper.frames.records import Frame, Label, PoseNoise, SceneInfo
from fcooper.frames.source import FrameSource

__all__ = ["LayoutSource", "is_layout", "write_frame", "write_labels", "write_scene"]

SCENE_FILE = "scene.json"
LABELS_DIR = "labels"

# Folder-safe names; no leading dot, because readers skip hidden folders.
_VEHICLE_ID = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]*")
_RESERVED = frozenset({LABELS_DIR, SCENE_FILE})

_SCENE_REQUIRED = ("name", "lidar", "rate_hz")
_SCENE_OPTIONAL = ("origin", "scenario", "seed")
_FRAME_REQUIRED = ("t", "pose")
_FRAME_OPTIONAL = ("pose_noise",)
_NOISE_KEYS = ("sigma_m", "sigma_deg", "true_pose")
_LABEL_REQUIRED = ("id", "box", "class")
_LABEL_OPTIONAL = ("points",)


def is_layout(root: Path) -> bool:
    """Whether ``root`` is one of our own frame directories (it holds ``scene.json``)."""
    return (root / SCENE_FILE).is_file()


def check_vehicle_id(path: Path, vehicle_id: str) -> None:
    """Raise :class:`FrameError` unless ``vehicle_id`` can be a vehicle folder name."""
    if not _VEHICLE_ID.fullmatch(vehicle_id) or vehicle_id in _RESERVED:
        raise FrameError(
            path,
            f"invalid vehicle id {vehicle_id!r} (letters, digits, '_', '.', '-'; no leading '.';"
            f" not {' or '.join(sorted(_RESERVED))})",
        )


def _frame_name(index: int) -> str:
    return f"{index:06d}"


# ---- parsing (shared by readers and writers) -------------------------------------------------


def _parse_scene(path: Path, obj: object) -> SceneInfo:
    d = fields.check_keys(path, obj, "scene", _SCENE_REQUIRED, _SCENE_OPTIONAL)
    rate = fields.number(path, d["rate_hz"], "rate_hz")
    if rate <= 0:
        raise FrameError(path, f"rate_hz must be positive, got {rate}")
    origin = d.get("origin")
    scenario = d.get("scenario")
    seed = d.get("seed")
    return SceneInfo(
        name=fields.string(path, d["name"], "name"),
        lidar=fields.string(path, d["lidar"], "lidar"),
        rate_hz=rate,
        origin=None if origin is None else _triple(fields.vector(path, origin, "origin", 3)),
        scenario=None if scenario is None else fields.string(path, scenario, "scenario"),
        seed=None if seed is None else fields.integer(path, seed, "seed"),
    )


def _triple(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _parse_frame_meta(path: Path, obj: object) -> tuple[float, np.ndarray, PoseNoise | None]:
    """``(t, pose (6,), pose_noise)`` from a frame's ``.json``."""
    d = fields.check_keys(path, obj, "frame", _FRAME_REQUIRED, _FRAME_OPTIONAL)
    t = fields.number(path, d["t"], "t")
    pose = fields.vector(path, d["pose"], "pose", 6)
    noise_obj = d.get("pose_noise")
    noise = None
    if noise_obj is not None:
        n = fields.check_keys(path, noise_obj, "pose_noise", _NOISE_KEYS)
        sigma_m = fields.number(path, n["sigma_m"], "pose_noise.sigma_m")
        sigma_deg = fields.number(path, n["sigma_deg"], "pose_noise.sigma_deg")
        if sigma_m < 0 or sigma_deg < 0:
            raise FrameError(path, "pose_noise sigmas must be >= 0 (negative)")
        true_pose = fields.vector(path, n["true_pose"], "pose_noise.true_pose", 6)
        noise = PoseNoise(sigma_m=sigma_m, sigma_deg=sigma_deg, true_pose=true_pose)
    return t, pose, noise


def _parse_labels(path: Path, obj: object) -> list[Label]:
    if not isinstance(obj, list):
        raise FrameError(path, f"labels must be a list, got {type(obj).__name__}")
    labels: list[Label] = []
    seen: set[str] = set()
    for i, item in enumerate(obj):
        what = f"label {i}"
        d = fields.check_keys(path, item, what, _LABEL_REQUIRED, _LABEL_OPTIONAL)
        label_id = fields.string(path, d["id"], f"{what}.id")
        if label_id in seen:
            raise FrameError(path, f"{what}: id {label_id!r} appears twice (duplicate)")
        seen.add(label_id)
        box = fields.vector(path, d["box"], f"{what}.box", 7)
        if (box[3:6] <= 0).any():
            raise FrameError(
                path, f"{what}: box sizes l, w, h must be > 0, got {box[3:6].tolist()}"
            )
        counts = d.get("points", {})
        if not isinstance(counts, dict):
            raise FrameError(path, f"{what}.points must be an object {{vehicle_id: hits}}")
        points = {
            str(vid): fields.integer(path, n, f"{what}.points[{vid!r}]", minimum=0)
            for vid, n in counts.items()
        }
        cls = fields.string(path, d["class"], f"{what}.class")
        labels.append(Label(id=label_id, box=box, cls=cls, points=points))
    return labels


# ---- writers ---------------------------------------------------------------------------------


def _json_scalar(value: object) -> object:
    """NumPy integers/floats as ``int``/``float``; anything else unchanged, for the parser."""
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def _json_vector(value: object) -> object:
    """An array-like of numbers as a (nested) list of ``float``; anything else unchanged."""
    try:
        return np.asarray(value, dtype=np.float64).tolist()
    except (TypeError, ValueError):
        return value


def _dump(path: Path, obj: object, indent: int | None = 2) -> None:
    try:
        text = json.dumps(obj, indent=indent, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise FrameError(path, f"cannot write as JSON: {exc}") from exc
    write_atomic(path, (text + "\n").encode("utf-8"))


def write_scene(root: Path, scene: SceneInfo) -> None:
    """Write ``root/scene.json`` (creating ``root``); every key is written, unset ones as null."""
    path = Path(root) / SCENE_FILE
    obj = {
        "name": scene.name,
        "lidar": scene.lidar,
        "rate_hz": _json_scalar(scene.rate_hz),
        "origin": None if scene.origin is None else _json_vector(scene.origin),
        "scenario": scene.scenario,
        "seed": _json_scalar(scene.seed),
    }
    _parse_scene(path, obj)
    _dump(path, obj)


def write_frame(root: Path, frame: Frame) -> None:
    """Write ``root/<vehicle_id>/<index:06d>.bin`` (points) and ``.json`` (t, pose, pose_noise).

    ``frame.points`` (N, 4) is stored as float32 (bit-exact for float32 input). The ``.bin`` goes
    first, so a reader never finds metadata without its cloud.
    """
    folder = Path(root) / frame.vehicle_id
    check_vehicle_id(folder, frame.vehicle_id)
    index = _json_scalar(frame.index)
    base = folder / _frame_name(fields.integer(folder, index, "frame index", minimum=0))
    meta_path = base.with_suffix(".json")
    noise = frame.pose_noise
    obj = {
        "t": _json_scalar(frame.t),
        "pose": _json_vector(frame.pose),
        "pose_noise": None
        if noise is None
        else {
            "sigma_m": _json_scalar(noise.sigma_m),
            "sigma_deg": _json_scalar(noise.sigma_deg),
            "true_pose": _json_vector(noise.true_pose),
        },
    }
    _parse_frame_meta(meta_path, obj)
    write_points_bin(base.with_suffix(".bin"), np.asarray(frame.points))
    _dump(meta_path, obj)


def write_labels(root: Path, index: int, labels: Sequence[Label]) -> None:
    """Write ``root/labels/<index:06d>.json``: one compact JSON object per line, world frame."""
    folder = Path(root) / LABELS_DIR
    number = fields.integer(folder, _json_scalar(index), "labels index", minimum=0)
    path = folder / f"{_frame_name(number)}.json"
    items = [
        {
            "id": label.id,
            "box": _json_vector(label.box),
            "class": label.cls,
            "points": {vid: _json_scalar(n) for vid, n in label.points.items()},
        }
        for label in labels
    ]
    _parse_labels(path, items)
    try:
        lines = [json.dumps(item, allow_nan=False) for item in items]
    except (TypeError, ValueError) as exc:
        raise FrameError(path, f"cannot write as JSON: {exc}") from exc
    body = "[\n" + ",\n".join(lines) + "\n]\n" if lines else "[]\n"
    write_atomic(path, body.encode("utf-8"))


# ---- reader ----------------------------------------------------------------------------------


class LayoutSource(FrameSource):
    """Reader of our own layout. Vehicle folders are the sub-folders (not hidden, not
    ``labels``) holding numbered ``.bin``/``.json`` files; other folders are ignored.

    Opening checks ``scene.json`` and that every ``.bin`` has its ``.json`` and vice versa;
    the frame files themselves are parsed by :meth:`read`.
    """

    def __init__(self, root: Path) -> None:
        scene_path = root / SCENE_FILE
        scene = _parse_scene(scene_path, load_json(scene_path))
        self._files: dict[str, dict[int, tuple[Path, Path]]] = {}
        for folder in sorted(p for p in root.iterdir() if p.is_dir()):
            if folder.name.startswith(".") or folder.name == LABELS_DIR:
                continue
            pairs = pair_files(folder, ".bin", ".json")
            if pairs:
                check_vehicle_id(folder, folder.name)
                self._files[folder.name] = pairs
        if not self._files:
            raise FrameError(root, "has scene.json but no vehicle folder with frames (<id>/*.bin)")
        labels_dir = root / LABELS_DIR
        self._labels = scan_numbered(labels_dir, (".json",))[".json"] if labels_dir.is_dir() else {}
        super().__init__(root, scene, {vid: pairs.keys() for vid, pairs in self._files.items()})

    def _read(self, vehicle_id: str, index: int) -> Frame:
        bin_path, meta_path = self._files[vehicle_id][index]
        points = read_points_bin(bin_path)
        t, pose, noise = _parse_frame_meta(meta_path, load_json(meta_path))
        return Frame(vehicle_id, index, t, points, pose, noise)

    def has_labels(self, index: int) -> bool:
        return index in self._labels

    def labels(self, index: int) -> list[Label] | None:
        """Labels of step ``index``; ``None`` when ``labels/<index>.json`` does not exist
        (unknown ground truth, as opposed to ``[]``: no objects)."""
        path = self._labels.get(index)
        if path is None:
            return None
        labels = _parse_labels(path, load_json(path))
        self._check_own_labels(index, labels)
        return labels
