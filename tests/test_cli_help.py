"""Every command's ``--help`` at 80 columns: it fits, and no default said in brackets was eaten
as Rich markup (``"hits [default: on]."`` printed as ``"hits ."``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
COMMANDS = [
    ["fcooper"], ["fcooper", "simulate"], ["fcooper", "train"], ["fcooper", "evaluate"],
    ["fcooper", "demo"], ["fcooper", "inspect"], ["vehicle-client"], ["vehicle-client", "keygen"],
    ["edge-server", "serve"], ["edge-server", "enroll"], ["netem"], ["netem", "proxy"],
]  # fmt: skip
# A word, a space, then the sentence's full stop: what is left where a [bracketed] text went.
EATEN = re.compile(r"[a-z)] \.(\s|$)")


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_help_fits_80_columns_and_keeps_its_defaults(command: list[str]) -> None:
    env = {**os.environ, "COLUMNS": "80", "TERM": "dumb"}
    run = subprocess.run(
        [str(BIN / command[0]), *command[1:], "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert lines and max(len(line) for line in lines) <= 80
    # join the wrapped cells of the options table before looking for an eaten default
    text = " ".join(line.strip("│ ").strip() for line in lines)
    assert not EATEN.search(text), EATEN.search(text)


def test_the_defaults_said_in_words_are_shown() -> None:
    env = {**os.environ, "COLUMNS": "200"}
    out = subprocess.run(
        [str(BIN / "vehicle-client"), "--help"], capture_output=True, text=True, env=env
    ).stdout
    for words in ("default: the directory's rate_hz", "default: on for vff and sff"):
        assert words in out, words
    out = subprocess.run(
        [str(BIN / "edge-server"), "enroll", "--help"], capture_output=True, text=True, env=env
    ).stdout
    assert "default: $FCOOPER_EDGE_KEYS_DIR" in out
