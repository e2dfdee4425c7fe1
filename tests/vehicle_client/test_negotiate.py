"""``GET /v1/info`` checked against the local model and the run's options; config parsing."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

from fcooper.errors import ConfigError
from fcooper.model.weights import SHIPPED_WEIGHTS, LoadedWeights, load_detector
from vehicle_client.config import ClientConfig, parse_channels
from vehicle_client.errors import NegotiationError
from vehicle_client.negotiate import check_info


@pytest.fixture(scope="module")
def loaded() -> LoadedWeights:
    return load_detector(SHIPPED_WEIGHTS)


@pytest.fixture
def info(loaded: LoadedWeights) -> dict[str, Any]:
    cfg = loaded.detector.config
    return {
        "model": {
            "id": loaded.model_id,
            "preset": cfg.name,
            "grid": list(cfg.grid.grid_size),
            "voxel_channels": cfg.voxel_channels,
            "spatial_channels": cfg.spatial_channels,
        },
        "kinds": ["voxel", "spatial", "points", "boxes"],
        "compressions": ["zstd", "gzip"],
        "dtypes": ["f32", "f16", "u8"],
        "auth": {"mode": "signed", "warning": None},
        "slots": {"slot_wait_s": 0.1, "max_skew_s": 0.05},
    }


def _check(info: dict[str, Any], loaded: LoadedWeights, **kw: Any) -> Any:
    options = {"kind": "voxel", "compression": "zstd", "dtype": "u8", "signing": True} | kw
    return check_info(info, loaded, **options)


def test_a_matching_edge_is_accepted(info: dict[str, Any], loaded: LoadedWeights) -> None:
    edge = _check(info, loaded)
    assert edge.model_id == loaded.model_id and edge.signed and edge.slot_wait_s == 0.1


@pytest.mark.parametrize(
    ("change", "options", "words"),
    [
        (("model", "id", "lite:ffff"), {}, ["lite:ffff", "same weights"]),
        (("model", "grid", [1, 2, 3]), {}, ["grid"]),
        (("model", "spatial_channels", 3), {}, ["spatial_channels"]),
        (("kinds", None, ["spatial"]), {}, ["kinds", "voxel"]),
        (("dtypes", None, ["f32"]), {}, ["dtypes", "u8"]),
        (None, {"signing": False}, ["signed frames only", "--keys-dir"]),
    ],
)
def test_mismatches_are_refused_clearly(
    info: dict[str, Any], loaded: LoadedWeights, change: Any, options: Any, words: list[str]
) -> None:
    info = copy.deepcopy(info)
    if change is not None:
        top, key, value = change
        if key is None:
            info[top] = value
        else:
            info[top][key] = value
    with pytest.raises(NegotiationError) as exc:
        _check(info, loaded, **options)
    assert all(w in str(exc.value) for w in words), str(exc.value)


def test_an_unsigned_edge_takes_an_unsigned_client(
    info: dict[str, Any], loaded: LoadedWeights
) -> None:
    info["auth"] = {"mode": "unsigned", "warning": "signatures are off"}
    edge = _check(info, loaded, signing=False)
    assert not edge.signed and edge.warning == "signatures are off"


def test_channels() -> None:
    assert parse_channels("55-57", None) == (55, 56, 57)
    assert parse_channels("7,3,3", None) == (3, 7)
    assert parse_channels("top2", [9, 4, 1]) == (4, 9)
    assert parse_channels(None, None) is None
    for bad in ("x", "9-3", "top0", "top"):
        with pytest.raises(ConfigError, match="channels"):
            parse_channels(bad, [1, 2])


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"mode": "fast"}, "mode"),
        ({"channels": (1,)}, "channels"),
        ({"mode": "raw", "foreground": True}, "foreground"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"key": Path("k"), "keys_dir": Path("d")}, "key"),
        ({"server": "127.0.0.1:8000"}, "server"),
    ],
)
def test_config_names_the_field(kw: dict[str, Any], field: str) -> None:
    options = {"frames": Path("."), "server": "http://h"} | kw
    with pytest.raises(ConfigError, match=f"^{field}"):
        ClientConfig(**options)
