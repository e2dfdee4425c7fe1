"""The demo's picture: per vehicle, its own boxes beside the fused ones, over the scene (BEV).

One panel per vehicle at one capture, world frame (x east, y north): every vehicle's cloud
(the receiver's in colour, the neighbours' grey), ground-truth cars as thin black outlines,
the receiver's detections alone dashed blue and the edge's fused detections solid red
(score >= 0.5). Headless (matplotlib Agg), like :mod:`fcooper.lab.bev`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # before pyplot: never needs a display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Polygon as PolygonPatch

from fcooper.errors import FCooperError
from fcooper.frames import open_frames
from fcooper.geometry import bev_corners, pose_to_matrix, transform_boxes, transform_points

__all__ = ["plot_fusion"]

SCORE = 0.5  # boxes drawn: score at least this
_HALF_M = 34.0  # half-width of a panel around its receiver (the lite grid is 64 m x 64 m)


def _boxes(rows: list[list[float]] | None, scores: list[float] | None) -> np.ndarray:
    boxes = np.asarray(rows or [], dtype=np.float64).reshape(-1, 7)
    keep = np.asarray(scores or [], dtype=np.float64).reshape(-1) >= SCORE
    return boxes[keep] if len(keep) == len(boxes) else boxes


def _draw(ax: Any, boxes: np.ndarray, **style: Any) -> None:
    for corners in bev_corners(boxes) if len(boxes) else []:
        ax.add_patch(PolygonPatch(corners, closed=True, fill=False, **style))


def plot_fusion(report: dict[str, Any], scene: Path, path: Path) -> Path:
    """Draw the report's last capture that every vehicle had answered; write ``path`` (PNG)."""
    answered = [f for f in report["frames"] if f["status"] == "ok" and f["fused_world"] is not None]
    if not answered:
        raise FCooperError("the client's report holds no answered frame to draw")
    index = max(f["index"] for f in answered)
    frames = {f["vehicle_id"]: f for f in answered if f["index"] == index}
    source = open_frames(scene)
    captured = source.frames_at(index)
    labels = source.labels(index) or []
    cars = np.array([lab.box for lab in labels if lab.cls == "car" and lab.id not in captured])
    fig, axes = plt.subplots(1, len(frames), figsize=(6.5 * len(frames), 7), dpi=100, squeeze=False)
    cmap = plt.get_cmap("tab10")
    for k, (ax, (vid, record)) in enumerate(zip(axes[0], sorted(frames.items()), strict=True)):
        receiver = captured[vid]
        for other, frame in sorted(captured.items()):
            world = transform_points(
                frame.points[:, :3].astype(np.float64), pose_to_matrix(frame.pose)
            )
            above = world[:, 2] > 0.25  # the ground drawn would hide the cars
            colour = cmap(k % 10) if other == vid else "#9a9a9a"
            ax.scatter(world[above, 0], world[above, 1], s=0.4, color=colour, lw=0,
                       alpha=0.8 if other == vid else 0.35)  # fmt: skip
        if len(cars):
            _draw(ax, cars, edgecolor="black", lw=0.8)
        alone = _boxes(record["alone_boxes"], record["alone_scores"])
        alone_world = transform_boxes(alone, pose_to_matrix(receiver.pose)) if len(alone) else alone
        _draw(ax, alone_world, edgecolor="#1e63d6", lw=1.6, ls="--")
        _draw(
            ax, _boxes(record["fused_world"], record["fused_scores"]), edgecolor="#d81b1b", lw=1.6
        )
        x, y, yaw = receiver.pose[0], receiver.pose[1], receiver.pose[5]
        ax.plot(x, y, marker=(3, 0, np.degrees(yaw) - 90), markersize=14, color=cmap(k % 10),
                markeredgecolor="black", zorder=5)  # fmt: skip
        found = (report.get("accuracy") or {}).get("found", {}).get(vid)
        tail = "" if found is None else (
            f"\ncars found over the run: alone {found['alone']}, fused {found['fused']} "
            f"of {found['gt']}"
        )  # fmt: skip
        ax.set_title(f"{vid}, capture {index}: fused with {', '.join(record['fused']) or 'nobody'}"
                     + tail, fontsize=10)  # fmt: skip
        ax.set_xlim(x - _HALF_M, x + _HALF_M)
        ax.set_ylim(y - _HALF_M, y + _HALF_M)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("world x / east (m)")
    axes[0][0].set_ylabel("world y / north (m)")
    handles = [
        plt.Line2D([], [], color="black", lw=0.8, label="ground-truth car"),
        plt.Line2D([], [], color="#1e63d6", lw=1.6, ls="--", label=f"alone (score >= {SCORE})"),
        plt.Line2D([], [], color="#d81b1b", lw=1.6, label=f"fused at the edge (score >= {SCORE})"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, frameon=False)
    fig.suptitle(f"{report['scene']['name']}: {report['options']['mode']} fusion vs the car alone")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
