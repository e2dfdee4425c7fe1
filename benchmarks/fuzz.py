"""The edge against damaged signed frames: a fuzz over real HTTP on loopback.

Starts ``edge-server serve`` here (shipped weights, signatures on, its own key directory in a
temp folder; per-receiver fusion, so that every frame that decodes is fused at once), and
sends ``--frames`` uploads one after the other: each a valid frame of one of VEHICLES
simulated test-split vehicles (VFF, SFF, raw and late in turn) damaged by
:func:`fcooper.lab.fuzz.mutate` and then signed with a fresh seq, so that it passes the
signature and reaches the decoder, the checks and the fusion; one in HEADER_SHARE has a header
changed instead (seq, time, Content-Encoding, Content-Length). Recorded: answers by status and
error code, any 5xx or non-JSON answer (with its body), client latency, the edge's RSS before
and after; at the end every vehicle sends one valid frame, which must be taken (no lockout).
Target (issue #25): 0 5xx and 0 lockouts over >= 10,000 frames. Writes
benchmarks/results/fuzz.{md,json}. Run: ``python benchmarks/fuzz.py``.
"""

from __future__ import annotations

import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch
from load import Capture, edge_server, make_keys, scene_captures

from fcooper.codec import WireFrame, encode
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
from fcooper.sim import SimConfig

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
FRAMES = 10_000  # damaged uploads
VEHICLES = 3
SCENE = SimConfig(scenario="multi-lane", vehicles=VEHICLES, frames=1, lidar="vlp16", seed=20_000)
KINDS = ("voxel", "spatial", "points", "boxes")
HEADER_SHARE = 0.1  # of the uploads: a header damaged instead of the body
SEED = 0
OUT = Path(__file__).parent / "results" / "fuzz"
# -------------------------------------------------------------------------------------------


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _damaged_headers(headers: dict[str, str], rng: np.random.Generator) -> dict[str, str]:
    """One header of a signed upload replaced by a value an attacker might try."""
    choices: list[tuple[str, str]] = [
        (HEADERS.seq, str(1 << 63)),
        (HEADERS.seq, "-1"),
        (HEADERS.seq, "1" * 30),
        (HEADERS.time, "1e308"),
        (HEADERS.time, "nan"),
        (HEADERS.time, "-inf"),
        ("Content-Encoding", "gzip"),
        ("Content-Encoding", "br"),
        (HEADERS.vehicle, "../etc/passwd"),
        (HEADERS.signature, "A" * 86 + "=="),
    ]
    name, value = choices[int(rng.integers(0, len(choices)))]
    return headers | {name: value}


