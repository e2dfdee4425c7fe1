"""Which cars a detector misses: recall by parked or moving, bumper gap, range and height.

AP folds precision and recall into one number; a detector shipped to real streets is judged by
the cars it does not find. For every ground-truth car of a receiver sample (own truth, the
receiver's LiDAR frame) :func:`car_records` notes what it is and whether a detection at score >=
``min_score`` matched it (BEV IoU 0.5 and 0.7, each detection matched at most once, best score
first, as :func:`fcooper.lab.metrics.match_frame` does):

- ``parked``: the car stands still over its scene's captures (its label's world box moves less
  than :data:`PARKED_MOVE_M` from the first to the last capture); None where a directory has
  only one labelled capture (KITTI);
- ``gap``: the bumper gap to the nearest vehicle in its row (same heading within 20 deg, centre
  lines within 1 m), metres; ``inf`` without one;
- ``range``: BEV distance from the receiver's sensor; ``height``: the box's height.

:func:`recall_table` groups the records into the bins of :data:`BINS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fcooper.frames import FrameSource
from fcooper.geometry import invert, pose_to_matrix, transform_boxes
from fcooper.lab.metrics import IOU_FUNCTIONS, match_frame
from fcooper.lab.samples import Sample

__all__ = [
    "BINS",
    "PARKED_MOVE_M",
    "CarRecord",
    "RecallRow",
    "car_records",
    "parked_ids",
    "recall_table",
]

#: A label whose world box moves less than this over its scene is a parked car (metres).
PARKED_MOVE_M = 0.1
_VEHICLES = ("car", "van", "truck")
_ROW_YAW = math.radians(20.0)
_ROW_OFFSET_M = 1.0

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class CarRecord:
    """One ground-truth car of one receiver sample and whether it was found."""

    scenario: str
    lidar: str
    range_m: float
    height_m: float
    gap_m: float
    parked: bool | None
    found: dict[float, bool]  # IoU threshold -> matched at score >= min_score


def parked_ids(source: FrameSource) -> set[str] | None:
    """Label ids of the vehicles that stand still from ``source``'s first labelled capture to
    its last (world frame); None with fewer than two labelled captures."""
    labelled = [i for i in source.indices() if source.has_labels(i)]
    if len(labelled) < 2:
        return None
    first = {lb.id: lb.box for lb in source.labels(labelled[0]) or ()}
    last = {lb.id: lb.box for lb in source.labels(labelled[-1]) or ()}
    return {
        k
        for k, box in first.items()
        if k in last and float(np.hypot(*(last[k][:2] - box[:2]))) < PARKED_MOVE_M
    }


def _row_gaps(cars: Array, others: Array) -> Array:
    """``(G,)`` bumper gap of each of ``cars (G, 7)`` to the nearest of ``others (O, 7)`` in its
    row (same frame); ``inf`` where none is. ``others`` may contain the cars themselves."""
    out = np.full(len(cars), np.inf)
    for k, g in enumerate(cars):
        c, s = math.cos(g[6]), math.sin(g[6])
        d = others[:, :2] - g[:2]
        along, across = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
        dyaw = np.abs((others[:, 6] - g[6] + np.pi / 2) % np.pi - np.pi / 2)
        row = (dyaw < _ROW_YAW) & (np.abs(across) < _ROW_OFFSET_M) & (np.abs(along) > 0.5)
        if row.any():
            gaps = np.abs(along[row]) - (g[3] + others[row, 3]) / 2
            out[k] = max(0.0, float(gaps.min()))
    return out


def car_records(
    sample: Sample,
    boxes: Array,
    scores: npt.NDArray[np.float64],
    parked: set[str] | None,
    min_score: float = 0.5,
) -> list[CarRecord]:
    """A :class:`CarRecord` per ground-truth car of ``sample`` (its ``gt_boxes``), judged
    against ``boxes (D, 7)`` and ``scores (D,)`` in the receiver's LiDAR frame."""
    gt = sample.gt_boxes
    if not len(gt):
        return []
    keep = scores >= min_score
    found = {}
    for thr in (0.5, 0.7):
        m = match_frame(boxes[keep], scores[keep], gt, thr, IOU_FUNCTIONS["bev"])
        found[thr] = np.isin(np.arange(len(gt)), m.matched[m.matched >= 0])
    T_r_world = invert(pose_to_matrix(sample.receiver.true_pose))
    vehicles = [lb for lb in sample.labels if lb.cls in _VEHICLES]
    world = np.stack([lb.box for lb in vehicles]) if vehicles else np.zeros((0, 7))
    local = transform_boxes(world, T_r_world) if len(world) else world
    gaps = _row_gaps(gt, local)
    ids = _ids_of(gt, local, [lb.id for lb in vehicles])
    return [
        CarRecord(
            sample.scenario,
            sample.lidar,
            float(np.hypot(g[0], g[1])),
            float(g[5]),
            float(gaps[k]),
            None if parked is None else ids[k] in parked,
            {thr: bool(found[thr][k]) for thr in found},
        )
        for k, g in enumerate(gt)
    ]


