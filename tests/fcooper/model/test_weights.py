"""Weights files: round trip, manifest hash, and clear errors for bad files."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from fcooper.errors import WeightsError
from fcooper.model import Detector, get_preset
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
    # Same tensor shapes, other meaning: trained with the VFE's x, y replaced by centre offsets.
    other = Detector(replace(get_preset("tiny"), sensor_xy=False, max_points=4))
    path = tmp_path / "tiny.pt"
    save_weights(other, path, {})
    with pytest.raises(WeightsError, match=r"tiny\.pt: .*changed: max_points, sensor_xy"):
        load_detector(path)
    # Post-processing thresholds and loss weights are not part of what the weights compute.
    tuned = replace(get_preset("tiny"), score_threshold=0.5, vote_iou=0.5, box_weights=(2.0,) * 7)
    save_weights(Detector(tuned), path, {})
    assert load_detector(path).detector.config == get_preset("tiny")
    # A record from before a field existed counts it at its default: loads while the preset
    # keeps the default, is refused once the preset turns the option on.
    det = Detector(get_preset("tiny"))
    record = json.loads(config_record(det.config))
    del record["normalise_inputs"]
    older = tmp_path / "older.pt"
    torch.save(
        {"preset": "tiny", "config": json.dumps(record), "state_dict": det.state_dict()}, older
    )
    assert load_detector(older).detector.config == get_preset("tiny")
    turned_on = replace(det.config, normalise_inputs=True)
    assert _config_changes(json.dumps(record), turned_on) == ["normalise_inputs"]
    # A file from before the config record loads unchecked.
    legacy = tmp_path / "legacy.pt"
    torch.save({"preset": "tiny", "state_dict": other.state_dict()}, legacy)
    assert load_detector(legacy).detector.config == get_preset("tiny")


def test_init_from_keeps_what_fits_and_lists_the_rest(tmp_path: Path) -> None:
    torch.manual_seed(0)
    old = Detector(get_preset("tiny"))
    path = tmp_path / "tiny.pt"
    save_weights(old, path, {"command": "fcooper train ..."})
    # The same preset with a stride-1 RPN: the upsampling layers change shape, a mixing layer
    # is new, everything else (VFE, middle, RPN blocks, heads) is copied.
    new = Detector(replace(get_preset("tiny"), output_stride=1))
    record = init_from(new, path)
    assert record.manifest["command"] == "fcooper train ..."
    assert record.fresh and all(k.startswith(("rpn.ups.", "rpn.fine.")) for k in record.fresh)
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
    """A fine-tune that adds VFE inputs (centre offsets) and widens the 1x1 middle conv to 3x3
    starts from a detector that computes exactly what the old one did."""
    torch.manual_seed(0)
    base = replace(get_preset("tiny"), bev_kernel=1)
    old = Detector(base).eval()
    path = tmp_path / "tiny.pt"
    save_weights(old, path, {})
    new = Detector(replace(base, bev_kernel=3, centre_offsets=True)).eval()
    record = init_from(new, path)
    assert record.fresh == [] and record.rescaled == []
    assert record.grown == ["middle.bev.0.weight", "vfe.vfe.0.pointwise.0.weight"]
    grown = new.state_dict()["middle.bev.0.weight"]
    assert torch.equal(grown[:, :, 1, 1], old.state_dict()["middle.bev.0.weight"][:, :, 0, 0])
    assert grown.abs().sum() == grown[:, :, 1, 1].abs().sum()

    maps = _maps_of_one_cloud(old, new)
    assert torch.allclose(maps[0], maps[1], atol=1e-5)


def test_init_from_rescales_the_first_layer_when_inputs_become_normalised(tmp_path: Path) -> None:
    torch.manual_seed(0)
    old = Detector(get_preset("tiny")).eval()
    path = tmp_path / "tiny.pt"
    save_weights(old, path, {})
    new = Detector(replace(get_preset("tiny"), normalise_inputs=True, centre_offsets=True)).eval()
    record = init_from(new, path)
    assert record.rescaled == ["vfe.vfe.0.pointwise.0.weight"]
    # And back: a file of normalised inputs into a preset in metres.
    back_path = tmp_path / "unit.pt"
    save_weights(new, back_path, {})
    back = Detector(replace(get_preset("tiny"), centre_offsets=True)).eval()
    assert init_from(back, back_path).rescaled == ["vfe.vfe.0.pointwise.0.weight"]
    maps = _maps_of_one_cloud(old, new, back)
    torch.testing.assert_close(maps[0], maps[1], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(maps[0], maps[2], atol=1e-4, rtol=1e-4)
