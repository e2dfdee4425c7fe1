"""Evaluation and training on recorded datasets: a tiny KITTI-layout dataset written here
(velodyne/ + label_2/ + calib/, as KITTI ships it) and, where present, the real KITTI frames."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcooper.cli import app
from fcooper.errors import ConfigError
from fcooper.frames import CameraView, Frame
from fcooper.lab.datasets import split_captures
from fcooper.lab.evaluate import EvalFrame, excluded_detections, operating_points
from fcooper.lab.metrics import match_frame
from fcooper.lab.report import run_frames_evaluation
from fcooper.lab.samples import Sample
from fcooper.lab.train import TrainConfig, train
from fcooper.model.weights import SHIPPED_WEIGHTS

# LiDAR (x forward, y left, z up) -> camera (x right, y down, z forward); a 1242 x 375 image.
TR = "0 -1 0 0 0 0 -1 0 1 0 0 0"
P2 = "720 0 621 0 0 720 187 0 0 0 1 0"
CAR = (8.0, 2.0, -0.9, 4.2, 1.8, 1.5, 0.2)  # inside the tiny preset's +-16 m


def _kitti_line(box: tuple[float, ...]) -> str:
    """``label_2`` line of a LiDAR box, for the identity R0_rect and the axes of ``TR``."""
    x, y, z, length, w, h, yaw = box
    ry = -yaw - np.pi / 2  # heading (cos yaw, sin yaw, 0) in the camera is (-sin, 0, cos)
    return (
        f"Car 0.00 0 0.00 500.00 150.00 700.00 250.00 {h:.2f} {w:.2f} {length:.2f} "
        f"{-y:.2f} {-z + h / 2:.2f} {x:.2f} {ry:.2f}"
    )


def write_kitti_dataset(root: Path, n: int = 3) -> Path:
    rng = np.random.default_rng(0)
    for i in range(n):
        name = f"{i:06d}"
        car = np.array(CAR) + np.array([i, 0, 0, 0, 0, 0, 0])
        local = rng.uniform(-0.5, 0.5, (300, 3)) * car[3:6]
        c, s = np.cos(car[6]), np.sin(car[6])
        xy = local[:, :2] @ np.array([[c, s], [-s, c]]) + car[:2]
        body = np.hstack([xy, local[:, 2:3] + car[2], np.full((300, 1), 0.3)])
        ground = np.hstack(
            [
                rng.uniform(-30, 30, (2000, 2)),
                np.full((2000, 1), -1.7),
                rng.uniform(0, 1, (2000, 1)),
            ]
        )
        (root / "velodyne").mkdir(parents=True, exist_ok=True)
        np.vstack([body, ground]).astype("<f4").tofile(root / "velodyne" / f"{name}.bin")
        (root / "calib").mkdir(exist_ok=True)
        (root / "calib" / f"{name}.txt").write_text(
            f"P2: {P2}\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: {TR}\n"
        )
        (root / "label_2").mkdir(exist_ok=True)
        dont_care = "DontCare -1 -1 -10 0.00 0.00 100.00 100.00 -1 -1 -1 -1000 -1000 -1000 -10"
        (root / "label_2" / f"{name}.txt").write_text(f"{_kitti_line(tuple(car))}\n{dont_care}\n")
    return root


def test_excluded_detections_are_ignored_unless_they_match() -> None:
    car = [10.0, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0]
    dets = [car, [10.0, 8.0, -1.0, 4.0, 1.8, 1.5, 0.0], [-10.0, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0]]
    m = match_frame(dets, [0.9, 0.8, 0.7], [car], 0.7, excluded=[True, False, True])
    assert m.tp.tolist() == [True, False, False]  # a match counts even outside the region
    assert m.ignored.tolist() == [False, False, True]


def test_samples_with_a_view_exclude_what_it_does_not_see() -> None:
    # A camera looking north (world +y): camera x = east, y = down, z = north.
    T = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=float)
    P = np.array([[720.0, 0, 621, 0], [0, 720, 187, 0], [0, 0, 1, 0]])
    view = CameraView(T, P, 1242.0, 375.0)
    # The receiver stands at the origin facing north: 20 m ahead of it is world (0, 20).
    pose = np.array([0.0, 0.0, 0.0, 0.0, 0.0, np.pi / 2])
    receiver = Frame("ego", 0, 0.0, np.zeros((0, 4), np.float32), pose)
    empty = np.zeros((0, 7))
    sample = Sample(receiver, empty, empty, (), "s", "recorded", "hdl64", (), view)
    ahead, behind = [20.0, 0.0, -1.0, 4, 1.8, 1.5, 0], [-20.0, 0.0, -1.0, 4, 1.8, 1.5, 0]
    got = excluded_detections(sample, np.array([ahead, behind]))
    assert got is not None and got.tolist() == [False, True]
    assert excluded_detections(Sample(receiver, empty, empty, (), "s", "r", "l"), empty) is None


def test_false_positives_per_frame() -> None:
    car = [10.0, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0]
    off = [10.0, 8.0, -1.0, 4.0, 1.8, 1.5, 0.0]
    truths = {"gt": (np.array([car]), np.zeros((0, 7)))}
    frames = [
        EvalFrame("s", "hdl64", np.array([car, off, off]), np.array([0.9, 0.6, 0.4]), truths),
        EvalFrame("s", "hdl64", np.array([off]), np.array([0.95]), truths, np.array([True])),
    ]
    ops = operating_points(frames, "gt")
    assert ops["hdl64"].frames == 2 and ops["hdl64"].false_positives == 1  # 0.4 and outside
    assert ops["hdl64"].fp_per_frame == 0.5 and ops["hdl64"].recall == {0.7: 0.5, 0.5: 0.5}
    assert list(ops) == ["hdl64", "all"]


def test_split_keeps_the_last_captures_for_validation(tmp_path: Path) -> None:
    from fcooper.frames import open_frames

    source = open_frames(write_kitti_dataset(tmp_path / "kitti", n=5))
    assert split_captures(source, 0.2) == ([0, 1, 2, 3], [4])
    assert split_captures(source, 0.5) == ([0, 1], [2, 3, 4])
    one = open_frames(write_kitti_dataset(tmp_path / "one", n=1))
    assert split_captures(one, 0.1) == ([0], [0])


def test_train_and_evaluate_on_a_kitti_layout(tmp_path: Path) -> None:
    data = write_kitti_dataset(tmp_path / "kitti" / "training", n=4)
    config = TrainConfig(
        out=tmp_path / "run",
        preset="tiny",
        scenes=0,  # nothing simulated: the recorded dataset only
        frames_dirs=(data,),
        val_share=0.25,  # captures 0-2 train, 3 validates
        steps=4,
        batch_size=2,
        val_every=4,
        checkpoint_every=4,
        command="pytest",
    )
    result = train(config)
    assert result.manifest["train_seeds"] == ["training/hdl64"]
    assert result.manifest["val_seeds"] == ["training/hdl64"]
    assert not (config.out / "data").exists()
    report = run_frames_evaluation(weights=result.weights, directories=[data], fusions=["none"])
    assert report.meta["samples"] == 4 and "camera's view" in report.meta["evaluated_region"]
    ops = report.operating["none"]["hdl64"]
    assert ops.frames == 4 and ops.num_gt == 4
    with pytest.raises(ConfigError, match="batch_size must be at most the 3 train samples"):
        train(replace(config, out=tmp_path / "big", batch_size=4))
    assert "False positives per frame" in report.markdown


def test_evaluate_command_takes_a_frame_directory(tmp_path: Path) -> None:
    data = write_kitti_dataset(tmp_path / "training", n=1)
    out = tmp_path / "eval"
    result = CliRunner().invoke(
        app, ["evaluate", "--frames", str(data), "--out", str(out), "--threads", "1"]
    )
    assert result.exit_code == 0, result.output
    assert "frame directories" in result.output and "FP / frame" in result.output
    payload = json.loads(out.with_suffix(".json").read_text())
    assert payload["meta"]["split"] == "frames" and payload["meta"]["samples"] == 1
    assert payload["operating_points"]["none"]["hdl64"]["frames"] == 1


REALDATA = Path(
    os.environ.get("FCOOPER_REALDATA", Path(__file__).parents[3] / "../shared/realdata")
)


@pytest.mark.slow
@pytest.mark.skipif(
    not (REALDATA / "kitti/training/label_2").is_dir(),
    reason=f"real KITTI frames not found at {REALDATA}/kitti/training (set FCOOPER_REALDATA)",
)
def test_shipped_weights_on_the_real_kitti_frames() -> None:
    report = run_frames_evaluation(
        weights=SHIPPED_WEIGHTS, directories=[REALDATA / "kitti/training"], fusions=["none"]
    )
    ops = report.operating["none"]["hdl64"]
    # 22 labelled cars lie inside the lite range of the 14 frames. The shipped weights find 59 %
    # at IoU 0.5 with 1.14 false positives per frame at score >= 0.5 (issue #16's budget: 2);
    # issue #26 aims at 90 % and 1. This guards today's figures against a regression.
    assert report.meta["samples"] == 14 and ops.num_gt == 22 and ops.recall[0.5] >= 0.55
    assert ops.frames == 14 and ops.fp_per_frame <= 2.0
