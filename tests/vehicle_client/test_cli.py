"""``vehicle-client`` end to end against a real edge: a fleet, the failure paths, keygen."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from fcooper.signing import generate_keys
from fcooper.sim import SimConfig, simulate
from vehicle_client.cli import app, main

RunClient = Callable[..., "subprocess.CompletedProcess[str]"]


def _report(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


@pytest.mark.parametrize("link", ["ideal", "dsrc-6"])
def test_a_fleet_is_replayed_and_fused(
    fleet: Any, edge: str, tmp_path: Path, link: str, run_client: RunClient
) -> None:
    out = tmp_path / "report.json"
    args = ["--frames", str(fleet.scene), "--server", edge, "--keys-dir", str(fleet.keys)]
    # 1 Hz, the rate a fleet uploads at: at 2 Hz a capture whose vehicle was still waiting for
    # its previous answer (1-1.6 s on a box whose other core was busy) was dropped.
    # the ideal link's run levels each cloud first (a level simulated rig: about unchanged)
    mounting = ["--mounting", "auto"] if link == "ideal" else []
    result = run_client(*args, "--link", link, "--rate", "1", "--report", str(out), *mounting)
    assert result.returncode == 0, result.stderr + result.stdout
    report = _report(out)
    assert report["outcome"] == "ok" and report["vehicles"] == ["car0", "car1", "car2"]
    assert report["options"]["mounting"] == ("auto" if mounting else "off")
    frames = report["frames"]
    assert len(frames) == 6 and {f["status"] for f in frames} == {"ok"}
    # Capture 1: every vehicle knows the others from capture 0, so the edge waits for them
    # (up to its 0.5 s slot wait: a loaded machine may still leave one out).
    last = [f for f in frames if f["index"] == 1]
    assert all(f["fused"] for f in last) and any(len(f["fused"]) == 2 for f in last), last
    assert all(f["fused_scores"] and f["alone_scores"] is not None for f in frames)
    stages = report["summary"]["stages_ms"]
    for stage in ("extract", "encode", "server.total", "server.fuse", "round_trip", "total"):
        assert stages[stage]["n"] == 6 and stages[stage]["median"] > 0, stage
    if link != "ideal":
        assert stages["uplink"]["median"] > 0 and "uplink_airtime" in stages
    assert report["accuracy"]["ap"]["fused"]["all"] is not None
    assert "stages" in result.stdout and "server.total" in result.stdout
    assert "per vehicle" in result.stdout and "Traceback" not in result.stderr


def test_server_down_is_one_line_and_exit_1(
    fleet: Any, free_port: int, run_client: RunClient
) -> None:
    url = f"http://127.0.0.1:{free_port}"
    result = run_client(
        "--frames", str(fleet.scene), "--server", url, "--keys-dir", str(fleet.keys)
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1 and len(lines) == 1, result.stderr
    assert url in lines[0] and "cannot reach" in lines[0]


def test_a_wrong_key_prints_the_edges_refusal(
    fleet: Any, edge: str, tmp_path: Path, run_client: RunClient
) -> None:
    stranger = generate_keys(tmp_path / "car0.key")  # not the key the edge enrolled for car0
    out = tmp_path / "report.json"
    result = run_client(
        "--frames", str(fleet.scene), "--server", edge, "--vehicles", "car0",
        "--key", str(stranger.private), "--link", "ideal", "--rate", "4", "--report", str(out),
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert "403 forged" in result.stderr and "Traceback" not in result.stderr
    frames = _report(out)["frames"]
    assert [f["status"] for f in frames] == ["stop_vehicle"]  # not retried, not continued


def test_ctrl_c_stops_cleanly_and_writes_the_report(
    fleet: Any, edge: str, tmp_path: Path, command: Callable[..., list[str]]
) -> None:
    out = tmp_path / "report.json"
    args = ["--frames", str(fleet.scene), "--server", edge, "--keys-dir", str(fleet.keys)]
    process = subprocess.Popen(
        command(*args, "--link", "ideal", "--rate", "0.2", "--report", str(out)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert process.stderr is not None
    try:
        for line in process.stderr:  # one line per finished frame: wait for capture 0
            if "frame 0: ok" in line:
                break
        process.send_signal(signal.SIGINT)  # capture 1 is 5 s away
        stderr = process.stderr.read()  # the rest (communicate() would miss what is buffered)
        assert process.stdout is not None
        stdout = process.stdout.read()
        process.wait(60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    report = _report(out)
    assert report["interrupted"] and report["outcome"] == "interrupted"
    assert any(f["status"] == "ok" and f["index"] == 0 for f in report["frames"])
    assert all(f["index"] == 0 for f in report["frames"])  # capture 1 never happened
    assert "stages" in stdout


def test_keygen_writes_a_pair_and_says_how_to_enrol_it(
    tmp_path: Path, command: Callable[..., list[str]]
) -> None:
    result = CliRunner().invoke(app, ["keygen", "car7", "--out", str(tmp_path / "k")])
    assert result.exit_code == 0, result.output
    private, public = tmp_path / "k" / "car7.key", tmp_path / "k" / "car7.key.pub"
    assert stat.S_IMODE(os.stat(private).st_mode) == 0o600 and public.is_file()
    assert f"edge-server enroll car7 {public}" in result.output
    again = subprocess.run(
        command("keygen", "car7", "--out", str(tmp_path / "k")),
        capture_output=True,
        text=True,
        check=False,
    )
    assert again.returncode == 1 and len(again.stderr.strip().splitlines()) == 1
    assert "already there" in again.stderr


@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["--frames", "x"], 2, ["--server"]),
        (["--frames", "/nowhere", "--server", "http://127.0.0.1:1"], 1, ["/nowhere"]),
        (["--frames", ".", "--server", "http://h", "--mode", "fast"], 1, ["--mode"]),
        (["--frames", ".", "--server", "http://h", "--rate", "0"], 1, ["--rate"]),
        (["--frames", ".", "--server", "h:1"], 1, ["--server", "http://"]),
        (["--frames", ".", "--server", "http://h", "--pose-sigma", "0.2"], 1, ["--pose-sigma"]),
        (["--frames", ".", "--server", "http://h", "--pose-sigma=-1,0"], 1, ["--pose-sigma"]),
        (["--frames", ".", "--server", "http://h", "--mounting", "tilted"], 1, ["--mounting"]),
        (["keygen", "car 7", "--out", "k"], 2, ["VEHICLE_ID"]),
    ],
)
def test_bad_invocations_are_one_line(
    args: list[str],
    code: int,
    words: list[str],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(sys, "argv", ["vehicle-client", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    lines = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == code, lines
    assert len(lines) == 1 and all(w in lines[0] for w in words), lines


@pytest.mark.parametrize(
    "args",
    [
        ["--frames", "/nowhere", "--server", "http://127.0.0.1:1"],
        ["--frames", ".", "--server", "h:1"],
        ["--frames", ".", "--server", "http://h", "--mode", "fast"],
        ["--frames", ".", "--server", "http://h", "--rate", "0"],
        ["--frames", ".", "--server", "http://h", "--dtype", "f8"],
        ["--frames", ".", "--server", "http://h", "--mounting", "tilted"],
    ],
    ids=["no-frames", "bad-server", "bad-mode", "bad-rate", "bad-dtype", "bad-mounting"],
)
def test_argument_errors_come_before_torch_loads(args: list[str]) -> None:
    """The common mistakes are answered in a fraction of a second: torch is not imported."""
    code = (
        "import sys\n"
        "from vehicle_client.cli import main\n"
        f"sys.argv = ['vehicle-client', *{args!r}]\n"
        "try:\n    main()\n"
        "except SystemExit as exit:\n"
        "    print(exit.code, 'torch' in sys.modules)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.stdout.split() == ["1", "False"], run.stdout + run.stderr


@pytest.fixture(scope="module")
def long_drive(tmp_path_factory: pytest.TempPathFactory, fleet: Any) -> Path:
    """Two vehicles over 8 captures (long enough to restart an edge under them)."""
    root = tmp_path_factory.mktemp("long-drive")
    simulate(SimConfig("multi-lane", 2, 8, "vlp16", 20_000), root)
    return root


def _until(process: subprocess.Popen[str], text: str, seen: list[str]) -> None:
    assert process.stderr is not None
    for line in process.stderr:  # one line per finished frame and per notice
        seen.append(line)
        if text in line:
            return
    raise AssertionError("".join(seen))


def _first_answer(command: Any, args: list[str], seen: list[str]) -> subprocess.Popen[str]:
    """``vehicle-client ARGS`` started, once its first capture is answered."""
    process = subprocess.Popen(command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)  # fmt: skip
    try:
        _until(process, "frame 0: ok", seen)
    except BaseException:
        process.kill()
        raise
    return process


def _to_the_end(process: subprocess.Popen[str], seen: list[str]) -> None:
    try:
        assert process.stderr is not None
        seen += process.stderr.readlines()
        process.wait(60)
    finally:
        if process.poll() is None:
            process.kill()


def test_the_fleet_rides_through_an_edge_restart(
    fleet: Any, long_drive: Path, tmp_path: Path, serve_edge: Any, command: Any
) -> None:
    """An edge restarted under a running fleet (same port, its replay state kept on disk):
    the captures while it is down are lost as ``unreachable``, the next ones are answered, the
    report has every capture and the exit says incomplete (3), not error."""
    out, state = tmp_path / "report.json", tmp_path / "replay.json"
    options = ("--slot-wait", "0.2", "--replay-file", str(state))
    seen: list[str] = []
    with serve_edge(fleet.enrolled, *options) as (url, _):
        args = ["--frames", str(long_drive), "--server", url, "--keys-dir", str(fleet.keys)]
        process = _first_answer(
            command, [*args, "--link", "ideal", "--rate", "1", "--report", str(out)], seen
        )
    port = url.rsplit(":", 1)[1]
    try:
        _until(process, "edge unreachable", seen)  # the fleet notices, and goes on
        with serve_edge(fleet.enrolled, *options, "--port", port):
            _to_the_end(process, seen)
    finally:
        if process.poll() is None:
            process.kill()
    text = "".join(seen)
    assert process.returncode == 3, text
    assert "answers again after" in text and "Traceback" not in text
    assert "incomplete: " in text and " unreachable: the edge refused connections" in text
    frames = _report(out)["frames"]
    assert len(frames) == 16 and {f["status"] for f in frames} == {"ok", "unreachable"}, frames
    lost = [f for f in frames if f["status"] == "unreachable"]
    assert lost and all("edge unreachable" in f["message"] for f in lost)
    last = max(f["index"] for f in lost)
    assert all(f["status"] == "ok" for f in frames if f["index"] > last)  # answered again
    assert any(f["index"] > last for f in frames)


def test_an_edge_that_stays_down_stops_the_run(
    fleet: Any, long_drive: Path, tmp_path: Path, serve_edge: Any, command: Any
) -> None:
    out, seen = tmp_path / "report.json", []
    with serve_edge(fleet.enrolled, "--slot-wait", "0.2") as (url, _):
        args = ["--frames", str(long_drive), "--server", url, "--keys-dir", str(fleet.keys)]
        options = ["--link", "ideal", "--rate", "2", "--outage", "1", "--report", str(out)]
        process = _first_answer(command, [*args, *options], seen)
    _to_the_end(process, seen)
    text = "".join(seen)
    assert process.returncode == 1, text
    assert "longer than --outage 1 s" in text and "Traceback" not in text
    statuses = {f["status"] for f in _report(out)["frames"]}
    assert "unreachable" in statuses and "ok" in statuses


def test_an_incomplete_run_says_why_in_one_line() -> None:
    from types import SimpleNamespace

    from vehicle_client.cli import _incomplete_line

    records = [SimpleNamespace(status=s) for s in ("ok", "dropped", "dropped", "timeout", "ok")]
    line = _incomplete_line(records, 10.0)
    assert line.startswith("incomplete: 2 of 5 captures answered; 2 dropped: ")
    assert "1 / 10 Hz" in line and "--rate 1" in line and "1 timeout: no answer" in line
