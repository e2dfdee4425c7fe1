"""Bird's-eye-view pictures of a capture: every vehicle's cloud in the world frame, GT boxes.

Up to 10 vehicles (tab10's colours), one square view with a legend entry per vehicle. More (a
corridor's fleet), the fleet's whole stretch in panels of at most 150 m of world x stacked top
(west) to bottom (east), at most 30 m beyond the fleet across the road, smaller markers and
ids, one legend entry for all the clouds.

Headless: uses matplotlib's Agg backend and writes a PNG; no display is needed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: never needs a display

import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch

from fcooper.frames import Frame, Label
from fcooper.geometry import bev_corners, pose_to_matrix, transform_points
from fcooper.lab.inspection import natural_order

__all__ = ["plot_bev"]

# Box edge colours by how many connected vehicles see the object (>= min_points hits).
# Chosen apart from tab10's first five (the vehicles' cloud colours).
_SEEN_COLOURS = {0: "#b0b0b0", 1: "#d81b60", 2: "#000000"}
# Points this close to the ground (world z, metres) are drawn faint so objects stand out.
_GROUND_Z = 0.25
# More vehicles than tab10 has colours: a legend entry each would cover the picture.
_MANY_VEHICLES = 10
_WIDTH_IN, _DPI = 11.0, 110
# A many-vehicle picture: panels 16 in wide of at most 150 m of world x (~12 px per metre, a
# car's id fits its length), at most 30 m beyond the fleet in y (the street, not the blocks).
_PANEL_IN, _PANEL_M, _ACROSS_M = 16.0, 150.0, 30.0


@dataclass(frozen=True)
class _Style:
    """How a vehicle is marked: triangle size and id font (points), the id's offset (points),
    whether its cloud gets a legend entry."""

    marker: float
    font: float
    offset: float
    legend: bool


_FEW, _MANY = _Style(16, 11, 8, True), _Style(9, 7, 4, False)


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
    extent_m: half-width of the view around the vehicles' centre; None fits all labels. With
        more than 10 vehicles, the margin around the fleet's bounds along x, at most 30 m of
        it across (None: 10 m around the fleet and the labels).
    """
    if len(frames) > _MANY_VEHICLES:
        return _plot_panels(frames, labels or [], path, min_points, title, extent_m)
    fig, ax = plt.subplots(figsize=(_WIDTH_IN, _WIDTH_IN), dpi=_DPI)
    cmap = plt.get_cmap("tab10")
    colours = {vid: cmap(i % 10) for i, vid in enumerate(sorted(frames))}
    clouds = {vid: _world_cloud(frames[vid]) for vid in sorted(frames)}
    centres = _draw(ax, frames, clouds, labels or [], colours, min_points, _FEW)
    _gt_legend(ax)
    if centres and extent_m is not None:
        cx, cy = np.mean(centres, axis=0)
        ax.set_xlim(cx - extent_m, cx + extent_m)
        ax.set_ylim(cy - extent_m, cy + extent_m)
    _finish(ax, title)
    return _save(fig, path)


