"""Smoke runs of the service benchmarks (load, slots, end_to_end, fuzz, scale): the real scripts
against a real ``edge-server`` they start on 127.0.0.1 (scale: with a real redis-server and
nginx), tiny sizes, results in a temp dir.

They check that each script runs end to end and writes well-formed results; timings are never
asserted. A machine that cannot listen on loopback skips them (an external reason); a server
that fails to start fails them.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def _loopback() -> None:
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            s.listen(1)
    except OSError as exc:
        pytest.skip(f"cannot listen on 127.0.0.1 here ({exc}): the edge server cannot start")


def _bench(name: str, out: Path, *args: str) -> dict[str, Any]:
    """Run ``benchmarks/<name>.py --out out`` and check what it wrote there."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / f"{name}.py"), "--out", str(out), *args],
        capture_output=True,
        text=True,
        check=False,
        cwd=ROOT,
        env=env,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.startswith("# ")  # stdout: the markdown only; progress is on stderr
    md = (out / f"{name}.md").read_text()
    assert md.startswith("# ") and "|---" in md
    payload: dict[str, Any] = json.loads((out / f"{name}.json").read_text())
    assert payload["machine"]["cpu"] and payload["machine"]["cores"] >= 1
    return payload


def _percentiles(p: dict[str, float]) -> bool:
    values = [p["p50"], p["p95"], p["p99"], p["max"]]
    return (
        p["n"] > 0 and all(math.isfinite(v) and v >= 0 for v in values) and values == sorted(values)
    )


@pytest.mark.slow
def test_load(tmp_path: Path) -> None:
    args = ("--duration", "3", "--warmup", "1", "--vehicles", "3", "--spreads", "100")
    out = _bench("load", tmp_path, *args)
    (step,) = out["steps"]
    assert step["vehicles"] == 3 and step["spread_ms"] == 100 and step["requests"] == 9
    assert step["ok"] + sum(step["errors"].values()) == step["requests"]
    assert _percentiles(step["client_ms"]) and _percentiles(step["health_ms"])
    assert {"decode", "fuse", "rpn", "nms", "total", "compute"} <= step["stages_ms"].keys()
    assert all(_percentiles(p) for p in step["stages_ms"].values())
    assert step["neighbours_fused"]  # responses were read
    assert step["usage"]["server_cpu_s"] is not None and step["usage"]["answered"] >= step["ok"]
    assert out["largest_sustained"] == {"100": 3 if step["sustained"] else None}
    # the corridor fleet (three cars 100 m apart: each answered alone, no shared tile)
    assert out["config"]["fleet"] == "corridor" and step["area_pass"]["ms"] > 0
    assert step["passes_per_slot"] is None or step["passes_per_slot"] >= 1
    assert out["server"]["info"]  # /v1/info of the edge it ran
    assert {t["verdict"] for t in out["targets"]} <= {"met", "missed", "not measured"}


@pytest.mark.slow
def test_slots(tmp_path: Path) -> None:
    out = _bench("slots", tmp_path, "--slots", "2", "--deadlines", "0,100", "--fleets", "3")
    rows = out["rows"]
    assert [(r["fleet"], r["deadline_ms"]) for r in rows] == [(3, 0), (3, 100)]
    for row in rows:
        assert row["uploads"] == 6
        assert 0.0 <= row["all_expected_share"] <= 1.0
        assert 0.0 <= row["mean_fused"] <= row["mean_expected"] <= 2.0
        assert _percentiles(row["client_ms"])
        assert all(math.isnan(v) or 0.0 <= v <= 1.0 for v in row["ap"].values())
    bounds = out["offline"]["3"]
    assert set(bounds) == {"all neighbours (offline)", "none (offline)"}


@pytest.mark.slow
def test_end_to_end(tmp_path: Path) -> None:
    links = ("--links", "dsrc-6+no-foreground")  # a client option, through the link
    payload = _bench("end_to_end", tmp_path, "--captures", "2", *links)
    (run,) = payload["runs"]
    assert run["link"] == "dsrc-6+no-foreground" and run["answered"] == run["frames"] == 6
    stages = run["stages_ms"]
    for key in ("extract", "uplink", "uplink_airtime", "server.rpn", "downlink", "total"):
        assert stages[key]["median"] > 0, key
    # the parts cannot exceed the whole: capture to boxes holds the uplink and the edge's RPN
    assert stages["total"]["median"] > stages["uplink_airtime"]["median"]
    assert "dsrc-6" in (tmp_path / "end_to_end.md").read_text()


@pytest.mark.slow
def test_fuzz(tmp_path: Path) -> None:
    payload = _bench("fuzz", tmp_path, "--frames", "12")
    assert sum(payload["statuses"].values()) == 12 and payload["five_xx"] == 0
    assert payload["lockouts"] == [] and payload["rss_mb"]["after"] > 0


@pytest.mark.slow
def test_scale(tmp_path: Path) -> None:
    for program in ("redis-server", "nginx"):
        if shutil.which(program) is None:
            pytest.skip(f"{program} is not installed (.ci/run installs it)")
    args = ("--duration", "3", "--warmup", "1", "--vehicles", "3", "--fusions", "receiver")
    out = _bench("scale", tmp_path, *args)
    steps = {s["setup"]: s for s in out["steps"]}
    assert set(steps) == {"alone", "redis", "replicas"}
    for setup, step in steps.items():
        assert step["requests"] == 9 and step["ok"] + sum(step["errors"].values()) == 9
        assert _percentiles(step["client_ms"])
        # Only the edges on Redis time the shared script, and Redis counts its calls.
        assert ("share" in step["stages_ms"]) == (setup != "alone")
        assert ("redis_calls_per_upload" in step) == (setup != "alone")
    assert steps["redis"]["redis_calls_per_upload"] >= 1  # the upload's own, at least
    assert out["district"]["rows"] and {t["verdict"] for t in out["targets"]} <= {"met", "missed"}
