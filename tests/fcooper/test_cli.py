"""The console commands as a user runs them: real processes, exit codes, one-line errors."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fcooper.cli import option_message
from fcooper.frames import (
    Frame,
    Label,
    SceneInfo,
    open_frames,
    write_frame,
    write_labels,
    write_scene,
)
from fcooper.lab.inspection import summarize, visibility_text
from fcooper.sim import SIM_VERSION

ROOT = Path(__file__).resolve().parents[2]


def _run(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    # The checkout first on the path, so that a run from another directory imports it too.
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", *args],
        capture_output=True,
        text=True,
        check=False,
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": path, "COLUMNS": "200", **(env or {})},
        timeout=300,
    )


def test_help_lists_the_jobs() -> None:
    result = _run("fcooper", "--help")
    assert result.returncode == 0
    for command in ("simulate", "inspect", "train", "evaluate", "rank-channels"):
        assert command in result.stdout
    # The description says what the tool does, not only its first two commands.
    assert "train the detector" in result.stdout and "evaluate" in result.stdout.split("──")[0]


def test_evaluate_help_works_from_any_directory(tmp_path: Path) -> None:
    result = _run("fcooper", "evaluate", "--help", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "shipped in the package" in result.stdout and "FCOOPER_DATA" in result.stdout
    assert "runs/data" not in result.stdout


@pytest.mark.slow
def test_evaluate_runs_from_any_directory(tmp_path: Path) -> None:
    """Default weights from the package and scenes into $FCOOPER_DATA: nothing from the cwd."""
    cwd, data = tmp_path / "elsewhere", tmp_path / "cache"
    cwd.mkdir()
    result = _run(
        "fcooper",
        "evaluate",
        "--scenes",
        "1",
        "--frames",
        "1",
        "--split",
        "val",
        "--threads",
        "1",
        cwd=cwd,
        env={"FCOOPER_DATA": str(data), "OMP_NUM_THREADS": "1"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "# Evaluation — val split" in result.stdout and "lite.pt" in result.stdout
    assert len(list((data / f"sim{SIM_VERSION}" / "val").iterdir())) == 6  # 3 scenarios x 2 sensors
    assert list(cwd.iterdir()) == []


def test_option_errors_name_the_flag(tmp_path: Path) -> None:
    result = _run("fcooper", "simulate", "--out", str(tmp_path / "s"), "--pose-noise-m", "-1")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "--pose-noise-m must be a finite number >= 0" in result.stderr
    assert "pose_noise_m" not in result.stderr
    result = _run("fcooper", "simulate", "--out", str(tmp_path / "s"), "--vehicles", "9")
    assert "--vehicles must be an integer in 2..5, got 9" in result.stderr


@pytest.mark.parametrize(
    ("argv", "message", "expected"),
    [
        (
            ["train", "-o", "x"],
            "batch_size must be >= 1, got 0",
            "--batch-size must be >= 1, got 0",
        ),
        (["train"], "fusion modes must be among none, vff", "--fusion must be among none, vff"),
        (["train"], "pose_noise_deg must be >= 0", "--pose-noise-deg must be >= 0"),
        (["evaluate"], "split must be val or test", "--split must be val or test"),
        (["rank-channels"], "scenes must be at most 16 (the", "--scenes must be at most 16 (the"),
        (
            ["simulate"],
            "rate_hz must be a finite number > 0",
            "--rate-hz must be a finite number > 0",
        ),
        (["evaluate"], "vehicles must be 2..5", "vehicles must be 2..5"),  # no such option there
        (["simulate"], "framesets are odd", "framesets are odd"),  # a word, not the field
        ([], "seed must be >= 0", "--seed must be >= 0"),  # no command named: any command's
    ],
)
def test_option_message(argv: list[str], message: str, expected: str) -> None:
    assert option_message(message, argv) == expected


def _tiny_scene(root: Path) -> None:
    """Two vehicles, three captures, the last unlabelled: object "a" is seen by car0 in
    frames 0 and 1 and by car1 in frame 1; "b" is in frame 1 only, seen by nobody."""
    write_scene(root, SceneInfo(name="tiny", lidar="vlp16", scenario="multi-lane"))
    points = np.zeros((3, 4), dtype=np.float32)
    for index in range(3):
        for k, vid in enumerate(("car0", "car1")):
            pose = np.array([10.0 * k, 0.0, 1.7, 0.0, 0.0, 0.0])
            write_frame(root, Frame(vid, index, float(index), points[: index + 1], pose))

    def box(x: float) -> np.ndarray:
        return np.array([x, 5.0, 0.8, 4.0, 1.8, 1.5, 0.0])

    write_labels(root, 0, [Label("a", box(5.0), "car", {"car0": 9, "car1": 2})])
    write_labels(
        root,
        1,
        [
            Label("a", box(6.0), "car", {"car0": 9, "car1": 7}),
            Label("b", box(30.0), "car", {"car1": 1}),
        ],
    )


def test_inspect_counts_distinct_objects_and_per_frame_visibility(tmp_path: Path) -> None:
    _tiny_scene(tmp_path)
    summary = summarize(open_frames(tmp_path), min_points=5)
    assert summary.labelled_frames == 2 and summary.objects == 2 and summary.object_frames == 3
    assert summary.visible_by == (1, 1, 1)  # b@1: nobody; a@0: car0 only; a@1: both
    car0, car1 = summary.vehicles
    assert (car0.objects_seen, car0.seen_per_frame) == (1, 1.0)  # "a", in both frames
    assert (car1.objects_seen, car1.seen_per_frame) == (1, 0.5)  # "a", in one frame of two
    text = visibility_text(summary)
    assert text.startswith("2 distinct labelled objects in 2 frames (3 object-frames)")
    assert "by exactly one 1 (33%)" in text

    result = _run("fcooper", "inspect", str(tmp_path), "--min-points", "5")
    assert result.returncode == 0, result.stderr
    assert "distinct objects seen" in result.stdout and text in result.stdout


@pytest.mark.slow
def test_simulate_then_inspect(tmp_path: Path) -> None:
    out = tmp_path / "s"
    sim = _run(
        "fcooper",
        "simulate",
        "--scenario",
        "parking-lot",
        "--vehicles",
        "3",
        "--frames",
        "2",
        "--lidar",
        "vlp16",
        "--seed",
        "1",
        "--out",
        str(out),
    )
    assert sim.returncode == 0, sim.stderr
    assert (out / "scene.json").is_file() and (out / "car2" / "000001.bin").is_file()
    ins = _run("fcooper", "inspect", str(out))
    assert ins.returncode == 0, ins.stderr
    assert "car0" in ins.stdout and "by exactly one" in ins.stdout
    png = out / "bev_000000.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_directory_is_one_line_and_exit_1(tmp_path: Path) -> None:
    (tmp_path / "junk.txt").write_text("nothing here")
    result = _run("fcooper", "inspect", str(tmp_path))
    assert result.returncode == 1
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and str(tmp_path) in lines[0]


def test_bad_option_exits_non_zero() -> None:
    result = _run("fcooper", "simulate", "--out", "/tmp/never", "--scenario", "moon")
    assert result.returncode == 1
    assert "scenario" in result.stderr and "Traceback" not in result.stderr
