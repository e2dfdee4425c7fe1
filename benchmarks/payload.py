"""The paper's data-volume figure, measured on the wire: bytes and AP for every payload variant.

For each test receiver sample, each neighbour's payload is produced as a vehicle would
(``fcooper.vehicle.extract``: features -> reducer; then ``fcooper.codec.encode``), decoded as the
edge would, and fused into the receiver's whole payload by ``fcooper.edge.fuse_and_detect``
(VFF / SFF / raw / late). Reported per variant and sensor: median bytes in memory (float32
features + int64 coordinates, the paper's "raw" sizes) and on the wire, encode and decode MB/s
of feature bytes, transmission time at DSRC goodput, and AP@0.7 (rotated BEV, cooperative
truth) near / far. Writes benchmarks/results/payload.{md,json} and payload.png.

Real frames: the KITTI HDL-64E frames of ``--real`` (the KITTI training frames you have,
outside the repository; CC BY-NC-SA — read, never copied; skipped with a line saying so where
absent), each encoded as a neighbour would send it: median wire bytes per variant, and what
share of a frame's voxels or cells the foreground reducer keeps, beside the same on our
simulated HDL-64E frames (there is no second car to fuse, so no AP). Run:
``python benchmarks/payload.py``.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
import torch

from fcooper.codec import (
    Payload,
    PointsPayload,
    SpatialPayload,
    VoxelPayload,
    WireFrame,
    decode,
    encode,
)
from fcooper.cooperative import CooperativeDetector
from fcooper.edge import FusionSettings, fuse_and_detect
from fcooper.lab.datasets import DataSpec, default_data_root, labelled_samples, scene_set
from fcooper.lab.evaluate import EvalFrame, overall_ap
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    machine_info,
    median_ms,
    run_benchmark,
    write_results,
)
from fcooper.lab.report import percent
from fcooper.lab.samples import GroundTruth, Sample
from fcooper.model import Detections, Detector
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.reducers import channel_range, top_k
from fcooper.vehicle import Extraction, extract

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS
SCENES = 4  # per scenario and sensor, test split (the scenes of Table 1)
FRAMES = 2  # the first captures only, to keep the sweep short
MIN_POINTS = 5
TOL = 0.1
# DSRC: 6 Mbit/s channel ~ 4.9 Mbit/s goodput (the paper's figure); 27 Mbit/s scaled alike.
GOODPUT_MBIT = {"6 Mbit/s": 4.9, "27 Mbit/s": 22.0}
DATA = default_data_root()
REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "kitti" / "training"
CODEC_REPEATS = 5  # encode / decode timings: median of this many warm runs per frame
OUT = Path(__file__).parent / "results" / "payload"
# -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Variant:
    """One way to ship a neighbour's contribution."""

    name: str
    kind: str  # voxel | spatial | points | boxes
    dtype: str = "f16"
    channels: str | None = None  # None (all), "key", "minimal", or "top-K"
    foreground: bool = False


@dataclass(frozen=True)
class Row:
    """Medians per neighbour frame for one variant and sensor."""

    variant: str
    lidar: str
    memory_bytes: float
    wire_bytes: float
    encode_mb_s: float
    decode_mb_s: float
    tx_ms: dict[str, float]
    ap_near: float
    ap_far: float
    ap_all: float


VARIANTS = [
    Variant("raw points", "points", "f32"),
    Variant("VFF f32", "voxel", "f32"),
    Variant("VFF f16", "voxel", "f16"),
    Variant("VFF u8", "voxel", "u8"),
    Variant("VFF u8 + foreground", "voxel", "u8", foreground=True),
    Variant("SFF full f16", "spatial", "f16"),
    Variant("SFF key range f16", "spatial", "f16", channels="key"),
    Variant("SFF minimal range f16", "spatial", "f16", channels="minimal"),
    Variant("SFF top-16 u8", "spatial", "u8", channels="top-16"),
    Variant("SFF top-16 u8 + foreground", "spatial", "u8", channels="top-16", foreground=True),
    Variant("late boxes", "boxes", "f32"),
]


