"""Saving and loading detector weights with their manifest (presets: docs/experiments.md).

A weights file ``NAME.pt`` holds ``{"preset": str, "config": str, "state_dict": {name: tensor}}``
and nothing else, so it loads with ``torch.load(weights_only=True)``: no pickled code runs.
``config`` is the preset's full definition as JSON: a preset whose definition changed since the
file was written (same tensor shapes, other meaning, e.g. another VFE input) is refused rather
than loaded into the wrong model (post-processing and loss weights may change); files written
before the field existed load unchecked, and a record naming a knob this version no longer has
loads only if it holds the one value the code now always uses. Beside it, ``NAME.json`` is the
manifest: preset, the file's SHA-256 (the *model hash* the wire format and the edge check, the
paper's "same model" assumption), and whatever the producer records — command, seeds, metrics.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fcooper.errors import WeightsError
from fcooper.model.config import DetectorConfig, get_preset
from fcooper.model.detector import Detector

__all__ = [
    "SHIPPED_WEIGHTS",
    "InitRecord",
    "LoadedWeights",
    "config_record",
    "display_path",
    "file_sha256",
    "init_from",
    "load_detector",
    "manifest_path",
    "save_weights",
    "update_manifest",
]


# The weights that ship inside the package (``fcooper train`` wrote them; recipe in lite.json):
# found from the installed package, whatever the current directory.
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "lite.pt"


def display_path(path: Path | str) -> str:
    """``path`` as reports print it: the shipped file as ``fcooper/weights/<name>`` (wherever the
    package is installed), any other as given."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(SHIPPED_WEIGHTS.parents[2]))
    except ValueError:
        return str(p)


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def manifest_path(weights: Path) -> Path:
    """The manifest beside a weights file: ``lite.pt`` -> ``lite.json``."""
    return weights.with_suffix(".json")


def _write_manifest(path: Path, manifest: dict[str, Any]) -> None:
    """Write ``manifest`` to ``path`` atomically: a concurrent reader sees the old or the new."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    tmp.replace(path)


def config_record(config: DetectorConfig) -> str:
    """A preset's full definition as canonical JSON (what a weights file's ``config`` holds)."""
    return json.dumps(asdict(config), sort_keys=True)


# Post-processing and loss knobs: changing them does not change what the weights compute.
_NOT_COMPUTED = frozenset(
    {
        "score_threshold",
        "nms_iou",
        "max_detections",
        "vote_iou",
        "refine_passes",
        "refine_weight",
        "alpha",
        "beta",
        "box_weights",
        "smooth_l1_beta",
    }
)


# Knobs removed from DetectorConfig (negative experiments, docs/experiments.md), each with the
# one value the code now always uses (its old default). A record holding that value describes
# the model this version builds; any other value, one it can no longer build.
_REMOVED = {
    "centre_offsets": False,  # no offsets to the voxel centre in the VFE input
    "sensor_xy": True,  # the VFE sees the points' sensor-frame x, y
    "normalise_inputs": False,  # the VFE input in metres
    "output_stride": 2,  # fcooper.model.rpn.RPN_STRIDE
    "sparse_spatial": True,  # the spatial map is 0 in BEV columns without a voxel
}


def _record(saved: object) -> dict[str, Any] | None:
    """A weights file's ``config`` record as a dict; None if it is not readable JSON of one."""
    if not isinstance(saved, str):
        return None
    try:
        old = json.loads(saved)
    except json.JSONDecodeError:
        return None
    return old if isinstance(old, dict) else None


def _unsupported(old: dict[str, Any]) -> str | None:
    """Why the saved record ``old`` describes a model this version cannot build (a removed knob
    at another value than the one now fixed), or None."""
    used = [
        f"{k}={json.dumps(old[k])}" for k, fixed in _REMOVED.items() if k in old and old[k] != fixed
    ]
    if not used:
        return None
    return f"written with {', '.join(used)}, which this version no longer supports"


