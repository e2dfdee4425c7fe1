"""The edge over minutes under attack, with a restart: does it keep serving, lose nothing, grow?

Starts ``edge-server serve`` here (shipped weights, signatures on, area fusion, the replay state
in a file, as compose runs it) on a loopback port, and drives VEHICLES corridor cars at 1 Hz
over real HTTP (frames extracted, encoded and signed beforehand, uploads spread over SPREAD_MS
after each capture; load.py's driver). Two runs on that edge:

1. **attack-free**, BASELINE_MINUTES long: the reference latency;
2. **under attack**, MINUTES long, with a process of attackers beside the fleet: HALF_OPEN
   connections announcing 8 MB bodies and sending nothing (no key needed), SLOW_HEADERS
   connections sending their headers a byte a second, FUZZ_HZ damaged frames a second signed
   by an enrolled attacker's key (fcooper.lab.fuzz.mutate), REPLAY_HZ re-sent copies of the
   fleet's own earlier frames (an on-path listener); and at RESTART_AT of the run the edge is
   stopped (SIGTERM) and started again on the same port with the same replay file.

Recorded per run: the fleet's uploads by outcome, client latency p50 / p99 of the answered
ones; under attack separately before the restart and after it, and the uploads lost while the
edge was down (connection refused: never accepted); the attackers' answers by status (any
5xx is a finding); the edge's RSS every RSS_PERIOD_S. Targets (issue #25): no legitimate frame
refused, p99 under attack (before the restart) within 1.5x of the attack-free run, 0 accepted
frames lost, RSS growth < 5 % over the first edge process after its first minute.
Writes benchmarks/results/soak.{md,json}. Run: ``python benchmarks/soak.py`` (about
BASELINE_MINUTES + MINUTES + 2 minutes).
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing
import os
import random
import signal
import subprocess
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch
from fuzz import _rss_mb
from load import (
    EdgeServer,
    Outcome,
    Upload,
    _die_with_parent,
    _free_port,
    corridor_fleet,
    drive,
    make_keys,
    percentiles,
    schedule,
    serve_command,
    serve_env,
    wait_ready,
)

from fcooper.codec import WireFrame, decode, encode
from fcooper.lab.fuzz import mutate
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    host_line,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.signing import HEADERS, upload_headers

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
VEHICLES = 10
MINUTES = 10.0  # the run under attack
BASELINE_MINUTES = 3.0  # the attack-free run
RESTART_AT = 0.8  # share of the attack run at which the edge restarts
SPREAD_MS = 300  # uploads leave uniformly within this after each capture
HALF_OPEN = 50
SLOW_HEADERS = 20
FUZZ_HZ = 5.0
REPLAY_HZ = 2.0
RSS_PERIOD_S = 5.0
P99_RATIO = 1.5  # the target: p99 under attack within this of the attack-free run
SEED = 0
OUT = Path(__file__).parent / "results" / "soak"
# -------------------------------------------------------------------------------------------

LOG = StepLog("soak")
ATTACKER = "x000"  # an enrolled vehicle that misbehaves


class Edge:
    """The edge process on a fixed port, restartable with the same settings."""

    def __init__(self, work: Path, keys_dir: Path, weights: Path) -> None:
        self.port = _free_port()
        self.env = serve_env(
            self.port, keys_dir, weights, replay_file=work / "replay.json", log_level="info"
        )
        self.work = work
        self.starts = 0
        self.server = EdgeServer(f"http://127.0.0.1:{self.port}", keys_dir)

    def start(self) -> None:
        self.starts += 1
        log = self.work / f"edge-{self.starts}.log"
        with log.open("wb") as sink:
            self.server.process = subprocess.Popen(
                serve_command(), stdout=sink, stderr=subprocess.STDOUT, env=self.env,
                preexec_fn=_die_with_parent,
            )  # fmt: skip
        self.server.log = log
        wait_ready(self.server)

    def stop(self) -> None:
        process = self.server.process
        if process is not None and process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def rss_mb(self) -> float:
        process = self.server.process
        return _rss_mb(process.pid) if process is not None and process.poll() is None else math.nan


# --- the attackers (a process of their own) --------------------------------------------------


async def _hold(host: str, port: int, head: bytes, drip: bool, counts: Counter[str]) -> None:
    """One connection that sends ``head`` (at once, or a byte a second when ``drip``) and then
    waits; opened again whenever the edge closes it."""
    while True:
        try:
            reader, writer = await asyncio.open_connection(host, port)
        except OSError:
            counts["refused connections"] += 1
            await asyncio.sleep(1.0)
            continue
        counts["connections"] += 1
        try:
            if drip:
                for byte in head:
                    writer.write(bytes([byte]))
                    await writer.drain()
                    await asyncio.sleep(1.0)
            else:
                writer.write(head)
                await writer.drain()
            answer = await reader.read(200)
            counts[f"closed: {answer.split(b' ', 2)[1].decode() if answer else 'no answer'}"] += 1
        except (OSError, IndexError, UnicodeDecodeError):
            counts["closed: reset"] += 1
        finally:
            writer.close()
        await asyncio.sleep(1.0)  # then again: a flood of new connections is another attack


async def _posting(url: str, hz: float, make: Any, counts: Counter[str], label: str) -> None:
    async with httpx.AsyncClient(base_url=url, timeout=10.0) as client:
        while True:
            made = make()
            if made is None:
                await asyncio.sleep(1.0)
                continue
            body, headers = made
            try:
                response = await client.post("/v1/frames", content=body, headers=headers)
                counts[f"{label} {response.status_code}"] += 1
            except httpx.HTTPError as exc:
                counts[f"{label} {type(exc).__name__}"] += 1
            await asyncio.sleep(1.0 / hz)


def _attack(url: str, seconds: float, key_bytes: bytes, frames: list[Upload], conn: Any) -> None:
    """The attackers of the module docstring for ``seconds``; their counts down ``conn``."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    os.nice(19)  # the attackers share the edge's two cores here: never ahead of the edge
    key = Ed25519PrivateKey.from_private_bytes(key_bytes)
    host, port = url.removeprefix("http://").split(":")
    rng = np.random.default_rng(SEED)
    counts: Counter[str] = Counter()
    half_open = (  # every header a signed upload has, the signature made up
        f"POST /v1/frames HTTP/1.1\r\nHost: edge\r\nContent-Encoding: zstd\r\n"
        f"Content-Length: 8000000\r\n{HEADERS.vehicle}: v000\r\n"
        f"{HEADERS.seq}: {(1 << 63) - 1}\r\n{HEADERS.time}: 1e308\r\n"
        f"{HEADERS.signature}: {'A' * 86}==\r\n\r\n"
    ).encode()
    slow = b"POST /v1/frames HTTP/1.1\r\nHost: edge\r\nX-Slow: " + b"a" * 60
    seq = [int(time.time() * 1000)]

    def fuzzed() -> tuple[bytes, dict[str, str]]:
        t = time.time()  # inside the edge's clock window: each frame is verified and decoded
        seq[0] = max(seq[0] + 1, int(t * 1000))
        body = mutate(signed_upload_body(frames[seq[0] % len(frames)], t, seq[0]), rng)
        return body, upload_headers(key, ATTACKER, seq[0], t, body)

    def replayed() -> tuple[bytes, dict[str, str]] | None:
        # What a listener has heard: frames sent a minute ago (a frame scheduled later may
        # still wait for its vehicle's connection, and a copy sent first would be the original).
        heard = [u for u in frames if u.t + u.delay_s < time.time() - 60.0]
        if not heard:
            return None  # nothing heard yet
        u = heard[int(rng.integers(len(heard)))]
        return u.body, u.headers

    async def main() -> None:
        tasks = [asyncio.create_task(_hold(host, int(port), half_open, False, counts))
                 for _ in range(HALF_OPEN)]  # fmt: skip
        tasks += [asyncio.create_task(_hold(host, int(port), slow, True, counts))
                  for _ in range(SLOW_HEADERS)]  # fmt: skip
        tasks.append(asyncio.create_task(_posting(url, FUZZ_HZ, fuzzed, counts, "fuzz")))
        tasks.append(asyncio.create_task(_posting(url, REPLAY_HZ, replayed, counts, "replay")))
        await asyncio.sleep(seconds)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(main())
    conn.send(dict(counts))
    conn.close()