def _ids_of(gt: Array, local: Array, ids: Sequence[str]) -> list[str | None]:
    """The label id of each ground-truth box (the vehicle label at its centre)."""
    out: list[str | None] = []
    for g in gt:
        d = np.hypot(local[:, 0] - g[0], local[:, 1] - g[1]) if len(local) else np.zeros(0)
        out.append(ids[int(np.argmin(d))] if len(d) and d.min() < 1e-3 else None)
    return out


def _binned(value: float, edges: Sequence[tuple[float, str]]) -> str:
    """The label of the first ``(upper edge, label)`` that ``value`` is below."""
    return next(label for hi, label in edges if value < hi)


_RANGES = ((10.0, "< 10 m"), (20.0, "10-20 m"), (32.0, "20-32 m"), (math.inf, ">= 32 m"))
_GAPS = ((1.0, "< 1 m"), (1.5, "1-1.5 m"), (2.0, "1.5-2 m"), (3.0, "2-3 m"), (math.inf, ">= 3 m"))
_HEIGHTS = ((1.5, "< 1.5 m"), (1.7, "1.5-1.7 m"), (math.inf, ">= 1.7 m"))


def _gap_bin(r: CarRecord) -> str:
    return "none in its row" if math.isinf(r.gap_m) else _binned(r.gap_m, _GAPS)


def _parked_bin(r: CarRecord) -> str:
    return "unknown" if r.parked is None else ("parked" if r.parked else "moving")


#: The groupings of :func:`recall_table`: name -> the bin of a record.
BINS: dict[str, Callable[[CarRecord], str]] = {
    "all": lambda r: "all",
    "parked": _parked_bin,
    "bumper gap": _gap_bin,
    "range": lambda r: _binned(r.range_m, _RANGES),
    "height": lambda r: _binned(r.height_m, _HEIGHTS),
}


@dataclass(frozen=True)
class RecallRow:
    """Recall of one bin: ``cars`` in it, the share found at IoU 0.5 and 0.7."""

    grouping: str
    bin: str
    cars: int
    recall: dict[float, float]


def recall_table(records: Iterable[CarRecord]) -> list[RecallRow]:
    """Per grouping of :data:`BINS` and per bin (in a fixed order), the recall."""
    records = list(records)
    rows = []
    for grouping, key in BINS.items():
        groups: dict[str, list[CarRecord]] = {}
        for r in records:
            groups.setdefault(key(r), []).append(r)
        for name in sorted(groups, key=_bin_order):
            group = groups[name]
            rows.append(
                RecallRow(
                    grouping,
                    name,
                    len(group),
                    {t: sum(r.found[t] for r in group) / len(group) for t in (0.5, 0.7)},
                )
            )
    return rows


def _bin_order(name: str) -> tuple[float, str]:
    """Bins in reading order: by their first number, words last."""
    head = name.lstrip("<>= ").split(" ")[0].split("-")[0]
    try:
        value = float(head)
    except ValueError:
        return (math.inf, name)
    return (value + {"<": -0.5, ">": 0.5}.get(name[0], 0.0), name)
