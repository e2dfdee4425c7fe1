"""Settings from the environment and keyword arguments, checked at the process edge."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from edge_server.settings import EdgeSettings, get_settings, load_settings
from fcooper.errors import ConfigError
from fcooper.model.weights import SHIPPED_WEIGHTS
from fcooper.vocabulary import COMPRESSIONS, DTYPES, KINDS


def test_settings_load_without_torch() -> None:
    """``edge-server --help`` and a bad setting are answered before torch loads: the settings
    check against fcooper.vocabulary, the codec's own vocabularies."""
    import fcooper.codec

    assert (fcooper.codec.KINDS, fcooper.codec.COMPRESSIONS, fcooper.codec.DTYPES) == (
        KINDS,
        COMPRESSIONS,
        DTYPES,
    )
    code = "import sys, edge_server.settings, vehicle_client.config; print('torch' in sys.modules)"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.stdout.split() == ["False"], run.stdout + run.stderr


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


def test_a_toml_file_under_the_environment_under_the_options(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Precedence: options > FCOOPER_EDGE_* > the --config file > defaults; lists as TOML
    arrays or as the environment's comma-separated strings."""
    config = tmp_path / "edge.toml"
    config.write_text(
        'slot_wait = 0.3\nmax_skew = 0.08\nkinds = ["voxel", "spatial"]\n'
        f'compressions = "zstd"\nkeys_dir = "{tmp_path}"\n'
    )
    monkeypatch.setenv("FCOOPER_EDGE_MAX_SKEW", "0.07")
    settings = load_settings(config, slot_wait="0.2", port=None)  # None: option not given
    assert settings.slot_wait == 0.2  # option over file
    assert settings.max_skew == 0.07  # environment over file
    assert settings.kinds == ("voxel", "spatial") and settings.compressions == ("zstd",)
    assert settings.keys_dir == tmp_path and settings.port == 8000  # file, default
    assert (
        load_settings(None, allow_unsigned=True).slot_wait
        == EdgeSettings(allow_unsigned=True).slot_wait
    )  # no file: as before
    assert EdgeSettings(allow_unsigned=True).kinds == tuple(KINDS)  # the file stays its own


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("slot_wai = 1\n", ["'slot_wai' is no edge setting"]),
        ("slot_wait = \n", ["not TOML"]),
        ("slot_wait = -1\nallow_unsigned = true\n", ["slot_wait:", "greater than"]),
        (None, ["cannot be read"]),
    ],
    ids=["unknown-key", "not-toml", "bad-value", "missing"],
)
def test_a_bad_file_is_named(tmp_path: Path, text: str | None, words: list[str]) -> None:
    config = tmp_path / "edge.toml"
    if text is not None:
        config.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_settings(config)
    assert str(caught.value).startswith(f"{config}: ")
    assert all(word in str(caught.value) for word in words), str(caught.value)


def test_a_bad_value_from_the_environment_is_not_blamed_on_the_file(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    config = tmp_path / "edge.toml"
    config.write_text("slot_wait = 0.3\nallow_unsigned = true\n")
    monkeypatch.setenv("FCOOPER_EDGE_SLOT_WAIT", "-1")
    with pytest.raises(ValidationError):
        load_settings(config)


def test_the_documented_file_loads(tmp_path: Path) -> None:
    """docs/edge.md's example TOML is a valid configuration."""
    doc = (Path(__file__).parents[2] / "docs" / "edge.md").read_text()
    example = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "edge.toml").write_text(example)
    settings = load_settings(tmp_path / "edge.toml")
    assert settings.slot_wait == 0.3 and settings.redis_url is not None
