"""Capture slots: what the edge's slot deadline buys in accuracy and costs in latency.

Vehicles capture at the same instant and upload over one shared 6 Mbit/s DSRC channel, so a
slot's frames reach the edge one after another: each takes ``len(body) * 8 / CHANNEL_BPS`` s
of airtime, queued in a random order each slot, and is POSTed (loopback) when its last bit
would have arrived. The edge holds each request until the neighbours expected for its slot have
arrived or the deadline (``slot_wait``) passes, then fuses with what it has. For deadlines
DEADLINES_MS (the server restarted per setting) and fleets FLEETS (a fleet of n is simulated
test scenes of at most GROUP_MAX vehicles, groups GROUP_GAP_M apart: beyond fusion range of
each other, inside one roadside unit's radio range), per setting: the share of uploads fused
with all their expected neighbours (every vehicle of the slot within the edge's range), the
mean neighbours fused, client latency p50/p99, and AP@0.7 (rotated BEV, cooperative ground
truth, docs/evaluation.md) of the boxes each response returned; and the same for every vehicle's
latest detections read LATEST_AT_S into the slot (``GET /v1/vehicles/{id}/detections``: the
answer, or its re-fusion with a neighbour that came after the deadline). Two offline rows per
fleet give the bounds: the same frames fused with all expected neighbours, and with none
(``fcooper.edge.fuse_and_detect``, no server). The first WARMUP slots are left out (the edge
has not met the fleet yet, so it expects nobody). A 29 kB frame takes ~48 ms of airtime, so
fleets of up to ~20 fit in a 1 s slot. Writes benchmarks/results/slots.{md,json}.
Run: ``python benchmarks/slots.py``.
"""

from __future__ import annotations

import asyncio
import math
import random
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

# benchmarks/ is on sys.path when a script here runs: the load benchmark's fleet, signing and
# server helpers are shared rather than copied.
from load import (
    Capture,
    EdgeServer,
    Outcome,
    ServerError,
    Upload,
    Vehicle,
    drive,
    edge_server,
    make_keys,
    percentiles,
    priority,
    server_info,
    signed_upload,
)

from fcooper.codec import decode
from fcooper.edge import FusionSettings, fuse_and_detect
from fcooper.frames import Frame, Label
from fcooper.lab.evaluate import EvalFrame, overall_ap
from fcooper.lab.inspection import DEFAULT_MIN_POINTS
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    host_line,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.lab.samples import GroundTruth, receiver_truth
from fcooper.model.weights import SHIPPED_WEIGHTS, LoadedWeights, load_detector
from fcooper.sim import SCENARIOS, SimConfig, simulate_frames
from fcooper.vehicle import extract

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
DEADLINES_MS = "0,50,100,200"  # the edge's slot_wait settings
FLEETS = "3,10"  # vehicles sharing the channel
SLOTS = 20  # capture slots per setting
WARMUP = 1  # first slots left out of the figures: the edge meets the fleet there
FRAMES = 5  # captures per simulated scene; later slots take the next scenes
GROUP_MAX = 5  # the simulator's largest fleet per scene
GROUP_GAP_M = 300.0  # between a fleet's groups (y): beyond the edge's 100 m fusion range
CHANNEL_BPS = 4.9e6  # goodput of a 6 Mbit/s DSRC channel (payload.md)
KIND, DTYPE = "voxel", "u8"  # VFF u8, zstd: ~29 kB, ~47 ms of airtime per VLP-16 frame
COMM_RANGE_M = 100.0  # the edge's comm_range (set on the server, used for expectations)
LATEST_AT_S = 0.95  # into each slot: read every vehicle's latest detections (re-fusions)
SEED_BASE = 20_000  # test split
SEED = 0  # upload order
TRUTH = "cooperative"
OUT = Path(__file__).parent / "results" / "slots"
# -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Shot:
    """One vehicle in one slot: the simulated frame (true pose, for the ground truth), the
    scene's labels, its group's simulated ids and the scenario."""

    frame: Frame
    labels: tuple[Label, ...]
    group: tuple[str, ...]
    scenario: str
    lidar: str


@dataclass(frozen=True)
class Fleet:
    """``vehicles`` with, per slot, each vehicle's capture and :class:`Shot`; ``expected``:
    per slot and vehicle, the other vehicles within range (the neighbours it should get)."""

    size: int
    vehicles: tuple[Vehicle, ...]
    shots: tuple[dict[str, Shot], ...]
    expected: tuple[dict[str, frozenset[str]], ...]


