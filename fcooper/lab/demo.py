"""``fcooper demo``: the whole system on one machine, each part its own process (README.md).

One command, no set-up: simulate a small scene (:mod:`fcooper.sim`), make a key pair per
vehicle in a temporary directory and enrol them (``edge-server enroll``), start
``edge-server serve`` on 127.0.0.1 (signatures on) and ``netem proxy`` in front of it (the
fleet's shared DSRC channel), replay the fleet with ``vehicle-client`` through the proxy, and
read back the client's JSON report: per vehicle, detections alone versus fused, bytes per
frame and the stage timing; a BEV picture of fused versus single-vehicle boxes.

The services are started as programs, never imported (``fcooper`` imports none of them):
the console scripts beside ``sys.executable`` (so a fresh venv works without activation),
else ``python -m``. Each runs in its own process group; every process started is stopped at
the end, on an error and on Ctrl-C (SIGTERM, then SIGKILL after a grace period), and on
Linux dies with the demo even if the demo itself is killed.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import httpx

from fcooper.errors import ConfigError, FCooperError
from fcooper.signing import generate_keys
from fcooper.sim import SimConfig, simulate

__all__ = ["DemoConfig", "DemoResult", "program", "run_demo"]

MODES = ("vff", "sff", "raw", "late")  # what the edge fuses (vehicle-client also has "none")
# Seconds a process gets to stop after SIGTERM before SIGKILL.
_GRACE_S = 10.0


@dataclass(frozen=True)
class DemoConfig:
    """The demo's embedded defaults.

    A test-split multi-lane scene (seed 20000) with three VLP-16 cars: 0.3 s to simulate on
    2 cores, and fusion shows (cars only a neighbour sees are found). ``slot_wait`` lets the
    edge wait for a slot's neighbours, which over a shared 6 Mbit/s channel arrive one after
    the other within about 0.2 s.
    """

    out: Path = Path("fcooper-demo")
    scenario: str = "multi-lane"
    vehicles: int = 3
    frames: int = 5
    lidar: str = "vlp16"
    seed: int = 20_000
    mode: str = "vff"
    link: str = "dsrc-6"
    slot_wait_s: float = 0.5
    startup_timeout_s: float = 90.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.frames < 1:
            raise ConfigError(f"frames must be >= 1, got {self.frames}")


@dataclass(frozen=True)
class DemoResult:
    """Where the demo wrote its files, the client's report, and how the link was applied."""

    report: dict[str, Any]
    report_path: Path
    bev_path: Path
    link_via: str  # "netem proxy" or "client transport"
    seconds: float


def program(name: str, module_main: str) -> list[str]:
    """The console script ``name`` beside this Python, else ``python -c`` of its entry."""
    script = Path(sys.executable).with_name(name)
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    module, func = module_main.rsplit(":", 1)
    return [sys.executable, "-c", f"from {module} import {func}; {func}()"]


EDGE = ("edge-server", "edge_server.cli:main")
NETEM = ("netem", "netem.cli:main")
CLIENT = ("vehicle-client", "vehicle_client.cli:main")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:
    """In a child before exec: SIGTERM it when the demo dies (Linux ``PR_SET_PDEATHSIG``)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)


class Processes:
    """The demo's child processes; :meth:`stop_all` ends every one of them."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.running: list[tuple[str, subprocess.Popen[bytes], IO[bytes]]] = []

    def start(
        self, name: str, argv: list[str], *, pipe_stderr: bool = False
    ) -> subprocess.Popen[bytes]:
        """Start ``argv``; stdout (and stderr unless piped) go to ``<logs>/<name>.log``."""
        log = (self.logs / f"{name}.log").open("wb")
        process = subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.PIPE if pipe_stderr else log,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # its own process group: Ctrl-C reaches the demo only
            preexec_fn=_die_with_parent,
        )
        self.running.append((name, process, log))
        return process

    def log_tail(self, name: str, lines: int = 5) -> str:
        path = self.logs / f"{name}.log"
        text = path.read_text(errors="replace") if path.exists() else ""
        return " | ".join(text.strip().splitlines()[-lines:])

    def stop_all(self) -> None:
        """SIGTERM each process group still running, last started first; SIGKILL after grace."""
        for _name, process, _log in reversed(self.running):
            if process.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(process.pid, signal.SIGTERM)
        deadline = time.monotonic() + _GRACE_S
        for _name, process, log in reversed(self.running):
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(process.pid, signal.SIGKILL)
                process.wait(5)
            log.close()
        self.running.clear()


def _wait_ready(
    check: Callable[[], bool],
    process: subprocess.Popen[bytes],
    what: str,
    procs: Processes,
    name: str,
    timeout: float,
) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise FCooperError(f"{what} exited with {process.returncode}: {procs.log_tail(name)}")
        if check():
            return
        time.sleep(0.1)
    raise FCooperError(f"{what} did not come up in {timeout:.0f} s: {procs.log_tail(name)}")