def _config_changes(saved: str, current: DetectorConfig) -> list[str]:
    """Fields of ``current`` that differ from the ``saved`` record, post-processing and loss
    weights aside. A field added since the record was written counts as its default there
    (e.g. a new option that is off by default); a field removed since counts as unchanged if
    the record holds the value the code now always uses, and raises :class:`WeightsError`
    (naming it) if not."""
    old = _record(saved)
    if old is None:
        return ["config (unreadable)"]
    if reason := _unsupported(old):
        raise WeightsError(reason)
    for k in _REMOVED:
        old.pop(k, None)
    new = json.loads(config_record(current))
    for f in fields(DetectorConfig):
        if f.name not in old and f.default is not MISSING:
            old[f.name] = json.loads(json.dumps(f.default))
    keys = (old.keys() | new.keys()) - _NOT_COMPUTED
    return sorted(k for k in keys if old.get(k) != new.get(k))


def save_weights(detector: Detector, path: Path, manifest: dict[str, Any]) -> dict[str, Any]:
    """Write ``path`` and its manifest; returns the manifest as written (with hash and preset)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in detector.state_dict().items()}
    tmp = path.with_name(f".{path.name}.tmp")
    blob = {
        "preset": detector.config.name,
        "config": config_record(detector.config),
        "state_dict": state,
    }
    torch.save(blob, tmp)
    tmp.replace(path)
    full = {
        "preset": detector.config.name,
        "sha256": file_sha256(path),
        "file": path.name,
        **manifest,
    }
    _write_manifest(manifest_path(path), full)
    return full


@dataclass(frozen=True)
class LoadedWeights:
    """A detector in eval mode plus what its files said about it."""

    detector: Detector
    sha256: str
    manifest: dict[str, Any]

    @property
    def model_id(self) -> str:
        """``<preset>:<first 16 hex of the hash>``: what the wire format's ``model`` field holds."""
        return f"{self.detector.config.name}:{self.sha256[:16]}"


def _read_blob(p: Path) -> dict[str, Any]:
    """The checked top level of the weights file ``p``: preset, state dict, maybe config."""
    if not p.is_file():
        raise WeightsError(f"{p}: no such weights file")
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise WeightsError(
            f"{p}: not a readable weights file ({exc.__class__.__name__}: {exc})"
        ) from exc
    if not isinstance(blob, dict) or set(blob) - {"config"} != {"preset", "state_dict"}:
        raise WeightsError(f"{p}: expected a dict with 'preset', 'config' and 'state_dict'")
    return blob


def _read_manifest(p: Path, digest: str) -> dict[str, Any]:
    """The manifest beside ``p`` ({} if there is none); refuses one for another file."""
    mpath = manifest_path(p)
    if not mpath.is_file():
        return {}
    try:
        manifest: dict[str, Any] = json.loads(mpath.read_text())
    except json.JSONDecodeError as exc:
        raise WeightsError(f"{mpath}: invalid JSON ({exc.msg}, line {exc.lineno})") from exc
    if manifest.get("sha256") not in (None, digest):
        raise WeightsError(f"{mpath}: sha256 does not match {p.name} (stale manifest?)")
    return manifest


def load_detector(
    path: Path | str, device: str | torch.device = "cpu", precision: str = "fp32"
) -> LoadedWeights:
    """Load weights written by :func:`save_weights` (or ``fcooper train``) into a new detector,
    in eval mode on ``device``, its RPN in ``precision`` (:meth:`Detector.set_precision`).

    Every tensor's name and shape is checked against the preset the file names; a mismatch,
    a missing file or a corrupt one raises :class:`WeightsError` naming the file.
    """
    p = Path(path)
    blob = _read_blob(p)
    detector = Detector(get_preset(str(blob["preset"])))
    try:
        changed = _config_changes(blob["config"], detector.config) if "config" in blob else []
    except WeightsError as exc:
        raise WeightsError(f"{p}: {exc}; retrain or check out the code it came from") from None
    if changed:
        raise WeightsError(
            f"{p}: written for another definition of preset {detector.config.name!r} "
            f"(changed: {', '.join(changed)}); retrain or check out the code it came from"
        )
    expected = detector.state_dict()
    got = blob["state_dict"]
    missing = sorted(set(expected) - set(got))
    extra = sorted(set(got) - set(expected))
    if missing or extra:
        raise WeightsError(f"{p}: tensors missing {missing[:3]} / unexpected {extra[:3]}")
    for name, tensor in expected.items():
        if tuple(got[name].shape) != tuple(tensor.shape):
            raise WeightsError(
                f"{p}: tensor {name} has shape {tuple(got[name].shape)}, the "
                f"{detector.config.name!r} preset needs {tuple(tensor.shape)}"
            )
    detector.load_state_dict(got)
    digest = file_sha256(p)
    detector = detector.to(device).eval()
    detector.set_precision(precision)
    return LoadedWeights(detector, digest, _read_manifest(p, digest))


