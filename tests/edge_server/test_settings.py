"""Settings from the environment and keyword arguments, checked at the process edge."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from edge_server import settings as settings_module
from edge_server.settings import EdgeSettings, get_settings
from fcooper.codec import COMPRESSIONS, DTYPES, KINDS
from fcooper.model.weights import SHIPPED_WEIGHTS


def test_the_vocabularies_are_the_codecs() -> None:
    # Repeated in settings so that --help needs no torch; they must not drift.
    assert settings_module._KINDS == KINDS
    assert settings_module._COMPRESSIONS == COMPRESSIONS
    assert settings_module._DTYPES == DTYPES


def test_defaults_are_safe(tmp_path: Path) -> None:
    s = EdgeSettings(keys_dir=tmp_path)
    assert s.weights == SHIPPED_WEIGHTS and not s.allow_unsigned and s.clock_window == 30.0
    assert s.kinds == KINDS and s.host == "127.0.0.1"
    with pytest.raises(ValidationError, match="keys_dir is required"):
        EdgeSettings()


def test_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("FCOOPER_EDGE_KEYS_DIR", str(tmp_path))
    monkeypatch.setenv("FCOOPER_EDGE_KINDS", "voxel, spatial")
    monkeypatch.setenv("FCOOPER_EDGE_POSE_GATE", "0.3,1")
    monkeypatch.setenv("FCOOPER_EDGE_SLOT_WAIT", "0.2")
    s = EdgeSettings()
    assert s.kinds == ("voxel", "spatial") and s.pose_gate == (0.3, 1.0) and s.slot_wait == 0.2
    get_settings.cache_clear()
    try:
        assert get_settings() is get_settings() and get_settings().keys_dir == tmp_path
    finally:
        get_settings.cache_clear()


@pytest.mark.parametrize(
    "bad",
    [
        {"kinds": "voxel,lidar"},
        {"compressions": ""},
        {"dtypes": "f64"},
        {"max_skew": -1},
        {"slot_wait": 60},
        {"port": 70000},
        {"pose_gate": "1"},
        {"surprise": 1},
    ],
)
def test_bad_values_are_refused(tmp_path: Path, bad: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        EdgeSettings(keys_dir=tmp_path, **bad)  # type: ignore[arg-type]
