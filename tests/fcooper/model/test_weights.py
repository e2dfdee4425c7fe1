"""Weights files: round trip, manifest hash, and clear errors for bad files."""

from __future__ import annotations

import json
from dataclasses import fields, replace
from pathlib import Path

import pytest
import torch

from fcooper.errors import WeightsError
from fcooper.model import Detector, DetectorConfig, get_preset
from fcooper.model.weights import (
    _config_changes,
    config_record,
    init_from,
    load_detector,
    save_weights,
)


def test_round_trip_and_manifest(tmp_path: Path) -> None:
    det = Detector(get_preset("tiny"))
    path = tmp_path / "tiny.pt"
    manifest = save_weights(det, path, {"command": "fcooper train --preset tiny"})
    loaded = load_detector(path)
    assert loaded.sha256 == manifest["sha256"]
    assert loaded.manifest["command"] == "fcooper train --preset tiny"
    assert loaded.model_id.startswith("tiny:")
    for k, v in det.state_dict().items():
        assert torch.equal(loaded.detector.state_dict()[k], v)
    # Plain torch can read it without running pickled code.
    blob = torch.load(path, weights_only=True)
    assert blob["preset"] == "tiny"


def test_bad_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(WeightsError, match="no such weights file"):
        load_detector(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match=r"junk\.pt: not a readable weights file"):
        load_detector(junk)
    # A tiny state dict under the lite preset's name: shapes do not fit.
    wrong = tmp_path / "wrong.pt"
    torch.save({"preset": "lite", "state_dict": Detector(get_preset("tiny")).state_dict()}, wrong)
    with pytest.raises(WeightsError, match=r"wrong\.pt: tensor"):
        load_detector(wrong)


def test_stale_manifest_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "tiny.pt"
    save_weights(Detector(get_preset("tiny")), path, {})
    manifest = json.loads(path.with_suffix(".json").read_text())
    manifest["sha256"] = "0" * 64
    path.with_suffix(".json").write_text(json.dumps(manifest))
    with pytest.raises(WeightsError, match="does not match"):
        load_detector(path)


def test_a_changed_preset_definition_is_refused(tmp_path: Path) -> None:
    # Same tensor shapes, other meaning: trained on fewer points per voxel, another anchor.
    tiny = get_preset("tiny")
    other = Detector(replace(tiny, max_points=4, anchors=replace(tiny.anchors, z=-1.2)))
    path = tmp_path / "tiny.pt"
    save_weights(other, path, {})
    with pytest.raises(WeightsError, match=r"tiny\.pt: .*changed: anchors, max_points"):
        load_detector(path)
    # Post-processing thresholds and loss weights are not part of what the weights compute.
    tuned = replace(get_preset("tiny"), score_threshold=0.5, vote_iou=0.5, box_weights=(2.0,) * 7)
    save_weights(Detector(tuned), path, {})
    assert load_detector(path).detector.config == get_preset("tiny")
    # A record from before a field existed counts it at its default: loads while the preset
    # keeps the default, is refused once the preset turns the option on.
    det = Detector(get_preset("tiny"))
    record = json.loads(config_record(det.config))
    del record["refine_rpn_features"]
    older = tmp_path / "older.pt"
    torch.save(
        {"preset": "tiny", "config": json.dumps(record), "state_dict": det.state_dict()}, older
    )
    assert load_detector(older).detector.config == get_preset("tiny")
    turned_on = replace(det.config, refine_rpn_features=True)
    assert _config_changes(json.dumps(record), turned_on) == ["refine_rpn_features"]
    # A file from before the config record loads unchecked.
    legacy = tmp_path / "legacy.pt"
    torch.save({"preset": "tiny", "state_dict": other.state_dict()}, legacy)
    assert load_detector(legacy).detector.config == get_preset("tiny")


def test_init_from_keeps_what_fits_and_lists_the_rest(tmp_path: Path) -> None:
    torch.manual_seed(0)
    old = Detector(get_preset("tiny"))
    path = tmp_path / "tiny.pt"
    save_weights(old, path, {"command": "fcooper train ..."})
    # The same preset with narrower RPN upsampling: those layers and the heads' weights change
    # shape, everything else (VFE, middle, RPN blocks, heads' biases) is copied.
    new = Detector(replace(get_preset("tiny"), rpn_up=8))
    record = init_from(new, path)
    assert record.manifest["command"] == "fcooper train ..."
    assert "rpn.score.weight" in record.fresh and "rpn.score.bias" not in record.fresh
    heads = ("rpn.score.weight", "rpn.box.weight")
    assert all(k.startswith("rpn.ups.") or k in heads for k in record.fresh)
    for name, tensor in new.state_dict().items():
        if name not in record.fresh:
            assert torch.equal(tensor, old.state_dict()[name]), name
    assert record.grown == []
    other = tmp_path / "other.pt"
    torch.save({"preset": "lite", "state_dict": {}}, other)
    with pytest.raises(WeightsError, match=r"other\.pt: preset 'lite', not 'tiny'"):
        init_from(new, other)


