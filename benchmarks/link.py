"""The link emulator's accuracy, and how many vehicles one radio channel carries at 1 Hz.

Accuracy: real bytes through ``netem proxy`` (a :class:`netem.LinkProxy` in this process, on
loopback) for every preset in PRESETS, payloads SIZES, one sender and SENDERS concurrent
senders (one connection each, all through the proxy's one channel). A sender writes an
8-byte length and the payload to a sink server behind the proxy, which answers 2 bytes; the
measured time runs from the first byte written to the answer read, and is compared with
:func:`netem.predict` for the same bytes (uplink + the answer's downlink; for 1609.4
alternating access at the sync-interval phase the transfer started in). With several
senders, each sender's time is compared with the model's mean and the last one's with its
makespan (CSMA shares the medium fairly only on average: docs/link.md). Where ``netem tc``
can run (Linux, root), TC_PRESETS are also sent between the namespaces it creates, the rate
shaped by the kernel's htb and compared with the model's airtime (no netem qdisc here:
latency not in that path).

Capacity: vehicles per channel at 1 Hz, from :func:`netem.vehicles_per_channel` (uplink
frames costed with n contenders + the boxes answer on the downlink), for each payload
variant's median wire size in benchmarks/results/payload.md (the VLP-16 rows, quoted in the
results), and per preset; beside it the airtime-only figure, which leaves contention out.

Writes benchmarks/results/link.{md,json}. Run: ``python benchmarks/link.py`` (``--quick``:
a few seconds, the smoke test's run).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import random
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from fcooper.lab.machine import StepLog, cell, machine_info, run_benchmark, write_results
from netem import PROFILES, LinkProxy, SharedChannel, get_profile, predict, vehicles_per_channel
from netem.model import frame_cost_s, segments
from netem.tc import netns_exec, tc_link, tc_unavailable

# --- configuration -------------------------------------------------------------------------
PRESETS = ["dsrc-6", "dsrc-27", "dsrc-6-alternating", "dsrc-6-lossy", "lte-v2x-20", "nr-v2x"]
SIZES = [10_000, 30_000, 100_000, 300_000, 1_000_000, 2_000_000]
SENDERS = 4  # the concurrent case (and 1)
REPEATS = 2  # runs per (preset, size, senders); the median is reported
TC_PRESETS = ["dsrc-6", "dsrc-27"]
BUDGET_VARIANT, BUDGET_VEHICLES = "VFF u8 + foreground", 50  # per dsrc-6 channel (budgets)
ANSWER_BYTES = 1_300  # the edge's answer on the downlink in the capacity table (late boxes)
TARGET = 0.05  # |measured / model - 1| for payloads >= 100 kB
QUICK = {"presets": ["dsrc-27", "nr-v2x"], "sizes": [10_000, 100_000], "senders": 2}
PAYLOAD_MD = Path(__file__).parent / "results" / "payload.md"
OUT = Path(__file__).parent / "results" / "link"
# -------------------------------------------------------------------------------------------

HEADER = 8  # the length prefix each sender writes before its payload
REPLY = b"ok"


async def _sink(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Read a length-prefixed payload, answer 2 bytes, repeat until the sender closes."""
    try:
        while True:
            n = int.from_bytes(await reader.readexactly(HEADER), "big")
            await reader.readexactly(n)
            writer.write(REPLY)
            await writer.drain()
    except (asyncio.IncompleteReadError, ConnectionError):
        pass
    finally:
        writer.close()


async def _send(address: tuple[str, int], nbytes: int, start: asyncio.Event) -> float:
    reader, writer = await asyncio.open_connection(*address)
    await start.wait()
    t0 = time.monotonic()
    writer.write(nbytes.to_bytes(HEADER, "big") + bytes(nbytes))
    await writer.drain()
    await reader.readexactly(len(REPLY))
    took = time.monotonic() - t0
    writer.close()
    return took


def _model(profile: str, nbytes: int, senders: int, t0: float) -> tuple[float, float]:
    """(mean, makespan) the model predicts for this run, started at monotonic time t0."""
    link = get_profile(profile)
    period = link.sync_interval_s
    up = predict(link, nbytes + HEADER, senders, phase_s=t0 % period)
    answer = predict(link, len(REPLY), 1, phase_s=(t0 + up.makespan_s) % period)
    return up.total_s + answer.total_s, up.makespan_s + answer.total_s


