"""Past one edge process: the edge alone, the edge on a shared Redis, two replicas behind nginx.

Per fusion (``--fusions``: area, receiver) and per setup, on this one box, a fresh real
``redis-server`` and fresh ``edge-server`` processes (load.py's): ``alone`` (the in-process
store only), ``redis`` (the same edge with ``--redis-url``: every upload also runs the shared
replay/rate/publish script, edge_server.shared), ``replicas`` (two edges on that Redis, one
torch thread each, behind nginx, round robin: fcooper.lab.services). The fleet is load.py's
corridor (N cars of one 300 m street, VFF u8 zstd, all capturing at each second, uploads within
``--spread-ms`` of it), driven by load.py's driver from this process.

Per step: answers per second, client p50 / p99, errors by status, the edge's ``share`` stage
(the Redis script's round trip as the edge timed it) and Redis commands per upload (Redis's
own ``total_commands_processed`` over the step: the upload's script, the answer's publication,
the subscriptions' reads; only the script is on the upload's path). Targets (issue #27): <= 3
Redis round trips per upload, Redis adding <= 2 ms p50 on loopback, two replicas >= 1.6x one
replica's throughput at the same p99 if the CPU allows.

Then a paper model of a city district: how many edge boxes (this run's largest N answered
at 1 Hz with p99 < 1 s and no errors, per box) and how many RSU radio channels (a 6 Mbit/s
DSRC channel's vehicles at 1 Hz, from benchmarks/results/link.json) ``--district`` connected
vehicles need. Writes benchmarks/results/scale.{md,json}. Run: ``python benchmarks/scale.py``.
"""

from __future__ import annotations

import asyncio
import json
import math
import random
import sys
import tempfile
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import torch
from load import (
    EdgeServer,
    corridor_fleet,
    drive,
    edge_server,
    make_keys,
    schedule,
    summarize,
)
from redis import Redis

from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    host_line,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.lab.services import RedisServer, nginx
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
DURATION_S = 20  # capture slots per step
WARMUP_S = 3  # first slots left out of the percentiles
VEHICLES = "10,30"  # corridor cars per step
SPREAD_MS = 100  # uploads leave within this after their capture
FUSIONS = "area,receiver"
SETUPS = ("alone", "redis", "replicas")
P99_1HZ_MS = 1000.0  # answered at 1 Hz: every answer before the next capture
DISTRICT = "200,1000,5000"  # connected vehicles of a district, for the paper model
LINK = Path(__file__).parent / "results" / "link.json"
PAYLOAD = "VFF u8 + foreground"  # the client's default payload, link.json's capacity row
OUT = Path(__file__).parent / "results" / "scale"
# -------------------------------------------------------------------------------------------


def _calls(url: str) -> tuple[int, int]:
    """Redis's count of the edges' calls (scripts and pass leases: each one round trip of an
    edge) and of every command it processed, those inside the scripts included."""
    with Redis.from_url(url) as client:
        stats = client.info("commandstats")
        calls = sum(
            int(stats.get(f"cmdstat_{c}", {}).get("calls", 0)) for c in ("evalsha", "eval", "set")
        )
        return calls, int(client.info("stats")["total_commands_processed"])


@contextmanager
def _setup(
    name: str, fusion: str, work: Path, keys_dir: Path, n_max: int
) -> Iterator[tuple[EdgeServer, str | None]]:
    """The setup's entry point (an edge, or the balancer) and its Redis URL (None: alone)."""
    settings: dict[str, object] = {"fusion": fusion, "max_vehicles": max(64, n_max)}
    with ExitStack() as stack:
        if name == "alone":
            yield stack.enter_context(edge_server(work, keys_dir, WEIGHTS, settings)), None
            return
        redis = stack.enter_context(RedisServer(work))
        settings["redis_url"] = redis.url
        if name == "redis":
            yield stack.enter_context(edge_server(work, keys_dir, WEIGHTS, settings)), redis.url
            return
        settings["torch_threads"] = 1  # two replicas on two cores
        replicas = [
            stack.enter_context(edge_server(work, keys_dir, WEIGHTS, settings)) for _ in range(2)
        ]
        balancer = stack.enter_context(nginx(work, [r.url for r in replicas]))
        yield EdgeServer(balancer, keys_dir), redis.url


