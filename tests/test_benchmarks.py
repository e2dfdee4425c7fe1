"""Smoke runs of every benchmark script: the real script, tiny sizes, results in a temp dir.

The full-size runs (``bash benchmarks/reproduce.sh``) write benchmarks/results/ and take minutes
to tens of minutes; these check that each script still runs end to end on the shipped weights and
writes well-formed results. They say nothing about speed (timings are never asserted).

Each run is a process on one thread, two at a time (the suite's box has two cores), and each
test checks what its run wrote. tests/conftest.py starts them as the session begins, at the
lowest CPU priority (nice 19): they use what the rest of the suite leaves idle, and never
slow a test that keeps time; the ``runs`` fixture hands them over (or starts them, when this
module runs without the conftest's start).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ("--scenes", "1", "--frames", "1")


def _lowest_priority() -> None:
    """In a smoke run's process before exec: nice 19, below every test of the suite."""
    os.nice(19)


def _run(
    command: list[str], env: dict[str, str], cwd: Path = ROOT
) -> subprocess.CompletedProcess[str]:
    """``command`` at the lowest priority, its output captured, 15 min at most."""
    return subprocess.run(
        command,
        capture_output=True,
        text=True,
        check=False,
        cwd=cwd,
        env=env,
        timeout=900,
        preexec_fn=_lowest_priority,
    )