def _plot_panels(
    frames: Mapping[str, Frame],
    labels: Sequence[Label],
    path: Path,
    min_points: int,
    title: str,
    extent_m: float | None,
) -> Path:
    """A many-vehicle capture: the fleet's bounds grown by ``extent_m`` (in y by at most
    :data:`_ACROSS_M`), cut along world x into equal panels of at most :data:`_PANEL_M`,
    stacked top (west) to bottom (east)."""
    order = natural_order(frames)
    cmap = plt.get_cmap("tab10")
    colours = {vid: cmap(i % 10) for i, vid in enumerate(order)}
    xy = np.array([frames[vid].pose[:2] for vid in order])
    if extent_m is None:
        xy = np.concatenate([xy, np.array([label.box[:2] for label in labels]).reshape(-1, 2)])
    margin = np.array([10.0, 10.0]) if extent_m is None else np.array([extent_m, extent_m])
    margin[1] = min(margin[1], _ACROSS_M)
    (x0, y0), (x1, y1) = xy.min(axis=0) - margin, xy.max(axis=0) + margin
    n = max(1, math.ceil((x1 - x0) / _PANEL_M))
    width = (x1 - x0) / n
    height = _PANEL_IN * (y1 - y0) / width + 0.6  # + title and axis labels
    fig, axes = plt.subplots(n, 1, figsize=(_PANEL_IN, n * height), dpi=_DPI, squeeze=False)
    clouds = {vid: _world_cloud(frames[vid]) for vid in order}
    for k, ax in enumerate(axes[:, 0]):
        a, b = x0 + k * width, x0 + (k + 1) * width
        near = [label for label in labels if a - 10.0 <= label.box[0] <= b + 10.0]
        inside = {vid: c[(c[:, 0] >= a) & (c[:, 0] <= b)] for vid, c in clouds.items()}
        _draw(ax, frames, inside, near, colours, min_points, _MANY)
        ax.set_xlim(a, b)
        ax.set_ylim(y0, y1)
        if k == 0:
            label = f"{len(frames)} vehicles' clouds, a colour each (10 colours, repeating)"
            ax.scatter([], [], s=1.2, color="grey", label=label)
            _gt_legend(ax)
        _finish(ax, title if k == 0 else "", legend=k == 0)
    return _save(fig, path)


def _world_cloud(frame: Frame) -> npt.NDArray[np.float64]:
    """``(N, 3)`` the frame's points in the world frame (its believed pose), metres."""
    world = transform_points(frame.points[:, :3].astype(np.float64), pose_to_matrix(frame.pose))
    return np.asarray(world, dtype=np.float64)


def _draw(
    ax: Axes,
    frames: Mapping[str, Frame],
    clouds: Mapping[str, npt.NDArray[np.float64]],
    labels: Sequence[Label],
    colours: Mapping[str, tuple[float, float, float, float]],
    min_points: int,
    style: _Style,
) -> list[tuple[float, float]]:
    """Each cloud of ``clouds`` (world frame; the vehicles in that order), its vehicle's marker
    and id, then the GT boxes; returns the vehicles' positions (x, y)."""
    centres = []
    for vid, world in clouds.items():
        frame = frames[vid]
        low = world[:, 2] < _GROUND_Z
        ax.scatter(world[low, 0], world[low, 1], s=0.05, color=colours[vid], alpha=0.15, lw=0)
        ax.scatter(
            world[~low, 0],
            world[~low, 1],
            s=1.2,
            color=colours[vid],
            alpha=0.8,
            lw=0,
            label=f"{vid} ({len(frame.points):,} pts)" if style.legend else None,
        )
        x, y, yaw = frame.pose[0], frame.pose[1], frame.pose[5]
        centres.append((x, y))
        ax.plot(
            x,
            y,
            marker=(3, 0, np.degrees(yaw) - 90),
            markersize=style.marker,
            color=colours[vid],
            markeredgecolor="black",
            zorder=5,
        )
        ax.annotate(
            vid,
            (x, y),
            xytext=(style.offset, style.offset),
            textcoords="offset points",
            fontsize=style.font,
            weight="bold",
            color="black",
            zorder=6,
        )

    for label in labels:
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
    return centres


def _gt_legend(ax: Axes) -> None:
    for k, text in ((0, "seen by none"), (1, "seen by 1 vehicle"), (2, "seen by 2+ vehicles")):
        ax.plot([], [], color=_SEEN_COLOURS[k], lw=2, label=f"GT box, {text}")


def _finish(ax: Axes, title: str, legend: bool = True) -> None:
    ax.set_aspect("equal")
    ax.set_xlabel("world x / east (m)")
    ax.set_ylabel("world y / north (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(loc="upper right", markerscale=12, fontsize=9, framealpha=0.9)


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