def _channels(v: Variant, S: int, ranking: list[int] | None) -> tuple[int, ...] | None:
    if v.channels is None:
        return None
    if v.channels == "key":  # the paper's 55-99 of 128, scaled to S
        return channel_range(55 * S // 128, 99 * S // 128)
    if v.channels == "minimal":  # the paper's 95-99 of 128
        return channel_range(95 * S // 128, 99 * S // 128)
    k = int(v.channels.split("-")[1])
    return top_k(ranking or list(range(S)), k)


def _memory_bytes(payload: Payload) -> int:
    """What the payload occupies uncompressed: float32 features and int64 coordinates."""
    if isinstance(payload, VoxelPayload | SpatialPayload):
        return payload.features.size * 4 + payload.features.shape[0] * 8
    if isinstance(payload, PointsPayload):
        return payload.points.size * 4
    return payload.boxes.size * 4 + payload.scores.size * 4


@torch.no_grad()
def main() -> None:
    args = benchmark_options(
        __doc__, OUT, weights=WEIGHTS, scenes=SCENES, frames=FRAMES, data=DATA, real=REAL
    )
    log = StepLog("payload")
    loaded = load_detector(args.weights)
    det: Detector = loaded.detector
    grid = det.config.grid
    S = det.config.spatial_channels
    ranking = loaded.manifest.get("channel_ranking")
    samples = list(
        scene_set(
            "test",
            DataSpec(args.data, args.scenes, args.frames),
            grid,
            MIN_POINTS,
            GroundTruth.COOPERATIVE,
            progress=log.counter("simulate test scenes"),
        )
    )
    stats: dict[tuple[str, str], dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    frames: dict[str, list[EvalFrame]] = defaultdict(list)
    coop = CooperativeDetector(det, FusionSettings(tol=TOL), model_id=loaded.model_id)
    for n, sample in enumerate(samples):
        _run_sample(coop, loaded.model_id, sample, ranking, S, stats, frames)
        log("detect, encode and decode", n + 1, len(samples))
    rows = []
    for v in VARIANTS:
        for lidar in ("vlp16", "hdl64"):
            st = stats[(v.name, lidar)]
            feature_mb = sum(st["memory"]) / 1e6
            ap = overall_ap([f for f in frames[v.name] if f.lidar == lidar])
            wire = statistics.median(st["wire"]) if st["wire"] else math.nan
            rows.append(
                Row(
                    variant=v.name,
                    lidar=lidar,
                    memory_bytes=statistics.median(st["memory"]) if st["memory"] else math.nan,
                    wire_bytes=wire,
                    encode_mb_s=feature_mb / max(sum(st["encode_s"]), 1e-9),
                    decode_mb_s=feature_mb / max(sum(st["decode_s"]), 1e-9),
                    tx_ms={k: 8 * wire / (g * 1e6) * 1e3 for k, g in GOODPUT_MBIT.items()},
                    ap_near=ap.get(f"{lidar}/near", math.nan),
                    ap_far=ap.get(f"{lidar}/far", math.nan),
                    ap_all=ap.get(f"{lidar}/all", math.nan),
                )
            )
    single = {
        li: overall_ap([f for f in frames["single vehicle"] if f.lidar == li])
        for li in ("vlp16", "hdl64")
    }
    hdl = [s.receiver.points for s in samples if s.lidar == "hdl64"]
    sizes = {"simulated hdl64": _frame_sizes(det, loaded.model_id, hdl, S, ranking)}
    if Path(args.real).is_dir():
        real = labelled_samples(args.real, grid, MIN_POINTS)
        clouds = [s.receiver.points for s in real]
        sizes[f"real KITTI ({len(clouds)} frames)"] = _frame_sizes(
            det, loaded.model_id, clouds, S, ranking
        )
        log("real frames", len(clouds), len(clouds))
    else:
        sizes["real KITTI"] = {}
    _write(args.out, rows, single, sizes, loaded.sha256, len(samples))


def _frame_sizes(
    det: Detector,
    model_id: str,
    clouds: list[npt.NDArray[np.float32]],
    S: int,
    ranking: list[int] | None,
) -> dict[str, dict[str, float]]:
    """Per variant, over ``clouds`` (one vehicle frame each): median wire bytes and, for the
    foreground variants, the median share of the unreduced payload's elements kept."""
    out: dict[str, dict[str, float]] = {}
    for v in VARIANTS:
        channels = _channels(v, S, ranking)
        wire, kept = [], []
        for points in clouds:
            payload = extract(
                det, points, v.kind, channels=channels, foreground=v.foreground
            ).payload
            frame = WireFrame("v", 0, 0.0, (0.0,) * 6, model_id, payload)
            wire.append(len(encode(frame, compression="zstd", dtype=v.dtype)))
            if v.foreground:
                whole = extract(det, points, v.kind, channels=channels).payload
                kept.append(payload.elements / max(whole.elements, 1))
        out[v.name] = {"wire_bytes": statistics.median(wire) if wire else math.nan}
        if kept:
            out[v.name]["kept"] = statistics.median(kept)
    return out


def _run_sample(
    coop: CooperativeDetector,
    model_id: str,
    sample: Sample,
    ranking: list[int] | None,
    S: int,
    stats: dict[tuple[str, str], dict[str, list[float]]],
    frames: dict[str, list[EvalFrame]],
) -> None:
    det = coop.detector
    receiver = sample.receiver
    truth = {"gt": (sample.gt_boxes, sample.ignore_boxes)}

    def record(name: str, dets: Detections) -> None:
        frames[name].append(
            EvalFrame(
                sample.scenario,
                sample.lidar,
                dets.boxes.double().numpy(),
                dets.scores.double().numpy(),
                truth,
            )
        )

    record("single vehicle", coop.detect(receiver, [], "none"))
    own: dict[str, WireFrame] = {}  # the receiver's whole upload per kind (exact, f32)
    # Variants that differ only in dtype share one extraction per neighbour.
    extractions: dict[tuple[str, str, tuple[int, ...] | None, bool], Extraction] = {}
    for v in VARIANTS:
        channels = _channels(v, S, ranking)
        received = []
        for frame in sample.neighbours:
            key = (frame.vehicle_id, v.kind, channels, v.foreground)
            if key not in extractions:
                extractions[key] = extract(
                    det, frame.points, v.kind, channels=channels, foreground=v.foreground
                )
            extraction = extractions[key]
            wire_frame = WireFrame(
                frame.vehicle_id, 0, frame.t, tuple(frame.pose), model_id, extraction.payload
            )
            body = encode(wire_frame, compression="zstd", dtype=v.dtype)
            received.append(decode(body, "zstd"))
            st = stats[(v.name, sample.lidar)]
            st["wire"].append(len(body))
            st["memory"].append(_memory_bytes(extraction.payload))
            # Warm medians per frame (the calls above were the warm-up): one cold call on a
            # shared 2-core box is mostly noise.
            enc = partial(encode, wire_frame, compression="zstd", dtype=v.dtype)
            dec = partial(decode, body, "zstd")
            st["encode_s"].append(median_ms(enc, CODEC_REPEATS, warmup=0) / 1e3)
            st["decode_s"].append(median_ms(dec, CODEC_REPEATS, warmup=0) / 1e3)
        if v.kind not in own:
            own[v.kind] = coop.upload(receiver, v.kind, whole=True)
        result = fuse_and_detect(det, own[v.kind], received, coop.settings, model=model_id)
        record(v.name, result.detections)


def _write(
    out: Path,
    rows: list[Row],
    single: dict[str, dict[str, float]],
    sizes: dict[str, dict[str, dict[str, float]]],
    sha: str,
    n: int,
) -> None:
    info = machine_info()
    lines = [
        "# Payload per neighbour frame: bytes, codec speed, link time and AP",
        "",
        f"{n} test receiver samples; zstd level 1; weights sha256 `{sha[:16]}`. Memory = "
        "float32 features + int64 coordinates (the paper's uncompressed sizes); wire = "
        "the encoded body. Link time at DSRC goodput 4.9 Mbit/s (6 Mbit/s channel) and "
        f"22 Mbit/s (27 Mbit/s). Machine: {info['cpu']}, {info['cores']} cores.",
        "",
        "| variant | sensor | memory kB | wire kB | enc MB/s | dec MB/s | ms @6 | ms @27 "
        "| AP near | AP far | AP all |",
        "|---|---|" + "---:|" * 9,
    ]
    for r in rows:
        tx = list(r.tx_ms.values())
        lines.append(
            f"| {r.variant} | {r.lidar} | {r.memory_bytes / 1e3:.1f} | {r.wire_bytes / 1e3:.1f} | "
            f"{r.encode_mb_s:.0f} | {r.decode_mb_s:.0f} | {tx[0]:.0f} | {tx[1]:.0f} | "
            f"{percent(r.ap_near)} | {percent(r.ap_far)} | {percent(r.ap_all)} |"
        )
    lines += [
        "",
        "Single vehicle (no payload): "
        + ", ".join(
            f"{li} AP near {percent(a.get(li + '/near', math.nan))} "
            f"far {percent(a.get(li + '/far', math.nan))}"
            for li, a in single.items()
        ),
        "",
        "## One vehicle frame on real LiDAR",
        "",
        "Median wire kB per frame (and, for a foreground variant, the share of the frame's "
        "voxels or cells it keeps): our simulated HDL-64E test frames against the real KITTI "
        "HDL-64E frames.",
        "",
        "| variant | " + " | ".join(sizes) + " |",
        "|---|" + "---:|" * len(sizes),
    ]
    for v in VARIANTS:
        cells = []
        for per_variant in sizes.values():
            size = per_variant.get(v.name)
            if size is None:
                cells.append("absent here")
                continue
            kept = f" ({100 * size['kept']:.0f} % kept)" if "kept" in size else ""
            cells.append(f"{size['wire_bytes'] / 1e3:.1f}{kept}")
        lines.append(f"| {v.name} | " + " | ".join(cells) + " |")
    write_results(
        out,
        {
            "machine": info,
            "weights_sha256": sha,
            "samples": n,
            "single_vehicle_ap": single,
            "frame_sizes": sizes,
            "rows": [asdict(r) for r in rows],
        },
        lines,
    )

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for lidar, marker in (("vlp16", "o"), ("hdl64", "s")):
        sub = [r for r in rows if r.lidar == lidar]
        ax.scatter(
            [r.wire_bytes / 1e3 for r in sub],
            [100 * r.ap_all for r in sub],
            marker=marker,
            label=lidar,
        )
        for r in sub:
            ax.annotate(
                r.variant,
                (r.wire_bytes / 1e3, 100 * r.ap_all),
                fontsize=6,
                xytext=(3, 3),
                textcoords="offset points",
            )
    ax.axvline(43, color="grey", ls="--", lw=0.8, label="43 kB = 71 ms @ 4.9 Mbit/s")
    ax.set_xscale("log")
    ax.set_xlabel("wire bytes per neighbour frame (kB, log)")
    ax.set_ylabel("AP@0.7, cooperative truth (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.savefig(out.with_suffix(".png"), bbox_inches="tight")


if __name__ == "__main__":
    run_benchmark(main)
