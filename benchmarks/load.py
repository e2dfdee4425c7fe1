"""The edge service under load: N emulated vehicles at 1 Hz over real HTTP on loopback.

A separate process from the edge: this script starts ``edge-server serve`` itself on a free
127.0.0.1 port with its own key directory in a temp folder (or takes ``--server URL`` and
``--keys DIR``, the directory that server reads enrolled keys from), waits for ``/readyz`` and
stops it at the end. Every frame is extracted, encoded and signed before the clock starts, so the
load generator spends its CPU on HTTP only. Two fleets (``--fleet``): ``corridor`` (the
default) simulates N connected cars on the 300 m ``corridor`` scene (test-split seed, VLP-16),
one area of vehicles that all see each other's neighbours, as a roadside unit on a busy road
does; ``groups`` reuses simulated test scenes of three vehicles under distinct ids, one scene's
three vehicles per group, groups 1 km apart so that each vehicle has its two group mates, and
only them, in range.
All vehicles of a slot capture at the same instant (capture time = the slot's wall-clock second)
and their uploads leave uniformly within a spread after it, as radios deliver them: SPREADS_MS
gives one sweep per spread, on a fresh edge each (100 ms: nearly together; 1000 ms: over the
whole second).

Per step of a sweep: client latency (scheduled send to response read), the server's
``times_ms`` per stage, p50/p95/p99; errors by status (or exception); ``/healthz`` latency from
a poller in a process of its own; CPU the server and this script spent. A sweep stops at the
first N with p99 >= P99_MS or any error (a vehicle gives up after TIMEOUT_S), though never
before N = ALWAYS_UP_TO (a full group: the requests fused with two neighbours that the compute
budget is about), and the corridor runs every N; its result is the largest N that it and every
smaller N sustained (p99 < P99_MS, no errors), and on the corridor also at 1 Hz (p99 <
P99_1HZ_MS: every answer before the next capture). Per step also the area passes per slot
(answers that share a pass carry its very stage times) and, in this process, the tiles and
time of one ``fuse_area`` pass over the step's first slot. Also recorded: the same fusion in
this process without the service (the reference for ``compute``) and the scheduling priority
the run had.
Targets (docs/benchmarks.md, "Budgets"): decode + fuse + RPN + NMS + refine p50 <= 50 ms,
p99 <= 120 ms (lite, 2 neighbours); >= 30 vehicles at 1 Hz with p99 < 250 ms and no errors;
>= 100 on the corridor with p99 < 1 s; health p99 < 20 ms at that load. Writes
benchmarks/results/load.{md,json}. Run: ``python benchmarks/load.py``.
"""

from __future__ import annotations

import asyncio
import ctypes
import math
import multiprocessing
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from prometheus_client.parser import text_string_to_metric_families

from fcooper.area import fuse_area
from fcooper.codec import Payload, WireFrame, decode, encode
from fcooper.edge import FusionSettings, fuse_and_detect
from fcooper.errors import FCooperError
from fcooper.lab.demo import EDGE, program
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    host_line,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.model.weights import SHIPPED_WEIGHTS, LoadedWeights, load_detector
from fcooper.signing import generate_keys, load_private_key, upload_headers
from fcooper.sim import SimConfig, simulate_frames
from fcooper.vehicle import extract

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
DURATION_S = 30  # seconds (= capture slots) of uploads per step
WARMUP_S = 3  # first slots of a step left out of the statistics (connections, first runs)
VEHICLES = "3,10,30,100"  # the sweep of N (groups: stops at its first failing step)
FLEET = "corridor"  # "corridor": N cars on one 300 m road; "groups": groups of three 1 km apart
CORRIDOR = SimConfig(scenario="corridor", vehicles=3, frames=5, lidar="vlp16", seed=20_000)
ALWAYS_UP_TO = 3  # ...but not before N = 3: one full group, the budgets' case of two neighbours
KIND, DTYPE = "voxel", "u8"  # VFF, u8 features, zstd
SLOT_WAIT_MS = 300  # the server's capture-slot deadline (its default)
SPREADS_MS = "100,1000"  # a sweep per spread: uploads leave uniformly within this after capture
P99_MS = 250.0  # a step is sustained with client p99 below this and no errors
P99_1HZ_MS = 1000.0  # ...and keeps up with 1 Hz (every answer before the next capture)
HEALTH_PERIOD_S = 0.1  # the /healthz poller's period
REFERENCE_REPEATS = 10  # in-process decode + fuse_and_detect runs, the reference for compute
TIMEOUT_S = 5.0  # a vehicle gives up on an answer after this (s): an error, "timeout"
GROUP_SPACING_M = 1000.0  # between the fleet's groups of three (the edge's range is 100 m)
SCENES = [  # test split; each gives a group's three vehicles and five captures, cycled
    SimConfig(scenario=s, vehicles=3, frames=5, seed=20_000 + k)
    for k, s in enumerate(("multi-lane", "intersection", "parking-lot", "multi-lane"))
]
SEED = 0  # upload offsets
EDGE_SETTINGS = ""  # more edge settings for a run, "k=v,k=v" (e.g. inference_workers=2)
SERVER = ""  # "" = start edge-server here; else its URL (with --keys)
KEYS = ""  # with --server: the directory that server reads <vehicle_id>.pub from
STAGES = ("decode", "slot_wait", "queue", "fuse", "middle", "rpn", "nms", "refine", "total")
# the compute budget's stages (docs/benchmarks.md#budgets), and an area pass's own
COMPUTE = ("decode", "place", "fuse", "middle", "rpn", "nms", "refine", "shift", "dedup", "answer")
OUT = Path(__file__).parent / "results" / "load"
# -------------------------------------------------------------------------------------------

