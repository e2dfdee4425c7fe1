"""DataSpec: which simulated scenes (seeds) a split holds."""

from __future__ import annotations

from pathlib import Path

import pytest

from fcooper.errors import ConfigError
from fcooper.lab.datasets import DataSpec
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
    with pytest.raises(ConfigError, match="val split holds 16 scenes"):
        DataSpec(Path("d"), scenes=17).configs("val")
    with pytest.raises(ConfigError, match="unknown scenario"):
        DataSpec(Path("d"), scenes=1, scenarios=("moon",)).configs("test")
