"""The edge side of the seam: a receiver's payload + its neighbours' -> boxes (paper Fig. 3).

The payload's kind fixes the fusion (README.md, the seam): ``voxel`` -> VFF, then middle layers and
RPN; ``spatial`` -> SFF, then RPN; ``points`` -> raw fusion (Cooper), then the whole detector;
``boxes`` -> late fusion. Neighbours are aligned with the poses the vehicles *report*
(``WireFrame.pose``), as an edge must.

:func:`select_neighbours` says which of the other vehicles' latest frames may be fused into a
receiver's, and why each of the others is not (:data:`SKIP_REASONS`):

- ``own_id``: the receiver's own earlier frame;
- ``kind``: another payload kind than the receiver's (a VFF table cannot join an SFF map);
- ``model``: made by another model, grid or channel count (:func:`check_frame`);
- ``pose_gate``: its reported pose sigma, or the receiver's, is worse than the gate (beyond
  0.2-0.5 m or 0.5-1 degree fusion scores below the single vehicle: robustness.md); a frame
  that reports no sigma passes;
- ``range``: farther than ``comm_range`` from the receiver (reported poses);
- ``skew``: captured more than ``max_skew`` seconds from the receiver;
- ``limit``: fusable, but farther than the ``max_neighbours`` nearest that are (memory and
  time per fusion grow with the neighbours fused; on a busy road an edge bounds them).

:func:`fuse_and_detect` checks the receiver's frame and every neighbour's it fuses (finite pose
and values, the same model) before any fusion, fuses, finishes detection one timed stage at a
time and returns the boxes in the receiver's LiDAR frame and in the world frame. The vehicle
side is :mod:`fcooper.vehicle`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
import torch

from fcooper.codec import (
    BoxesPayload,
    Payload,
    PointsPayload,
    SpatialPayload,
    VoxelPayload,
    WireFrame,
)
from fcooper.errors import ConfigError, InputError, ModelMismatchError
from fcooper.footprint import DEFAULT_FOOTPRINT, Footprint, drop_own
from fcooper.fusion import late_boxes, raw_points, sff, vff
from fcooper.geometry import pose_to_matrix, relative_transform, transform_boxes
from fcooper.model import Detections, Detector, VoxelFeatures
from fcooper.vehicle import Stopwatch, check_points
from fcooper.voxel import VoxelGrid

__all__ = [
    "MODES",
    "SKIP_REASONS",
    "EdgeResult",
    "FusionSettings",
    "SentMap",
    "Skipped",
    "check_frame",
    "check_model",
    "check_values",
    "finish",
    "fuse",
    "fuse_and_detect",
    "fusion_input",
    "pose_trusted",
    "select_neighbours",
]

SKIP_REASONS = ("own_id", "kind", "model", "pose_gate", "range", "skew", "limit")
# The fusion each payload kind gets (paper §3: VFF, SFF; baselines raw and late).
MODES = {"voxel": "vff", "spatial": "sff", "points": "raw", "boxes": "late"}

Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class FusionSettings:
    """Knobs of the edge's fusion step.

    tol:        VFF boundary tolerance in metres (paper §3.1 cases b-d).
    comm_range: neighbours farther than this (metres, reported poses) are not fused.
    max_skew:   neighbours captured more than this many seconds apart are not fused.
    pose_gate:  (metres, degrees) or None: a neighbour is not fused when its reported pose
                sigma or the receiver's exceeds either.
    max_neighbours: fuse at most this many (the nearest, reported poses); None: all.
    own_footprint: the receiver's own body around its sensor; detections on it are the
                receiver itself and are dropped (:mod:`fcooper.footprint`); None keeps them
                (a roadside unit, which carries no car).
    """

    tol: float = 0.1
    comm_range: float = 100.0
    max_skew: float = 0.05
    pose_gate: tuple[float, float] | None = None
    max_neighbours: int | None = None
    own_footprint: Footprint | None = DEFAULT_FOOTPRINT

    def __post_init__(self) -> None:
        values = (self.tol, self.comm_range, self.max_skew, *(self.pose_gate or ()))
        if not all(math.isfinite(v) and v >= 0 for v in values):
            raise ConfigError(f"fusion settings must be finite and >= 0, got {self}")
        if self.max_neighbours is not None and self.max_neighbours < 0:
            raise ConfigError(f"max_neighbours must be >= 0 or None, got {self.max_neighbours}")


@dataclass(frozen=True)
class Skipped:
    """A neighbour that was not fused: its id, one of :data:`SKIP_REASONS`, and the numbers."""

    vehicle_id: str
    reason: str
    detail: str


@dataclass(frozen=True)
class EdgeResult:
    """One receiver's fused detection.

    detections:  boxes (N, 7) and scores (N,), the receiver's LiDAR frame (reported pose).
    world_boxes: (N, 7) float64 the same boxes in the world frame.
    mode:        ``vff`` | ``sff`` | ``raw`` | ``late`` (from the payload kind).
    fused:       ids of the neighbours fused in; skipped: the others, with the reason.
    times:       seconds per stage that ran: ``fuse``, ``voxelize``/``vfe`` (raw), ``middle``
                 (VFF, raw), ``rpn``, ``nms`` (decoding, NMS and voting), ``refine``.
    """

    detections: Detections
    world_boxes: npt.NDArray[np.float64]
    mode: str
    fused: tuple[str, ...]
    skipped: tuple[Skipped, ...]
    times: dict[str, float]


def check_frame(detector: Detector, frame: WireFrame, model: str | None = None) -> None:
    """Refuse a frame ``detector`` cannot use: :class:`ModelMismatchError` for another ``model``
    id (when given), grid or channel count (:func:`check_model`); :class:`InputError` for a
    non-finite pose, pose sigma or payload value (:func:`check_values`)."""
    check_model(detector, frame, model)
    check_values(frame)


def check_model(detector: Detector, frame: WireFrame, model: str | None = None) -> None:
    """:class:`ModelMismatchError` unless ``frame`` was made by ``model`` (when given) on
    ``detector``'s grid with its channel count. Reads shapes only."""
    cfg = detector.config
    if model is not None and frame.model != model:
        raise ModelMismatchError("model", model, frame.model)
    payload = frame.payload
    nx, ny, _ = cfg.grid.grid_size
    if isinstance(payload, VoxelPayload):
        _expect("grid", cfg.grid.grid_size, tuple(payload.grid))
        _expect("channels", cfg.voxel_channels, payload.features.shape[1])
    elif isinstance(payload, SpatialPayload):
        _expect("grid", (nx, ny), tuple(payload.grid))
        _expect("channels", cfg.spatial_channels, payload.num_channels)