async def _proxy_runs(
    presets: list[str], sizes: list[int], senders: list[int], repeats: int, seed: int, log: StepLog
) -> list[dict[str, Any]]:
    sink = await asyncio.start_server(_sink, "127.0.0.1", 0)
    upstream = sink.sockets[0].getsockname()[:2]
    rows = []
    for profile in presets:
        channel = SharedChannel(get_profile(profile), random.Random(seed))
        async with LinkProxy(channel, upstream) as proxy:
            go = asyncio.Event()
            go.set()
            await _send(proxy.address, 10_000, go)  # warm-up: first-call costs out of the rows
            for n in senders:
                for size in sizes:
                    means, lasts, model_means, model_lasts = [], [], [], []
                    for _ in range(repeats):
                        go = asyncio.Event()
                        tasks = [
                            asyncio.ensure_future(_send(proxy.address, size, go)) for _ in range(n)
                        ]
                        await asyncio.sleep(0.02)  # connected, idle
                        t0 = time.monotonic()
                        go.set()
                        took = await asyncio.gather(*tasks)
                        mean, last = _model(profile, size, n, t0)
                        means.append(statistics.mean(took))
                        lasts.append(max(took))
                        model_means.append(mean)
                        model_lasts.append(last)
                    rows.append(
                        {
                            "path": "proxy",
                            "profile": profile,
                            "bytes": size,
                            "senders": n,
                            "measured_s": statistics.median(means),
                            "model_s": statistics.median(model_means),
                            "measured_last_s": statistics.median(lasts),
                            "model_last_s": statistics.median(model_lasts),
                        }
                    )
                    log(f"proxy {profile} {n}x {size} B: {rows[-1]['measured_s']:.3f} s")
    sink.close()
    await sink.wait_closed()
    return rows


_TC_SERVER = """
import socket, sys
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind((sys.argv[1], 9100)); s.listen(); print("ready", flush=True)
while True:
    c, _ = s.accept(); n = int.from_bytes(c.recv(8, socket.MSG_WAITALL), "big")
    while n > 0: n -= len(c.recv(min(n, 65536)))
    c.sendall(b"ok"); c.close()
"""
_TC_CLIENT = """
import json, socket, sys, time
out = []
for n in map(int, sys.argv[2].split(",")):
    for _ in range(int(sys.argv[3])):
        c = socket.create_connection((sys.argv[1], 9100)); time.sleep(0.05)
        t = time.monotonic(); c.sendall(n.to_bytes(8, "big") + bytes(n)); c.recv(2)
        out.append([n, time.monotonic() - t]); c.close(); time.sleep(0.1)
print(json.dumps(out))
"""


def _tc_runs(
    presets: list[str], sizes: list[int], repeats: int, log: StepLog
) -> list[dict[str, Any]]:
    rows = []
    for profile in presets:
        link_profile = get_profile(profile)
        with tc_link(link_profile, prefix=f"nlb{os.getpid() % 100_000}") as link:
            server = subprocess.Popen(
                netns_exec(link.edge_ns, [sys.executable, "-c", _TC_SERVER, link.edge_ip]),
                stdout=subprocess.PIPE,
                text=True,
            )
            try:
                assert server.stdout is not None and server.stdout.readline().strip() == "ready"
                argv = [sys.executable, "-c", _TC_CLIENT, link.edge_ip]
                argv += [",".join(map(str, sizes)), str(repeats)]
                result = subprocess.run(
                    netns_exec(link.vehicle_ns, argv), capture_output=True, text=True, timeout=600
                )
            finally:
                server.kill()
                server.wait()
            if result.returncode != 0:
                raise OSError(f"tc client: {result.stderr.strip()[-500:]}")
            took: dict[int, list[float]] = {}
            for n, t in json.loads(result.stdout):
                took.setdefault(n, []).append(t)
        for size in sizes:
            rate_only = sum(
                frame_cost_s(link_profile, s) for s in segments(link_profile, size + HEADER)
            )
            rate_only /= link_profile.service_fraction
            measured = statistics.median(took[size])
            rows.append(
                {
                    "path": "tc",
                    "profile": profile,
                    "bytes": size,
                    "senders": 1,
                    "measured_s": measured,
                    "model_s": rate_only,
                    "measured_last_s": measured,
                    "model_last_s": rate_only,
                }
            )
            log(f"tc {profile} {size} B: {measured:.3f} s (model airtime {rate_only:.3f} s)")
    return rows


def _payload_rows() -> list[tuple[str, float]]:
    """(variant, wire kB) of the VLP-16 rows of payload.md."""
    rows = []
    for line in PAYLOAD_MD.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) > 3 and cells[1] == "vlp16":
            rows.append((cells[0], float(cells[3])))
    if not rows:
        raise OSError(f"{PAYLOAD_MD}: no vlp16 rows")
    return rows