Pose = tuple[float, float, float, float, float, float]


class ServerError(FCooperError):
    """The edge server did not start, or answered something this benchmark cannot read."""


# --- the fleet and its frames --------------------------------------------------------------


@dataclass(frozen=True)
class Capture:
    """One simulated vehicle's capture: its world pose and the payload it uploads."""

    pose: Pose
    payload: Payload


@dataclass(frozen=True)
class Vehicle:
    """An emulated vehicle: its id, signing key, and where its captures come from."""

    vehicle_id: str
    key: Ed25519PrivateKey
    captures: tuple[Capture, ...]  # one per scene frame, replayed back and forth (cycle())
    offset: tuple[float, float]  # added to the scene pose (m, world frame)


@dataclass(frozen=True)
class Upload:
    """One pre-encoded, pre-signed upload: sent at ``t + delay_s`` (wall clock)."""

    vehicle_id: str
    slot: int
    t: float
    delay_s: float
    body: bytes
    headers: dict[str, str]


def scene_captures(loaded: LoadedWeights, config: SimConfig, kind: str) -> list[dict[str, Capture]]:
    """Per frame of ``config``: each vehicle's capture (payload extracted as a vehicle would)."""
    captures = []
    with torch.inference_mode():
        for _, frames, _ in simulate_frames(config):
            captures.append(
                {
                    vid: Capture(
                        tuple(float(v) for v in f.pose),  # type: ignore[arg-type]
                        extract(loaded.detector, f.points, kind).payload,
                    )
                    for vid, f in frames.items()
                }
            )
    return captures


def make_keys(
    vehicle_ids: Sequence[str], private_dir: Path, enrol_dir: Path
) -> dict[str, Ed25519PrivateKey]:
    """A key pair per vehicle: private keys in ``private_dir``, public keys enrolled as
    ``enrol_dir/<vehicle_id>.pub`` (the edge's key directory)."""
    enrol_dir.mkdir(parents=True, exist_ok=True)
    keys: dict[str, Ed25519PrivateKey] = {}
    for vid in vehicle_ids:
        pair = generate_keys(private_dir / f"{vid}.key", overwrite=True)
        shutil.copyfile(pair.public, enrol_dir / f"{vid}.pub")
        keys[vid] = load_private_key(pair.private)
    return keys


def signed_upload(
    vehicle: Vehicle, slot: int, t: float, delay_s: float, model_id: str, capture: Capture
) -> Upload:
    """The body and headers of ``vehicle``'s frame captured at ``t`` (seq = the slot's second,
    so seqs increase across steps and runs)."""
    x, y, z, roll, pitch, yaw = capture.pose
    dx, dy = vehicle.offset
    pose = (x + dx, y + dy, z, roll, pitch, yaw)
    seq = round(t)
    frame = WireFrame(vehicle.vehicle_id, seq, t, pose, model_id, capture.payload)
    body = encode(frame, compression="zstd", dtype=DTYPE)
    headers = upload_headers(vehicle.key, vehicle.vehicle_id, seq, t, body)
    return Upload(vehicle.vehicle_id, slot, t, delay_s, body, headers)


