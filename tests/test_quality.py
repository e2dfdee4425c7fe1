"""The code base is ruff- and mypy-clean: the default state, checked with the tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Where tests/conftest.py keeps the mypy run it started for :func:`test_mypy_clean`.
MYPY = pytest.StashKey[subprocess.Popen[str]]()


def _run_module(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, check=False
    )


def test_ruff_clean() -> None:
    result = _run_module("ruff", "check", ".")
    assert result.returncode == 0, result.stdout + result.stderr


def start_mypy() -> subprocess.Popen[str]:
    """mypy over the packages, in the background: tests/conftest.py starts it as the session
    begins when this test is selected (on 2 cores its ~30 s overlap the single-threaded tests
    instead of adding to the suite's time)."""
    return subprocess.Popen(
        [sys.executable, "-m", "mypy"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.mark.slow
def test_mypy_clean(request: pytest.FixtureRequest) -> None:
    process = request.config.stash.get(MYPY, None) or start_mypy()
    output, _ = process.communicate(timeout=600)
    assert process.returncode == 0, output
