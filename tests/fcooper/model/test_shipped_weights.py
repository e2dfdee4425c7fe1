"""The weights in the repo: loadable, matching their manifest, and produced by `fcooper train`."""

from __future__ import annotations

from pathlib import Path

import torch

from fcooper.model.weights import file_sha256, load_detector, manifest_path

WEIGHTS = Path(__file__).parents[3] / "fcooper" / "weights" / "lite.pt"


def test_shipped_lite_weights_match_their_manifest_and_run() -> None:
    loaded = load_detector(WEIGHTS)
    manifest = loaded.manifest
    assert manifest_path(WEIGHTS).exists() and manifest["preset"] == "lite"
    assert manifest["sha256"] == file_sha256(WEIGHTS) == loaded.sha256
    assert manifest["command"].startswith("fcooper train ")
    assert manifest["train_seeds"] and manifest["metrics"]
    assert WEIGHTS.stat().st_size < 10_000_000  # "a few MB"
    assert torch.load(WEIGHTS, map_location="cpu", weights_only=True)  # no pickled code
    spatial = loaded.detector.config.spatial_channels
    assert sorted(manifest["channel_ranking"]) == list(range(spatial))
    with torch.no_grad():
        (out,) = loaded.detector([torch.zeros((0, 4))])
    assert len(out) == 0