@dataclass(frozen=True)
class InitRecord:
    """What :func:`init_from` took from a weights file (for the new file's manifest)."""

    sha256: str
    manifest: dict[str, Any]
    fresh: list[str]  # tensors left at their new initialisation (absent or reshaped there)
    grown: list[str]  # weights embedded in zeros because their inputs or kernel grew


def _grown(old: torch.Tensor, layer: nn.Module) -> torch.Tensor | None:
    """``old`` embedded in zeros of ``layer``'s weight if ``layer`` is a Linear or a "same"
    padded Conv whose inputs or kernel grew (same outputs, dim 0; more inputs, dim 1, the old
    ones first; a wider kernel, dims 2+, the old one at its centre), else None.

    The layer then computes what it did as long as the new inputs come after the old ones: the
    new entries start at 0 and are learnt.
    """
    if isinstance(layer, nn.Conv2d | nn.Conv3d):
        if any(p != k // 2 for p, k in zip(layer.padding, layer.kernel_size, strict=True)):
            return None
    elif not isinstance(layer, nn.Linear):
        return None
    shape = tuple(layer.weight.shape)
    if old.dim() != len(shape) or old.shape[0] != shape[0]:
        return None
    grow = [n - o for o, n in zip(old.shape, shape, strict=True)]
    if min(grow) < 0 or not any(grow) or any(g % 2 for g in grow[2:]):
        return None
    out = old.new_zeros(shape)
    start = [0, 0, *(g // 2 for g in grow[2:])]
    out[tuple(slice(s, s + n) for s, n in zip(start, old.shape, strict=True))] = old
    return out


def init_from(detector: Detector, path: Path | str) -> InitRecord:
    """Start ``detector`` from the weights file ``path`` (fine-tuning): every tensor whose name
    and shape match is copied, a weight whose inputs or kernel grew is embedded in zeros (see
    :func:`_grown`: a 1x1 conv widened to 3x3, the refiner given the RPN's features too), the
    rest keep their fresh initialisation. Everything not copied as is gets listed.

    Unlike :func:`load_detector` this accepts a file of an older definition of the same preset
    (e.g. another RPN head); it refuses one of another preset, one sharing no tensor, and one
    written with a removed knob at another value than the one now fixed (its tensors would
    mean something else here).
    """
    p = Path(path)
    blob = _read_blob(p)
    if blob["preset"] != detector.config.name:
        raise WeightsError(f"{p}: preset {blob['preset']!r}, not {detector.config.name!r}")
    if (old := _record(blob.get("config"))) is not None and (reason := _unsupported(old)):
        raise WeightsError(f"{p}: {reason}")
    got = blob["state_dict"]
    state = detector.state_dict()
    same = {k: v for k, v in got.items() if k in state and tuple(v.shape) == tuple(state[k].shape)}
    if not same:
        raise WeightsError(f"{p}: no tensor fits preset {detector.config.name!r}")
    grown = {
        k: g
        for k, v in got.items()
        if k.endswith(".weight")
        and k in state
        and k not in same
        and (g := _grown(v, detector.get_submodule(k.removesuffix(".weight")))) is not None
    }
    detector.load_state_dict(same | grown, strict=False)
    digest = file_sha256(p)
    return InitRecord(
        digest,
        _read_manifest(p, digest),
        sorted(set(state) - set(same) - set(grown)),
        sorted(grown),
    )


def update_manifest(weights: Path, fields: dict[str, Any]) -> dict[str, Any]:
    """Add or replace ``fields`` in the manifest of ``weights`` (the weights file is unchanged)."""
    manifest = _read_manifest(weights, file_sha256(weights))
    manifest.update(fields)
    _write_manifest(manifest_path(weights), manifest)
    return manifest