def check_values(frame: WireFrame) -> None:
    """:class:`InputError` naming the field if ``frame``'s pose, pose sigma or payload holds a
    non-finite value (decoded frames never do; frames built in memory may). One scan."""
    if not np.isfinite(np.asarray(frame.pose, dtype=np.float64)).all():
        raise InputError("pose", f"{frame.vehicle_id}: non-finite value")
    sigma = frame.pose_sigma
    if sigma is not None and not np.isfinite(np.asarray(sigma, dtype=np.float64)).all():
        raise InputError("pose_sigma", f"{frame.vehicle_id}: non-finite value")
    for name, values in _arrays(frame.payload):
        if not np.isfinite(values).all():
            raise InputError(name, f"{frame.vehicle_id}: non-finite value")


def _expect(field: str, expected: object, got: object) -> None:
    if expected != got:
        raise ModelMismatchError(field, expected, got)


def _arrays(payload: Payload) -> list[tuple[str, npt.NDArray[np.float32]]]:
    if isinstance(payload, VoxelPayload | SpatialPayload):
        return [("feats", payload.features)]
    if isinstance(payload, PointsPayload):
        return [("points", payload.points)]
    return [("boxes", payload.boxes), ("scores", payload.scores)]


def pose_trusted(frame: WireFrame, gate: tuple[float, float] | None) -> bool:
    """Whether ``frame``'s reported pose sigma passes ``gate`` (m, deg); no gate or no
    sigma passes."""
    sigma = frame.pose_sigma
    if gate is None or sigma is None:
        return True
    return sigma[0] <= gate[0] and sigma[1] <= gate[1]


def select_neighbours(
    detector: Detector,
    receiver: WireFrame,
    others: Sequence[WireFrame],
    settings: FusionSettings,
    model: str | None = None,
) -> tuple[list[WireFrame], list[Skipped]]:
    """The frames of ``others`` that may be fused into ``receiver``'s, in the order given, and
    every other one with its reason (the first that applies, in :data:`SKIP_REASONS` order;
    ``limit`` last, over the fusable ones: all but the ``max_neighbours`` nearest)."""
    kept: list[WireFrame] = []
    skipped: list[Skipped] = []
    receiver_trusted = pose_trusted(receiver, settings.pose_gate)
    for frame in others:
        reason, detail = _skip_reason(detector, receiver, frame, settings, model, receiver_trusted)
        if reason is None:
            kept.append(frame)
        else:
            skipped.append(Skipped(frame.vehicle_id, reason, detail))
    limit = settings.max_neighbours
    if limit is not None and len(kept) > limit:
        nearest = sorted(kept, key=lambda f: _distance(receiver, f))  # stable: ties keep order
        dropped = {id(f) for f in nearest[limit:]}
        for frame in nearest[limit:]:
            detail = (
                f"{_distance(receiver, frame):.1f} m away; the {limit} nearest of "
                f"{len(kept)} fusable are fused"
            )
            skipped.append(Skipped(frame.vehicle_id, "limit", detail))
        kept = [f for f in kept if id(f) not in dropped]
    return kept, skipped


