"""Edge-side cost of one receiver with two neighbours: decode, fuse, middle, RPN, NMS, refine.

Three vehicles of a simulated test scene extract their payloads as vehicles would
(``fcooper.vehicle.extract``) and encode them (f16 and u8, zstd); timed is what the edge does
per receiver: decoding the three bodies, then ``fcooper.edge.fuse_and_detect``, whose own
per-stage times (fuse, middle, RPN, NMS + voting, box refinement) are reported as medians over
REPEATS, with the total (decode + fuse_and_detect). VFF, SFF (all channels) and late fusion,
for each torch thread count. Budget (docs/benchmarks.md, "Budgets"): decode + fuse + RPN + NMS
p50 <= 50 ms. Writes benchmarks/results/edge_speed.{md,json}. Run:
``python benchmarks/edge_speed.py``.
"""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from pathlib import Path

import torch

from fcooper.codec import WireFrame, decode, encode
from fcooper.edge import FusionSettings, fuse_and_detect
from fcooper.frames import Frame
from fcooper.lab.machine import (
    benchmark_options,
    host_line,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.model.weights import SHIPPED_WEIGHTS, LoadedWeights, load_detector
from fcooper.sim import SimConfig, simulate_frames
from fcooper.vehicle import extract

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
REPEATS = 30
THREADS = (1, 2)
TOL = 0.1
VARIANTS = (("voxel", "f16"), ("voxel", "u8"), ("spatial", "f16"), ("boxes", "f32"))
SCENES = [
    SimConfig(scenario="multi-lane", vehicles=3, frames=1, lidar=li, seed=20_000)
    for li in ("vlp16", "hdl64")
]
STAGES = ("decode", "fuse", "middle", "rpn", "nms", "refine", "total")
OUT = Path(__file__).parent / "results" / "edge_speed"
# -------------------------------------------------------------------------------------------


def _bodies(loaded: LoadedWeights, frames: dict[str, Frame], kind: str, dtype: str) -> list[bytes]:
    """The vehicles' encoded uploads of ``kind``, the receiver's (first id) first."""
    out = []
    for seq, vid in enumerate(sorted(frames)):
        frame = frames[vid]
        payload = extract(loaded.detector, frame.points, kind).payload
        wire = WireFrame(vid, seq, frame.t, tuple(frame.pose), loaded.model_id, payload)
        out.append(encode(wire, dtype=dtype))
    return out


def _time(loaded: LoadedWeights, bodies: list[bytes], repeats: int) -> dict[str, object]:
    """Median ms per stage of decode + fuse_and_detect, after one warm-up run."""
    settings = FusionSettings(tol=TOL)
    samples: dict[str, list[float]] = defaultdict(list)
    result = None
    for k in range(repeats + 1):
        start = time.perf_counter()
        frames = [decode(b, "zstd") for b in bodies]
        decoded = time.perf_counter()
        result = fuse_and_detect(
            loaded.detector, frames[0], frames[1:], settings, model=loaded.model_id
        )
        if k == 0:
            continue  # warm-up
        samples["decode"].append(decoded - start)
        samples["total"].append(time.perf_counter() - start)
        for stage, seconds in result.times.items():
            samples[stage].append(seconds)
    assert result is not None
    row: dict[str, object] = {
        f"{stage}_ms": 1e3 * statistics.median(v) for stage, v in samples.items()
    }
    row.update(
        bytes=sum(len(b) for b in bodies),
        fused=len(result.fused),
        boxes=len(result.detections),
    )
    return row


def main() -> None:
    args = benchmark_options(__doc__, OUT, weights=WEIGHTS, repeats=REPEATS)
    loaded = load_detector(args.weights)
    rows: list[dict[str, object]] = []
    with torch.inference_mode():
        for config in SCENES:
            _, frames, _ = next(iter(simulate_frames(config)))  # once per scene
            for kind, dtype in VARIANTS:
                bodies = _bodies(loaded, frames, kind, dtype)
                for threads in THREADS:
                    torch.set_num_threads(threads)
                    row: dict[str, object] = {
                        "lidar": config.lidar,
                        "kind": kind,
                        "dtype": dtype,
                        "threads": threads,
                    }
                    row.update(_time(loaded, bodies, args.repeats))
                    rows.append(row)
    info = machine_info()
    lines = [
        "# Edge: one receiver and two neighbours, decode to boxes (median ms, lite preset)",
        "",
        f"{host_line(info)}. Weights "
        f"`{loaded.model_id}`. Scene: multi-lane test seed 20000, three vehicles; the receiver "
        "and both neighbours decoded per request. `nms` = decoding, NMS and box voting; "
        "`refine` = all passes of the box refiner. Budget (docs/benchmarks.md#budgets): "
        "decode + fuse + RPN + NMS p50 <= 50 ms, p99 <= 120 ms.",
        "",
        "| sensor | payload | threads | kB (3 bodies) | "
        + " | ".join(STAGES)
        + " | fused | boxes |",
        "|---|---|---:|---:|" + "---:|" * len(STAGES) + "---:|---:|",
    ]
    for r in rows:
        cells = [f"{r[f'{s}_ms']:.1f}" if f"{s}_ms" in r else "-" for s in STAGES]
        lines.append(
            f"| {r['lidar']} | {r['kind']} {r['dtype']} | {r['threads']} | "
            f"{int(r['bytes']) / 1e3:.1f} | "  # type: ignore[call-overload]
            + " | ".join(cells)
            + f" | {r['fused']} | {r['boxes']} |"
        )
    write_results(args.out, {"machine": info, "rows": rows}, lines)


if __name__ == "__main__":
    run_benchmark(main)
