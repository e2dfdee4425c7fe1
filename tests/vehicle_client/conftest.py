"""Shared pieces of the client tests: a tiny simulated fleet, its keys, and a real edge.

The edge is ``edge-server serve`` in a subprocess on a free port of 127.0.0.1 (shipped lite
weights, signatures on), started once per session; the client runs as ``python -m
vehicle_client`` subprocesses against it, as a user would run it.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from fcooper.signing import generate_keys
from fcooper.sim import SimConfig, simulate

VEHICLES = ("car0", "car1", "car2")


@dataclass(frozen=True)
class Fleet:
    scene: Path  # frame directory: 3 vehicles, 2 captures, VLP-16
    keys: Path  # <vehicle>.key private keys (what the client reads)
    enrolled: Path  # <vehicle>.pub (what the edge reads)


@pytest.fixture(scope="session")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Fleet:
    root = tmp_path_factory.mktemp("vc-fleet")
    config = SimConfig(scenario="multi-lane", vehicles=3, frames=2, lidar="vlp16", seed=20_000)
    simulate(config, root / "scene")
    enrolled = root / "enrolled"
    enrolled.mkdir()
    for vid in VEHICLES:
        pair = generate_keys(root / "keys" / f"{vid}.key")
        (enrolled / f"{vid}.pub").write_bytes(pair.public.read_bytes())
    return Fleet(root / "scene", root / "keys", enrolled)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def free_port() -> int:
    """A TCP port of 127.0.0.1 that nothing listens on (just now)."""
    return _free_port()


@pytest.fixture(scope="session")
def edge(fleet: Fleet) -> Iterator[str]:
    """A real ``edge-server serve`` on a free port; its base URL."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FCOOPER_EDGE")}
    command = [
        sys.executable,
        "-c",
        "from edge_server.cli import main; main()",
        "serve",
        "--port",
        "0",
        "--keys-dir",
        str(fleet.enrolled),
        "--slot-wait",
        "0.5",
        "--ttl",
        "600",
        "--rate-limit-hz",
        "0",
        "--torch-threads",
        "1",
    ]
    process = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, env=env)
    log: list[str] = []
    url: list[str] = []
    started = threading.Event()

    def read() -> None:
        assert process.stderr is not None
        for line in process.stderr:  # drained to the end, so the pipe never fills
            log.append(line)
            if match := re.search(r"running on (http://127\.0\.0\.1:\d+)", line):
                url.append(match.group(1))
                started.set()
        started.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert started.wait(120) and url, "".join(log)
        yield url[0]
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)
        reader.join(10)


def client_command(*args: str) -> list[str]:
    """``vehicle-client ARGS`` as this Python runs it."""
    return [sys.executable, "-m", "vehicle_client", *args]


def _run_client(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        client_command(*args), capture_output=True, text=True, timeout=timeout, check=False
    )


RunClient = Callable[..., "subprocess.CompletedProcess[str]"]


@pytest.fixture
def run_client() -> RunClient:
    """``run_client(*args)``: ``vehicle-client ARGS`` to the end (not a terminal: no live
    table, one line per finished frame on stderr)."""
    return _run_client


@pytest.fixture
def command() -> Callable[..., list[str]]:
    """``command(*args)``: the argv of ``vehicle-client ARGS`` (for Popen)."""
    return client_command