def fleet(
    n: int, groups: list[list[dict[str, Capture]]], keys: Mapping[str, Ed25519PrivateKey]
) -> list[Vehicle]:
    """``n`` vehicles ``v000``...: vehicle ``i`` is member ``i % 3`` of group ``i // 3``, which
    replays scene ``group % len(groups)``; groups sit on a grid GROUP_SPACING_M apart."""
    side = max(1, math.ceil(math.sqrt(math.ceil(n / 3))))
    out = []
    for i in range(n):
        group, member = divmod(i, 3)
        frames = groups[group % len(groups)]
        vid = sorted(frames[0])[member]
        offset = (GROUP_SPACING_M * (group % side), GROUP_SPACING_M * (group // side))
        captures = tuple(frame[vid] for frame in frames)
        out.append(Vehicle(f"v{i:03d}", keys[f"v{i:03d}"], captures, offset))
    return out


def corridor_fleet(
    loaded: LoadedWeights, n: int, keys: Mapping[str, Ed25519PrivateKey]
) -> list[Vehicle]:
    """``n`` cars of the corridor scene as vehicles ``v000``...: their own poses and payloads."""
    frames = scene_captures(loaded, replace(CORRIDOR, vehicles=n), KIND)
    return [
        Vehicle(f"v{i:03d}", keys[f"v{i:03d}"], tuple(f[vid] for f in frames), (0.0, 0.0))
        for i, vid in enumerate(sorted(frames[0]))
    ]


def area_pass(loaded: LoadedWeights, vehicles: Sequence[Vehicle]) -> dict[str, Any]:
    """One :func:`fcooper.area.fuse_area` over the vehicles' first captures in this process
    (what the edge's pass of a slot does, without the service): its tiles and ms."""
    frames = [
        decode(signed_upload(v, 0, 1.0, 0.0, loaded.model_id, v.captures[0]).body, "zstd")
        for v in vehicles
    ]
    with torch.inference_mode():
        fuse_area(loaded.detector, frames, model=loaded.model_id)  # warm-up: tile sizes
        start = time.perf_counter()
        result = fuse_area(loaded.detector, frames, model=loaded.model_id)
    return {"tiles": len(result.tiles), "ms": 1e3 * (time.perf_counter() - start)}


def cycle(k: int, n: int) -> int:
    """Capture ``k`` of a replay over ``n`` scene frames, back and forth (0 1 2 1 0 1 ...): a
    vehicle never jumps from its last pose back to its first, which the edge would refuse as
    a pose out of reach (edge_server.plausibility)."""
    if n == 1:
        return 0
    k %= 2 * (n - 1)
    return k if k < n else 2 * (n - 1) - k


def schedule(
    vehicles: Sequence[Vehicle], slots: int, model_id: str, rng: random.Random, spread_s: float
) -> tuple[float, list[Upload]]:
    """Every upload of a step, encoded and signed: slot ``k`` captures at ``t0 + k`` where
    ``t0`` is a whole wall-clock second far enough ahead to finish encoding first; each upload
    leaves uniformly within ``spread_s`` after its capture."""
    start = time.perf_counter()
    signed_upload(vehicles[0], 0, 1.0, 0.0, model_id, vehicles[0].captures[0])
    per_frame = time.perf_counter() - start
    t0 = float(math.ceil(time.time() + 2.0 + 2.0 * per_frame * slots * len(vehicles)))
    uploads = []
    for k in range(slots):
        for v in vehicles:
            capture = v.captures[cycle(k, len(v.captures))]
            delay = rng.uniform(0.0, spread_s)
            uploads.append(signed_upload(v, k, t0 + k, delay, model_id, capture))
    return t0, uploads


def in_process_ms(
    loaded: LoadedWeights, vehicles: Sequence[Vehicle], repeats: int
) -> dict[str, float]:
    """Median ms of decode + ``fcooper.edge.fuse_and_detect`` for one receiver and its two
    group mates in this process, no server, per torch thread count: what ``compute`` costs
    on this machine right now without the service around it."""
    group = [signed_upload(v, 0, 1.0, 0.0, loaded.model_id, v.captures[0]) for v in vehicles[:3]]
    out = {}
    threads = torch.get_num_threads()
    with torch.inference_mode():
        for n in (1, 2):
            torch.set_num_threads(n)
            times = []
            for _ in range(repeats + 1):  # the first is a warm-up
                start = time.perf_counter()
                frames = [decode(u.body, "zstd") for u in group]
                fuse_and_detect(
                    loaded.detector, frames[0], frames[1:], FusionSettings(), model=loaded.model_id
                )
                times.append(1e3 * (time.perf_counter() - start))
            out[f"{n}_threads"] = float(np.median(times[1:]))
    torch.set_num_threads(threads)
    return out


# --- the edge server as a subprocess -------------------------------------------------------


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` and its threads (Linux /proc)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    fields = stat.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class EdgeServer:
    """A running edge: its URL, where it reads enrolled keys, and the process when started
    here (None for ``--server``)."""

    url: str
    keys_dir: Path
    process: subprocess.Popen[bytes] | None = None
    log: Path | None = None
    command: list[str] = field(default_factory=list)

    def cpu_seconds(self) -> float | None:
        return _cpu_seconds(self.process.pid) if self.process is not None else None

    def log_tail(self, chars: int = 3000) -> str:
        return self.log.read_text(errors="replace")[-chars:] if self.log else ""


def _die_with_parent() -> None:
    """In the edge's process before exec: SIGTERM it when this script dies (Linux
    ``PR_SET_PDEATHSIG``), so a killed benchmark never leaves a server behind."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


def serve_command() -> list[str]:
    """``edge-server serve``, beside this Python if installed there."""
    return [*program(*EDGE), "serve"]


def serve_env(port: int, keys_dir: Path, weights: Path, **settings: object) -> dict[str, str]:
    """The environment of a benchmark's edge: loopback only, ``port``, keys and weights, and
    any further ``FCOOPER_EDGE_*`` setting by name (e.g. ``slot_wait=0.1``)."""
    values = {"host": "127.0.0.1", "port": port, "keys_dir": keys_dir, "weights": weights}
    values.update(settings)
    return {**os.environ, **{f"FCOOPER_EDGE_{k.upper()}": str(v) for k, v in values.items()}}


def wait_ready(server: EdgeServer, timeout_s: float = 180.0) -> None:
    """Poll ``/readyz`` until it answers 200; :class:`ServerError` with the log's tail if the
    process exits or the time runs out."""
    deadline = time.monotonic() + timeout_s
    with httpx.Client(base_url=server.url, timeout=2.0) as client:
        while time.monotonic() < deadline:
            if server.process is not None and server.process.poll() is not None:
                raise ServerError(
                    f"edge-server exited with status {server.process.returncode}:\n"
                    + server.log_tail()
                )
            try:
                if client.get("/readyz").status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
    raise ServerError(f"edge-server not ready after {timeout_s:.0f} s:\n" + server.log_tail())


@contextmanager
def edge_server(
    workdir: Path, keys_dir: Path, weights: Path, settings: Mapping[str, object], url: str = ""
) -> Iterator[EdgeServer]:
    """An edge to load: ``url`` (an already running server that reads enrolled keys from
    ``keys_dir``), or one started here on a free loopback port with ``keys_dir`` and
    ``settings`` (:func:`serve_env`), its log in ``workdir``, stopped (SIGINT, then SIGKILL
    after 20 s) on exit."""
    if url:
        server = EdgeServer(url.rstrip("/"), keys_dir)
        wait_ready(server, timeout_s=10.0)
        yield server
        return
    port = _free_port()
    command, env = serve_command(), serve_env(port, keys_dir, weights, **settings)
    log = workdir / f"edge-{port}.log"
    with log.open("wb") as sink:
        process = subprocess.Popen(
            command, stdout=sink, stderr=subprocess.STDOUT, env=env, preexec_fn=_die_with_parent
        )
    shown = [f"{k}={v}" for k, v in sorted(env.items()) if k.startswith("FCOOPER_EDGE_")]
    server = EdgeServer(f"http://127.0.0.1:{port}", keys_dir, process, log, shown + command)
    try:
        wait_ready(server)
        yield server
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def server_info(server: EdgeServer) -> dict[str, Any]:
    """``GET /v1/info`` of the edge (what it runs, its limits and settings)."""
    with httpx.Client(base_url=server.url, timeout=5.0) as client:
        response = client.get("/v1/info")
    if response.status_code != 200:
        raise ServerError(f"/v1/info answered {response.status_code}: {response.text[:200]}")
    info: dict[str, Any] = response.json()
    return info


def fusion_counts(server: EdgeServer) -> dict[str, float]:
    """From ``/metrics``: frames answered, re-fusions by outcome and rejections so far."""
    with httpx.Client(base_url=server.url, timeout=5.0) as client:
        text = client.get("/metrics").text
    counts: dict[str, float] = defaultdict(float)
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == "fcooper_frames_total":
                counts["answered"] += sample.value
            elif sample.name == "fcooper_refusions_total":
                counts[f"refusions_{sample.labels['outcome']}"] += sample.value
            elif sample.name == "fcooper_rejections_total":
                counts["rejected"] += sample.value
    return dict(counts)


# --- one step of load ----------------------------------------------------------------------


@dataclass
class Outcome:
    """What one upload got: status (or the exception's name), client ms, the response."""

    upload: Upload
    status: str
    client_ms: float
    late_ms: float  # how much later than scheduled the request left this process (ms)
    response: dict[str, Any] | None
    refused: str | None = None  # an error answer's detail, its numbers as N (for counting)


async def _send(client: httpx.AsyncClient, upload: Upload, at: float) -> Outcome:
    """POST ``upload`` at event-loop time ``at``, giving up after TIMEOUT_S in all. Latency
    counts from ``at``, not from when the request left: a late start of this process, or the
    vehicle's previous upload still holding its connection, is the vehicle's wait too."""
    loop = asyncio.get_running_loop()
    await asyncio.sleep(max(0.0, at - loop.time()))
    late = 1e3 * (loop.time() - at)
    post = client.post("/v1/frames", content=upload.body, headers=upload.headers)
    try:
        response = await asyncio.wait_for(post, TIMEOUT_S)
    except asyncio.TimeoutError:
        return Outcome(upload, "timeout", 1e3 * (loop.time() - at), late, None)
    except httpx.HTTPError as exc:
        return Outcome(upload, type(exc).__name__, 1e3 * (loop.time() - at), late, None)
    elapsed = 1e3 * (loop.time() - at)
    if response.status_code == 200:
        return Outcome(upload, "200", elapsed, late, response.json())
    return Outcome(upload, str(response.status_code), elapsed, late, None, _reason(response))


def _reason(response: httpx.Response) -> str:
    """An error answer's ``detail`` (docs/edge.md, "Errors") with its numbers as N, so that
    "64 requests in flight" and "65 requests in flight" count as one reason."""
    try:
        detail = str(response.json().get("detail", ""))
    except ValueError:
        detail = response.text[:80]
    return f"{response.status_code} " + re.sub(r"\d+(\.\d+)?", "N", detail)


def _poll_health(url: str, period_s: float, stop: Any, conn: Any) -> None:
    """``/healthz`` latencies (ms; None for a failure), sent down ``conn`` once ``stop`` is set.
    Runs in a process of its own, so a burst of uploads in this one does not delay its reads."""
    out: list[float | None] = []
    with httpx.Client(base_url=url, timeout=TIMEOUT_S) as client:
        while not stop.is_set():
            start = time.perf_counter()
            try:
                ok = client.get("/healthz").status_code == 200
            except httpx.HTTPError:
                ok = False
            out.append(1e3 * (time.perf_counter() - start) if ok else None)
            stop.wait(max(0.0, period_s - (time.perf_counter() - start)))
    conn.send(out)
    conn.close()


async def drive(url: str, t0: float, uploads: Sequence[Upload]) -> list[Outcome]:
    """Send every upload at its time (wall clock ``t + delay_s``), each vehicle on its own
    client and connection, as vehicles are. (One shared pool of N connections cost 8 ms of
    client CPU per request at N = 40 against 1.3 ms: httpcore scans its whole pool for every
    request, so a shared pool would have measured the load generator.)"""
    loop = asyncio.get_running_loop()
    base = loop.time() + (t0 - time.time())  # event-loop time of the first capture
    limits = httpx.Limits(max_connections=1, max_keepalive_connections=1)
    ids = sorted({u.vehicle_id for u in uploads})
    clients = {v: httpx.AsyncClient(base_url=url, timeout=TIMEOUT_S, limits=limits) for v in ids}
    try:
        tasks = [_send(clients[u.vehicle_id], u, base + (u.t - t0) + u.delay_s) for u in uploads]
        return list(await asyncio.gather(*tasks))
    finally:
        await asyncio.gather(*(c.aclose() for c in clients.values()))


def run_uploads(
    server: EdgeServer, t0: float, uploads: Sequence[Upload]
) -> tuple[list[Outcome], list[float | None], dict[str, float | None]]:
    """Run one step; also what it cost: CPU seconds of the server and of this process, wall
    seconds from the first capture, the edge's answers, re-fusions and rejections (/metrics)."""
    fork = multiprocessing.get_context("fork")  # the poller needs httpx only, nothing forked
    stop, (receive, send) = fork.Event(), fork.Pipe(duplex=False)
    poller = fork.Process(target=_poll_health, args=(server.url, HEALTH_PERIOD_S, stop, send))
    load_before = os.getloadavg()[0]
    counts = fusion_counts(server)
    server_cpu, own_cpu = server.cpu_seconds(), time.process_time()
    poller.start()
    try:
        outcomes = asyncio.run(drive(server.url, t0, uploads))
    finally:
        stop.set()
        health: list[float | None] = receive.recv() if receive.poll(TIMEOUT_S + 5) else []
        poller.join(timeout=5)
    usage: dict[str, float | None] = {
        "loadavg_before": load_before,  # 1-min load average: anything else running shows here
        "wall_s": time.time() - t0,
        "client_cpu_s": time.process_time() - own_cpu,
        "server_cpu_s": None,
    }
    after = server.cpu_seconds()
    if after is not None and server_cpu is not None:
        usage["server_cpu_s"] = after - server_cpu
    for name, value in fusion_counts(server).items():  # what the edge did over the step
        usage[name] = value - counts.get(name, 0.0)
    return outcomes, health, usage


# --- statistics ----------------------------------------------------------------------------


def percentiles(values: Sequence[float]) -> dict[str, float]:
    """p50, p95, p99, max and count of ``values`` (ms); NaNs when empty."""
    if not values:
        return {"p50": math.nan, "p95": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    a = np.asarray(values, dtype=np.float64)
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {
        "p50": float(p50),
        "p95": float(p95),
        "p99": float(p99),
        "max": float(a.max()),
        "n": len(a),
    }


def stage_stats(responses: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Percentiles of each ``times_ms`` stage over the responses that ran it, and of
    ``compute`` (the sum of the :data:`COMPUTE` stages)."""
    samples: dict[str, list[float]] = defaultdict(list)
    for r in responses:
        times = r.get("times_ms", {})
        for stage, ms in times.items():
            samples[stage].append(float(ms))
        samples["compute"].append(sum(float(times.get(s, 0.0)) for s in COMPUTE))
    return {stage: percentiles(v) for stage, v in samples.items()}


def summarize(
    outcomes: Sequence[Outcome], health: Sequence[float | None], warmup: int
) -> dict[str, Any]:
    """A step's figures, leaving out the first ``warmup`` slots (errors are counted in all)."""
    measured = [o for o in outcomes if o.upload.slot >= warmup]
    ok = [o for o in measured if o.response is not None]
    statuses = Counter(o.status for o in outcomes)
    errors = {s: n for s, n in sorted(statuses.items()) if s != "200"}
    responses = [o.response for o in ok if o.response is not None]
    fused = Counter(len(r.get("fused", [])) for r in responses)
    two = [r for r in responses if len(r.get("fused", [])) == 2]
    health_ok = [h for h in health if h is not None]
    passes: dict[int, set[float]] = defaultdict(set)  # answers of one pass share its stage times
    for o in ok:
        if o.response is not None and "place" in o.response.get("times_ms", {}):
            passes[o.upload.slot].add(o.response["times_ms"].get("rpn", 0.0))
    return {
        "passes_per_slot": float(np.mean([len(v) for v in passes.values()])) if passes else None,
        "requests": len(outcomes),
        "measured": len(measured),
        "ok": statuses.get("200", 0),
        "errors": errors,
        "refused": dict(Counter(o.refused for o in outcomes if o.refused).most_common()),
        "client_ms": percentiles([o.client_ms for o in ok]),
        "late_start_ms": percentiles([o.late_ms for o in measured]),
        "stages_ms": stage_stats(responses),
        "compute_2_neighbours_ms": stage_stats(two).get("compute", percentiles([])),
        "neighbours_fused": {str(k): n for k, n in sorted(fused.items())},
        "mean_fused": sum(k * n for k, n in fused.items()) / max(1, len(responses)),
        "health_ms": percentiles(health_ok),
        "health_errors": len(health) - len(health_ok),
    }


def sustained(step: dict[str, Any], p99_ms: float = P99_MS) -> bool:
    """No error and client p99 below ``p99_ms``."""
    p99 = step["client_ms"]["p99"]
    return not step["errors"] and not step["health_errors"] and math.isfinite(p99) and p99 < p99_ms


# --- report --------------------------------------------------------------------------------


def _ms(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.1f}"


def _errors(errors: dict[str, int]) -> str:
    return ", ".join(f"{n} x {s}" for s, n in errors.items()) or "0"


def _step_row(s: dict[str, Any]) -> str:
    st, c, use = s["stages_ms"], s["client_ms"], s["usage"]
    nan = {"p50": math.nan, "p99": math.nan}
    server_cpu = use["server_cpu_s"]
    refusions = sum(v for k, v in use.items() if k.startswith("refusions_") and v is not None)
    return (
        f"| {s['spread_ms']} | {s['vehicles']} | {s['requests']} | {_errors(s['errors'])} | "
        f"{_ms(c['p50'])} | {_ms(c['p95'])} | {_ms(c['p99'])} | "
        f"{_ms(st.get('compute', nan)['p50'])} | {_ms(st.get('compute', nan)['p99'])} | "
        f"{_ms(st.get('slot_wait', nan)['p50'])} | {_ms(st.get('queue', nan)['p99'])} | "
        f"{s['mean_fused']:.2f} | {_ms(s['health_ms']['p50'])} | {_ms(s['health_ms']['p99'])} | "
        + f"{refusions:.0f} | "
        + (f"{server_cpu / use['wall_s']:.2f}" if server_cpu is not None else "-")
        + f" | {use['client_cpu_s'] / use['wall_s']:.2f} | {use['loadavg_before']:.1f} | "
        + (f"{s['passes_per_slot']:.1f}" if s.get("passes_per_slot") is not None else "-")
        + " | "
        + (f"{a['tiles']} / {a['ms']:.0f}" if (a := s.get("area_pass")) else "-")
        + " |"
    )


def _stage_table(s: dict[str, Any]) -> list[str]:
    lines = [
        "",
        f"## Per stage at N = {s['vehicles']}, uploads within {s['spread_ms']} ms (ms)",
        "",
        "| stage | p50 | p95 | p99 | max | n |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    rows = [("client", s["client_ms"]), ("late start (load generator)", s["late_start_ms"])]
    rows += [(k, s["stages_ms"][k]) for k in (*STAGES, "compute") if k in s["stages_ms"]]
    rows.append(("compute, 2 neighbours fused", s["compute_2_neighbours_ms"]))
    rows.append(("health", s["health_ms"]))
    for name, p in rows:
        lines.append(
            f"| {name} | {_ms(p['p50'])} | {_ms(p['p95'])} | {_ms(p['p99'])} | "
            f"{_ms(p['max'])} | {p['n']} |"
        )
    lines.append(f"\nNeighbours fused (count: requests): {s['neighbours_fused']}")
    if s.get("refused"):
        lines.append(f"\nRefused, by the answer's detail (count): {s['refused']}")
    return lines


def markdown(payload: dict[str, Any]) -> list[str]:
    info, cfg, steps = payload["machine"], payload["config"], payload["steps"]
    best = payload["largest_sustained"]
    pool = ", ".join(f"{k} {v}" for k, v in payload["server"]["info"].get("inference", {}).items())
    lines = [
        "# Edge service under load: N vehicles at 1 Hz over HTTP on loopback",
        "",
        f"{host_line(info)}; the load "
        "generator ran on the same machine in a separate process (its CPU share is a column). "
        f"Edge: `{payload['server']['model']}`, VFF {cfg['dtype']} zstd, slot wait "
        f"{cfg['slot_wait_ms']} ms, inference {pool}; server settings "
        f"`{' '.join(payload['server']['settings'])}`. {cfg['duration_s']} slots per step; the "
        f"first {cfg['warmup_s']} are left out of the percentiles (errors count in all). "
        + (
            "Each vehicle has its two group mates in range. "
            if cfg.get("fleet", "groups") == "groups"
            else f"The fleet: N cars of the `{cfg['corridor']}` scene (a 300 m street, both "
            "directions, kerbside parking; all linked: one area pass per slot). "
        )
        + "All vehicles capture at the slot's second; "
        "`spread` = their uploads leave uniformly within that many ms of it (100: nearly "
        "together, as on several radio channels; 1000: spread over the whole second). "
        "`client` = from the scheduled send to the response read, slot wait and queueing "
        "included; `compute` = decode + fuse + middle + RPN + NMS + refine as the server timed "
        "them; `fused` = mean neighbours fused; `re-fusions` = background re-fusions for a "
        "neighbour that came after the answer; CPU = cores busy over the step; load before = "
        "the 1-min load average as the step began (other work on the machine shows there); "
        "passes per slot = distinct area passes that answered a slot (answers of one pass "
        "share its stage times); in process = one `fuse_area` over the step's first slot "
        "without the service, its tiles and ms; "
        f"scheduling priority of the run: {cfg['priority']}.",
        "",
        "Reference, the same decode + `fuse_and_detect` of one receiver and two neighbours in "
        "this process without the service: "
        + ", ".join(
            f"{v:.1f} ms ({k.replace('_', ' ')})" for k, v in payload["in_process_ms"].items()
        )
        + " (median).",
        "",
        f"**Largest N sustained** (client p99 < {cfg['p99_ms']:.0f} ms, no errors): "
        + "; ".join(
            f"uploads within {spread} ms: **{n if n is not None else 'none of the steps'}**"
            for spread, n in best.items()
        )
        + "."
        + (
            " At 1 Hz (p99 < 1 s, no errors): "
            + "; ".join(
                f"uploads within {spread} ms: **{n if n is not None else 'none of the steps'}**"
                for spread, n in payload["largest_sustained_1hz"].items()
            )
            + "."
            if "largest_sustained_1hz" in payload
            else ""
        ),
        "",
        "| spread | N | requests | errors | client p50 | p95 | p99 | compute p50 | p99 | "
        "slot wait p50 | queue p99 | fused | health p50 | p99 | re-fusions | server CPU | "
        "client CPU | load before | passes per slot | in process: tiles / ms |",
        "|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
        "---:|---:|",
    ]
    lines += [_step_row(s) for s in steps]
    for spread, n in best.items():
        mine = [s for s in steps if s["spread_ms"] == int(spread)]
        shown = {mine[0]["vehicles"], n, mine[-1]["vehicles"]} if mine else set()
        for s in mine:
            if s["vehicles"] in shown:
                lines += _stage_table(s)
    lines += ["", "## Targets (docs/benchmarks.md#budgets)", ""]
    lines += [f"- {t['what']}: {t['measured']} — **{t['verdict']}**" for t in payload["targets"]]
    return lines


def targets(
    steps: Sequence[dict[str, Any]], best: int | None, best_1hz: int | None = None
) -> list[dict[str, str]]:
    """The budgets (docs/benchmarks.md, "Budgets") against the first spread's steps: compute of
    the requests fused with two neighbours at the lightest step that has them (the per-request
    cost) and at the largest sustained N; vehicles; health at that N."""
    out = []
    spread = steps[0]["spread_ms"]
    mine = [s for s in steps if s["spread_ms"] == spread]
    with_two = [s for s in mine if s["compute_2_neighbours_ms"]["n"] > 0]
    chosen = with_two[:1] + [s for s in with_two[1:] if s["vehicles"] == best]
    for s in chosen:
        c = s["compute_2_neighbours_ms"]
        met = c["p50"] <= 50 and c["p99"] <= 120
        out.append(
            {
                "what": f"decode+fuse+RPN+NMS+refine, 2 neighbours, N = {s['vehicles']}: "
                "p50 <= 50 ms, p99 <= 120 ms",
                "measured": f"p50 {_ms(c['p50'])} ms, p99 {_ms(c['p99'])} ms ({c['n']} requests)",
                "verdict": "met" if met else "missed",
            }
        )
    if not chosen:
        out.append(
            {
                "what": "decode+fuse+RPN+NMS+refine, 2 neighbours: p50 <= 50 ms, p99 <= 120 ms",
                "measured": "no request was fused with two neighbours",
                "verdict": "not measured",
            }
        )
    out.append(
        {
            "what": f">= 30 vehicles at 1 Hz, p99 < 250 ms, no errors (uploads within {spread} ms)",
            "measured": f"largest N sustained {best}",
            "verdict": "met" if best is not None and best >= 30 else "missed",
        }
    )
    out.append(
        {
            "what": f">= 100 vehicles at 1 Hz, p99 < 1 s, no errors (uploads within {spread} ms)",
            "measured": f"largest N sustained {best_1hz}",
            "verdict": "met" if best_1hz is not None and best_1hz >= 100 else "missed",
        }
    )
    at = next((s for s in mine if s["vehicles"] == best), None)
    if at is not None:
        h = at["health_ms"]["p99"]
        out.append(
            {
                "what": f"health p99 < 20 ms at N = {best}",
                "measured": f"p99 {_ms(h)} ms",
                "verdict": "met" if h < 20 else "missed",
            }
        )
    return out


# --- main ----------------------------------------------------------------------------------


def priority() -> str:
    """The scheduling priority this run had: ``nice`` and, where the kernel groups processes
    by session (autogroup), the group's nice, which is what counts against other sessions."""
    text = f"nice {os.nice(0)}"
    autogroup = Path("/proc/self/autogroup")
    if autogroup.is_file():
        text += f", {autogroup.read_text().strip()}"
    return text


def _ints(name: str, text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ServerError(f"--{name} must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 0:
        raise ServerError(f"--{name} must list integers >= 0, got {text!r}")
    return values


def _settings(text: str) -> dict[str, str]:
    """``"k=v,k=v"`` -> extra edge settings (``FCOOPER_EDGE_K=v``)."""
    pairs = [part.split("=", 1) for part in text.split(",") if part.strip()]
    if any(len(p) != 2 for p in pairs):
        raise ServerError(f"--edge-settings must be k=v,k=v, got {text!r}")
    return {k.strip(): v.strip() for k, v in pairs}


def _sweep(
    edge: EdgeServer,
    loaded: LoadedWeights,
    fleets: Callable[[int], tuple[list[Vehicle], dict[str, Any] | None]],
    args: Any,
    spread_ms: int,
    log: StepLog,
) -> list[dict[str, Any]]:
    """One step per fleet size of ``--vehicles``; the groups stop after the first unsustained
    one (past :data:`ALWAYS_UP_TO`), the corridor runs every size."""
    rng = random.Random(SEED)
    steps = []
    for n in _ints("vehicles", args.vehicles):
        vehicles, in_process = fleets(n)
        t0, uploads = schedule(vehicles, args.duration, loaded.model_id, rng, spread_ms / 1e3)
        log(f"spread {spread_ms} ms, N = {n}: {len(uploads)} uploads")
        outcomes, health, usage = run_uploads(edge, t0, uploads)
        step = {"spread_ms": spread_ms, "vehicles": n, **summarize(outcomes, health, args.warmup)}
        step["usage"] = usage
        step["sustained"] = sustained(step)
        step["sustained_1hz"] = sustained(step, P99_1HZ_MS)
        step["area_pass"] = in_process
        steps.append(step)
        c = step["client_ms"]
        log(
            f"spread {spread_ms} ms, N = {n}: client p50 {c['p50']:.1f} p99 {c['p99']:.1f} ms, "
            f"errors {_errors(step['errors'])}, health p99 {step['health_ms']['p99']:.1f} ms"
        )
        if args.fleet == "groups" and not step["sustained"] and n >= ALWAYS_UP_TO:
            break
    return steps


def _largest(
    steps: Sequence[dict[str, Any]], spreads: Sequence[int], key: str
) -> dict[str, int | None]:
    """Per spread, the largest N that it and every smaller N sustained (``key`` of a step)."""
    best: dict[str, int | None] = {}
    for spread in spreads:
        best[str(spread)] = None
        for s in (s for s in steps if s["spread_ms"] == spread):
            if not s[key]:
                break
            best[str(spread)] = s["vehicles"]
    return best


def main() -> None:
    args = benchmark_options(
        __doc__,
        OUT,
        weights=WEIGHTS,
        duration=DURATION_S,
        warmup=WARMUP_S,
        vehicles=VEHICLES,
        fleet=FLEET,
        spreads=SPREADS_MS,
        slot_wait_ms=SLOT_WAIT_MS,
        edge_settings=EDGE_SETTINGS,
        server=SERVER,
        keys=KEYS,
    )
    sizes, spreads = _ints("vehicles", args.vehicles), _ints("spreads", args.spreads)
    if args.server and not args.keys:
        raise ServerError("--server needs --keys: the directory that server reads keys from")
    log = StepLog("load")
    loaded = load_detector(args.weights)
    torch.set_num_threads(1)
    if args.fleet not in ("corridor", "groups"):
        raise ServerError(f"--fleet must be corridor or groups, got {args.fleet!r}")
    log("simulate and extract payloads")
    groups = [scene_captures(loaded, c, KIND) for c in SCENES]
    built: dict[int, tuple[list[Vehicle], dict[str, Any] | None]] = {}

    def fleets(n: int) -> tuple[list[Vehicle], dict[str, Any] | None]:
        if n not in built:
            if args.fleet == "groups":
                built[n] = (fleet(n, groups, keys), None)
            else:
                log(f"corridor of {n} cars: simulate, extract, one pass in this process")
                vehicles = corridor_fleet(loaded, n, keys)
                built[n] = (vehicles, area_pass(loaded, vehicles))
        return built[n]

    steps: list[dict[str, Any]] = []
    settings: dict[str, object] = {
        "slot_wait": args.slot_wait_ms / 1e3,
        "max_vehicles": max(64, max(sizes)),
        **_settings(args.edge_settings),
    }
    with tempfile.TemporaryDirectory(prefix="fcooper-load-") as tmp:
        work = Path(tmp)
        enrolled = Path(args.keys) if args.server else work / "enrolled"
        keys = make_keys([f"v{i:03d}" for i in range(max(3, *sizes))], work / "private", enrolled)
        log("in-process reference")
        reference = in_process_ms(loaded, fleet(3, groups, keys), REFERENCE_REPEATS)
        for spread in spreads:  # a fresh edge per spread: nothing carried over
            with edge_server(work, enrolled, args.weights, settings, args.server) as edge:
                info = server_info(edge)
                steps += _sweep(edge, loaded, fleets, args, spread, log)
                command = edge.command
    best = _largest(steps, spreads, "sustained")
    best_1hz = _largest(steps, spreads, "sustained_1hz")
    shown = [c for c in command if c.startswith("FCOOPER_EDGE_")]
    payload: dict[str, Any] = {
        "machine": machine_info(),
        "config": {
            "duration_s": args.duration,
            "warmup_s": args.warmup,
            "vehicles": sizes,
            "fleet": args.fleet,
            "corridor": f"{CORRIDOR.scenario}-s{CORRIDOR.seed} {CORRIDOR.lidar}",
            "spreads_ms": spreads,
            "kind": KIND,
            "dtype": DTYPE,
            "slot_wait_ms": args.slot_wait_ms,
            "p99_ms": P99_MS,
            "health_period_s": HEALTH_PERIOD_S,
            "scenes": [f"{c.scenario}-s{c.seed}" for c in SCENES],
            "command": " ".join(["python", "benchmarks/load.py", *sys.argv[1:]]),
            "priority": priority(),
        },
        "server": {
            "model": loaded.model_id,
            "settings": [c for c in shown if "KEYS_DIR" not in c and "PORT" not in c],
            "command": command,
            "info": info,
        },
        "in_process_ms": reference,
        "steps": steps,
        "largest_sustained": best,
        "largest_sustained_1hz": best_1hz,
    }
    payload["targets"] = targets(steps, best[str(spreads[0])], best_1hz[str(spreads[0])])
    write_results(args.out, payload, markdown(payload))


if __name__ == "__main__":
    run_benchmark(main)
