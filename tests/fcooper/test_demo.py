"""``fcooper demo``: one command runs edge, link and fleet as processes, and stops them all."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def _demo(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "fcooper", "demo", "--out", str(out), *args]


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_the_demo_shows_fusion_and_leaves_nothing_running(tmp_path: Path) -> None:
    done = subprocess.run(
        _demo(tmp_path / "demo", "--frames", "2"), capture_output=True, text=True, timeout=170
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "each car alone vs fused" in done.stdout and "where the milliseconds go" in done.stdout
    assert "AP@0.7" in done.stdout and "Traceback" not in done.stderr
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert {f["status"] for f in report["frames"]} == {"ok"} and len(report["frames"]) == 6
    assert any(f["fused"] for f in report["frames"])
    assert (tmp_path / "demo" / "bev_fused_vs_alone.png").stat().st_size > 10_000
    pids = [int(p) for p in re.findall(r"pid (\d+)", done.stderr)]
    assert len(pids) >= 1 and all(_gone(p) for p in pids)


def test_ctrl_c_stops_every_process(tmp_path: Path) -> None:
    demo = subprocess.Popen(
        _demo(tmp_path / "demo", "--frames", "30"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # As from a terminal: a shell's background job (CI run with `&`) inherits SIGINT
        # ignored, and Python then never raises KeyboardInterrupt.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    assert demo.stderr is not None
    pids, lines = [], []
    try:
        for line in demo.stderr:
            lines.append(line)
            pids += [int(p) for p in re.findall(r"pid (\d+)", line)]
            if "frame 0: ok" in line:  # the fleet is under way
                break
        demo.send_signal(signal.SIGINT)
        stderr = demo.stderr.read()  # the rest (communicate() would miss what is buffered)
        demo.wait(60)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 130, "".join(lines) + stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    assert pids and all(_gone(p) for p in pids)
    # SIGTERM reached the client, which wrote its report on the way out.
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["interrupted"]
