"""What the client prints: the live fleet table while it runs and the report's tables after.

rich renderables only (no typer, no I/O): the CLI decides where they go.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text

from vehicle_client.replay import Fleet, FrameRecord

__all__ = ["fleet_table", "frame_line", "report_tables"]


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def fleet_table(fleet: Fleet) -> Table:
    """One row per vehicle: progress, state and its latest answer."""
    table = Table(title=f"{fleet.config.mode} via {fleet.link.profile} -> {fleet.config.base_url}")
    for col in (
        "vehicle",
        "frames",
        "ok",
        "failed",
        "state",
        "bytes",
        "fused with",
        "boxes",
        "total ms",
    ):
        table.add_column(
            col, justify="left" if col in ("vehicle", "state", "fused with") else "right"
        )
    for p in fleet.progress.values():
        last = p.last
        table.add_row(
            p.vehicle_id,
            f"{p.done}/{p.planned}",
            str(p.ok),
            str(p.failed),
            p.state,
            "-" if last is None or last.wire_bytes is None else f"{last.wire_bytes:,}",
            "-" if last is None else (", ".join(last.fused) or "nobody"),
            "-" if last is None else str(len(last.fused_scores or last.alone_scores or [])),
            _ms(None if last is None else last.times_ms.get("total")),
        )
    return table


def frame_line(record: FrameRecord) -> str | None:
    """One line per finished frame, for logs (when there is no live table); None for a refused
    or failed upload, which the replay has already said."""
    head = f"{record.vehicle_id} frame {record.index}: {record.status}"
    total = _ms(record.times_ms.get("total"))
    if record.status == "local":
        return f"{head}, {len(record.alone_scores or [])} boxes, {total} ms"
    if record.status in ("dropped", "interrupted"):
        return f"{head}" + (f" ({record.message})" if record.message else "")
    if record.status != "ok":
        return None
    fused = ", ".join(record.fused) or "nobody"
    return (
        f"{head}, {record.wire_bytes or 0:,} B up, fused with {fused}, "
        f"{len(record.fused_scores or [])} boxes, {total} ms"
    )


def _stage_table(stages: Mapping[str, Mapping[str, float]]) -> Table:
    table = Table(title="stages (ms per answered frame)")
    for col in ("stage", "median", "p95", "max", "frames"):
        table.add_column(col, justify="left" if col == "stage" else "right")
    for name, s in stages.items():
        if name == "retransmissions":
            continue
        label = Text(name, style="bold" if name in ("total", "uplink", "server.total") else "")
        table.add_row(label, _ms(s["median"]), _ms(s["p95"]), _ms(s["max"]), str(s["n"]))
    return table


def _vehicle_table(report: Mapping[str, Any]) -> Table:
    summary = report["summary"]
    acc = report.get("accuracy") or {}
    found = acc.get("found", {})
    table = Table(
        title="per vehicle: detections alone vs fused",
        caption="alone / fused: boxes per frame at score >= 0.5; nbrs: neighbours fused per "
        "frame; found: ground-truth cars matched at BEV IoU 0.7, alone / fused / of all",
    )
    cols: tuple[str, ...] = (
        "vehicle",
        "frames",
        "alone",
        "fused",
        "nbrs",
        "bytes",
        "total ms",
    )
    cols += ("found a/f/GT",) if found else ()
    for col in cols:
        table.add_column(col, justify="left" if col == "vehicle" else "right")
    for vid, v in summary["per_vehicle"].items():
        row = [
            vid,
            f"{v['answered']}/{v['frames']}",
            "-" if v["alone_mean"] is None else f"{v['alone_mean']:.1f}",
            "-" if v["fused_mean"] is None else f"{v['fused_mean']:.1f}",
            "-" if v["neighbours_mean"] is None else f"{v['neighbours_mean']:.1f}",
            "-" if v["wire_bytes_median"] is None else f"{v['wire_bytes_median']:,.0f}",
            _ms(v["total_ms_median"]),
        ]
        if found:
            f = found.get(vid)
            row.append("-" if f is None else f"{f['alone']} / {f['fused']} / {f['gt']}")
        table.add_row(*row)
    return table


def _accuracy_text(report: Mapping[str, Any]) -> Text | None:
    acc = report.get("accuracy")
    if not acc:
        return None
    parts = []
    for side in ("alone", "fused"):
        ap = acc["ap"].get(side)
        if ap is None:
            continue
        figures = " / ".join(
            "-" if ap.get(r) is None else f"{ap[r]:.1f}" for r in ("all", "near", "far")
        )
        parts.append(f"{side} {figures}")
    return Text(
        f"AP@{acc['threshold']} BEV, {acc['truth']} ground truth, all / near / far, "
        f"{acc['frames']} frames: " + ";  ".join(parts)
    )


def report_tables(report: Mapping[str, Any]) -> Group:
    """The stage table, the per-vehicle table, bytes and AP of a finished run."""
    summary = report["summary"]
    parts: list[Any] = [_stage_table(summary["stages_ms"]), _vehicle_table(report)]
    wire = summary.get("wire_bytes")
    if wire:
        parts.append(
            Text(
                f"bytes on the wire per frame: median {wire['median']:,.0f}, p95 "
                f"{wire['p95']:,.0f}; {wire['sum']:,} in all"
            )
        )
    ap = _accuracy_text(report)
    if ap is not None:
        parts.append(ap)
    statuses = ", ".join(f"{n} {s}" for s, n in summary["by_status"].items())
    parts.append(Text(f"{summary['frames']} frames: {statuses} ({report['outcome']})"))
    return Group(*parts)