def _step(
    entry: EdgeServer, redis_url: str | None, vehicles: list[Any], args: Any, model_id: str
) -> dict[str, Any]:
    rng = random.Random(0)
    t0, uploads = schedule(vehicles, args.duration, model_id, rng, args.spread_ms / 1e3)
    before = _calls(redis_url) if redis_url else None
    outcomes = asyncio.run(drive(entry.url, t0, uploads))
    step = summarize(outcomes, [], args.warmup)
    measured = [o for o in outcomes if o.upload.slot >= args.warmup]
    seconds = max(1, args.duration - args.warmup)
    step["answers_per_s"] = sum(o.response is not None for o in measured) / seconds
    if redis_url is not None and before is not None:
        (calls, commands), sent = _calls(redis_url), max(1, len(uploads))
        step["redis_calls_per_upload"] = (calls - before[0]) / sent
        step["redis_commands_per_upload"] = (commands - before[1]) / sent
    step.pop("health_ms", None)
    step.pop("health_errors", None)
    return step


def _district(best: int | None, sizes: list[int]) -> dict[str, Any]:
    """Edge boxes and DSRC channels a district's connected vehicles need (paper model)."""
    try:
        per_channel = int(json.loads(LINK.read_text())["capacity"][PAYLOAD]["dsrc-6"])
    except (OSError, KeyError, ValueError):
        per_channel = None
    rows = []
    for v in sizes:
        rows.append(
            {
                "vehicles": v,
                "edge_boxes": math.ceil(v / best) if best else None,
                "dsrc_channels": math.ceil(v / per_channel) if per_channel else None,
            }
        )
    return {"per_box": best, "per_channel": per_channel, "payload": PAYLOAD, "rows": rows}


def _ms(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.1f}"