def _script(name: str, *args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    return _run([sys.executable, str(ROOT / "benchmarks" / f"{name}.py"), *args], env, cwd)


def _checked(name: str, out: Path, result: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    """What a benchmark run with ``--out out`` (a directory) wrote there, checked."""
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.startswith("# ")  # stdout: the markdown only; progress is on stderr
    md = (out / f"{name}.md").read_text()
    assert md.startswith("# ") and "|---" in md
    payload: dict[str, Any] = json.loads((out / f"{name}.json").read_text())
    assert payload["machine"]["cpu"]
    return payload


def _recipe(out: Path) -> tuple[subprocess.CompletedProcess[str], ...]:
    """``RECIPE_SMOKE=1 bash benchmarks/train_lite.sh`` into ``out``, twice (the rerun must
    redo nothing), copying the result to ``out/ship/model.pt``."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT), "RECIPE_SMOKE": "1",
           "OUT": str(out), "PYTHON": sys.executable,
           "WEIGHTS_OUT": str(out / "ship" / "model.pt")}  # fmt: skip
    command = ["bash", str(ROOT / "benchmarks" / "train_lite.sh")]
    return tuple(_run(command, env) for _ in range(2))


#: The runs each test checks (the ``runs`` fixture starts only those of the selected tests).
RUNS_OF = {
    "test_table1": ("table1",),
    "test_robustness": ("robustness",),
    "test_channels": ("channels",),
    "test_payload": ("payload",),
    "test_timing_benchmarks": ("edge_speed", "detector_speed", "sim_speed"),
    "test_link": ("link",),
    "test_domain": ("domain",),
    "test_recall": ("recall",),
    "test_realism": ("realism",),
    "test_area": ("area",),
    "test_corridor": ("corridor",),
    "test_train_recipe_smoke": ("recipe",),
}


class Runs:
    """The smoke runs of ``wanted``, started together on two workers; :meth:`get` waits for
    one. Benchmarks on the TINY test scenes share them: table1, if wanted, simulates them
    before the others that read them start."""

    def __init__(self, root: Path, wanted: set[str]) -> None:
        data = root / "data"
        tiny = (*TINY, "--data", str(data))
        absent = str(root / "no-real-frames")
        self.root = root
        self._pool = ThreadPoolExecutor(max_workers=2)
        self._futures: dict[str, Future[Any]] = {}
        jobs: dict[str, tuple[str, ...]] = {
            "table1": tiny,
            # scenes of its own (its drift-free ones are table1's: two runs, one cache)
            "robustness": (*TINY, "--data", str(root / "own"), "--modes", "vff", "--quick"),
            "recipe": (),
            "channels": tiny,
            "payload": (*tiny, "--real", absent),
            "domain": (*tiny, "--real", absent),
            "recall": (*tiny, "--real", absent, "--mounts", "", "--tilts", "4:0.4"),
            "realism": (*tiny, "--real", absent),
            "edge_speed": ("--repeats", "2"),
            "detector_speed": ("--presets", "lite", "--repeats", "2"),
            "sim_speed": ("--frames", "2", "--vehicles", "2"),
            "link": ("--quick",),
            "area": (*tiny, "--modes", "vff"),
            "corridor": ("--vehicles", "4,10", "--precisions", "fp32,bf16", "--repeats", "1"),
        }
        for name, args in jobs.items():  # in this order: table1 holds a worker from the start
            if name not in wanted:
                continue
            scenes = self._futures.get("table1") if args[: len(tiny)] == tiny else None
            if name == "recipe":
                self._futures[name] = self._pool.submit(_recipe, root / "recipe")
            else:
                self._futures[name] = self._pool.submit(self._run, name, args, scenes)

    def _run(
        self, name: str, args: tuple[str, ...], scenes: Future[Any] | None
    ) -> tuple[Path, subprocess.CompletedProcess[str]]:
        if scenes is not None:
            scenes.result()  # table1 (running since the start) has simulated the shared scenes
        out = self.root / name  # --out is a directory, made when missing
        return out, _script(name, "--out", str(out), *args)

    def get(self, name: str) -> Any:
        return self._futures[name].result()

    def bench(self, name: str) -> tuple[Path, dict[str, Any]]:
        """A benchmark's results directory and its checked JSON."""
        out, result = self.get(name)
        return out, _checked(name, out, result)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


#: Where tests/conftest.py keeps the runs it started as the session began.
RUNS = pytest.StashKey[Runs]()


def wanted_runs(items: list[pytest.Item]) -> set[str]:
    """The smoke runs the selected tests of this module check."""
    here = Path(__file__).resolve()
    return {
        run
        for item in items
        if Path(str(item.path)).resolve() == here
        for run in RUNS_OF.get(getattr(item, "originalname", item.name), ())
    }


@pytest.fixture(scope="module")
def runs(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Runs]:
    early = request.config.stash.get(RUNS, None)
    if early is not None:  # started with the session (tests/conftest.py), closed at its end
        yield early
        return
    started = Runs(tmp_path_factory.mktemp("runs"), wanted_runs(request.session.items))
    yield started
    started.close()


def test_bad_input_gets_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "nope.pt"
    result = _script("channels", "--weights", str(missing), "--out", str(tmp_path / "c"))
    assert result.returncode == 1
    assert result.stderr.strip() == f"channels.py: error: {missing}: no such weights file"
    assert not (tmp_path / "c").exists()


def test_options_from_any_directory(tmp_path: Path) -> None:
    """--help from elsewhere: results default to benchmarks/results beside the script, weights
    to the package's, scenes to the cache (none of them relative to the current directory)."""
    from fcooper.lab.datasets import default_data_root
    from fcooper.model.weights import SHIPPED_WEIGHTS

    result = _script("table1", "--help", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    text = " ".join(result.stdout.split())  # argparse wraps long defaults
    assert "--out DIR directory for the results: table1.md, table1.json" in text
    # argparse also breaks a long path after a hyphen ("/tmp/ci-" "check/..."): compare the
    # paths with every space taken out.
    packed = "".join(result.stdout.split())
    assert f"(default:{ROOT / 'benchmarks' / 'results'})" in packed
    assert f"default:{SHIPPED_WEIGHTS}" in packed and f"default:{default_data_root()}" in packed
    assert "runs/data" not in text


def test_benchmark_options_out_is_a_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fcooper.lab.machine import benchmark_options

    default = tmp_path / "results" / "table1"
    monkeypatch.setattr(sys, "argv", ["table1.py", "--scenes", "2"])
    args = benchmark_options(None, default, scenes=4)
    assert args.out == default and args.scenes == 2
    monkeypatch.setattr(sys, "argv", ["table1.py", "--out", str(tmp_path / "t1")])
    assert benchmark_options(None, default, scenes=4).out == tmp_path / "t1" / "table1"
    for argv, quick in ((["robustness.py"], False), (["robustness.py", "--quick"], True)):
        monkeypatch.setattr(sys, "argv", argv)  # a bool knob is a switch, off unless given
        assert benchmark_options(None, default, quick=False).quick is quick


def test_step_log_lines(capsys: pytest.CaptureFixture[str]) -> None:
    from fcooper.lab.machine import StepLog

    log = StepLog("bench", interval_s=3600.0)
    log("load weights")
    count = log.counter("detect vff")
    for k in range(1, 5):
        count(k, 4)
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert captured.out == "" and len(lines) == 3  # first and last of the count only
    assert lines[0].startswith("bench") and lines[0].endswith("load weights")
    assert lines[1].endswith("detect vff 1/4") and lines[2].endswith("detect vff 4/4")


def _is_ap(value: float) -> bool:
    return math.isnan(value) or 0.0 <= value <= 1.0


@pytest.mark.slow
def test_table1(runs: Runs) -> None:
    results, out = runs.bench("table1")
    modes = {key.split("/")[0] for key in out["ap"]}
    assert modes == {"none", "vff", "sff", "raw", "late"}
    assert all(_is_ap(ap) for ap in out["ap"].values())
    assert (results / "table1_cdf.png").stat().st_size > 0
    assert "--scenes 1" in out["meta"]["command"]


@pytest.mark.slow
def test_robustness(runs: Runs) -> None:
    results, out = runs.bench("robustness")
    for setting in ("drift 0.1 m 0.5 deg", "sender offset 0.1 m 0 deg", "skew 200 ms"):
        assert setting in out["ap"]
    assert out["ap"].keys() == out["ap50"].keys()
    for setting, by_mode in out["ap50"].items():
        for mode, ap50 in by_mode.items():  # a looser IoU never lowers AP
            ap70 = out["ap"][setting][mode]
            assert all(_is_ap(v) for v in ap50.values())
            assert all(ap50[k] >= ap70[k] for k in ap70 if not math.isnan(ap70[k])), setting
    assert (results / "robustness.png").stat().st_size > 0


@pytest.mark.slow
def test_channels(runs: Runs) -> None:
    _, out = runs.bench("channels")
    assert "single vehicle" in out["ap"] and any(k.startswith("top-") for k in out["ap"])


@pytest.mark.slow
def test_payload(runs: Runs) -> None:
    results, out = runs.bench("payload")
    assert (results / "payload.png").stat().st_size > 0
    sizes = out["frame_sizes"]["simulated hdl64"]
    assert 0 < sizes["VFF u8 + foreground"]["kept"] <= 1
    assert 0 < sizes["VFF u8 + foreground"]["wire_bytes"] <= sizes["VFF u8"]["wire_bytes"]
    assert "absent here" in (results / "payload.md").read_text()
    rows = {(r["variant"], r["lidar"]): r for r in out["rows"]}
    raw, vff = rows[("raw points", "vlp16")], rows[("VFF f32", "vlp16")]
    assert 0 < vff["wire_bytes"] < raw["wire_bytes"]  # features are smaller than the points
    assert all(_is_ap(r["ap_all"]) and r["encode_mb_s"] > 0 for r in out["rows"])


@pytest.mark.slow
def test_timing_benchmarks(runs: Runs) -> None:
    _, edge = runs.bench("edge_speed")
    assert all(row["total_ms"] > 0 for row in edge["rows"])  # decode + fuse_and_detect
    _, det = runs.bench("detector_speed")
    assert {row["preset"] for row in det["rows"]} == {"lite"}
    _, sim = runs.bench("sim_speed")
    assert len(sim["rows"]) == 6


@pytest.mark.slow
def test_link(runs: Runs) -> None:
    _, out = runs.bench("link")
    assert {r["path"] for r in out["rows"]} >= {"proxy"}
    assert all(r["measured_s"] > 0 and r["model_s"] > 0 for r in out["rows"])
    assert out["capacity"]["VFF u8"]["dsrc-6"] >= 1


@pytest.mark.slow
def test_domain(runs: Runs) -> None:
    results, out = runs.bench("domain")
    rows = {(r["variant"], r["lidar"]): r for r in out["rows"] if r["data"] == "simulated"}
    assert {v for v, _ in rows} == {"as simulated", "constant 0.5", "constant 0.29", "random",
                                    "x 0.2", "x 5"}  # fmt: skip
    for r in rows.values():
        assert r["fp_per_frame"] >= 0 and 0 <= r["recall_07"] <= r["recall_05"] <= 1
    md = (results / "domain.md").read_text()
    assert "no frames at" in md and "## Targets" in md  # says the real rows are missing


@pytest.mark.slow
def test_recall(runs: Runs) -> None:
    results, out = runs.bench("recall")
    rows = {r["set"]: r for r in out["rows"]}
    tilted = "corridor pitched 4 deg, raised 0.4 m"
    assert set(rows) == {  # no real frames here
        "test split", "residential", "corridor 1.73 m", tilted, f"{tilted}, levelled"
    }  # fmt: skip
    assert rows[tilted]["cars"] > 0 and rows[f"{tilted}, levelled"]["cars"] > 0
    for r in rows.values():
        assert r["frames"] > 0 and r["fp_per_frame"] >= 0 and r["self_per_frame"] >= 0
        assert 0 <= r["recall_07"] <= r["recall_05"] <= 1
        every = next(b for b in r["breakdown"] if b["grouping"] == "all")
        assert every["cars"] == r["cars"] and every["recall_05"] == pytest.approx(r["recall_05"])
    md = (results / "recall.md").read_text()
    assert "no frames at" in md and "### corridor 1.73 m" in md


@pytest.mark.slow
def test_realism(runs: Runs) -> None:
    results, out = runs.bench("realism")
    rows = [r for r in out["rows"] if r["data"] == "simulated"]
    assert len(rows) == 7 and all(r["frames"] > 0 for r in rows)  # 6 pairs + all HDL-64E
    for r in rows:
        assert r["points"] > 0 and 0 < r["band_share"] < 1 and r["clutter_cells"] >= 0
    assert "no frames at" in (results / "realism.md").read_text()


@pytest.mark.slow
def test_area(runs: Runs) -> None:
    results, out = runs.bench("area")
    names = {"per receiver", "area", "area 40 deg"}
    assert {r["mode"] for r in out["accuracy"]} == {"vff"}
    assert all(names <= set(r) for r in out["accuracy"])
    assert {r["kind"] for r in out["compute"]} == {"voxel", "spatial"}
    assert all(r["area_ms"] > 0 and r["per_receiver_ms"] > 0 for r in out["compute"])
    assert "## Accuracy" in (results / "area.md").read_text()


@pytest.mark.slow
def test_corridor(runs: Runs) -> None:
    results, out = runs.bench("corridor")
    cases = [(r["precision"], r["vehicles"]) for r in out["rows"]]
    assert cases == [("fp32", 4), ("fp32", 10), ("bf16", 4), ("bf16", 10)]
    for four, ten in (out["rows"][:2], out["rows"][2:]):
        # four cars 100 m apart are each alone; ten share crops, with the same boxes in bf16
        assert four["crops"] == 0 and "per_receiver" in four["area_stages_ms"]
        assert ten["crops"] >= 1 and ten["boxes"] == out["rows"][1]["boxes"]
    assert all(r["fleet_m"] > 250 and r["area_ms"] > 0 for r in out["rows"])
    text = (results / "corridor.md").read_text()
    assert "fp32: compute per slot at N = 10 is" in text and "bf16: compute" in text


@pytest.mark.slow
def test_train_recipe_smoke(runs: Runs) -> None:
    """The whole from-scratch recipe runs end to end, its manifest says how it was made,
    WEIGHTS_OUT gets a copy, and a rerun redoes nothing."""
    from fcooper.model.weights import file_sha256

    first, again = runs.get("recipe")
    assert first.returncode == 0, first.stderr[-3000:]
    out = runs.root / "recipe"
    manifest = json.loads((out / "lite.json").read_text())
    assert manifest["recipe"] == "RECIPE_SMOKE=1 bash benchmarks/train_lite.sh"
    assert manifest["commit"] != "unknown"  # the code that trained (git describe)
    assert len(manifest["channel_ranking"]) == 64
    assert len(manifest["feature_bounds"]["voxel"]) == 32 and manifest["feature_bounds"]["samples"]
    assert "--fusion" in manifest["command"] and manifest["train"]["hard_negatives"] == 128
    assert "residential" in manifest["train"]["scenarios"] and not manifest["train"]["height_aug"]
    stage2 = manifest["init_weights"]  # each stage's record nests inside the next one's
    assert "lite2" in stage2["file"] and "--fusion" in stage2["command"]
    assert "residential" not in stage2["command"]
    stage1 = stage2["init_weights"]
    assert "lite1" in stage1["file"] and "--init-weights" not in stage1["command"]  # scratch
    shipped = out / "ship" / "model.pt"
    copy = json.loads(shipped.with_suffix(".json").read_text())
    assert copy == {**manifest, "file": "model.pt"}
    assert copy["sha256"] == file_sha256(shipped)
    assert again.returncode == 0 and again.stdout.count("done already") == 4  # nothing redone


def test_domain_sorts_false_positives_by_what_lies_under_them() -> None:
    """domain.py's anatomy of the real-frame false positives: an empty footprint, one whose
    points stay near its floor (ground, kerb) and one with a tall surface in it; a detection
    matching a car is no false positive."""
    import importlib.util

    from fcooper.frames import Frame
    from fcooper.lab.evaluate import EvalFrame
    from fcooper.lab.samples import Sample

    spec = importlib.util.spec_from_file_location("domain", ROOT / "benchmarks" / "domain.py")
    assert spec is not None and spec.loader is not None
    domain = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(domain)

    def car(x: float) -> list[float]:
        return [x, 0.0, -0.95, 4.0, 1.8, 1.5, 0.0]  # floor at -1.7 m

    rng = np.random.default_rng(0)
    patch = rng.uniform(-1.5, 1.5, (200, 2))
    low = np.column_stack([patch[:, 0] + 10, patch[:, 1], np.full(200, -1.5), np.zeros(200)])
    tall = np.column_stack([patch[:, 0] + 30, patch[:, 1], rng.uniform(-1.7, 0.5, 200),
                            np.zeros(200)])  # fmt: skip
    found = np.column_stack([patch[:, 0] + 40, patch[:, 1], np.full(200, -1.0), np.zeros(200)])
    points = np.concatenate([low, tall, found]).astype(np.float32)
    boxes = np.array([car(10), car(20), car(30), car(40), car(50)])
    frame = Frame("car0", 0, 0.0, points, np.zeros(6))
    gt = np.array([car(40)])
    sample = Sample(frame, gt, np.zeros((0, 7)), (), "s", "recorded", "hdl64")
    scores = np.array([0.9, 0.8, 0.7, 0.95, 0.3])  # the last is under MIN_SCORE
    evaluated = EvalFrame("recorded", "hdl64", boxes, scores, {"gt": (gt, np.zeros((0, 7)))})
    anatomy = domain._anatomy([sample], [evaluated])
    assert {k: v["fp"] for k, v in anatomy.items()} == {"nearly empty": 1, "low": 1, "tall": 1}
    assert anatomy["low"]["range_m"] == pytest.approx(10) and anatomy["tall"]["score"] == 0.7
