"""Edge-side cost of fusion: fuse two neighbours into a receiver, then RPN + NMS (DESIGN.md §9).

The vehicles' voxel tables / spatial maps are computed beforehand (they arrive over the wire);
timed are ``vff`` + middle + RPN + NMS, and ``sff`` + RPN + NMS, for a receiver with two
neighbours, medians over REPEATS; "RPN + NMS" includes the box refinement of presets that have
one, which is also timed on its own (all its passes, on the receiver's boxes). Wire decoding is
measured by benchmarks/payload.py. Writes benchmarks/results/edge_speed.{md,json}. Run:
``python benchmarks/edge_speed.py``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from fcooper.fusion import sff, vff
from fcooper.geometry import pose_to_matrix, relative_transform
from fcooper.lab.machine import (
    benchmark_options,
    machine_info,
    median_ms,
    run_benchmark,
    write_results,
)
from fcooper.model import Detector, get_preset
from fcooper.model.weights import load_detector
from fcooper.sim import SimConfig, simulate_frames

# --- configuration -------------------------------------------------------------------------
WEIGHTS = Path("fcooper/weights/lite.pt")
REPEATS = 30
THREADS = (1, 2)
TOL = 0.1
SCENES = [
    SimConfig(scenario="multi-lane", vehicles=3, frames=1, lidar=li, seed=20_000)
    for li in ("vlp16", "hdl64")
]
OUT = Path(__file__).parent / "results" / "edge_speed"
# -------------------------------------------------------------------------------------------


def _rows(det: Detector, config: SimConfig, repeats: int) -> list[dict[str, object]]:
    _, frames, _ = next(iter(simulate_frames(config)))
    ids = sorted(frames)
    with torch.inference_mode():
        tables = [det.voxel_features(det.voxelize(torch.from_numpy(frames[v].points))) for v in ids]
        maps = det.spatial_features(tables)
    T_world_r = pose_to_matrix(frames[ids[0]].pose)
    links = [relative_transform(T_world_r, pose_to_matrix(frames[v].pose)) for v in ids[1:]]
    grid = det.config.grid
    senders = list(zip(tables[1:], links, strict=True))
    warps = list(zip(maps[1:], links, strict=True))
    with torch.inference_mode():
        fused = vff(tables[0], senders, grid, TOL).table
        boxes = det.detect(maps[:1])[0].boxes
        refine_maps = det.rpn_maps(maps[:1])[2][0]
    rows: list[dict[str, object]] = []
    for threads in THREADS:
        torch.set_num_threads(threads)
        with torch.inference_mode():
            rows.append(
                {
                    "lidar": config.lidar,
                    "threads": threads,
                    "voxels": [len(t) for t in tables],
                    "fused_voxels": len(fused),
                    "vff_fuse_ms": median_ms(lambda: vff(tables[0], senders, grid, TOL), repeats),
                    "vff_middle_rpn_nms_ms": median_ms(
                        lambda: det.detect(det.spatial_features([fused])), repeats
                    ),
                    "sff_fuse_ms": median_ms(lambda: sff(maps[0], warps, grid), repeats),
                    "rpn_nms_ms": median_ms(lambda: det.detect(maps[:1]), repeats),
                    "boxes": len(boxes),
                }
            )
            if det.refiner is not None:
                rows[-1]["refine_ms"] = median_ms(lambda: det.refine(refine_maps, boxes), repeats)
    return rows


def main() -> None:
    args = benchmark_options(__doc__, OUT, weights=WEIGHTS, repeats=REPEATS)
    det = (
        load_detector(args.weights).detector
        if args.weights.exists()
        else Detector(get_preset("lite"))
    )
    rows = [row for config in SCENES for row in _rows(det.eval(), config, args.repeats)]
    info = machine_info()
    lines = [
        "# Edge: fusing two neighbours, then RPN + NMS (median ms, lite preset)",
        "",
        f"Machine: {info['cpu']}, {info['cores']} cores, torch {info['torch']}. Budget: "
        "fusing two vehicles <= 10 ms; decode + fuse + RPN + NMS p50 <= 50 ms.",
        "",
        "| sensor | threads | voxels (r, s1, s2) | VFF fuse | VFF middle+RPN+NMS "
        "| SFF fuse | RPN+NMS | boxes | of which refinement |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['lidar']} | {r['threads']} | {r['voxels']} | {r['vff_fuse_ms']:.1f} | "
            f"{r['vff_middle_rpn_nms_ms']:.1f} | {r['sff_fuse_ms']:.1f} | "
            f"{r['rpn_nms_ms']:.1f} | {r['boxes']} | "
            + (f"{r['refine_ms']:.1f} |" if "refine_ms" in r else "off |")
        )
    write_results(args.out, {"machine": info, "rows": rows}, lines)


if __name__ == "__main__":
    run_benchmark(main)