def _distance(receiver: WireFrame, frame: WireFrame) -> float:
    """Metres between the two reported positions in the ground plane."""
    return math.hypot(frame.pose[0] - receiver.pose[0], frame.pose[1] - receiver.pose[1])


def _skip_reason(
    detector: Detector,
    receiver: WireFrame,
    frame: WireFrame,
    settings: FusionSettings,
    model: str | None,
    receiver_trusted: bool,
) -> tuple[str | None, str]:
    if frame.vehicle_id == receiver.vehicle_id:
        return "own_id", "the receiver's own frame"
    if frame.kind != receiver.kind:
        return "kind", f"{frame.kind} payload, the receiver sent {receiver.kind}"
    try:
        check_model(detector, frame, model)
    except ModelMismatchError as exc:
        return "model", str(exc)
    gate = settings.pose_gate
    if gate is not None and not receiver_trusted:
        return "pose_gate", f"the receiver's pose sigma {receiver.pose_sigma} exceeds {gate}"
    if not pose_trusted(frame, gate):
        return "pose_gate", f"pose sigma {frame.pose_sigma} exceeds {gate}"
    distance = _distance(receiver, frame)
    if distance > settings.comm_range:
        return "range", f"{distance:.1f} m away, range {settings.comm_range:g} m"
    skew = abs(frame.t - receiver.t)
    if skew > settings.max_skew:
        when = "before" if frame.t < receiver.t else "after"
        limit = settings.max_skew * 1e3
        return "skew", f"captured {skew * 1e3:.0f} ms {when} the receiver, limit {limit:.0f} ms"
    return None, ""


@torch.no_grad()
def fuse_and_detect(
    detector: Detector,
    receiver: WireFrame,
    others: Sequence[WireFrame] = (),
    settings: FusionSettings | None = None,
    *,
    model: str | None = None,
) -> EdgeResult:
    """Fuse ``receiver``'s payload with those of ``others`` it may be fused with
    (:func:`select_neighbours`) and finish detection.

    model: the edge's model id (``LoadedWeights.model_id``); when given, a receiver frame of
    another model raises :class:`ModelMismatchError` and a neighbour's is skipped. Grid and
    channel counts are always checked against ``detector``. Raises :class:`InputError` for a
    non-finite pose or value in the receiver's frame or a neighbour's that would be fused,
    before anything is fused.
    """
    settings = settings or FusionSettings()
    detector.eval()
    check_model(detector, receiver, model)
    peers, skipped = select_neighbours(detector, receiver, others, settings, model)
    for frame in (receiver, *peers):  # only what will be fused: the store holds many frames
        check_values(frame)
    T_world_r = pose_to_matrix(np.asarray(receiver.pose))
    links = [relative_transform(T_world_r, pose_to_matrix(np.asarray(f.pose))) for f in peers]
    senders = [(f.payload, T) for f, T in zip(peers, links, strict=True)]
    clock = Stopwatch()
    detections = drop_own(
        _detect(detector, receiver.payload, senders, settings, clock), settings.own_footprint
    )
    world = transform_boxes(detections.boxes.detach().cpu().double().numpy(), T_world_r)
    return EdgeResult(
        detections,
        world,
        MODES[receiver.kind],
        tuple(f.vehicle_id for f in peers),
        tuple(skipped),
        clock.times,
    )


class SentMap(NamedTuple):
    """A spatial map as sent: ``values (K, H, W)`` in the channels ``channels (K,)`` int64 of
    the full map (None: all S, in order)."""

    values: torch.Tensor
    channels: torch.Tensor | None = None


FuseInput = VoxelFeatures | torch.Tensor | npt.NDArray[np.float32]