def _airtime_only(profile: str, nbytes: int) -> int:
    link = get_profile(profile)
    if link.ideal:
        return 10**6
    per = sum(frame_cost_s(link, s) for s in segments(link, nbytes))
    per += sum(frame_cost_s(link, s) for s in segments(link, ANSWER_BYTES))
    return math.floor(link.service_fraction / per)


def _budget(payloads: dict[str, float], capacity: dict[str, dict[str, int]]) -> list[str]:
    """The capacity budget's verdict (BUDGET_VARIANT, BUDGET_VEHICLES on dsrc-6; budgets:
    docs/benchmarks.md); where it is missed, the largest upload that would meet it."""
    if BUDGET_VARIANT not in payloads:
        return []
    kb, n = payloads[BUDGET_VARIANT], capacity[BUDGET_VARIANT]["dsrc-6"]
    line = f"Budget: {BUDGET_VARIANT} ({kb:.1f} kB) carries {n} vehicles on dsrc-6 against "
    if n >= BUDGET_VEHICLES:
        return ["", line + f"{BUDGET_VEHICLES}: met."]
    link = get_profile("dsrc-6")
    lo, hi = 0, round(kb * 1000)  # bytes that fit, bytes that do not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        fits = vehicles_per_channel(link, mid, ANSWER_BYTES) >= BUDGET_VEHICLES
        lo, hi = (mid, hi) if fits else (lo, mid)
    return [
        "",
        line + f"{BUDGET_VEHICLES}: **missed**; {BUDGET_VEHICLES} vehicles need uploads of at "
        f"most {lo / 1000:.1f} kB.",
    ]


def _error(row: dict[str, Any], key: str = "") -> float:
    return row[f"measured{key}_s"] / row[f"model{key}_s"] - 1.0


def _header(
    rows: list[dict[str, Any]], info: dict[str, Any], seed: int, repeats: int, n: int
) -> list[str]:
    """The title, the accuracy summary per preset and the head of the accuracy table."""
    lines = [
        "# Link emulator: measured transfer time against the model, and channel capacity",
        "",
        f"Machine: {info['cpu']}, {info['cores']} cores, {info['os']}. Real bytes through "
        f"`netem proxy` on loopback (one `SharedChannel` per preset), seed {seed}, median of "
        f"{repeats} run(s); model: `netem.predict` (docs/link.md). Target: within "
        f"{TARGET:.0%} for payloads >= 100 kB.",
        "",
        f"Worst |error| over payloads >= 100 kB, per path and preset: one sender, and the last "
        f"of {n} concurrent senders against the model's makespan.",
        "",
        "| path | profile | one sender | makespan | within target |",
        "|---|---|---:|---:|---|",
    ]
    for path, profile in dict.fromkeys((r["path"], r["profile"]) for r in rows):
        big = [
            r
            for r in rows
            if r["path"] == path and r["profile"] == profile and r["bytes"] >= 100_000
        ]
        if not big:
            continue
        one = max((abs(_error(r)) for r in big if r["senders"] == 1), default=math.nan)
        last = max((abs(_error(r, "_last")) for r in big if r["senders"] > 1), default=math.nan)
        ok = "yes" if max(one, 0 if math.isnan(last) else last) <= TARGET else "no"
        shown = cell(last, ".1%")  # "-" on the tc path: one sender only
        lines.append(f"| {path} | {profile} | {one:.1%} | {shown} | {ok} |")
    fixed = "about 1 ms per direction"
    alone = [r for r in rows if (r["path"], r["profile"], r["senders"]) == ("proxy", "nr-v2x", 1)]
    if alone:
        r = min(alone, key=lambda r: r["bytes"])
        over = (r["measured_s"] - r["model_s"]) / 2 * 1000
        fixed = f"{over:.1f} ms per direction over the model at {r['bytes'] // 1000} kB here"
    lines += [
        "",
        "Where the target is missed, and why: `dsrc-6-lossy` draws its Gilbert-Elliott bursts "
        "(a 100 kB transfer is 69 frames, a handful of bursts; the model is the loss "
        "process's mean, so single runs spread by several per cent either way); `lte-v2x-20` "
        "has ±10 ms of uniform jitter on each direction, on 80-180 ms transfers; `nr-v2x` "
        f"moves 100 kB in 14 ms, where the userspace path's fixed cost shows ({fixed}: the "
        "event loop's timers wake at the 1 ms resolution of epoll, plus the loopback hops and "
        "the proxy's copies) and, at 2 MB, some 8000 contention rounds a second of Python on "
        "two shared cores.",
        "",
        "| path | profile | bytes | senders | measured s | model s | error | last measured s "
        "| model makespan s | error |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    return lines


def _options() -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=OUT.parent.absolute(),
        metavar="DIR",
        help="directory for the results: link.md, link.json, created if missing "
        "(default: %(default)s)",
    )
    parser.add_argument("--quick", action="store_true", help="a smoke run of a few seconds")
    parser.add_argument("--repeats", type=int, default=REPEATS, help="default: %(default)s")
    parser.add_argument("--seed", type=int, default=0, help="default: %(default)s")
    parser.add_argument("--no-tc", action="store_true", help="leave the kernel path out")
    args = parser.parse_args()
    args.out = args.out / OUT.name
    return args