def _groups(n: int) -> list[int]:
    """Split ``n`` vehicles into the fewest groups of at most GROUP_MAX, sizes within one."""
    count = math.ceil(n / GROUP_MAX)
    if n < 2 or n < 2 * count:
        raise ServerError(f"a fleet needs at least 2 vehicles per scene, got {n}")
    return [n // count + (1 if g < n % count else 0) for g in range(count)]


def build_fleet(
    loaded: LoadedWeights,
    n: int,
    slots: int,
    keys: Mapping[str, Ed25519PrivateKey],
    log: StepLog,
) -> Fleet:
    """The fleet of ``n``: group ``g`` in slot ``k`` replays frame ``k % FRAMES`` of test scene
    ``SEED_BASE + (k // FRAMES) * groups + g`` (scenarios in turn), ids ``n<n>g<g>car<i>``;
    each vehicle's captures are one per slot."""
    sizes = _groups(n)
    scenes: dict[int, tuple[SimConfig, list[tuple[dict[str, Frame], list[Label]]]]] = {}
    captures: dict[str, list[Capture]] = {}
    shots: list[dict[str, Shot]] = [{} for _ in range(slots)]
    offsets: dict[str, tuple[float, float]] = {}
    for k in range(slots):
        for g, size in enumerate(sizes):
            index = (k // FRAMES) * len(sizes) + g
            if index not in scenes:
                config = SimConfig(
                    scenario=SCENARIOS[index % len(SCENARIOS)],
                    vehicles=size,
                    frames=FRAMES,
                    seed=SEED_BASE + index,
                )
                log(f"fleet {n}: simulate {config.scene_name}")
                scenes[index] = (config, [(f, lab) for _, f, lab in simulate_frames(config)])
            config, steps = scenes[index]
            frames, labels = steps[k % FRAMES]
            group = tuple(sorted(frames))
            for sim_id in group:
                vid = f"n{n}g{g}{sim_id}"
                frame = frames[sim_id]
                with torch.inference_mode():
                    payload = extract(loaded.detector, frame.points, KIND).payload
                pose = tuple(float(v) for v in frame.pose)
                captures.setdefault(vid, []).append(Capture(pose, payload))  # type: ignore[arg-type]
                offsets[vid] = (0.0, GROUP_GAP_M * g)
                shots[k][vid] = Shot(frame, tuple(labels), group, config.scenario, config.lidar)
    vehicles = tuple(
        Vehicle(vid, keys[vid], tuple(captures[vid]), offsets[vid]) for vid in sorted(captures)
    )
    expected = tuple(_expected(vehicles, k) for k in range(slots))
    return Fleet(n, vehicles, tuple(shots), expected)


def _position(v: Vehicle, k: int) -> np.ndarray:
    x, y = v.captures[k].pose[:2]
    return np.array([x + v.offset[0], y + v.offset[1]])


def _expected(vehicles: tuple[Vehicle, ...], k: int) -> dict[str, frozenset[str]]:
    """Per vehicle, the others within COMM_RANGE_M in slot ``k`` (reported world poses); a
    pair from different groups in range would fuse unrelated scenes, so it is refused."""
    out = {}
    for v in vehicles:
        near = {
            o.vehicle_id
            for o in vehicles
            if o is not v and np.linalg.norm(_position(v, k) - _position(o, k)) <= COMM_RANGE_M
        }
        group = v.vehicle_id.split("car")[0]
        if any(not o.startswith(group) for o in near):
            raise ServerError(f"GROUP_GAP_M too small: {v.vehicle_id} has {sorted(near)} in range")
        out[v.vehicle_id] = frozenset(near)
    return out


def dsrc_schedule(
    fleet: Fleet, slots: int, t0: float, model_id: str, rng: random.Random
) -> list[Upload]:
    """Every upload, signed: in slot ``k`` (capture ``t0 + k``) the vehicles take the channel
    in a random order, each sent when its frame's last bit would have arrived."""
    uploads = []
    for k in range(slots):
        order = list(fleet.vehicles)
        rng.shuffle(order)
        airtime = 0.0
        for v in order:
            upload = signed_upload(v, k, t0 + k, 0.0, model_id, v.captures[k])
            airtime += len(upload.body) * 8 / CHANNEL_BPS
            uploads.append(
                Upload(upload.vehicle_id, k, upload.t, airtime, upload.body, upload.headers)
            )
    return uploads


def _eval_frame(shot: Shot, boxes: Any, scores: Any, grid: Any) -> EvalFrame:
    gt, ignore = receiver_truth(
        shot.frame, shot.labels, grid, DEFAULT_MIN_POINTS, GroundTruth.COOPERATIVE, shot.group
    )
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    return EvalFrame(shot.scenario, shot.lidar, b, s, {TRUTH: (gt, ignore)})


def _ap(frames: list[EvalFrame]) -> dict[str, float]:
    """AP@0.7 all / near / far over ``frames`` (NaN without any)."""
    if not frames:
        return {"all": math.nan, "near": math.nan, "far": math.nan}
    ap = overall_ap(frames, TRUTH, 0.7)
    lidar = frames[0].lidar
    return {r: float(ap.get(f"{lidar}/{r}", math.nan)) for r in ("all", "near", "far")}


def offline_bounds(
    loaded: LoadedWeights, fleet: Fleet, uploads: list[Upload], warmup: int
) -> dict[str, dict[str, float]]:
    """AP of every receiver after ``warmup`` fused offline with all its expected neighbours,
    and with none: the frames the server got, through ``fcooper.edge.fuse_and_detect``."""
    decoded = {(u.vehicle_id, u.slot): decode(u.body, "zstd") for u in uploads if u.slot >= warmup}
    settings = FusionSettings(comm_range=COMM_RANGE_M)
    grid = loaded.detector.config.grid
    rows: dict[str, list[EvalFrame]] = {"all neighbours (offline)": [], "none (offline)": []}
    with torch.inference_mode():
        for (vid, k), frame in sorted(decoded.items()):
            shot = fleet.shots[k][vid]
            for name, others in (
                ("all neighbours (offline)", sorted(fleet.expected[k][vid])),
                ("none (offline)", []),
            ):
                neighbours = [decoded[(o, k)] for o in others]
                result = fuse_and_detect(
                    loaded.detector, frame, neighbours, settings, model=loaded.model_id
                )
                dets = result.detections
                rows[name].append(
                    _eval_frame(
                        shot, dets.boxes.double().numpy(), dets.scores.double().numpy(), grid
                    )
                )
    return {name: _ap(frames) for name, frames in rows.items()}


def measure(fleet: Fleet, outcomes: list[Outcome], grid: Any, warmup: int) -> dict[str, Any]:
    """One setting's figures from its responses after the first ``warmup`` slots (errors are
    counted in all)."""
    ok = [o for o in outcomes if o.response is not None and o.upload.slot >= warmup]
    errors: dict[str, int] = {}
    for o in outcomes:
        if o.response is None:
            errors[o.status] = errors.get(o.status, 0) + 1
    complete, fused, expected, frames, waits, queued = 0, [], [], [], [], []
    for o in ok:
        r = o.response
        assert r is not None
        want = fleet.expected[o.upload.slot][o.upload.vehicle_id]
        got = set(r.get("fused", []))
        complete += want <= got
        fused.append(len(got & want))
        expected.append(len(want))
        waits.append(float(r.get("times_ms", {}).get("slot_wait", 0.0)))
        queued.append(float(r.get("times_ms", {}).get("queue", 0.0)))
        shot = fleet.shots[o.upload.slot][o.upload.vehicle_id]
        frames.append(_eval_frame(shot, r.get("boxes", []), r.get("scores", []), grid))
    return {
        "uploads": len(outcomes),
        "measured": len(ok),
        "errors": errors,
        "all_expected_share": complete / len(ok) if ok else math.nan,
        "mean_fused": float(np.mean(fused)) if fused else math.nan,
        "mean_expected": float(np.mean(expected)) if expected else math.nan,
        "client_ms": percentiles([o.client_ms for o in ok]),
        "slot_wait_ms": percentiles(waits),
        "queue_ms": percentiles(queued),
        "ap": _ap(frames),
    }


def measure_latest(
    fleet: Fleet, latest: list[dict[str, Any]], t0: float, grid: Any, warmup: int
) -> dict[str, Any]:
    """The latest detections read at the end of each slot after ``warmup``: how many were of
    that slot's frame (not an older one), how many re-fused (revision > 0), neighbours, AP."""
    latest = [d for d in latest if d["slot"] >= warmup]
    current = [d for d in latest if abs(float(d["t"]) - (t0 + d["slot"])) < 1e-6]
    frames, complete, fused = [], 0, []
    for d in current:
        want = fleet.expected[d["slot"]][d["vehicle_id"]]
        got = set(d.get("fused", []))
        complete += want <= got
        fused.append(len(got & want))
        shot = fleet.shots[d["slot"]][d["vehicle_id"]]
        frames.append(_eval_frame(shot, d.get("boxes", []), d.get("scores", []), grid))
    return {
        "read": len(latest),
        "of_slot": len(current),
        "revised": sum(int(d.get("revision", 0)) > 0 for d in current),
        "all_expected_share": complete / len(current) if current else math.nan,
        "mean_fused": float(np.mean(fused)) if fused else math.nan,
        "ap": _ap(frames),
    }


def _f(x: float, digits: int = 1) -> str:
    return "-" if not math.isfinite(x) else f"{x:.{digits}f}"


def markdown(payload: dict[str, Any]) -> list[str]:
    info, cfg = payload["machine"], payload["config"]
    lines = [
        "# Capture slots: deadline vs neighbours fused, AP and latency",
        "",
        f"{host_line(info)}; edge "
        f"`{payload['model']}` on loopback, restarted per deadline. VFF {cfg['dtype']} zstd "
        f"frames (mean {cfg['mean_body_kB']:.1f} kB, {cfg['mean_airtime_ms']:.0f} ms of "
        f"airtime each at {cfg['channel_bps'] / 1e6:.1f} Mbit/s) queue on one DSRC channel in "
        f"a random order each slot; {cfg['slots']} slots per setting, the first {cfg['warmup']} "
        "left out (the edge meets the fleet there). `all expected` = share "
        f"of uploads fused with every vehicle of their slot within {cfg['comm_range_m']:.0f} m; "
        "`fused` = mean neighbours fused / expected; latency from the moment the frame's last "
        "bit arrived to the response; `queue` = the server's wait for its inference worker; "
        "AP@0.7 rotated BEV, cooperative ground truth, of the boxes each response returned "
        "(%). The offline rows fuse the same frames with all expected neighbours or with none "
        f"(no server, no deadline). Scheduling priority of the run: {cfg['priority']}.",
        "",
        "| fleet | deadline ms | uploads | errors | all expected | fused | latency p50 | p99 "
        "| slot wait p50 | p99 | queue p50 | p99 | AP all | near | far |",
        "|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in payload["rows"]:
        c, w, q, ap = row["client_ms"], row["slot_wait_ms"], row["queue_ms"], row["ap"]
        errors = ", ".join(f"{n} x {s}" for s, n in row["errors"].items()) or "0"
        lines.append(
            f"| {row['fleet']} | {row['deadline_ms']} | {row['uploads']} | {errors} | "
            f"{_f(100 * row['all_expected_share'], 0)} % | {_f(row['mean_fused'], 2)} / "
            f"{_f(row['mean_expected'], 2)} | {_f(c['p50'])} | {_f(c['p99'])} | "
            f"{_f(w['p50'])} | {_f(w['p99'])} | {_f(q['p50'])} | {_f(q['p99'])} | "
            f"{_f(100 * ap['all'])} | "
            f"{_f(100 * ap['near'])} | {_f(100 * ap['far'])} |"
        )
    for fleet, bounds in payload["offline"].items():
        for name, ap in bounds.items():
            lines.append(
                f"| {fleet} | {name} | | | | | | | | | | | {_f(100 * ap['all'])} | "
                f"{_f(100 * ap['near'])} | {_f(100 * ap['far'])} |"
            )
    lines += [
        "",
        f"## Latest detections {cfg['latest_at_s']:.2f} s into each slot",
        "",
        "`GET /v1/vehicles/{id}/detections` for every vehicle: the upload's answer, or its "
        "re-fusion with a neighbour of the slot that came after the deadline (`revised`). "
        "`of slot` = answers about that slot's frame (not an older one).",
        "",
        "| fleet | deadline ms | read | of slot | revised | all expected | fused | AP all | near "
        "| far |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in payload["rows"]:
        la, ap = row["latest"], row["latest"]["ap"]
        lines.append(
            f"| {row['fleet']} | {row['deadline_ms']} | {la['read']} | {la['of_slot']} | "
            f"{la['revised']} | {_f(100 * la['all_expected_share'], 0)} % | "
            f"{_f(la['mean_fused'], 2)} | {_f(100 * ap['all'])} | {_f(100 * ap['near'])} | "
            f"{_f(100 * ap['far'])} |"
        )
    return lines


def _ints(name: str, text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ServerError(f"--{name} must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 0:
        raise ServerError(f"--{name} must list integers >= 0, got {text!r}")
    return values


async def _latest(url: str, t0: float, slots: int, ids: list[str]) -> list[dict[str, Any]]:
    """Every vehicle's ``/v1/vehicles/{id}/detections`` at ``LATEST_AT_S`` into each slot:
    its upload's answer, or a re-fusion with a neighbour of its slot that came later."""
    loop = asyncio.get_running_loop()
    base = loop.time() + (t0 - time.time())
    out: list[dict[str, Any]] = []
    async with httpx.AsyncClient(base_url=url, timeout=10.0) as client:
        for k in range(slots):
            await asyncio.sleep(max(0.0, base + k + LATEST_AT_S - loop.time()))
            for vid in ids:
                response = await client.get(f"/v1/vehicles/{vid}/detections")
                if response.status_code == 200:
                    out.append({"slot": k, **response.json()})
    return out


async def _run(
    server: EdgeServer, uploads: list[Upload], t0: float, slots: int, ids: list[str]
) -> tuple[list[Outcome], list[dict[str, Any]]]:
    """The uploads, and the latest detections read along."""
    outcomes, latest = await asyncio.gather(
        drive(server.url, t0, uploads), _latest(server.url, t0, slots, ids)
    )
    return outcomes, latest


def main() -> None:
    args = benchmark_options(
        __doc__,
        OUT,
        weights=WEIGHTS,
        deadlines=DEADLINES_MS,
        fleets=FLEETS,
        slots=SLOTS,
        warmup=WARMUP,
    )
    deadlines, sizes = _ints("deadlines", args.deadlines), _ints("fleets", args.fleets)
    log = StepLog("slots")
    loaded = load_detector(args.weights)
    torch.set_num_threads(1)
    grid = loaded.detector.config.grid
    rng = random.Random(SEED)
    rows: list[dict[str, Any]] = []
    offline: dict[str, dict[str, dict[str, float]]] = {}
    bodies: list[int] = []
    with tempfile.TemporaryDirectory(prefix="fcooper-slots-") as tmp:
        work = Path(tmp)
        enrolled = work / "enrolled"
        fleets = {}
        for n in sizes:
            ids = [f"n{n}g{g}car{i}" for g, size in enumerate(_groups(n)) for i in range(size)]
            keys = make_keys(ids, work / "private", enrolled)
            fleets[n] = build_fleet(loaded, n, args.slots, keys, log)
        for n, fleet in fleets.items():
            for deadline in deadlines:
                settings = {"slot_wait": deadline / 1e3, "comm_range": COMM_RANGE_M}
                with edge_server(work, enrolled, args.weights, settings) as edge:
                    info = server_info(edge)
                    t0 = float(math.ceil(time.time() + 3.0))  # after encoding (~0.3 s)
                    uploads = dsrc_schedule(fleet, args.slots, t0, loaded.model_id, rng)
                    log(f"fleet {n}, deadline {deadline} ms: {len(uploads)} uploads")
                    ids = [v.vehicle_id for v in fleet.vehicles]
                    outcomes, latest = asyncio.run(_run(edge, uploads, t0, args.slots, ids))
                bodies += [len(u.body) for u in uploads]
                row = {
                    "fleet": n,
                    "deadline_ms": deadline,
                    **measure(fleet, outcomes, grid, args.warmup),
                    "latest": measure_latest(fleet, latest, t0, grid, args.warmup),
                }
                rows.append(row)
                log(
                    f"fleet {n}, deadline {deadline} ms: all expected "
                    f"{100 * row['all_expected_share']:.0f} %, p99 {row['client_ms']['p99']:.0f} ms"
                )
            log(f"fleet {n}: offline bounds")
            offline[str(n)] = offline_bounds(loaded, fleet, uploads, args.warmup)
    mean_body = float(np.mean(bodies)) if bodies else math.nan
    payload: dict[str, Any] = {
        "machine": machine_info(),
        "model": loaded.model_id,
        "config": {
            "deadlines_ms": deadlines,
            "fleets": sizes,
            "slots": args.slots,
            "warmup": args.warmup,
            "kind": KIND,
            "dtype": DTYPE,
            "channel_bps": CHANNEL_BPS,
            "comm_range_m": COMM_RANGE_M,
            "latest_at_s": LATEST_AT_S,
            "group_gap_m": GROUP_GAP_M,
            "mean_body_kB": mean_body / 1e3,
            "mean_airtime_ms": 1e3 * mean_body * 8 / CHANNEL_BPS,
            "command": " ".join(["python", "benchmarks/slots.py", *sys.argv[1:]]),
            "priority": priority(),
        },
        "server_info": info,
        "rows": rows,
        "offline": offline,
    }
    write_results(args.out, payload, markdown(payload))


if __name__ == "__main__":
    run_benchmark(main)