def fuse(
    det: Detector,
    kind: str,
    own: FuseInput,
    senders: Sequence[tuple[Any, Matrix]],
    *,
    tol: float = 0.1,
    generator: torch.Generator | None = None,
    clock: Stopwatch | None = None,
    sender_grid: VoxelGrid | None = None,
) -> torch.Tensor:
    """Fusion and the detector's stages up to the RPN: the RPN's input ``(1, S, H, W)``.

    kind ``voxel``: ``own`` and senders' :class:`VoxelFeatures` -> VFF -> middle layers;
    ``spatial``: ``own (S, H, W)`` and senders' :class:`SentMap` -> SFF; ``points``:
    ``own (N, 4)`` and senders' ``(N_k, 4)`` float32 numpy clouds -> raw fusion -> voxelize
    (``generator``: VoxelNet's random sampling) + VFE + middle. Senders come with ``T_r_s``;
    their voxels and cells lie in ``sender_grid`` (default: ``det``'s grid; an area tile's
    detector has a larger one, :mod:`fcooper.area`). Differentiable (training calls it with
    gradients on); ``clock`` times each stage.
    """
    clock = clock or Stopwatch()
    grid = det.config.grid
    if kind == "voxel":
        assert isinstance(own, VoxelFeatures)
        with clock.stage("fuse"):
            fused = vff(own, senders, grid, tol, sender_grid).table
        with clock.stage("middle"):
            return det.spatial_features([fused])
    if kind == "spatial":
        assert isinstance(own, torch.Tensor)
        with clock.stage("fuse"):
            spatial = own
            for sent, T in senders:  # maxout is associative: one sender at a time
                spatial = sff(spatial, [(sent.values, T)], grid, sent.channels, sender_grid)
        return spatial[None]
    if kind == "points":
        assert isinstance(own, np.ndarray)
        with clock.stage("fuse"):
            cloud = check_points(raw_points(own, senders))
        with clock.stage("voxelize"):
            voxels = det.voxelize(cloud, generator)
        with clock.stage("vfe"):
            table = det.voxel_features(voxels)
        with clock.stage("middle"):
            return det.spatial_features([table])
    raise InputError("kind", f"{kind!r} has no fused spatial map (voxel, spatial or points)")


def fusion_input(payload: Payload) -> Any:
    """What :func:`fuse` takes of a sender's payload: :class:`VoxelFeatures` (voxel), a
    :class:`SentMap` (spatial), the ``(N, 4)`` points, or :class:`Detections` (boxes)."""
    if isinstance(payload, VoxelPayload):
        return payload.to_features()
    if isinstance(payload, SpatialPayload):
        return SentMap(payload.to_map(), torch.from_numpy(payload.channels))
    if isinstance(payload, PointsPayload):
        return payload.points
    return payload.to_detections()


def _detect(
    det: Detector,
    own: Payload,
    senders: Sequence[tuple[Payload, Matrix]],
    settings: FusionSettings,
    clock: Stopwatch,
) -> Detections:
    """Fuse by the payload kind, then the detector's remaining stages, each timed."""
    inputs = [(fusion_input(p), T) for p, T in senders if p.kind == own.kind]
    if isinstance(own, BoxesPayload):
        with clock.stage("fuse"):
            cfg = det.config
            return late_boxes(own.to_detections(), inputs, cfg.grid, cfg.nms_iou, cfg.vote_iou)
    own_input: FuseInput
    if isinstance(own, PointsPayload):
        own_input = own.points
    elif isinstance(own, VoxelPayload):
        own_input = own.to_features()
    else:
        own_input = own.to_map(dense=True)  # (S, H, W); channels not sent are 0
    spatial = fuse(det, own.kind, own_input, inputs, tol=settings.tol, clock=clock)
    return finish(det, spatial, clock)


def finish(
    det: Detector, spatial: torch.Tensor, clock: Stopwatch, sensors: torch.Tensor | None = None
) -> Detections:
    """The detector's stages after fusion on a fused map ``(1, S, H, W)``, each timed: ``rpn``,
    ``nms`` (decoding, NMS and voting), ``refine``. Boxes in the map's frame.

    sensors: ``(K, 2)`` x, y of the LiDARs whose features the map holds, in its frame; the
    refiner reads each box's direction to the nearest. None: the receiver's, at the origin."""
    with clock.stage("rpn"):
        scores, deltas, maps_for_refiner = det.rpn_maps(spatial.to(det.device))
    with clock.stage("nms"):
        (kept,) = det.postprocess(scores, deltas)
    with clock.stage("refine"):
        nearest = None
        if sensors is not None and len(kept):
            sensors = sensors.to(kept.boxes)
            nearest = sensors[torch.cdist(kept.boxes[:, :2], sensors).argmin(dim=1)]
        boxes = det.refine(maps_for_refiner[0], kept.boxes, nearest)
    return Detections(boxes, kept.scores)
