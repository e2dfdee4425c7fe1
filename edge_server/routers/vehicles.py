"""``GET /v1/vehicles`` (the store) and ``GET /v1/vehicles/{id}/detections`` (the latest): for
readers only (:func:`edge_server.dependencies.check_reader`, 401 ``read_access``)."""

from __future__ import annotations

import time

from fastapi import APIRouter, HTTPException, Path

from edge_server.dependencies import ReaderDep, StateDep
from edge_server.schemas import VehicleDetections, VehicleSummary

__all__ = ["router"]

# Where the vehicles are: for the read token or the read_from networks only (docs/edge.md).
router = APIRouter(prefix="/v1/vehicles", tags=["vehicles"], dependencies=[ReaderDep])

VehicleId = Path(pattern=r"^[A-Za-z0-9_.-]{1,64}$")


@router.get("", response_model=list[VehicleSummary])
async def list_vehicles(state: StateDep) -> list[VehicleSummary]:
    """Every vehicle heard from within the TTL, oldest arrival first."""
    now = time.monotonic()
    return [
        VehicleSummary(
            vehicle_id=e.vehicle_id,
            kind=e.frame.kind,
            seq=e.frame.seq,
            t=e.frame.t,
            pose=list(e.frame.pose),
            pose_sigma=None if e.frame.pose_sigma is None else list(e.frame.pose_sigma),
            age_s=round(now - e.received, 3),
            body_bytes=e.body_bytes,
            stored_bytes=e.stored_bytes,
            revision=None if e.detections is None else e.revision,
        )
        for e in state.store.all()
    ]


@router.get("/{vehicle_id}/detections", response_model=VehicleDetections)
async def latest_detections(state: StateDep, vehicle_id: str = VehicleId) -> VehicleDetections:
    """The vehicle's latest detections: its upload's answer, or the re-fusion of that frame
    with a neighbour of its slot that came later (``revision`` > 0); while a newer frame is
    still being answered, the previous frame's (their ``seq`` and ``t`` say which)."""
    entry = state.store.get(vehicle_id)
    latest = None if entry is None else entry.latest_detections()
    if latest is None:
        raise HTTPException(404, f"no detections for vehicle {vehicle_id!r}")
    result, revision = latest
    return VehicleDetections(**result.model_dump(), revision=revision)
