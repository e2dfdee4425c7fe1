"""End to end: capture to fused boxes for a fleet of three, through the emulated radio.

A simulated test scene of three VLP-16 cars (multi-lane, seed 20000, CAPTURES captures at 1 Hz)
is replayed by ``vehicle-client`` (its own process, extraction live at each capture as a car
does) against ``edge-server serve`` (its own process, signatures on, slot deadline SLOT_WAIT_MS)
over each link preset of LINKS (netem's in-process transport: the three cars share one
channel, so the client's report splits the uplink into queueing and airtime); the cars send
VFF u8 with the client's default foreground reducer (only the cells near their own RPN's
hits), a preset with ``+no-foreground`` every voxel. The edge runs its default, area fusion
(the three cars share one pass per capture slot). Per stage:
median and p95 over the answered frames, as the client's report gives them: extract, encode,
uplink, the edge's own stages, downlink, total. Budget (docs/benchmarks.md, "Budgets"): extract
+ uplink + edge + downlink p50 <= 100 ms for 3 vehicles, VFF u8, ``dsrc-6`` (the paper's 71 ms
is the link alone). Writes benchmarks/results/end_to_end.{md,json}. Run:
``python benchmarks/end_to_end.py``.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from load import edge_server, make_keys, server_info

from fcooper.errors import FCooperError
from fcooper.lab.demo import CLIENT, program
from fcooper.lab.machine import (
    benchmark_options,
    host_line,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.model.weights import SHIPPED_WEIGHTS
from fcooper.sim import SimConfig, simulate

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
CAPTURES = 20  # 1 Hz captures per car replayed per link
# Link presets, one run each; "+no-foreground": the cars send every voxel, not only the cells
# near their own RPN's hits (the client's default), to show what the reducer buys.
LINKS = "dsrc-6,dsrc-6+no-foreground,dsrc-27,ideal"
SLOT_WAIT_MS = 100
MODE = "vff"
DTYPE = "u8"
SEED = 20_000  # the test split's first multi-lane seed
BUDGET_MS = 100.0
# The rows shown, from the client's report (stages_ms keys) with their labels.
ROWS = {
    "extract": "extract (voxelize + VFE; + own RPN for the foreground)",
    "encode": "encode + sign",
    "uplink": "uplink (queue + airtime + latency)",
    "uplink_queue": "  of which waiting for the channel",
    "uplink_airtime": "  of which own airtime",
    "server.decode": "edge: decode",
    "server.slot_wait": "edge: slot wait",
    "server.queue": "edge: queue for the worker",
    "server.place": "edge: place (area pass)",
    "server.fuse": "edge: fuse",
    "server.middle": "edge: middle layers",
    "server.rpn": "edge: RPN",
    "server.nms": "edge: NMS + voting",
    "server.refine": "edge: refine",
    "server.shift": "edge: shift (area pass)",
    "downlink": "downlink",
    "total": "total (capture to fused boxes)",
}
OUT = Path(__file__).parent / "results" / "end_to_end"
# -------------------------------------------------------------------------------------------


def _replay(scene: Path, url: str, keys: Path, variant: str, report: Path) -> dict[str, Any]:
    """``vehicle-client`` over the link of ``variant`` (``preset[+foreground|+no-foreground]``);
    its JSON report."""
    link, _, extra = variant.partition("+")
    command = [*program(*CLIENT), "--frames", str(scene), "--server", url]
    command += ["--link", link, "--keys-dir", str(keys), "--mode", MODE, "--dtype", DTYPE]
    command += [f"--{extra}"] if extra in ("foreground", "no-foreground") else []
    command += ["--report", str(report), "--no-live"]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if not report.exists():
        raise FCooperError(f"vehicle-client wrote no report (exit {done.returncode}):\n"
                           + done.stderr[-2000:])  # fmt: skip
    result: dict[str, Any] = json.loads(report.read_text())
    return result


def main() -> None:
    args = benchmark_options(
        __doc__, OUT, weights=WEIGHTS, captures=CAPTURES, links=LINKS, slot_wait_ms=SLOT_WAIT_MS
    )
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="fcooper-e2e-") as tmp:
        work = Path(tmp)
        scene = work / "scene"
        config = SimConfig(
            scenario="multi-lane", vehicles=3, frames=args.captures, lidar="vlp16", seed=SEED
        )
        simulate(config, scene)
        vehicles = sorted(p.name for p in scene.iterdir() if p.is_dir() and p.name != "labels")
        make_keys(vehicles, work / "keys", work / "enrolled")
        settings = {"slot_wait": args.slot_wait_ms / 1e3}
        with edge_server(work, work / "enrolled", args.weights, settings) as server:
            info = server_info(server)
            for link in [v.strip() for v in args.links.split(",") if v.strip()]:
                began = time.perf_counter()
                report = _replay(scene, server.url, work / "keys", link, work / f"{link}.json")
                summary = report["summary"]
                runs.append({
                    "link": link,
                    "seconds": round(time.perf_counter() - began, 1),
                    "outcome": report["outcome"],
                    "frames": summary.get("frames"),
                    "answered": summary.get("by_status", {}).get("ok", 0),
                    "stages_ms": summary["stages_ms"],
                    "wire_bytes": summary.get("wire_bytes"),
                    "accuracy": report.get("accuracy"),
                })  # fmt: skip
    machine = machine_info()
    links = [r["link"] for r in runs]
    lines = [
        "# End to end: three cars, capture to fused boxes, per link (ms)",
        "",
        f"{host_line(machine)}; edge, "
        f"fleet and link emulation all on this machine (the fleet's extraction and the edge's "
        f"fusion share its cores). Edge `{info['model']['id']}`, slot wait "
        f"{args.slot_wait_ms} ms; fleet: `vehicle-client`, {MODE.upper()} {DTYPE} (foreground "
        "reducer, the default, but where the column says no-foreground), multi-lane "
        f"VLP-16 seed {SEED}, three cars, {args.captures} captures at 1 Hz, the three sharing "
        "one emulated channel. Median (p95) over the answered frames.",
        "",
        "| stage | " + " | ".join(links) + " |",
        "|---|" + "---:|" * len(links),
    ]
    for key, label in ROWS.items():
        cells = []
        for r in runs:
            s = r["stages_ms"].get(key)
            cells.append("-" if s is None else f"{s['median']:.1f} ({s['p95']:.1f})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append(
        "| frames answered | " + " | ".join(f"{r['answered']}/{r['frames']}" for r in runs) + " |"
    )
    budget = next((r for r in runs if r["link"] == "dsrc-6"), None)
    if budget is not None and "total" in budget["stages_ms"]:
        p50 = budget["stages_ms"]["total"]["median"]
        verdict = "met" if p50 <= BUDGET_MS else "**missed**"
        lines += [
            "",
            f"Budget (docs/benchmarks.md#budgets), end to end p50 <= {BUDGET_MS:.0f} ms for 3 "
            f"vehicles, VFF u8, dsrc-6: {p50:.1f} ms — {verdict}.",
        ]
    write_results(args.out, {"machine": machine, "edge": info, "runs": runs}, lines)


if __name__ == "__main__":
    run_benchmark(main)
