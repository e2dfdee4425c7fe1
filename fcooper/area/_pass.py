"""One capture slot's area pass, from the uploads to every vehicle's answer
(:mod:`fcooper.area`)."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import torch

from fcooper.area._features import (
    _empty_input,
    _offsets,
    _placed_voxels,
    _positions,
    _seen_by,
    _shifted,
    _subset,
)
from fcooper.area._tiles import (
    Area,
    Box,
    Matrix,
    TileName,
    _clusters,
    _cross_tile_dedup,
    _keep_mask,
    _plans,
    in_box,
    receptive_radius,
    tile_detector,
)
from fcooper.codec import BoxesPayload, WireFrame
from fcooper.edge import (
    MODES,
    EdgeResult,
    FusionSettings,
    check_model,
    check_values,
    finish,
    fuse,
    fuse_and_detect,
    fusion_input,
    pose_trusted,
)
from fcooper.footprint import OWN_SHARE, Footprint
from fcooper.geometry import (
    bev_overlap,
    invert,
    pose_to_matrix,
    transform_boxes,
    transform_points,
)
from fcooper.model import Detections, Detector
from fcooper.model.nms import nms_vote
from fcooper.vehicle import Stopwatch


@dataclass(frozen=True)
class AreaAnswer(EdgeResult):
    """One vehicle's answer from the area pass: :class:`EdgeResult` (boxes in its LiDAR frame
    and the world's, its fused neighbours: the uploads that share a tile with it) and, per box,
    ``seen_by``: the ids of the uploads with features under it."""

    seen_by: tuple[tuple[str, ...], ...] = ()


@dataclass(frozen=True)
class AreaResult:
    """One slot's area pass.

    boxes:   (M, 7) float64 every box of the area pass, world frame; scores (M,) (a vehicle
             answered per receiver has its boxes in its answer only).
    seen_by: per box, the uploads with features under it.
    tiles:   the tiles that ran: lattice indices ``(i, j)``, or ``(c,)`` the crop over cluster
             ``c`` of uploads (``(c, i, j)``: a tile of a cluster too long for one crop).
    answers: per vehicle id, its :class:`AreaAnswer`.
    times:   seconds per stage over the slot: ``place``, then the tiles' ``fuse``, ``middle``
             (VFF, raw), ``voxelize``/``vfe`` (raw), ``rpn``, ``nms``, ``refine``, ``shift``
             (VFF, SFF), then ``dedup``, ``answer`` and ``per_receiver`` (the vehicles
             answered per receiver, when there are any).
    """

    boxes: npt.NDArray[np.float64]
    scores: npt.NDArray[np.float64]
    seen_by: tuple[tuple[str, ...], ...]
    tiles: tuple[TileName, ...]
    answers: dict[str, AreaAnswer]
    times: dict[str, float] = field(default_factory=dict)


def _split(
    detector: Detector,
    uploads: Sequence[WireFrame],
    area: Area,
    settings: FusionSettings,
    model: str | None,
) -> tuple[list[WireFrame], list[WireFrame]]:
    """The uploads whose data joins the area pass (a trusted pose, a kind the area fuses),
    and those answered per receiver: an untrusted pose, another kind, or a position outside
    the area's extent (its data, inside the area, still joins; its range is not the area's
    to answer)."""
    joined, alone = [], []
    T_area_world = invert(area.matrix(0.0))
    for frame in uploads:
        check_model(detector, frame, model)
        check_values(frame)
        x, y = transform_points(np.array([frame.pose[:3]]), T_area_world)[0, :2]
        e = area.extent
        fused = pose_trusted(frame, settings.pose_gate) and frame.kind in area.kinds
        if fused:
            joined.append(frame)
        if not fused or (e is not None and not (e[0] <= x < e[2] and e[1] <= y < e[3])):
            alone.append(frame)
    return joined, alone


@torch.no_grad()
def fuse_area(
    detector: Detector,
    uploads: Sequence[WireFrame],
    area: Area | None = None,
    settings: FusionSettings | None = None,
    *,
    model: str | None = None,
    focus: Collection[str] | None = None,
) -> AreaResult:
    """One capture slot's uploads -> the area's boxes and every vehicle's answer (the steps of
    the module docstring). ``uploads``: one frame per vehicle, of one slot; several kinds may
    mix (each kind is its own pass: a VFF table cannot join an SFF map). ``model`` and the
    errors as in :func:`fcooper.edge.fuse_and_detect`.

    ``focus``: vehicle ids whose answers are wanted (uploads that came after their slot's
    pass). The pass then covers only the window of their detection ranges (its bounding box in
    the area frame), with every upload's features within the receptive radius of it: the boxes
    centred in the window are those a pass over everything gives there, at the cost of the
    window; answered are the vehicles whose whole range lies in it (the focus ones among
    them), and the result holds the window's boxes only."""
    area = area or Area()
    settings = settings or FusionSettings()
    detector.eval()
    clock = Stopwatch()
    joined, alone = _split(detector, uploads, area, settings, model)
    window, wanted = None, {f.vehicle_id for f in uploads}
    if focus is not None:  # the vehicles answered: those whose whole range lies in the window
        window = _window(detector, [f for f in uploads if f.vehicle_id in focus], area)
        if window is None:
            return AreaResult(np.zeros((0, 7)), np.zeros(0), (), (), {}, clock.times)
        ranges = {f.vehicle_id: _range_box(detector, f, area) for f in uploads}
        wanted = {v for v, r in ranges.items() if _within(r, window)}
        alone = [f for f in alone if f.vehicle_id in wanted]
        # VFF and SFF elements lie in their grid: an upload whose grid stays farther than the
        # receptive radius from the window has nothing for it (raw points reach beyond)
        reach = _grown(detector, window)
        joined = [
            f
            for f in joined
            if f.kind not in ("voxel", "spatial") or _overlap(ranges[f.vehicle_id], reach)
        ]
    boxes: list[Matrix] = []
    scores: list[npt.NDArray[np.float64]] = []
    seen: list[tuple[str, ...]] = []
    answers: dict[str, AreaAnswer] = {}
    ran: list[TileName] = []
    apart: list[WireFrame] = []  # answered in their own frame, alone
    for kind in dict.fromkeys(f.kind for f in joined):
        group = [f for f in joined if f.kind == kind]
        kind_boxes, kind_scores, tiles, shared, isolated = _pass(
            detector, group, area, clock, window
        )
        isolated = [f for f in isolated if f.vehicle_id in wanted]
        apart += [f for f in isolated if not any(f is a for a in alone)]
        ran += [t for t in tiles if t not in ran]
        poses = [pose_to_matrix(np.asarray(f.pose)) for f in group]
        with clock.stage("answer"):
            kind_seen = _seen_by(kind_boxes, group, poses, detector)
            partners = _partners(group, shared)
            own = _on_footprints(kind_boxes, poses, settings.own_footprint)
            for v, (frame, T_world_r) in enumerate(zip(group, poses, strict=True)):
                if frame.vehicle_id not in wanted or any(frame is f for f in (*alone, *apart)):
                    continue
                answers[frame.vehicle_id] = _answer(
                    detector, frame, T_world_r, kind_boxes, kind_scores, kind_seen, shared,
                    partners, None if own is None else own[:, v],
                )  # fmt: skip
        boxes.append(kind_boxes)
        scores.append(kind_scores)
        seen += kind_seen
    for frame in (*alone, *apart):  # per receiver: with the others, or alone if apart
        others = [] if any(frame is f for f in apart) else [f for f in uploads if f is not frame]
        with clock.stage("per_receiver"):
            result = fuse_and_detect(detector, frame, others, settings, model=model)
        answers[frame.vehicle_id] = AreaAnswer(**vars(result))
    return AreaResult(
        np.concatenate(boxes) if boxes else np.zeros((0, 7)),
        np.concatenate(scores) if scores else np.zeros(0),
        tuple(seen),
        tuple(ran),
        answers,
        clock.times,
    )