def markdown(payload: dict[str, Any]) -> list[str]:
    cfg, steps = payload["config"], payload["steps"]
    lines = [
        "# Past one edge process: a shared Redis, two replicas behind nginx",
        "",
        f"{host_line(payload['machine'])}; everything on this one box: the load generator, "
        "redis-server, nginx and the edges. The fleet: N cars of the corridor (VFF u8 zstd), "
        f"{cfg['duration_s']} slots per step (the first {cfg['warmup_s']} left out of the "
        f"percentiles), uploads within {cfg['spread_ms']} ms of each capture. `alone`: one "
        "edge, in-process store; `redis`: the same edge sharing through Redis (one script per "
        "upload); `replicas`: two edges on that Redis, one torch thread each, behind nginx. "
        "`share` = the Redis script's round trip as the edge timed it; calls per upload = "
        "the edges' calls Redis served per upload (each one round trip: the upload's script, "
        "on its path; in area fusion the pass's lease, once per slot, group and edge; the "
        "answer's publication, after the answer); commands per upload = every command Redis "
        "processed, those inside the scripts included.",
        "",
        "| fusion | setup | N | answers/s | errors | client p50 | p99 | share p50 | p99 | "
        "Redis calls per upload | commands per upload |",
        "|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for s in steps:
        share = s["stages_ms"].get("share", {})
        errors = ", ".join(f"{k}: {v}" for k, v in s["errors"].items()) or "0"
        calls, commands = (s.get(f"redis_{k}_per_upload") for k in ("calls", "commands"))
        lines.append(
            f"| {s['fusion']} | {s['setup']} | {s['vehicles']} | {s['answers_per_s']:.1f} | "
            f"{errors} | {_ms(s['client_ms']['p50'])} | {_ms(s['client_ms']['p99'])} | "
            f"{_ms(share.get('p50'))} | {_ms(share.get('p99'))} | "
            f"{'-' if calls is None else f'{calls:.2f}'} | "
            f"{'-' if commands is None else f'{commands:.1f}'} |"
        )
    d = payload["district"]
    lines += [
        "",
        "## A district, on paper",
        "",
        f"Per edge box: {d['per_box'] or 'none'} vehicles answered at 1 Hz (p99 < 1 s, no "
        "errors; the largest N tried above that one setup of this box sustained, so a lower "
        "bound: load.md finds where one edge saturates); per 6 Mbit/s DSRC channel: "
        f"{d['per_channel'] or 'unknown'} vehicles sending `{d['payload']}` at 1 Hz "
        "(benchmarks/results/link.md). A roadside unit has one such channel for its uploads.",
        "",
        "| connected vehicles | edge boxes | RSU channels |",
        "|---:|---:|---:|",
    ]
    lines += [
        f"| {r['vehicles']} | {r['edge_boxes'] or '-'} | {r['dsrc_channels'] or '-'} |"
        for r in d["rows"]
    ]
    lines += ["", "## Targets (issue #27)", ""]
    lines += [f"- {t['what']}: {t['measured']} — **{t['verdict']}**" for t in payload["targets"]]
    return lines


def targets(steps: list[dict[str, Any]]) -> list[dict[str, str]]:
    def find(fusion: str, setup: str, n: int) -> dict[str, Any] | None:
        return next(
            (s for s in steps if (s["fusion"], s["setup"], s["vehicles"]) == (fusion, setup, n)),
            None,
        )

    out = []
    calls = [s["redis_calls_per_upload"] for s in steps if "redis_calls_per_upload" in s]
    if calls:
        worst = max(calls)
        out.append(
            {
                "what": "<= 3 Redis round trips per upload (calls per upload, worst step)",
                "measured": f"{worst:.2f} (on the upload's path: the script, and in area "
                "fusion the pass's lease once per slot, group and edge; after it: the answer's "
                "publication)",
                "verdict": "met" if worst <= 3 else "missed",
            }
        )
    shares = [s["stages_ms"]["share"]["p50"] for s in steps if "share" in s["stages_ms"]]
    if shares:
        worst = max(shares)
        out.append(
            {
                "what": "Redis adds <= 2 ms p50 (the share stage, worst step)",
                "measured": f"{worst:.2f} ms",
                "verdict": "met" if worst <= 2.0 else "missed",
            }
        )
    for s in steps:
        if s["setup"] != "replicas":
            continue
        one = find(s["fusion"], "redis", s["vehicles"])
        if one is None or not one["answers_per_s"]:
            continue
        ratio = s["answers_per_s"] / one["answers_per_s"]
        p99s = f"p99 {s['client_ms']['p99']:.0f} vs {one['client_ms']['p99']:.0f} ms"
        out.append(
            {
                "what": f"two replicas >= 1.6x one's throughput ({s['fusion']}, N = "
                f"{s['vehicles']})",
                "measured": f"{ratio:.2f}x answers/s, {p99s}",
                "verdict": "met" if ratio >= 1.6 else "missed",
            }
        )
    return out


def main() -> None:
    args = benchmark_options(
        __doc__,
        OUT,
        duration=DURATION_S,
        warmup=WARMUP_S,
        vehicles=VEHICLES,
        spread_ms=SPREAD_MS,
        fusions=FUSIONS,
        district=DISTRICT,
    )
    sizes = [int(v) for v in args.vehicles.split(",") if v]
    fusions = [f for f in args.fusions.split(",") if f]
    log = StepLog("scale")
    loaded = load_detector(WEIGHTS)
    torch.set_num_threads(1)
    steps: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="fcooper-scale-") as tmp:
        work = Path(tmp)
        keys = make_keys([f"v{i:03d}" for i in range(max(sizes))], work / "private", work / "keys")
        fleets = {n: corridor_fleet(loaded, n, keys) for n in sizes}
        for fusion in fusions:
            for setup in SETUPS:
                with _setup(setup, fusion, work, work / "keys", max(sizes)) as (entry, url):
                    for n in sizes:
                        step = _step(entry, url, fleets[n], args, loaded.model_id)
                        step.update(fusion=fusion, setup=setup, vehicles=n)
                        steps.append(step)
                        c = step["client_ms"]
                        log(
                            f"{fusion} {setup} N = {n}: {step['answers_per_s']:.1f} answers/s, "
                            f"p50 {c['p50']:.0f} p99 {c['p99']:.0f} ms, errors {step['errors']}"
                        )
    at_1hz = [
        s["vehicles"] for s in steps if not s["errors"] and s["client_ms"]["p99"] < P99_1HZ_MS
    ]
    district = [int(v) for v in args.district.split(",") if v]
    payload: dict[str, Any] = {
        "machine": machine_info(),
        "config": {
            "duration_s": args.duration,
            "warmup_s": args.warmup,
            "vehicles": sizes,
            "spread_ms": args.spread_ms,
            "fusions": fusions,
            "setups": list(SETUPS),
            "command": " ".join(["python", "benchmarks/scale.py", *sys.argv[1:]]),
        },
        "steps": steps,
        "district": _district(max(at_1hz) if at_1hz else None, district),
    }
    payload["targets"] = targets(steps)
    write_results(args.out, payload, markdown(payload))


if __name__ == "__main__":
    run_benchmark(main)