def signed_upload_body(upload: Any, t: float, seq: int) -> bytes:
    """The attacker's copy of a fleet frame's body, re-encoded under its own id, seq and time."""
    frame = decode(upload.body, "zstd")
    mine = WireFrame(ATTACKER, seq, t, frame.pose, frame.model, frame.payload, frame.pose_sigma)
    return encode(mine)


# --- runs ----------------------------------------------------------------------------------


def _run(
    edge: Edge, vehicles: list[Any], model_id: str, minutes: float, attack: bool, key: Any
) -> dict[str, Any]:
    slots = max(2, round(60 * minutes))
    t0, uploads = schedule(vehicles, slots, model_id, random.Random(SEED), SPREAD_MS / 1e3)
    rss: list[tuple[float, int, float]] = []
    stop = threading.Event()
    restart: dict[str, float] = {}

    def sample() -> None:
        while not stop.wait(RSS_PERIOD_S):
            rss.append((time.time() - t0, edge.starts, edge.rss_mb()))

    def restarter() -> None:
        delay = t0 + RESTART_AT * slots - time.time()
        if stop.wait(max(0.0, delay)):
            return
        restart["down"] = time.time() - t0
        edge.stop()
        edge.start()
        restart["up"] = time.time() - t0
        LOG(f"restarted: down {restart['down']:.0f}-{restart['up']:.0f} s")
        # The new edge dies with the thread that started it (PR_SET_PDEATHSIG is per thread):
        # this one lives until the run is over.
        stop.wait()

    threads = [threading.Thread(target=sample, daemon=True)]
    attackers = None
    fork = multiprocessing.get_context("fork")
    receive, send = fork.Pipe(duplex=False)
    if attack:
        threads.append(threading.Thread(target=restarter, daemon=True))
        seconds = t0 - time.time() + slots + 2.0
        private = key.private_bytes_raw()
        copies = uploads  # a listener replays what it has heard (uploads already sent)
        attackers = fork.Process(
            target=_attack, args=(edge.server.url, seconds, private, copies, send)
        )
        attackers.start()
    for thread in threads:
        thread.start()
    LOG(f"{'under attack' if attack else 'attack-free'}: {len(uploads)} uploads over {slots} s")
    outcomes = asyncio.run(drive(edge.server.url, t0, uploads))
    process = edge.server.process
    alive = process is not None and process.poll() is None  # before the restarter lets it go
    stop.set()
    for thread in threads:
        thread.join(timeout=60)
    attack_counts: dict[str, int] = {}
    if attackers is not None:
        attack_counts = receive.recv() if receive.poll(60) else {"no report": 1}
        attackers.join(timeout=10)
    summary = _summary(outcomes, rss, restart, attack_counts, t0)
    summary["edge_alive"] = alive
    if not alive:
        summary["edge_log_tail"] = edge.server.log_tail(2000)
    return summary