def _range_box(detector: Detector, frame: WireFrame, area: Area) -> Box:
    """The bounding box of ``frame``'s detection range (its BEV grid) in the area frame."""
    lo, hi = detector.config.grid.range_min, detector.config.grid.range_max
    corners = np.array([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0], [lo[0], hi[1], 0]])
    T = invert(area.matrix(0.0)) @ pose_to_matrix(np.asarray(frame.pose))
    xy = transform_points(corners, T)[:, :2]
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    return float(x0), float(y0), float(x1), float(y1)


def _window(detector: Detector, frames: Sequence[WireFrame], area: Area) -> Box | None:
    """The bounding box of ``frames``' detection ranges; None without frames."""
    boxes = np.array([_range_box(detector, f, area) for f in frames]).reshape(-1, 4)
    if not len(boxes):
        return None
    lo, hi = boxes[:, :2].min(axis=0), boxes[:, 2:].max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _grown(detector: Detector, box: Box) -> Box:
    """``box`` grown by the receptive radius (:func:`receptive_radius`): the features a box
    centred in it can read."""
    grow = receptive_radius(detector) * detector.config.grid.voxel_size[0]
    return box[0] - grow, box[1] - grow, box[2] + grow, box[3] + grow


def _within(inner: Box, outer: Box) -> bool:
    eps = 1e-6
    return (
        inner[0] >= outer[0] - eps
        and inner[1] >= outer[1] - eps
        and inner[2] <= outer[2] + eps
        and inner[3] <= outer[3] + eps
    )