def _http_ready(url: str) -> Callable[[], bool]:
    def check() -> bool:
        try:
            return httpx.get(url, timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    return check


def _tcp_ready(port: int) -> Callable[[], bool]:
    def check() -> bool:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return True
        except OSError:
            return False

    return check


def _proxy_available() -> bool:
    """Whether ``netem proxy`` is built (its ``--help`` exits 0)."""
    try:
        done = subprocess.run(
            [*program(*NETEM), "proxy", "--help"], capture_output=True, timeout=60
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def _keys(vehicle_ids: tuple[str, ...], root: Path) -> tuple[Path, Path]:
    """A key pair per vehicle in ``root/keys``, enrolled at ``root/enrolled`` by the edge's
    own ``edge-server enroll`` (as an operator would)."""
    private, enrolled = root / "keys", root / "enrolled"
    for vid in vehicle_ids:
        pair = generate_keys(private / f"{vid}.key")
        argv = [*program(*EDGE), "enroll", vid, str(pair.public), "--keys-dir", str(enrolled)]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise FCooperError(f"edge-server enroll {vid} failed: {done.stderr.strip()}")
    return private, enrolled


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM stops the demo as Ctrl-C does (the children stopped), not outright."""
    try:
        previous = signal.signal(signal.SIGTERM, _interrupt)
    except ValueError:  # not the main thread: leave SIGTERM alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _workdir() -> Iterator[Path]:
    path = Path(tempfile.mkdtemp(prefix="fcooper-demo-"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def _edge(procs: Processes, enrolled: Path, config: DemoConfig) -> tuple[str, int]:
    """``edge-server serve`` on a free port, ready; its URL and pid."""
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    options = {"host": "127.0.0.1", "port": port, "keys-dir": enrolled}
    options |= {"slot-wait": config.slot_wait_s, "log-level": "info"}
    edge = procs.start("edge", [*program(*EDGE), "serve", *_flags(options)])
    ready = _http_ready(f"{url}/readyz")
    _wait_ready(ready, edge, "edge-server", procs, "edge", config.startup_timeout_s)
    return url, edge.pid


def _proxy(procs: Processes, edge_url: str, config: DemoConfig) -> tuple[str, int]:
    """``netem proxy`` on a free port in front of the edge, listening; its URL and pid."""
    port = _free_port()
    options = {"listen": f"127.0.0.1:{port}", "upstream": edge_url.removeprefix("http://")}
    options |= {"profile": config.link, "log-level": "info"}
    proxy = procs.start("netem", [*program(*NETEM), "proxy", *_flags(options)])
    _wait_ready(_tcp_ready(port), proxy, "netem proxy", procs, "netem", config.startup_timeout_s)
    return f"http://127.0.0.1:{port}", proxy.pid


def _flags(options: Mapping[str, object]) -> list[str]:
    return [item for name, value in options.items() for item in (f"--{name}", str(value))]


def _fleet(procs: Processes, argv: list[str], report: Path, say: Callable[[str], None]) -> None:
    """Run ``vehicle-client`` to the end, passing its per-frame lines on to ``say``."""
    client = procs.start("client", argv, pipe_stderr=True)
    assert client.stderr is not None
    said = []
    for raw in client.stderr:
        said.append(raw.decode(errors="replace").rstrip())
        say("  " + said[-1])
    code = client.wait()
    # 3: the run finished with some frames not answered; the report says which.
    if code not in (0, 3) or not report.is_file():
        raise FCooperError(f"vehicle-client exited with {code}: {' | '.join(said[-3:])}")


def run_demo(config: DemoConfig, say: Callable[[str], None] = lambda _t: None) -> DemoResult:
    """Run the demo (module docstring); ``say`` gets one line per step."""
    from fcooper.lab.demo_plot import plot_fusion

    started = time.perf_counter()
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    scene, report_path = out / "scene", out / "report.json"
    sim = SimConfig(config.scenario, config.vehicles, config.frames, config.lidar, config.seed)
    summary = simulate(sim, scene, overwrite=True)
    say(f"simulated {sim.scene_name}: {summary.vehicles} vehicles x {summary.frames} captures "
        f"({config.lidar}) in {scene}")  # fmt: skip
    report_path.unlink(missing_ok=True)  # never read an earlier run's report as this one's
    procs = Processes(out)
    with _workdir() as work, _sigterm_interrupts():
        try:
            keys, enrolled = _keys(sim.vehicle_ids, work)
            say(f"made and enrolled a key pair per vehicle ({', '.join(sim.vehicle_ids)})")
            server, pid = _edge(procs, enrolled, config)
            say(f"edge-server serve on {server}, pid {pid}: signed frames only (log edge.log)")
            link, link_via = config.link, "client transport"
            if config.link != "ideal" and _proxy_available():
                server, pid = _proxy(procs, server, config)
                link, link_via = "ideal", "netem proxy"  # the proxy shapes, the client not
                say(f"netem proxy --profile {config.link} on {server}, pid {pid} -> the edge")
            options = {"frames": scene, "server": server, "keys-dir": keys, "mode": config.mode}
            options |= {"link": link, "report": report_path}
            say(f"vehicle-client: {config.vehicles} vehicles, {config.mode} over {config.link} "
                f"({link_via}) ...")  # fmt: skip
            _fleet(procs, [*program(*CLIENT), *_flags(options), "--no-live"], report_path, say)
        finally:
            procs.stop_all()
    report = json.loads(report_path.read_text())
    bev = plot_fusion(report, scene, out / "bev_fused_vs_alone.png")
    return DemoResult(report, report_path, bev, link_via, time.perf_counter() - started)
