"""A real Prometheus server (Debian's `prometheus` binary) scraping a running edge.

The test writes a scrape configuration for the edge of conftest.py, starts Prometheus on a free
port with its own data directory, and asks its HTTP API: the scrape is up, an ``fcooper_``
series moved after the vehicles uploaded, and every query of the Grafana dashboard is valid
PromQL that Prometheus evaluates.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from .conftest import REPO, Edge
from .test_dashboard import metric_names, queries

pytestmark = pytest.mark.slow

PROMETHEUS = shutil.which("prometheus")
SCRAPE_S = 1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def prometheus(edge: Edge, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    if PROMETHEUS is None:
        pytest.skip("no prometheus binary (apt-get install prometheus)")
    root = tmp_path_factory.mktemp("prometheus")
    target = edge.url.removeprefix("http://")
    # The stack's own configuration, its target and interval changed for a test-sized scrape.
    config = (REPO / "deploy/prometheus/prometheus.yml").read_text()
    config = config.replace('["edge:8000"]', f'["{target}"]').replace("5s", f"{SCRAPE_S}s")
    assert target in config
    (root / "prometheus.yml").write_text(config)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    command = [
        PROMETHEUS,
        f"--config.file={root / 'prometheus.yml'}",
        f"--storage.tsdb.path={root / 'data'}",
        f"--web.listen-address=127.0.0.1:{port}",
    ]
    with (root / "prometheus.log").open("w") as log:
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while not _ready(url):
            assert process.poll() is None, _tail(root / "prometheus.log")
            assert time.monotonic() < deadline, _tail(root / "prometheus.log")
            time.sleep(0.2)
        yield url
    finally:
        process.terminate()
        process.wait(30)


def _ready(url: str) -> bool:
    try:
        return httpx.get(f"{url}/-/ready", timeout=2).status_code == 200
    except httpx.HTTPError:
        return False


def _tail(path: Path) -> str:
    return "".join(path.read_text().splitlines(keepends=True)[-20:])


def query(url: str, expr: str) -> list[dict[str, Any]]:
    answer = httpx.get(f"{url}/api/v1/query", params={"query": expr}, timeout=10).json()
    assert answer["status"] == "success", (expr, answer)
    return list(answer["data"]["result"])


def wait_for(url: str, expr: str, ok: Any, timeout_s: float = 30) -> float:
    """Poll ``expr`` (one series) until ``ok(value)``; the value."""
    deadline = time.monotonic() + timeout_s
    value = float("nan")
    while time.monotonic() < deadline:
        result = query(url, expr)
        if result and ok(value := float(result[0]["value"][1])):
            return value
        time.sleep(SCRAPE_S / 2)
    raise AssertionError(f"{expr} stayed at {value}")


def test_prometheus_scrapes_the_edge_and_sees_frames_move(prometheus: str, edge: Edge) -> None:
    edge.upload_round()
    wait_for(prometheus, 'up{job="fcooper-edge"}', lambda v: v == 1)
    before = wait_for(prometheus, "sum(fcooper_frames_total)", lambda v: v >= 2)
    fused_before = wait_for(prometheus, "sum(fcooper_neighbours_fused_total)", lambda v: v >= 1)
    edge.upload_round()
    edge.upload_round()
    after = wait_for(prometheus, "sum(fcooper_frames_total)", lambda v: v >= before + 4)
    assert after >= before + 4
    wait_for(prometheus, "sum(fcooper_neighbours_fused_total)", lambda v: v > fused_before)
    # The series moved inside Prometheus's own storage, not just at the last scrape.
    assert query(prometheus, "increase(fcooper_frames_total[5m]) > 0")
    decode_p50 = (
        'histogram_quantile(0.5, sum by (le) (fcooper_stage_seconds_bucket{stage="decode"}))'
    )
    assert float(query(prometheus, decode_p50)[0]["value"][1]) > 0


def test_prometheus_evaluates_every_dashboard_query(prometheus: str, edge: Edge) -> None:
    edge.upload_round()
    wait_for(prometheus, "sum(fcooper_frames_total)", lambda v: v >= 2)
    time.sleep(3 * SCRAPE_S)  # rate() needs two samples inside its window
    # Series that need what this test never provokes: a refused request, a skipped neighbour,
    # a late neighbour's re-fusion. Every other query must come back with data.
    rare = {
        "fcooper_rejections_total",
        "fcooper_neighbours_skipped_total",
        "fcooper_refusions_total",
    }
    for title, expr in queries():
        result = query(prometheus, expr)  # valid PromQL, evaluated
        assert result or metric_names(expr) & rare, (title, expr)