def _overlap(a: Box, b: Box) -> bool:
    return a[0] < b[2] and a[2] > b[0] and a[1] < b[3] and a[3] > b[1]


def _pass(
    detector: Detector,
    group: Sequence[WireFrame],
    area: Area,
    clock: Stopwatch,
    window: Box | None = None,
) -> tuple[
    Matrix, npt.NDArray[np.float64], list[TileName], dict[str, set[TileName]], list[WireFrame]
]:
    """One kind's area pass: world boxes (M, 7), scores (M,), the tiles that ran, per upload
    the tiles its elements reached, and the uploads left to answer per receiver: those whose
    data lie apart from everyone's (in their own frame, alone, they are exactly the single
    vehicle; in a crop of their own they would be moved for nothing). ``window`` (area
    frame): only the boxes centred in it, from the features within the receptive radius of it
    (one crop over them)."""
    cfg = detector.config
    z = area.z if area.z is not None else float(np.median([f.pose[2] for f in group]))
    T_world_area = area.matrix(z)
    T_area_world = invert(T_world_area)
    links = [T_area_world @ pose_to_matrix(np.asarray(f.pose)) for f in group]
    kind = group[0].kind
    if kind == "boxes":  # late fusion: no map, one NMS and vote over the area
        with clock.stage("fuse"):
            moved = [
                transform_boxes(f.payload.boxes.astype(np.float64), T)
                for f, T in zip(group, links, strict=True)
                if isinstance(f.payload, BoxesPayload)
            ]
            every = np.concatenate(moved)
            every_scores = np.concatenate(
                [f.payload.scores for f in group if isinstance(f.payload, BoxesPayload)]
            )
            kept_boxes, kept_scores = nms_vote(
                torch.from_numpy(every),
                torch.from_numpy(every_scores).double(),
                cfg.nms_iou,
                cfg.vote_iou,
            )
        world = transform_boxes(kept_boxes.numpy(), T_world_area)
        return (
            world,
            kept_scores.numpy().astype(np.float64),
            [],
            {f.vehicle_id: set() for f in group},
            [],
        )
    with clock.stage("place"):
        elements: list[Matrix] = [
            transform_points(_positions(f, detector), T).astype(np.float64)
            for f, T in zip(group, links, strict=True)
        ]  # (E, 3) each upload's elements in the area frame
        places = [e[:, :2] for e in elements]
        reach = None
        if window is not None:  # the window grown by the receptive radius: one crop of it
            reach = _grown(detector, window)
            near = [n for n, xy in enumerate(places) if in_box(xy, reach).any()]
            clusters = [near] if near else []
        elif area.tile_cells is None:
            clusters = _clusters(detector, places)
        else:
            clusters = []
        isolated = [group[c[0]] for c in clusters if len(c) == 1]
        plans = _plans(detector, area, places, [c for c in clusters if len(c) > 1], reach)
        shared: dict[str, set[TileName]] = {f.vehicle_id: set() for f in group}
        for plan in plans:
            for n, _ in plan.members:
                shared[group[n].vehicle_id].add(plan.name)
        # VFF with tol 0 puts a voxel in the one cell its centre falls in: every upload's
        # voxels are placed at once by their moved centres (the same cells VFF would pick)
        placed = kind == "voxel" and area.tol == 0
        tables = [fusion_input(f.payload) for f in group] if placed else []
    boxes: list[Matrix] = []
    scores: list[npt.NDArray[np.float64]] = []
    owner: list[npt.NDArray[np.int64]] = []
    seams: list[npt.NDArray[np.bool_]] = []
    for t, plan in enumerate(plans):
        lattice, key, members = plan.lattice, plan.key, plan.members
        tile_det = tile_detector(detector, lattice.cells)
        tile_grid = tile_det.config.grid
        cx, cy = lattice.centre(key)
        T_area_tile = pose_to_matrix(np.array([cx, cy, 0.0, 0.0, 0.0, 0.0]))
        T_tile_area = invert(T_area_tile)
        centre = np.array([cx, cy, 0.0])
        if placed:
            with clock.stage("fuse"):
                table = _placed_voxels(
                    [(tables[n], elements[n][index] - centre, index) for n, index in members],
                    tile_grid,
                )
            with clock.stage("middle"):
                spatial = tile_det.spatial_features([table])
        else:
            senders = [(_subset(group[n], index), T_tile_area @ links[n]) for n, index in members]
            spatial = fuse(
                tile_det,
                kind,
                _empty_input(tile_det, kind),  # type: ignore[arg-type]
                senders,
                tol=area.tol,
                clock=clock,
                sender_grid=cfg.grid,
            )
        sensors = torch.tensor(np.array([(T_tile_area @ links[n])[:2, 3] for n, _ in members]))
        found = finish(tile_det, spatial, clock, sensors)
        local = found.boxes.double().cpu().numpy()
        if kind in ("voxel", "spatial"):
            with clock.stage("shift"):
                xy = np.concatenate(
                    [
                        (elements[n][index] if kind == "voxel" else elements[n])[:, :2]
                        for n, index in members
                    ]
                )
                local = _shifted(local, _offsets(xy - centre[:2], tile_grid), tile_grid)
        keep, seam = _keep_mask(local, key, lattice, plan.ran)
        if window is not None:
            keep &= in_box(local[:, :2] + np.array([cx, cy]), window)
        boxes.append(transform_boxes(local[keep], T_world_area @ T_area_tile))
        scores.append(found.scores.double().cpu().numpy()[keep])
        owner.append(np.full(int(keep.sum()), t))
        seams.append(seam[keep])
    if not plans:
        return np.zeros((0, 7)), np.zeros(0), [], shared, isolated
    with clock.stage("dedup"):
        world = np.concatenate(boxes)
        world_scores = np.concatenate(scores)
        index = _cross_tile_dedup(
            world, world_scores, np.concatenate(owner), np.concatenate(seams), cfg.nms_iou
        )
        order = index[np.argsort(-world_scores[index], kind="stable")]
    return world[order], world_scores[order], [p.name for p in plans], shared, isolated


