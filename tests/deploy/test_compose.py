"""compose.yaml through real compose parsers: Docker Compose v2's own (the compose-go package
ships its binary; `config` needs no engine) and podman-compose's."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from .conftest import REPO

COMPOSE = REPO / "compose.yaml"
LONG_RUNNING = {"edge", "link", "fleet", "prometheus", "grafana"}


def _tool(name: str) -> str:
    """A console script of this environment, else one on PATH; skips where there is none."""
    here = Path(sys.executable).with_name(name)
    found = str(here) if here.exists() else shutil.which(name)
    if found is None:
        pytest.skip(f"{name} is not installed (pip install -e '.[test]')")
    return found


@pytest.fixture(scope="module")
def config() -> dict[str, Any]:
    """``docker compose config`` of compose.yaml: validated against the compose specification,
    anchors and merges resolved, defaults filled in."""
    out = subprocess.run(
        [_tool("docker-compose"), "--file", str(COMPOSE), "config", "--format", "json"],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin"},  # no FCOOPER_* of the caller: the defaults
    )
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout))


def test_the_stack_has_its_services(config: dict[str, Any]) -> None:
    assert set(config["services"]) == LONG_RUNNING | {"fleet-init"}


def test_every_long_running_service_has_a_healthcheck(config: dict[str, Any]) -> None:
    for name in LONG_RUNNING:
        test = config["services"][name]["healthcheck"]["test"]
        assert test[0] == "CMD" and len(test) > 1, name


def test_dependencies_wait_on_conditions(config: dict[str, Any]) -> None:
    services = config["services"]
    waits = {
        name: {dep: spec["condition"] for dep, spec in service.get("depends_on", {}).items()}
        for name, service in services.items()
    }
    assert waits["edge"] == {"fleet-init": "service_completed_successfully"}
    assert waits["fleet"] == {
        "fleet-init": "service_completed_successfully",
        "edge": "service_healthy",
        "link": "service_healthy",
    }
    assert waits["link"] == {"edge": "service_healthy"}
    assert waits["prometheus"] == {"edge": "service_healthy"}
    assert waits["grafana"] == {"prometheus": "service_healthy"}


def test_only_named_volumes_no_host_paths(config: dict[str, Any]) -> None:
    declared = set(config["volumes"])
    for name, service in config["services"].items():
        for volume in service.get("volumes", []):
            assert volume["type"] == "volume", (name, volume)
            assert volume["source"] in declared, (name, volume)
    # Private keys stay with the fleet: the edge gets the public ones, read-only, and a volume
    # of its own for the replay state that outlives a restart.
    edge = config["services"]["edge"]["volumes"]
    assert [(v["source"], bool(v.get("read_only"))) for v in edge] == [
        ("edge-keys", True),
        ("edge-state", False),
    ]
    for name in ("edge", "link", "prometheus", "grafana"):
        assert "fleet-data" not in {
            v["source"] for v in config["services"][name].get("volumes", [])
        }


def test_the_fcooper_services_run_one_image_built_from_deploy(config: dict[str, Any]) -> None:
    services = config["services"]
    names = ("fleet-init", "edge", "link", "fleet")
    assert {services[n]["image"] for n in names} == {"fcooper-edge:latest"}
    # Built once, by the edge; the others run what it built.
    assert services["edge"]["build"]["dockerfile"] == "deploy/Dockerfile"
    assert Path(services["edge"]["build"]["context"]) == REPO
    assert [n for n in names if "build" in services[n]] == ["edge"]
    assert Path(services["prometheus"]["build"]["context"]) == REPO / "deploy/prometheus"
    assert Path(services["grafana"]["build"]["context"]) == REPO / "deploy/grafana"


def test_the_fleet_goes_through_the_link(config: dict[str, Any]) -> None:
    services = config["services"]
    assert services["fleet"]["environment"]["FCOOPER_FLEET_SERVER"] == "http://link:9000"
    assert "edge:8000" in services["link"]["command"]


def test_podman_compose_reads_it() -> None:
    if shutil.which("podman") is None:  # podman-compose asks `podman version` first
        pytest.skip("podman-compose needs the podman binary (apt-get install podman)")
    out = subprocess.run(
        [_tool("podman-compose"), "--file", str(COMPOSE), "config"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    for service in LONG_RUNNING | {"fleet-init"}:
        assert f"  {service}:" in out.stdout


@pytest.fixture(scope="module")
def scaled() -> dict[str, Any]:
    """``docker compose -f compose.yaml -f compose.scale.yaml config``: the scale-out stack."""
    files = ["--file", str(COMPOSE), "--file", str(REPO / "compose.scale.yaml")]
    out = subprocess.run(
        [_tool("docker-compose"), *files, "config", "--format", "json"],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin"},
    )
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout))


def test_the_scaled_stack_puts_replicas_on_redis_behind_the_balancer(
    scaled: dict[str, Any],
) -> None:
    services = scaled["services"]
    assert set(services) == LONG_RUNNING | {"fleet-init", "redis", "balancer"}
    edge = services["edge"]
    assert edge["deploy"]["replicas"] == 2 and not edge.get("ports")  # the balancer's port
    assert edge["environment"]["FCOOPER_EDGE_REDIS_URL"] == "redis://redis:6379/0"
    assert "FCOOPER_EDGE_REPLAY_FILE" not in edge["environment"]  # in Redis, not one file
    assert edge["depends_on"]["redis"]["condition"] == "service_healthy"
    assert [p["target"] for p in services["balancer"]["ports"]] == [8000]
    assert "balancer:8000" in services["link"]["command"]
    assert services["link"]["depends_on"]["balancer"]["condition"] == "service_healthy"
    assert [v["source"] for v in services["redis"]["volumes"]] == ["redis-data"]
    assert "--appendonly" in services["redis"]["command"]  # the replay state survives
    assert any("prometheus-replicas.yml" in c for c in services["prometheus"]["command"])
    for name in ("redis", "balancer"):
        assert services[name]["healthcheck"]["test"][0] == "CMD", name
        assert (REPO / f"deploy/{name}/Dockerfile.debian").is_file()  # no registry needed


@pytest.mark.parametrize("name", ["prometheus.yml", "prometheus-replicas.yml"])
def test_the_prometheus_configurations_are_valid(name: str) -> None:
    promtool = shutil.which("promtool")
    if promtool is None:
        pytest.skip("no promtool (apt-get install prometheus)")
    path = REPO / "deploy/prometheus" / name
    out = subprocess.run([promtool, "check", "config", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