def _summary(
    outcomes: list[Outcome], rss: list[tuple[float, int, float]], restart: dict[str, float],
    attack_counts: dict[str, int], t0: float,
) -> dict[str, Any]:  # fmt: skip
    down, up = restart.get("down", math.inf), restart.get("up", math.inf)

    def phase(o: Outcome) -> str:
        sent = o.upload.t + o.upload.delay_s - t0
        if sent < down:
            return "before"
        return "down" if sent < up + 2.0 else "after"  # 2 s for connections to come back

    by_phase: dict[str, Counter[str]] = {}
    latency: dict[str, list[float]] = {}
    for o in outcomes:
        p = phase(o)
        by_phase.setdefault(p, Counter())[o.status] += 1
        if o.status == "200":
            latency.setdefault(p, []).append(o.client_ms)
    first = [mb for t, start, mb in rss if start == 1 and t >= 60.0 and not math.isnan(mb)]
    return {
        "uploads": len(outcomes),
        "statuses": {p: dict(c) for p, c in by_phase.items()},
        "latency_ms": {p: percentiles(v) for p, v in latency.items()},
        "restart": restart,
        "rss_mb": rss,
        "rss_growth": (first[-1] / first[0] - 1.0) if len(first) >= 2 else math.nan,
        "attackers": attack_counts,
    }


def _accepted_lost(run: dict[str, Any]) -> int:
    """Legitimate uploads not answered 200 outside the restart window."""
    return sum(
        n for p, c in run["statuses"].items() if p != "down" for s, n in c.items() if s != "200"
    )