def main() -> None:
    args = _options()
    log = StepLog("link")
    presets = QUICK["presets"] if args.quick else PRESETS
    sizes = QUICK["sizes"] if args.quick else SIZES
    many = QUICK["senders"] if args.quick else SENDERS
    repeats = 1 if args.quick else args.repeats
    assert isinstance(presets, list) and isinstance(sizes, list) and isinstance(many, int)
    senders = [1, many]
    rows = asyncio.run(_proxy_runs(presets, sizes, senders, repeats, args.seed, log))
    tc_reason = "left out (--no-tc)" if args.no_tc else tc_unavailable()
    if tc_reason is None:
        tc_presets = TC_PRESETS[1:] if args.quick else TC_PRESETS
        rows += _tc_runs(tc_presets, [s for s in sizes if s >= 100_000], repeats, log)
    payloads = _payload_rows()
    capacity = {
        variant: {
            p: vehicles_per_channel(get_profile(p), round(kb * 1000), ANSWER_BYTES)
            for p in PROFILES
            if p != "ideal"
        }
        | {"dsrc-6 airtime only": _airtime_only("dsrc-6", round(kb * 1000))}
        for variant, kb in payloads
    }
    info = machine_info()
    lines = _header(rows, info, args.seed, repeats, senders[1])
    lines += [
        f"| {r['path']} | {r['profile']} | {r['bytes']:,} | {r['senders']} | {r['measured_s']:.4f} "
        f"| {r['model_s']:.4f} | {_error(r):+.1%} | {r['measured_last_s']:.4f} "
        f"| {r['model_last_s']:.4f} | {_error(r, '_last'):+.1%} |"
        for r in rows
    ]
    lines += [
        "",
        "The `error` of the mean over several senders is CSMA's short-term unfairness, not "
        "a timing error: a station that has just won draws its next backoff from CWmin again "
        "and tends to win again, so some senders finish early; the model's mean assumes fair "
        "round-robin sharing, its makespan (all bytes through the medium) does not depend on "
        "the order.",
        "",
    ]
    if tc_reason is None:
        lines += [
            "`tc` rows: `netem tc` namespaces, rate shaped by htb at the model's IP-level rate, "
            "one sender, compared with the model's airtime only: this kernel has no netem "
            "qdisc, so latency (2 ms) is not in that path (`netem proxy --latency-only` adds it).",
            "",
        ]
    else:
        lines += [f"Kernel path: not measured ({tc_reason}).", ""]
    cols = [p for p in PROFILES if p != "ideal"] + ["dsrc-6 airtime only"]
    lines += [
        "## Vehicles per channel at 1 Hz",
        "",
        "Each vehicle uploads one frame per second (the payload's median wire size, VLP-16, "
        f"from [payload.md](payload.md)) and receives a {ANSWER_BYTES} B answer; "
        "captures are synchronised, so every upload contends with the others (Bianchi, n "
        "contenders). `dsrc-6 airtime only` leaves contention out (a perfect scheduler on "
        "the same channel). The budget (docs/benchmarks.md#budgets): "
        f"{BUDGET_VARIANT} >= {BUDGET_VEHICLES} on dsrc-6.",
        "",
        "| variant | wire kB | " + " | ".join(cols) + " |",
        "|---|---:|" + "---:|" * len(cols),
    ]
    lines += [
        f"| {variant} | {kb:.1f} | " + " | ".join(str(capacity[variant][c]) for c in cols) + " |"
        for variant, kb in payloads
    ]
    lines += _budget(dict(payloads), capacity)
    lines += ["", "Rows quoted from payload.md (variant | sensor | wire kB):", ""]
    lines += [f"- {variant} | vlp16 | {kb:.1f}" for variant, kb in payloads]
    write_results(
        args.out,
        {
            "machine": info,
            "rows": rows,
            "capacity": capacity,
            "payloads_kb": dict(payloads),
            "tc": tc_reason or "measured",
            "meta": {"command": " ".join(sys.argv)},
        },
        lines,
    )


if __name__ == "__main__":
    run_benchmark(main)
