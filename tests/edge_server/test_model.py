"""Limits derived from the detector, and the memory budget the edge refuses to exceed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from edge_server.model import codec_limits, load_model, memory_budget
from edge_server.settings import EdgeSettings
from fcooper.codec import SpatialPayload, WireFrame, decode, encode
from fcooper.errors import CodecError, ConfigError
from fcooper.model import get_preset


def test_limits_follow_the_detector(tmp_path: Path) -> None:
    settings = EdgeSettings(keys_dir=tmp_path)
    cfg = get_preset("lite")
    limits, body = codec_limits(cfg, settings)
    nx, ny, nz = cfg.grid.grid_size
    assert limits.max_grid_cells == nx * ny * nz
    assert limits.max_channels == max(cfg.voxel_channels, cfg.spatial_channels)
    assert limits.max_n == max(nx * ny * nz, settings.max_points)
    # Every f32 frame of the model fits: all voxels, all channels.
    assert limits.max_decompressed_bytes >= nx * ny * nz * cfg.voxel_channels * 4
    assert (
        body
        > limits.max_decompressed_bytes
        == codec_limits(cfg, settings)[0].max_decompressed_bytes
    )
    given = EdgeSettings(keys_dir=tmp_path, max_body_bytes=1000, max_decompressed_bytes=5000)
    assert codec_limits(cfg, given)[0].max_decompressed_bytes == 5000
    assert codec_limits(cfg, given)[1] == 1000


def test_a_tiny_body_declaring_a_huge_grid_is_refused_at_decode(tmp_path: Path) -> None:
    limits, _ = codec_limits(get_preset("lite"), EdgeSettings(keys_dir=tmp_path))
    payload = SpatialPayload(
        cells=np.array([[4095, 4095]]),
        features=np.ones((1, 64), np.float32),
        channels=np.arange(64),
        grid=(4096, 4096),
        num_channels=64,
    )
    body = encode(WireFrame("car0", 0, 0.0, (0.0,) * 6, "lite:x", payload), dtype="u8")  # type: ignore[arg-type]
    assert len(body) < 400
    with pytest.raises(CodecError) as info:
        decode(body, "zstd", limits)
    assert info.value.field == "grid"


def test_the_budget_adds_up_and_refuses_to_start(tiny_weights: Path, tmp_path: Path) -> None:
    settings = EdgeSettings(weights=tiny_weights, keys_dir=tmp_path)
    model = load_model(settings)
    m = model.memory
    assert m.total == m.bodies + m.decoding + m.store + m.fusion <= m.budget
    assert m.bodies == settings.max_in_flight * model.max_body_bytes
    assert memory_budget(model.config, model.limits, settings) == m
    tight = EdgeSettings(weights=tiny_weights, keys_dir=tmp_path, memory_budget_bytes=m.total - 1)
    with pytest.raises(ConfigError, match="memory_budget_bytes"):
        load_model(tight)
