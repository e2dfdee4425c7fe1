"""Suite-wide settings, and the one way tests start a real edge server.

Tests use one torch thread: the models they run are small, and on a 2-core machine shared with
the subprocesses some tests start, OpenMP's spinning threads made steps 10-20x slower. NumPy's
OpenBLAS runs on one thread too (set before NumPy loads; the processes the tests start inherit
it): once in a clean-clone run its thread pool never finished a (128k x 3) @ (3 x 3) product of
the simulator's ray directions, the main thread spinning in ``exec_blas`` for minutes (in
tests/fcooper/sim/test_sim_simulate.py, after the in-process edges of earlier tests had run
BLAS from their worker threads).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy is imported: see above
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import settings

from fcooper.frames import Frame
from fcooper.geometry import invert, pose_to_matrix, transform_boxes
from fcooper.lab.services import RedisServer, ServiceMissingError
from fcooper.sim import SimConfig, simulate_frames

torch.set_num_threads(1)

# CI runs the property tests on a fixed set of examples (a red build must be reproducible);
# elsewhere hypothesis keeps exploring new ones.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

EdgeStarter = Callable[..., AbstractContextManager[tuple[str, list[str]]]]


@contextmanager
def _serve_edge(
    keys_dir: Path, *options: str, killable: bool = False
) -> Iterator[tuple[str, list[str]]]:
    """``edge-server serve`` of this Python on a free port of 127.0.0.1, reading enrolled keys
    from ``keys_dir``: no ``FCOOPER_EDGE_*`` of the environment, TTL 600 s, no rate limit, no
    clock window, one torch thread, then ``options``. Yields its base URL and its log lines
    (stderr, drained to the end so the pipe never fills; uvicorn's first lines name its pid);
    stops it with SIGTERM (SIGKILL after 30 s) and checks that it shut down cleanly, unless
    ``killable`` (the test may kill it)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FCOOPER_EDGE")}
    command = [sys.executable, "-c", "from edge_server.cli import main; main()", "serve"]
    command += ["--port", "0", "--keys-dir", str(keys_dir), "--ttl", "600"]
    # No clock window: tests send the times of recorded scenes (0.0, 1.0, ...), not GPS time.
    command += ["--rate-limit-hz", "0", "--torch-threads", "1", "--clock-window", "0", *options]
    process = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, env=env)
    log: list[str] = []
    url: list[str] = []
    started = threading.Event()

    def read() -> None:
        assert process.stderr is not None
        for line in process.stderr:
            log.append(line)
            if match := re.search(r"running on (http://127\.0\.0\.1:\d+)", line):
                url.append(match.group(1))
                started.set()
        started.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert started.wait(120) and url, "".join(log)
        yield url[0], log
    finally:
        process.terminate()
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)
        reader.join(10)
    # uvicorn shuts down cleanly on SIGTERM, then re-raises it: the exit is the signal's.
    clean = (0, -signal.SIGTERM, -signal.SIGKILL) if killable else (0, -signal.SIGTERM)
    assert process.returncode in clean, "".join(log[-20:])


def pytest_collection_finish(session: pytest.Session) -> None:
    """Start in the background as the session begins what slow tests will wait for: mypy when
    ``test_mypy_clean`` is to run (tests/test_quality.py waits for it there), and the benchmark
    smoke runs of the selected tests of tests/test_benchmarks.py, at the lowest CPU priority
    (they take what the other tests leave idle)."""
    if any(item.name == "test_mypy_clean" for item in session.items):
        from tests.test_quality import MYPY, start_mypy

        session.config.stash[MYPY] = start_mypy()
    from tests.test_benchmarks import RUNS, Runs, wanted_runs

    wanted = wanted_runs(session.items)
    if wanted:
        root = Path(tempfile.mkdtemp(prefix="fcooper-bench-smokes-"))
        session.config.stash[RUNS] = Runs(root, wanted)


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Wait for (or cancel) the early benchmark runs and remove what they wrote."""
    from tests.test_benchmarks import RUNS

    runs = session.config.stash.get(RUNS, None)
    if runs is not None:
        runs.close()
        shutil.rmtree(runs.root, ignore_errors=True)


@pytest.fixture(scope="session")
def serve_edge() -> EdgeStarter:
    """``with serve_edge(keys_dir, "--slot-wait", "0.5") as (url, log):`` a real edge server."""
    return _serve_edge


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[RedisServer]:
    """A real Redis for the test (skipped, saying why, where redis-server is not installed:
    .ci/run installs it)."""
    try:
        server = RedisServer(tmp_path)
    except ServiceMissingError as exc:
        pytest.skip(str(exc))
    with server:
        yield server


#: A simulated two-car scene (multi-lane, HDL-64E, 1 capture) with cars only the neighbour saw.
HIDDEN_CARS_SEED = 20_091


def tiny_cloud(seed: int, n: int = 3000) -> np.ndarray:
    """A random cloud ``(n, 4)`` float32 inside the tiny preset's grid (x, y in +-14 m)."""
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(-14, 14, (n, 2)), rng.uniform(-2.5, 0.5, n)])
    return np.column_stack([xyz, rng.uniform(0, 1, n)]).astype(np.float32)


def neighbour_only_cars(seed: int = HIDDEN_CARS_SEED) -> tuple[dict[str, Frame], np.ndarray]:
    """``(frames, hidden)`` of a two-car scene: ``hidden (H, 7)`` the cars that the neighbour
    ``car1`` hit 20+ times and the receiver ``car0`` not at all, in car0's LiDAR frame, inside the
    ``lite`` grid. Fails the calling test if there is none (a simulator change moved them: pick
    another seed)."""
    config = SimConfig(scenario="multi-lane", vehicles=2, frames=1, lidar="hdl64", seed=seed)
    _, frames, labels = next(iter(simulate_frames(config)))
    hidden = np.array(
        [
            lab.box
            for lab in labels
            if lab.cls == "car"
            and lab.points.get("car1", 0) >= 20
            and lab.points.get("car0", 0) == 0
            and lab.id not in frames
        ]
    ).reshape(-1, 7)
    hidden = transform_boxes(hidden, invert(pose_to_matrix(frames["car0"].true_pose)))
    hidden = hidden[np.abs(hidden[:, :2]).max(axis=1) < 30]
    assert len(hidden) > 0, f"seed {seed}: no car only the neighbour saw"
    return frames, hidden
