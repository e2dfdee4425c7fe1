"""The Grafana dashboard asks only for metrics the edge exports.

Every panel's PromQL is parsed by a real PromQL parser (promql-parser, Prometheus's grammar)
and the metric names it selects are compared with the sample names the edge's metric families
expose: a counter ``x`` as ``x_total``, a histogram as ``x_bucket``, ``x_sum`` and ``x_count``.
The fast test reads the families of the edge's own registry (edge_server.metrics); the slow one
the text a running ``edge-server serve`` answers on /metrics after signed frames came in.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import pytest
from prometheus_client import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from edge_server.metrics import EdgeMetrics

from .conftest import REPO, Edge

promql_parser = pytest.importorskip("promql_parser", reason="pip install promql-parser")

DASHBOARD = REPO / "deploy/grafana/dashboards/fcooper.json"
# Grafana's own variables, as Grafana substitutes them before the query reaches Prometheus.
GRAFANA_VARIABLES = {"$__rate_interval": "1m", "$__interval": "15s"}
SUFFIXES = {
    "counter": ("_total", "_created"),
    "histogram": ("_bucket", "_sum", "_count", "_created"),
    "summary": ("", "_sum", "_count", "_created"),
    "gauge": ("",),
    "unknown": ("",),
}


def panels(dashboard: dict[str, Any]) -> Iterator[dict[str, Any]]:
    for panel in dashboard["panels"]:
        yield panel
        yield from panels(panel) if "panels" in panel else ()


def queries() -> list[tuple[str, str]]:
    """(panel title, PromQL with Grafana's variables substituted) of every target."""
    dashboard = json.loads(DASHBOARD.read_text())
    found = []
    for panel in panels(dashboard):
        for target in panel.get("targets", []):
            expr = target["expr"]
            for variable, value in GRAFANA_VARIABLES.items():
                expr = expr.replace(variable, value)
            found.append((panel["title"], expr))
    return found


def metric_names(expr: str) -> set[str]:
    """The metric names an expression selects (a bare name or a ``__name__`` matcher)."""
    names: set[str] = set()

    def visit(node: Any) -> None:
        if isinstance(node, promql_parser.VectorSelector):
            by_matcher = [m.value for m in node.matchers.matchers if m.name == "__name__"]
            names.update([node.name] if node.name else by_matcher)

    promql_parser.walk(promql_parser.parse(expr), visit)
    return names


def exported(metrics_text: str) -> set[str]:
    """Sample names that a /metrics text's families expose, also those not yet observed."""
    names = set()
    for family in text_string_to_metric_families(metrics_text):
        names.update(family.name + suffix for suffix in SUFFIXES[family.type])
        names.update(sample.name for sample in family.samples)
    return names


def test_the_dashboard_covers_what_operators_look_for() -> None:
    asked = {name for _, expr in queries() for name in metric_names(expr)}
    assert {
        "fcooper_stage_seconds_bucket",
        "fcooper_wire_bytes_total",
        "fcooper_decompressed_bytes_total",
        "fcooper_active_vehicles",
        "fcooper_neighbours_fused_total",
        "fcooper_neighbours_skipped_total",
        "fcooper_rejections_total",
        "fcooper_queue_depth",
    } <= asked
    dashboard = json.loads(DASHBOARD.read_text())
    uids = {t["datasource"]["uid"] for p in panels(dashboard) for t in p.get("targets", [])}
    provisioned = (REPO / "deploy/grafana/provisioning/datasources/prometheus.yaml").read_text()
    assert uids == {"fcooper-prometheus"} and "uid: fcooper-prometheus" in provisioned


def test_the_parser_finds_histogram_suffixes_and_name_matchers() -> None:
    expr = (
        'histogram_quantile(0.9, sum by (le) (rate(fcooper_stage_seconds_bucket{stage="rpn"}[1m])))'
        ' / on() group_left sum(rate({__name__="fcooper_frames_total"}[5m] offset 1m))'
    )
    assert metric_names(expr) == {"fcooper_stage_seconds_bucket", "fcooper_frames_total"}


def test_every_query_names_a_metric_of_the_edges_registry() -> None:
    names = exported(generate_latest(EdgeMetrics().registry).decode())
    assert "fcooper_stage_seconds_bucket" in names and "fcooper_frames_total" in names
    for title, expr in queries():
        asked = metric_names(expr)
        assert asked, (title, expr)
        assert asked <= names, (title, sorted(asked - names))


@pytest.mark.slow
def test_every_query_names_a_metric_a_running_edge_serves(edge: Edge) -> None:
    edge.upload_round()
    text = edge.metrics()
    assert 'fcooper_stage_seconds_bucket{le="0.001",stage="decode"}' in text
    names = exported(text)
    for title, expr in queries():
        assert metric_names(expr) <= names, (title, sorted(metric_names(expr) - names))
