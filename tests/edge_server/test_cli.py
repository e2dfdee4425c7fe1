"""``edge-server``: enroll, and every failure one readable line with a non-zero exit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from edge_server.cli import app
from fcooper.signing import generate_keys


def _run(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    code = "from edge_server.cli import main; main()"
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, check=False, env=env
    )


def test_enroll(tmp_path: Path) -> None:
    pair = generate_keys(tmp_path / "car7")
    keys = tmp_path / "keys"
    result = CliRunner().invoke(app, ["enroll", "car7", str(pair.public), "--keys-dir", str(keys)])
    assert result.exit_code == 0, result.output
    assert (keys / "car7.pub").read_bytes() == pair.public.read_bytes()
    assert "enrolled car7" in result.output


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["enroll", "car7", "/nowhere.pub", "--keys-dir", "/tmp/k"], ["/nowhere.pub"]),
        (["enroll", "car7", "/nowhere.pub"], ["--keys-dir"]),
        (["serve"], ["keys_dir is required"]),
        (["serve", "--allow-unsigned", "--max-skew", "-1"], ["--max-skew", "greater than"]),
        (["serve", "--allow-unsigned", "--kinds", "lidar"], ["kinds"]),
        (["serve", "--config", "/nowhere/edge.toml"], ["/nowhere/edge.toml", "cannot be read"]),
    ],
)
def test_failures_are_one_line_and_exit_1(args: list[str], words: list[str]) -> None:
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith("FCOOPER_EDGE")}
    result = _run(*args, env=env)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1 and len(lines) == 1, result.stderr
    assert all(word in lines[0] for word in words) and "Traceback" not in result.stderr


@pytest.mark.slow
def test_serve_refuses_a_bad_weights_file_or_budget(tmp_path: Path, tiny_weights: Path) -> None:
    (tmp_path / "broken.pt").write_bytes(b"not torch")
    bad = _run("serve", "--allow-unsigned", "--weights", str(tmp_path / "broken.pt"))
    tight = _run(
        "serve", "--allow-unsigned", "--weights", str(tiny_weights), "--memory-budget-bytes", "1000"
    )
    for result, word in ((bad, "broken.pt"), (tight, "memory_budget_bytes")):
        assert result.returncode == 1 and word in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1


def test_help_lists_every_setting() -> None:
    from edge_server.settings import EdgeSettings

    result = CliRunner().invoke(app, ["serve", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    for name in EdgeSettings.model_fields:
        assert "--" + name.replace("_", "-") in result.output
