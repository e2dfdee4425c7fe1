"""The JSON the edge answers with (pydantic models, so ``/docs`` shows every field).

:class:`FrameResult` is the contract of ``POST /v1/frames`` that load generators and clients are
written against: keep its fields as they are. Boxes are ``[x, y, z, l, w, h, yaw]`` (m, rad),
box centre; ``boxes`` in the receiver's LiDAR frame (its reported pose), ``world_boxes`` in the
world frame (docs/formats.md).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

__all__ = [
    "AuthInfo",
    "FrameResult",
    "Info",
    "MemoryInfo",
    "Mode",
    "ModelInfo",
    "SkippedNeighbour",
    "SlotInfo",
    "StoreInfo",
    "VehicleDetections",
    "VehicleSummary",
]


Mode = Literal["vff", "sff", "raw", "late"]


class SkippedNeighbour(BaseModel):
    """A stored neighbour that was not fused, and why (:data:`fcooper.edge.SKIP_REASONS`)."""

    vehicle_id: str
    reason: str
    detail: str


class FrameResult(BaseModel):
    """The fused detection for one uploaded frame."""

    vehicle_id: str
    seq: int
    t: float = Field(description="Capture time of the frame (s, shared clock).")
    mode: Mode
    boxes: list[list[float]] = Field(description="(N, 7), the receiver's LiDAR frame.")
    world_boxes: list[list[float]] = Field(description="(N, 7), the world frame.")
    scores: list[float]
    fused: list[str] = Field(description="Neighbours fused in.")
    skipped: list[SkippedNeighbour]
    times_ms: dict[str, float] = Field(
        description="Milliseconds per stage that ran: receive (the body, from the request's "
        "start), decode, slot_wait, queue, fuse, middle, rpn, nms, refine (voxelize, vfe for "
        "raw fusion), total (from the request's start, receive included). Area fusion: the "
        "slot's pass, shared by its uploads: place, fuse, middle, rpn, nms, refine, shift, "
        "dedup, answer."
    )
    seen_by: list[list[str]] | None = Field(
        default=None,
        description="Area fusion: per box, the uploads with features under it (None per receiver).",
    )


class VehicleDetections(FrameResult):
    """A vehicle's latest detections: its upload's answer, or a re-fusion of it with a
    neighbour of the same capture slot that arrived later (``revision`` > 0)."""

    revision: int


class VehicleSummary(BaseModel):
    """One stored vehicle."""

    vehicle_id: str
    kind: str
    seq: int
    t: float
    pose: list[float] = Field(description="x, y, z, roll, pitch, yaw (m, rad), world frame.")
    pose_sigma: list[float] | None = Field(description="Reported accuracy (m, deg).")
    age_s: float = Field(description="Seconds since the frame arrived (edge clock).")
    body_bytes: int
    stored_bytes: int
    revision: int | None = Field(description="Of its latest detections; None: none yet.")


class ModelInfo(BaseModel):
    id: str = Field(description="What a frame's 'model' field must hold.")
    preset: str
    sha256: str
    grid: list[int] = Field(description="Voxel grid nx, ny, nz; the BEV grid is nx, ny.")
    range_min: list[float]
    range_max: list[float]
    voxel_size: list[float]
    voxel_channels: int
    spatial_channels: int
    precision: str = Field(description="The RPN's inference precision: fp32 or bf16.")


class MemoryInfo(BaseModel):
    """Upper bounds in bytes (:class:`edge_server.model.MemoryBudget`)."""

    bodies: int
    decoding: int
    store: int
    fusion: int
    total: int
    budget: int


class StoreInfo(BaseModel):
    vehicles: int
    bytes: int
    max_vehicles: int
    max_bytes: int
    ttl_s: float


class AuthInfo(BaseModel):
    mode: Literal["signed", "unsigned"]
    algorithm: str
    headers: dict[str, str]
    signed_message: str
    replay: str
    clock_window_s: float | None
    warning: str | None


class SlotInfo(BaseModel):
    slot_wait_s: float
    max_skew_s: float
    comm_range_m: float
    tol_m: float
    pose_gate: list[float] | None
    max_refusions: int
    max_neighbours: int


class Info(BaseModel):
    """What a client needs to negotiate with this edge."""

    model: ModelInfo
    kinds: list[str]
    compressions: list[str]
    dtypes: list[str]
    limits: dict[str, int]
    memory: MemoryInfo
    store: StoreInfo
    auth: AuthInfo
    slots: SlotInfo
    inference: dict[str, float]
    rate_limit: dict[str, float]
