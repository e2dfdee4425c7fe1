"""A few steps of real training and a real evaluation on simulated scenes (tiny preset)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from fcooper.errors import ConfigError
from fcooper.lab.report import run_evaluation
from fcooper.lab.train import (
    OLD_VAL_AP_KEY,
    VAL_AP_KEY,
    TrainConfig,
    manifest_val_ap,
    train,
)
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector


def test_manifest_metric_reads_new_and_old_manifests() -> None:
    assert manifest_val_ap({"metrics": {VAL_AP_KEY: 0.25}}) == 0.25
    assert manifest_val_ap({"metrics": {OLD_VAL_AP_KEY: 0.5}}) == 0.5
    assert manifest_val_ap({"metrics": {}}) is None and manifest_val_ap({}) is None
    shipped = json.loads(SHIPPED_WEIGHTS.with_suffix(".json").read_text())
    ap = manifest_val_ap(shipped)
    assert ap is not None and 0.0 <= ap <= 1.0


@pytest.mark.slow
def test_train_resume_and_evaluate(tmp_path: Path) -> None:
    config = TrainConfig(
        out=tmp_path / "run",
        preset="tiny",
        scenes=1,
        frames=1,
        vehicles=2,
        steps=4,
        batch_size=2,
        val_every=2,
        checkpoint_every=2,
        scenarios=("parking-lot",),
        lidars=("vlp16",),
        command="pytest",
    )
    seen: list[int] = []
    result = train(config, progress=lambda step, total, row: seen.append(step))
    assert seen == [1, 2, 3, 4]
    rows = [json.loads(line) for line in (config.out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "val_ap" in r] == [2, 4]
    assert all(r["refine"] >= 0 for r in rows)  # tiny has a box refiner; its term is logged
    assert result.manifest["command"] == "pytest" and result.manifest["preset"] == "tiny"
    assert load_detector(result.weights).sha256 == result.manifest["sha256"]
    # The metric is that of the weights written: the validation at the last step.
    assert result.manifest["metrics"] == {VAL_AP_KEY: rows[-1]["val_ap"]}
    assert manifest_val_ap(result.manifest) == rows[-1]["val_ap"]
    # The same seeds give the same weights.
    again = train(replace(config, out=tmp_path / "again", data_root=config.out / "data"))
    assert again.manifest["sha256"] == result.manifest["sha256"]

    # An interrupted run (Ctrl-C after step 3) resumes from its last checkpoint (step 2).
    longer = replace(config, out=tmp_path / "run2", steps=6)

    def interrupt(step: int, total: int, row: dict[str, float]) -> None:
        if step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(longer, progress=interrupt)
    seen.clear()
    train(longer, progress=lambda step, total, row: seen.append(step), resume=True)
    assert seen == [3, 4, 5, 6]
    finished = load_detector(longer.out / "tiny.pt").sha256
    # Resuming a finished run takes no step and writes the same weights, with their metric.
    seen.clear()
    done = train(longer, progress=lambda step, total, row: seen.append(step), resume=True)
    assert seen == [] and done.manifest["sha256"] == finished
    assert manifest_val_ap(done.manifest) is not None
    with pytest.raises(ConfigError, match="same preset and steps"):
        train(replace(longer, steps=8), resume=True)

    # Fused training from those weights: every mode runs forward and backward.
    fused = replace(
        config,
        out=tmp_path / "fused",
        steps=8,
        fusion_modes=("none", "vff", "sff", "raw"),
        init_weights=result.weights,
        val_every=8,
        pose_noise_m=0.2,
        pose_noise_deg=1.0,
        hard_negatives=16,
        data_root=config.out / "data",  # reuses the scenes simulated above
    )
    fused_result = train(fused)
    start = fused_result.manifest["init_weights"]
    assert start["sha256"] == result.manifest["sha256"] and start["command"] == "pytest"
    assert start["fresh_tensors"] == []
    assert not (fused.out / "data").exists()
    assert fused_result.manifest["train"]["pose_noise_m"] == 0.2
    assert fused_result.manifest["train"]["hard_negatives"] == 16
    rows = [json.loads(line) for line in (fused.out / "log.jsonl").read_text().splitlines()]
    assert all(r["hard"] > 0 for r in rows if "hard" in r) and any("hard" in r for r in rows)
    with pytest.raises(ConfigError, match="hard_negatives"):
        replace(config, hard_negatives=-1)
    with pytest.raises(ConfigError, match="pose noise"):
        replace(config, pose_noise_deg=-1.0)
    with pytest.raises(ConfigError, match="fusion modes"):
        replace(config, fusion_modes=("late",))

    report = run_evaluation(
        weights=result.weights,
        split="val",
        fusions=("none", "vff", "sff", "raw", "late"),
        scenes=1,
        frames=1,
        data_root=tmp_path / "data",
    )
    assert set(report.rows) == {"none", "vff", "sff", "raw", "late"}
    rows_none = report.rows["none"]
    assert {r.truth for r in rows_none} == {"own", "cooperative"}
    assert {r.range for r in rows_none} == {"all", "near", "far"}
    assert all(math.isnan(r.ap) or 0.0 <= r.ap <= 1.0 for r in rows_none)
    md, js = report.write(tmp_path / "out" / "baseline")
    assert (
        "fusion = none" in md.read_text() and json.loads(js.read_text())["meta"]["split"] == "val"
    )