def _partners(
    group: Sequence[WireFrame], shared: dict[str, set[TileName]]
) -> dict[frozenset[TileName], tuple[str, ...]]:
    """Per set of tiles that some vehicle's data reached, the uploads (in group order) that
    share one of them; for a vehicle whose data reached none, every upload."""
    out: dict[frozenset[TileName], tuple[str, ...]] = {}
    for tiles in {frozenset(t) for t in shared.values()}:
        out[tiles] = tuple(f.vehicle_id for f in group if tiles & shared[f.vehicle_id] or not tiles)
    return out


def _on_footprints(
    boxes: Matrix, poses: Sequence[Matrix], footprint: Footprint | None
) -> npt.NDArray[np.bool_] | None:
    """``(M, V)``: which world ``boxes (M, 7)`` lie on vehicle ``v``'s own ``footprint`` at
    ``poses[v]`` (``T_world_r``), as :func:`fcooper.footprint.on_footprint` decides in its
    frame: every vehicle at once, one clipping of the few boxes near a footprint."""
    if footprint is None:
        return None
    if not len(boxes) or not len(poses):
        return np.zeros((len(boxes), len(poses)), dtype=bool)
    T = np.stack(poses)  # (V, 4, 4)
    body = footprint.box()
    centre = T[:, :3, :3] @ body[:3] + T[:, :3, 3]  # (V, 3)
    yaw = np.arctan2(T[:, 1, 0], T[:, 0, 0])
    prints = np.column_stack(
        [centre, np.tile(body[3:6], (len(poses), 1)), yaw + body[6]]
    )  # (V, 7) the footprints in the world
    return bev_overlap(boxes, prints) >= OWN_SHARE


def _answer(
    detector: Detector,
    frame: WireFrame,
    T_world_r: Matrix,
    boxes: Matrix,
    scores: npt.NDArray[np.float64],
    seen: Sequence[tuple[str, ...]],
    shared: dict[str, set[TileName]],
    partners: dict[frozenset[TileName], tuple[str, ...]],
    own: npt.NDArray[np.bool_] | None,
) -> AreaAnswer:
    """The area's boxes centred in the vehicle's detection range, in its frame, but those on
    its own footprint (``own``, :func:`_on_footprints`: the vehicle itself); its fused
    neighbours: ``partners`` of its tiles (:func:`_partners`) but itself."""
    local = transform_boxes(boxes, invert(T_world_r)) if len(boxes) else np.zeros((0, 7))
    inside = detector.config.grid.in_bev_range(torch.from_numpy(local)).numpy()
    if own is not None:
        inside &= ~own
    index = np.flatnonzero(inside)
    fused = tuple(v for v in partners[frozenset(shared[frame.vehicle_id])] if v != frame.vehicle_id)
    detections = Detections(
        torch.from_numpy(local[index]).float(), torch.from_numpy(scores[index]).float()
    )
    return AreaAnswer(
        detections,
        boxes[index],
        MODES[frame.kind],
        fused,
        (),
        {},
        tuple(seen[int(i)] for i in index),
    )