def _markdown(payload: dict[str, Any]) -> list[str]:
    base, hit = payload["baseline"], payload["attack"]
    p99_base = base["latency_ms"]["before"]["p99"]
    p99_hit = hit["latency_ms"].get("before", {}).get("p99", math.nan)
    ratio = p99_hit / p99_base if p99_base else math.nan
    lost = _accepted_lost(hit) + _accepted_lost(base)
    five = sum(n for k, n in hit["attackers"].items() if " 5" in k and not k.endswith(" 503"))
    lines = [
        "# Soak: the fleet at 1 Hz under attack, with an edge restart",
        "",
        f"{payload['host']}. {payload['vehicles']} corridor cars at 1 Hz (VFF u8, signed, "
        f"uploads within {SPREAD_MS} ms of each capture), area fusion, the replay state in a "
        f"file. Attack-free run {payload['baseline_minutes']:g} min; under attack "
        f"{payload['minutes']:g} min: {HALF_OPEN} half-open uploads, {SLOW_HEADERS} "
        f"connections sending headers a byte a second, {FUZZ_HZ:g} damaged frames/s signed by "
        f"an enrolled attacker, {REPLAY_HZ:g} replays/s of the fleet's frames, and the edge "
        f"restarted (SIGTERM, same port and replay file) at {RESTART_AT:.0%} of the run.",
        "",
        "| run | phase | uploads by status | p50 ms | p99 ms |",
        "|---|---|---|---:|---:|",
    ]
    for name, run in (("attack-free", base), ("under attack", hit)):
        for p in ("before", "down", "after"):
            if p not in run["statuses"]:
                continue
            lat = run["latency_ms"].get(p, {"p50": math.nan, "p99": math.nan})
            statuses = ", ".join(f"{k}: {v}" for k, v in sorted(run["statuses"][p].items()))
            label = {"before": "serving" if name == "attack-free" else "before the restart",
                     "down": "edge down (+2 s)", "after": "after the restart"}[p]  # fmt: skip
            lines.append(f"| {name} | {label} | {statuses} | {lat['p50']:.0f} | {lat['p99']:.0f} |")
    restart = hit["restart"]
    lines += [
        "",
        f"Edge down from {restart.get('down', math.nan):.0f} s to "
        f"{restart.get('up', math.nan):.0f} s of the attack run (stop + start + model load).",
        "",
        "Attackers' answers: "
        + ", ".join(f"{k}: {v}" for k, v in sorted(hit["attackers"].items())),
        "",
        "RSS of the edge (MB, first process, every "
        f"{RSS_PERIOD_S:g} s after its first minute): growth {100 * hit['rss_growth']:+.1f} %; "
        "samples "
        + ", ".join(f"{mb:.0f}" for t, s, mb in hit["rss_mb"][:: max(1, len(hit["rss_mb"]) // 12)]),
        "",
        "## Targets (issue #25)",
        "",
        f"- legitimate frames not answered outside the restart window: {lost} (target 0) — "
        + ("met" if lost == 0 else "**missed**"),
        f"- p99 under attack / attack-free: {p99_hit:.0f} / {p99_base:.0f} ms = {ratio:.2f} "
        f"(target <= {P99_RATIO}) — " + ("met" if ratio <= P99_RATIO else "**missed**"),
        f"- attackers' 5xx other than 503 back-pressure: {five} (target 0) — "
        + ("met" if five == 0 else "**missed**"),
        f"- the edge alive at the end: {hit['edge_alive']}"
        + ("" if hit["edge_alive"] else f" (its log: {hit.get('edge_log_tail', '')[-300:]!r})"),
        f"- RSS growth {100 * hit['rss_growth']:+.1f} % (target < 5 %) — "
        + ("met" if hit["rss_growth"] < 0.05 else "**missed**"),
    ]
    return lines


def main() -> None:
    args = benchmark_options(
        __doc__, OUT, weights=WEIGHTS, vehicles=VEHICLES, minutes=MINUTES,
        baseline_minutes=BASELINE_MINUTES,
    )  # fmt: skip
    torch.set_num_threads(1)
    loaded = load_detector(args.weights)
    with tempfile.TemporaryDirectory(prefix="fcooper-soak-") as tmp:
        work = Path(tmp)
        ids = [f"v{i:03d}" for i in range(args.vehicles)]
        keys = make_keys([*ids, ATTACKER], work / "private", work / "enrolled")
        LOG(f"extract {args.vehicles} corridor cars")
        vehicles = corridor_fleet(loaded, args.vehicles, keys)
        edge = Edge(work, work / "enrolled", args.weights)
        edge.start()
        try:
            baseline = _run(edge, vehicles, loaded.model_id, args.baseline_minutes, False, None)
            attack = _run(edge, vehicles, loaded.model_id, args.minutes, True, keys[ATTACKER])
        finally:
            edge.stop()
    info = machine_info()
    payload = {
        "machine": info,
        "host": host_line(info),
        "vehicles": args.vehicles,
        "minutes": args.minutes,
        "baseline_minutes": args.baseline_minutes,
        "baseline": baseline,
        "attack": attack,
    }
    write_results(args.out, payload, _markdown(payload))


if __name__ == "__main__":
    run_benchmark(main)
