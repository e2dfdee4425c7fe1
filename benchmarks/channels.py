"""The paper's channel study: SFF AP@0.7 versus which spatial channels the senders transmit.

Selections: all channels; a key range and a minimal range in the paper's proportions (its
55-99 and 95-99 of 128 channels, scaled to the preset's S); and the top-k of the ranking that
``fcooper rank-channels`` stored in the weights' manifest. Test split, cooperative truth.
Writes benchmarks/results/channels.{md,json} (``--out DIR``: into DIR instead), with one progress
line per step on stderr. Run: ``python benchmarks/channels.py``.
"""

from __future__ import annotations

import math
from pathlib import Path

from fcooper.cooperative import CooperativeDetector
from fcooper.lab.datasets import DataSpec, default_data_root, scene_set
from fcooper.lab.evaluate import eval_frames, overall_ap
from fcooper.lab.machine import (
    StepLog,
    benchmark_options,
    machine_info,
    run_benchmark,
    write_results,
)
from fcooper.lab.report import percent
from fcooper.lab.samples import GroundTruth
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.reducers import channel_range, top_k

# --- configuration -------------------------------------------------------------------------
WEIGHTS = SHIPPED_WEIGHTS  # the package's weights, wherever it is installed
SCENES = 4  # per scenario and sensor, test split (the scenes of Table 1)
FRAMES = 2  # the first captures only, to keep the sweep short
MIN_POINTS = 5
TOP_K = (2, 4, 8, 16, 32)
DATA = default_data_root()  # $FCOOPER_DATA, else ~/.cache/fcooper/data
OUT = Path(__file__).parent / "results" / "channels"
# -------------------------------------------------------------------------------------------


def main() -> None:
    args = benchmark_options(__doc__, OUT, weights=WEIGHTS, scenes=SCENES, frames=FRAMES, data=DATA)
    log = StepLog("channels")
    loaded = load_detector(args.weights)
    det = loaded.detector
    S = det.config.spatial_channels
    ranking = loaded.manifest.get("channel_ranking")
    selections: dict[str, tuple[int, ...] | None] = {
        f"all 0-{S - 1}": None,
        # The paper's 55-99 and 95-99 out of 0-127, scaled to S channels.
        f"key range {55 * S // 128}-{99 * S // 128}": channel_range(55 * S // 128, 99 * S // 128),
        f"minimal range {95 * S // 128}-{99 * S // 128}": channel_range(
            95 * S // 128, 99 * S // 128
        ),
    }
    if ranking:
        selections.update({f"top-{k} (ranked)": top_k(ranking, k) for k in TOP_K if k < S})
    samples = list(
        scene_set(
            "test",
            DataSpec(args.data, args.scenes, args.frames),
            det.config.grid,
            MIN_POINTS,
            GroundTruth.COOPERATIVE,
            progress=log.counter("simulate test scenes"),
        )
    )
    single = eval_frames(det, samples, "none", progress=log.counter("single vehicle"))
    results = {"single vehicle": overall_ap(single)}
    for k, (name, channels) in enumerate(selections.items()):
        coop = CooperativeDetector(det, channels=channels, model_id=loaded.model_id)
        stage = f"sff {name} ({k + 1}/{len(selections)})"
        results[name] = overall_ap(eval_frames(coop, samples, "sff", progress=log.counter(stage)))
    info = machine_info()
    cols = [f"{li} {r}" for li in ("vlp16", "hdl64") for r in ("near", "far", "all")]
    lines = [
        "# SFF channel selection: AP@0.7 versus channels sent",
        "",
        f"Rotated BEV IoU, cooperative truth, {len(samples)} test receiver samples, weights "
        f"sha256 `{loaded.sha256[:16]}`, S = {S} spatial channels. Channels not sent keep "
        "the receiver's own values.",
        "",
        "| channels sent | " + " | ".join(cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for name, ap in results.items():
        cells = [percent(ap.get(c.replace(" ", "/"), math.nan)) for c in cols]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    write_results(
        args.out,
        {
            "machine": info,
            "weights_sha256": loaded.sha256,
            "samples": len(samples),
            "selections": {k: list(v) if v else None for k, v in selections.items()},
            "ap": results,
        },
        lines,
    )


if __name__ == "__main__":
    run_benchmark(main)
