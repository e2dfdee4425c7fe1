"""Bird's-eye-view pictures of a capture: every vehicle's cloud in the world frame, GT boxes.

Headless: uses matplotlib's Agg backend and writes a PNG; no display is needed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: never needs a display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Polygon as PolygonPatch

from fcooper.frames import Frame, Label
from fcooper.geometry import bev_corners, pose_to_matrix, transform_points

__all__ = ["plot_bev"]

# Box edge colours by how many connected vehicles see the object (>= min_points hits).
# Chosen apart from tab10's first five (the vehicles' cloud colours).
_SEEN_COLOURS = {0: "#b0b0b0", 1: "#d81b60", 2: "#000000"}
# Points this close to the ground (world z, metres) are drawn faint so objects stand out.
_GROUND_Z = 0.25


def plot_bev(
    frames: Mapping[str, Frame],
    labels: Sequence[Label] | None,
    path: Path,
    *,
    min_points: int,
    title: str = "",
    extent_m: float | None = None,
) -> Path:
    """Draw one capture of several vehicles in the world frame and save it as a PNG.

    frames: vehicle id -> frame; each cloud is moved to the world with the frame's (believed)
        pose, so pose noise shows up as misaligned clouds, as the edge would see it.
    labels: world-frame ground truth (or None); boxes are coloured grey / magenta / black when 0 /
        1 / 2+ vehicles see the object, connected vehicles are marked with their id.
    extent_m: half-width of the view around the vehicles' centre; None fits all labels.
    """
    fig, ax = plt.subplots(figsize=(11, 11), dpi=110)
    cmap = plt.get_cmap("tab10")
    colours = {vid: cmap(i % 10) for i, vid in enumerate(sorted(frames))}
    centres = []
    for vid, frame in sorted(frames.items()):
        world = transform_points(frame.points[:, :3].astype(np.float64), pose_to_matrix(frame.pose))
        low = world[:, 2] < _GROUND_Z
        ax.scatter(world[low, 0], world[low, 1], s=0.05, color=colours[vid], alpha=0.15, lw=0)
        ax.scatter(
            world[~low, 0],
            world[~low, 1],
            s=1.2,
            color=colours[vid],
            alpha=0.8,
            lw=0,
            label=f"{vid} ({len(frame.points):,} pts)",
        )
        x, y, yaw = frame.pose[0], frame.pose[1], frame.pose[5]
        centres.append((x, y))
        ax.plot(
            x,
            y,
            marker=(3, 0, np.degrees(yaw) - 90),
            markersize=16,
            color=colours[vid],
            markeredgecolor="black",
            zorder=5,
        )
        ax.annotate(
            vid,
            (x, y),
            xytext=(8, 8),
            textcoords="offset points",
            fontsize=11,
            weight="bold",
            color="black",
            zorder=6,
        )

    for label in labels or []:
        seen = min(sum(n >= min_points for n in label.points.values()), 2)
        corners = bev_corners(label.box[None])[0]
        connected = label.id in frames
        ax.add_patch(
            PolygonPatch(
                corners,
                closed=True,
                fill=connected,
                alpha=0.9,
                facecolor=colours.get(label.id, "none"),
                edgecolor=_SEEN_COLOURS[seen],
                lw=1.8 if connected else 1.2,
            )
        )
        front = corners[[0, 3]].mean(axis=0)  # heading tick: centre to the front edge
        ax.plot([label.box[0], front[0]], [label.box[1], front[1]], color=_SEEN_COLOURS[seen], lw=1)

    for k, text in ((0, "seen by none"), (1, "seen by 1 vehicle"), (2, "seen by 2+ vehicles")):
        ax.plot([], [], color=_SEEN_COLOURS[k], lw=2, label=f"GT box, {text}")
    if centres and extent_m is not None:
        cx, cy = np.mean(centres, axis=0)
        ax.set_xlim(cx - extent_m, cx + extent_m)
        ax.set_ylim(cy - extent_m, cy + extent_m)
    ax.set_aspect("equal")
    ax.set_xlabel("world x / east (m)")
    ax.set_ylabel("world y / north (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", markerscale=12, fontsize=9, framealpha=0.9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
