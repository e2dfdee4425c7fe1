"""deploy/smoke.sh: compose.yaml run for real with podman and with Docker Engine (base image,
build, up, health, checks, down). Minutes, not seconds: on a fresh 2-core machine the debootstrap
base and the image build alone take about four, so CI runs it only when asked
(FCOOPER_SMOKE=1)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import REPO

pytestmark = pytest.mark.slow

SMOKE = REPO / "deploy/smoke.sh"


def _missing(engine: str) -> str | None:
    """Why the smoke cannot run here with ``engine``, or None."""
    if os.environ.get("CI") and os.environ.get("FCOOPER_SMOKE") != "1":
        return (
            "CI skips the container smoke (about 6 min cold on 2 cores: debootstrap, image"
            " build); FCOOPER_SMOKE=1 runs it"
        )
    tools = {
        "podman": (("podman", "podman"), ("runc", "runc")),
        "docker": (("docker", "docker.io"),),
    }
    for tool, package in tools[engine]:
        if shutil.which(tool) is None:
            return f"no {tool} (apt-get install {package})"
    if engine == "podman":
        if not Path(sys.executable).with_name("podman-compose").exists() and not shutil.which(
            "podman-compose"
        ):
            return "no podman-compose (pip install podman-compose)"
    elif subprocess.run(["docker", "info"], capture_output=True).returncode != 0:
        return "no Docker daemon answers (start it: dockerd &)"
    base = subprocess.run(
        [engine, "image", "inspect", "localhost/fcooper-base:bookworm"], capture_output=True
    )
    if base.returncode != 0 and shutil.which("debootstrap") is None:
        return "no base image localhost/fcooper-base:bookworm and no debootstrap to make one"
    return None


@pytest.mark.parametrize(
    ("engine", "scale"),
    [("podman", False), ("podman", True), ("docker", False), ("docker", True)],
    ids=["podman-one-edge", "podman-replicas", "docker-one-edge", "docker-replicas"],
)
def test_the_stack_comes_up_fuses_the_fleet_and_goes_down(engine: str, scale: bool) -> None:
    """compose.yaml; with ``scale``, compose.scale.yaml on top: two replicas on Redis behind
    nginx, each of which took frames itself and fused neighbours the other took. Docker builds
    in ``docker compose up --build`` with deploy/offline.env, as a user without a registry."""
    if reason := _missing(engine):
        pytest.skip(reason)
    env = {
        **os.environ,
        "FCOOPER_SMOKE_ENGINE": engine,
        "FCOOPER_SMOKE_SCALE": "1" if scale else "0",
    }
    run = subprocess.run(
        ["bash", str(SMOKE)], capture_output=True, text=True, timeout=1200, env=env
    )
    output = run.stdout + run.stderr
    if run.returncode == 2:  # a prerequisite the script itself found missing
        pytest.skip(run.stderr.strip().splitlines()[-1])
    assert run.returncode == 0, output[-6000:]
    assert "smoke: passed" in run.stdout
    assert "with neighbours fused" in run.stdout
    if scale:
        assert run.stdout.count("smoke: replica took") == 2, run.stdout[-3000:]
    # Nothing of the run is left: no container, volume or network of its project.
    project = "label=com.docker.compose.project=fcooper-smoke"
    for listing in (["ps", "--all"], ["volume", "ls"], ["network", "ls"]):
        left = subprocess.run(
            [engine, *listing, "--quiet", "--filter", project], capture_output=True, text=True
        )
        assert left.returncode == 0 and left.stdout.strip() == "", (listing, left.stdout)