def _maps_of_one_cloud(*detectors: Detector) -> list[torch.Tensor]:
    """Each detector's spatial map of the same seeded random cloud (3000 points, 30 x 30 m)."""
    gen = torch.Generator().manual_seed(1)
    lo, hi = torch.tensor([-15.0, -15.0, -2.5, 0.0]), torch.tensor([15.0, 15.0, 0.5, 1.0])
    points = lo + (hi - lo) * torch.rand((3000, 4), generator=gen)
    with torch.no_grad():
        return [d.spatial_features([d.voxel_features(d.voxelize(points))]) for d in detectors]


def test_init_from_grows_inputs_and_kernels_without_changing_the_output(tmp_path: Path) -> None:
    """A fine-tune that widens the 1x1 middle conv to 3x3 and gives the refiner the RPN's
    features too starts from a detector that computes exactly what the old one did."""
    torch.manual_seed(0)
    base = replace(get_preset("tiny"), bev_kernel=1)
    old = Detector(base).eval()
    assert old.refiner is not None
    torch.nn.init.normal_(old.refiner.out.weight, std=0.1)  # not the identity it starts as
    path = tmp_path / "tiny.pt"
    save_weights(old, path, {})
    new = Detector(replace(base, bev_kernel=3, refine_rpn_features=True)).eval()
    record = init_from(new, path)
    assert record.fresh == []
    assert record.grown == ["middle.bev.0.weight", "refiner.reduce.0.weight"]
    grown = new.state_dict()["middle.bev.0.weight"]
    assert torch.equal(grown[:, :, 1, 1], old.state_dict()["middle.bev.0.weight"][:, :, 0, 0])
    assert grown.abs().sum() == grown[:, :, 1, 1].abs().sum()

    maps = _maps_of_one_cloud(old, new)
    assert torch.allclose(maps[0], maps[1], atol=1e-5)
    boxes = torch.tensor(
        [[4.0, 1.0, -0.95, 3.9, 1.6, 1.56, 0.3], [-6.0, -3.0, -1.0, 4.2, 1.7, 1.5, 2.0]]
    )
    with torch.no_grad():
        refined = [
            d.refine(d.rpn_maps(m)[2][0], boxes) for d, m in zip((old, new), maps, strict=True)
        ]
    assert not torch.allclose(refined[0], boxes, atol=1e-3)
    torch.testing.assert_close(refined[0], refined[1], atol=1e-5, rtol=1e-5)


def _with_record(tmp_path: Path, name: str, **saved: object) -> Path:
    """A tiny weights file whose config record holds ``saved`` on top of the preset's."""
    det = Detector(get_preset("tiny"))
    record = json.loads(config_record(det.config)) | saved
    path = tmp_path / name
    torch.save(
        {"preset": "tiny", "config": json.dumps(record), "state_dict": det.state_dict()}, path
    )
    return path


def test_removed_knobs_load_at_their_fixed_value_and_are_refused_otherwise(tmp_path: Path) -> None:
    """Records written before the negative experiments' knobs were removed (the shipped weights
    among them) name them at their old defaults, which is what the code now always does."""
    defaults = {
        "centre_offsets": False,
        "sensor_xy": True,
        "normalise_inputs": False,
        "output_stride": 2,
        "sparse_spatial": True,
    }
    assert not defaults.keys() & {f.name for f in fields(DetectorConfig)}
    older = _with_record(tmp_path, "older.pt", **defaults)
    assert load_detector(older).detector.config == get_preset("tiny")
    assert init_from(Detector(get_preset("tiny")), older).fresh == []
    for knob, value, shown in [
        ("centre_offsets", True, "true"),
        ("sensor_xy", False, "false"),
        ("normalise_inputs", True, "true"),
        ("output_stride", 1, "1"),
        ("sparse_spatial", False, "false"),
    ]:
        path = _with_record(tmp_path, f"{knob}.pt", **(defaults | {knob: value}))
        message = rf"{knob}\.pt: written with {knob}={shown}, which this version no longer supports"
        with pytest.raises(WeightsError, match=message):
            load_detector(path)
        with pytest.raises(WeightsError, match=message):
            init_from(Detector(get_preset("tiny")), path)
