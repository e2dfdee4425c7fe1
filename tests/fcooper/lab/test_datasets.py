"""DataSpec: which simulated scenes (seeds) a split holds."""

from __future__ import annotations

from pathlib import Path

import pytest

from fcooper.errors import ConfigError
from fcooper.lab.datasets import DATA_ENV, DataSpec, default_data_root
from fcooper.sim import split_seeds


def _seeds(spec: DataSpec, split: str) -> dict[tuple[str, str], list[int]]:
    out: dict[tuple[str, str], list[int]] = {}
    for c in spec.configs(split):
        out.setdefault((c.scenario, c.lidar), []).append(c.seed)
    return out


def test_a_scene_keeps_its_seed_whatever_else_is_selected() -> None:
    full = _seeds(DataSpec(Path("d"), scenes=5), "train")
    assert len(full) == 6 and all(len(s) == 5 for s in full.values())
    every = [seed for s in full.values() for seed in s]
    assert len(set(every)) == len(every) and all(s in split_seeds("train") for s in every)
    fewer = _seeds(DataSpec(Path("d"), scenes=2), "train")
    assert all(fewer[pair] == full[pair][:2] for pair in fewer)
    one = _seeds(
        DataSpec(Path("d"), scenes=5, scenarios=("parking-lot",), lidars=("hdl64",)), "train"
    )
    assert one[("parking-lot", "hdl64")] == full[("parking-lot", "hdl64")]


def test_asking_for_more_scenes_than_the_split_holds_is_an_error() -> None:
    assert len(DataSpec(Path("d"), scenes=16).configs("val")) == 96
    with pytest.raises(
        ConfigError, match=r"scenes must be at most 16 \(the val split holds 16 scenes"
    ):
        DataSpec(Path("d"), scenes=17).configs("val")
    with pytest.raises(ConfigError, match="unknown scenario"):
        DataSpec(Path("d"), scenes=1, scenarios=("moon",)).configs("test")


def test_default_data_root_never_depends_on_the_current_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(DATA_ENV, raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_data_root() == tmp_path / "home" / ".cache" / "fcooper" / "data"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # ignored, as the XDG spec says
    assert default_data_root() == tmp_path / "home" / ".cache" / "fcooper" / "data"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_data_root() == tmp_path / "xdg" / "fcooper" / "data"
    monkeypatch.setenv(DATA_ENV, str(tmp_path / "scenes"))
    assert default_data_root() == tmp_path / "scenes"
    monkeypatch.setenv(DATA_ENV, "rel")  # made absolute once, against the cwd of the call
    assert default_data_root() == Path.cwd() / "rel"
    monkeypatch.setenv(DATA_ENV, "")  # empty: unset
    assert default_data_root() == tmp_path / "xdg" / "fcooper" / "data"
