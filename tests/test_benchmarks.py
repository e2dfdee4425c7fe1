"""Smoke runs of every benchmark script: the real script, tiny sizes, results in a temp dir.

The full-size runs (``bash benchmarks/reproduce.sh``) write benchmarks/results/ and take minutes
to tens of minutes; these check that each script still runs end to end on the shipped weights and
writes well-formed results. They say nothing about speed (timings are never asserted).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ("--scenes", "1", "--frames", "1")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Test scenes simulated once and shared by the accuracy benchmarks."""
    return tmp_path_factory.mktemp("data")


def _script(name: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, f"benchmarks/{name}.py", *args],
        capture_output=True,
        text=True,
        check=False,
        cwd=ROOT,
        env=env,
        timeout=600,
    )


def _bench(name: str, out: Path, *args: str) -> dict[str, Any]:
    result = _script(name, "--out", str(out / name), *args)
    assert result.returncode == 0, result.stderr[-3000:]
    md = (out / f"{name}.md").read_text()
    assert md.startswith("# ") and "|---" in md
    payload: dict[str, Any] = json.loads((out / f"{name}.json").read_text())
    assert payload["machine"]["cpu"]
    return payload


def test_bad_input_gets_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "nope.pt"
    result = _script("channels", "--weights", str(missing), "--out", str(tmp_path / "c"))
    assert result.returncode == 1
    assert result.stderr.strip() == f"channels.py: error: {missing}: no such weights file"
    assert not (tmp_path / "c.md").exists()


def _is_ap(value: float) -> bool:
    return math.isnan(value) or 0.0 <= value <= 1.0


@pytest.mark.slow
def test_table1(tmp_path: Path, data: Path) -> None:
    out = _bench("table1", tmp_path, *TINY, "--data", str(data))
    modes = {key.split("/")[0] for key in out["ap"]}
    assert modes == {"none", "vff", "sff", "raw", "late"}
    assert all(_is_ap(ap) for ap in out["ap"].values())
    assert (tmp_path / "table1_cdf.png").stat().st_size > 0
    assert "--scenes 1" in out["meta"]["command"]


@pytest.mark.slow
def test_robustness(tmp_path: Path, data: Path) -> None:
    out = _bench("robustness", tmp_path, *TINY, "--data", str(data))
    for setting in ("drift 0.1 m 0.5 deg", "sender offset 0.1 m 0 deg", "skew 200 ms"):
        assert setting in out["ap"]
    assert out["ap"].keys() == out["ap50"].keys()
    for setting, by_mode in out["ap50"].items():
        for mode, ap50 in by_mode.items():  # a looser IoU never lowers AP
            ap70 = out["ap"][setting][mode]
            assert all(_is_ap(v) for v in ap50.values())
            assert all(ap50[k] >= ap70[k] for k in ap70 if not math.isnan(ap70[k])), setting
    assert (tmp_path / "robustness.png").stat().st_size > 0


@pytest.mark.slow
def test_channels(tmp_path: Path, data: Path) -> None:
    out = _bench("channels", tmp_path, *TINY, "--data", str(data))
    assert "single vehicle" in out["ap"] and any(k.startswith("top-") for k in out["ap"])


@pytest.mark.slow
def test_payload(tmp_path: Path, data: Path) -> None:
    out = _bench("payload", tmp_path, *TINY, "--data", str(data))
    assert (tmp_path / "payload.png").stat().st_size > 0
    rows = {(r["variant"], r["lidar"]): r for r in out["rows"]}
    raw, vff = rows[("raw points", "vlp16")], rows[("VFF f32", "vlp16")]
    assert 0 < vff["wire_bytes"] < raw["wire_bytes"]  # features are smaller than the points
    assert all(_is_ap(r["ap_all"]) and r["encode_mb_s"] > 0 for r in out["rows"])


@pytest.mark.slow
def test_timing_benchmarks(tmp_path: Path) -> None:
    edge = _bench("edge_speed", tmp_path, "--repeats", "2")
    assert all(row["vff_fuse_ms"] > 0 for row in edge["rows"])
    det = _bench("detector_speed", tmp_path, "--presets", "lite", "--repeats", "2")
    assert {row["preset"] for row in det["rows"]} == {"lite"}
    sim = _bench("sim_speed", tmp_path, "--frames", "2", "--vehicles", "2")
    assert len(sim["rows"]) == 6
