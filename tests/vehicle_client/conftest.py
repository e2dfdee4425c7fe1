"""Shared pieces of the client tests: a tiny simulated fleet, its keys, and a real edge.

The edge is ``edge-server serve`` in a subprocess on a free port of 127.0.0.1 (shipped lite
weights, signatures on), started once per session; the client runs as ``python -m
vehicle_client`` subprocesses against it, as a user would run it.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from fcooper.signing import generate_keys
from fcooper.sim import SimConfig, simulate

from ..conftest import EdgeStarter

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
def edge(fleet: Fleet, serve_edge: EdgeStarter) -> Iterator[str]:
    """A real ``edge-server serve`` on a free port; its base URL."""
    with serve_edge(fleet.enrolled, "--slot-wait", "0.5") as (url, _):
        yield url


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