def main() -> None:
    args = benchmark_options(__doc__, OUT, weights=WEIGHTS, frames=FRAMES)
    log = StepLog("fuzz")
    torch.set_num_threads(1)
    loaded = load_detector(args.weights)
    by_kind: dict[str, dict[str, Capture]] = {
        kind: scene_captures(loaded, SCENE, kind)[0] for kind in KINDS
    }
    vids = sorted(by_kind["voxel"])
    rng = np.random.default_rng(SEED)
    statuses: Counter[str] = Counter()
    codes: Counter[str] = Counter()
    bad: list[dict[str, Any]] = []
    latencies: list[float] = []
    seq = int(time.time()) * 1000  # seqs and times moving forward from the wall clock
    with tempfile.TemporaryDirectory(prefix="fcooper-fuzz-") as tmp:
        work = Path(tmp)
        keys = make_keys(vids, work / "private", work / "enrolled")
        settings = {"fusion": "receiver", "rate_limit_hz": 0, "clock_window": 0}
        with (
            edge_server(work, work / "enrolled", args.weights, settings) as edge,
            httpx.Client(base_url=edge.url, timeout=60) as client,
        ):
            assert edge.process is not None
            rss_before = _rss_mb(edge.process.pid)
            log(f"{args.frames} damaged frames")
            for k in range(args.frames):
                vid, kind = vids[k % len(vids)], KINDS[(k // len(vids)) % len(KINDS)]
                capture = by_kind[kind][vid]
                seq += 1
                t = seq / 1000
                frame = WireFrame(vid, seq, t, capture.pose, loaded.model_id, capture.payload)
                body = encode(frame)
                header_damage = rng.random() < HEADER_SHARE
                if not header_damage:
                    body = mutate(body, rng)
                headers = upload_headers(keys[vid], vid, seq, t, body)
                if header_damage:
                    headers = _damaged_headers(headers, rng)
                start = time.perf_counter()
                response = client.post("/v1/frames", content=body, headers=headers)
                latencies.append(1e3 * (time.perf_counter() - start))
                statuses[str(response.status_code)] += 1
                try:
                    codes[response.json().get("error", "ok")] += 1
                except ValueError:
                    codes["(not JSON)"] += 1
                    bad.append({"k": k, "status": response.status_code, "body": response.text})
                if response.status_code >= 500 and len(bad) < 20:
                    bad.append({"k": k, "status": response.status_code, "body": response.text})
                if (k + 1) % 1000 == 0:
                    log(f"{k + 1} frames: {dict(statuses)}")
            lockouts = []
            for vid in vids:  # every vehicle goes on: one valid frame each
                seq += 1
                capture = by_kind["voxel"][vid]
                frame = WireFrame(
                    vid, seq, seq / 1000, capture.pose, loaded.model_id, capture.payload
                )
                body = encode(frame)
                answer = client.post(
                    "/v1/frames",
                    content=body,
                    headers=upload_headers(keys[vid], vid, seq, seq / 1000, body),
                )
                if answer.status_code != 200:
                    lockouts.append(
                        {"vehicle": vid, "status": answer.status_code, "body": answer.text}
                    )
            rss_after = _rss_mb(edge.process.pid)
    five = sum(n for s, n in statuses.items() if s.startswith("5"))
    payload = {
        "machine": machine_info(),
        "config": {
            "frames": args.frames,
            "vehicles": VEHICLES,
            "kinds": KINDS,
            "header_share": HEADER_SHARE,
            "seed": SEED,
            "scene": f"{SCENE.scenario}-s{SCENE.seed}",
        },
        "statuses": dict(statuses),
        "codes": dict(codes),
        "five_xx": five,
        "bad": bad,
        "lockouts": lockouts,
        "latency_ms": {
            q: float(np.percentile(latencies, p)) for q, p in (("p50", 50), ("p99", 99))
        },
        "rss_mb": {"before": rss_before, "after": rss_after},
    }
    lines = [
        "# The edge against damaged signed frames (fuzz over HTTP on loopback)",
        "",
        f"{host_line(payload['machine'])}. `edge-server serve` with the shipped weights, "
        f"signatures on, per-receiver fusion; {args.frames} uploads of {VEHICLES} vehicles "
        "(VFF, SFF, raw, late in turn), each a valid frame damaged at random "
        "(`fcooper.lab.fuzz.mutate`) and then signed, or (one in "
        f"{round(1 / HEADER_SHARE)}) with one header damaged instead.",
        "",
        f"- **5xx answers: {five}**; answers that are not JSON: {codes.get('(not JSON)', 0)}",
        f"- **lockouts** (a vehicle's valid frame refused after the fuzz): {len(lockouts)}",
        "- by error code: " + ", ".join(f"`{c}`: {n}" for c, n in codes.most_common()),
        f"- client latency p50 {payload['latency_ms']['p50']:.1f} ms, "
        f"p99 {payload['latency_ms']['p99']:.1f} ms",
        f"- edge RSS {rss_before:.0f} MB before, {rss_after:.0f} MB after",
        "",
        "| status | answers |",
        "|---:|---:|",
        *(f"| {s} | {n} |" for s, n in sorted(statuses.items())),
        "",
        f"Target (issue #25): 0 5xx and 0 lockouts over >= 10,000 frames — "
        f"**{'met' if five == 0 and not lockouts and args.frames >= 10_000 else 'missed'}**.",
    ]
    write_results(args.out, payload, lines)


if __name__ == "__main__":
    run_benchmark(main)
