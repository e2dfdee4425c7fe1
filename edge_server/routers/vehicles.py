"""``GET /v1/vehicles`` (the store) and ``GET /v1/vehicles/{id}/detections`` (the latest): for
readers only (:func:`edge_server.dependencies.check_reader`, 401 ``read_access``), and a
vehicle's own detections for the vehicle itself, with its signature.

The detections are a long poll when asked: ``?seq=S&revision=R&wait=W`` answers as soon as the
vehicle's detections are newer than revision ``R`` of its frame ``S`` (a later frame, or a
re-fusion of that one with a neighbour that came late), else after ``W`` seconds (at most
:data:`MAX_WAIT_S`) with what there is. A vehicle keeps one such request open to receive each
revision as it is made, without polling.
"""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, HTTPException, Path, Query

from edge_server.dependencies import ReaderDep, ReaderOrVehicleDep, StateDep
from edge_server.schemas import FrameResult, VehicleDetections, VehicleSummary

__all__ = ["MAX_WAIT_S", "router"]

router = APIRouter(prefix="/v1/vehicles", tags=["vehicles"])

MAX_WAIT_S = 30.0

VehicleId = Path(pattern=r"^[A-Za-z0-9_.-]{1,64}$")


# Where the vehicles are: for the read token or the read_from networks only (docs/edge.md).
@router.get("", response_model=list[VehicleSummary], dependencies=[ReaderDep])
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


@router.get(
    "/{vehicle_id}/detections",
    response_model=VehicleDetections,
    dependencies=[ReaderOrVehicleDep],
)
async def latest_detections(
    state: StateDep,
    vehicle_id: str = VehicleId,
    seq: int | None = Query(None, ge=0, description="The frame whose detections the caller has."),
    revision: int = Query(-1, ge=-1, description="...and their revision (-1: none)."),
    wait: float = Query(0.0, ge=0.0, le=MAX_WAIT_S, description="Seconds to wait for newer."),
) -> VehicleDetections:
    """The vehicle's latest detections: its upload's answer, or the re-fusion of that frame
    with a neighbour of its slot that came later (``revision`` > 0); while a newer frame is
    still being answered, the previous frame's (their ``seq`` and ``t`` say which). With
    ``wait``, a long poll (module docstring)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wait

    def latest() -> tuple[FrameResult, int] | None:
        entry = state.store.get(vehicle_id)
        return None if entry is None else entry.latest_detections()

    def newer(found: tuple[FrameResult, int] | None) -> bool:
        return found is not None and (seq is None or (found[0].seq, found[1]) > (seq, revision))

    found = latest()
    while not newer(found) and (left := deadline - loop.time()) > 0:
        await state.pipeline.updated(vehicle_id, left)
        found = latest()
    if found is None:
        raise HTTPException(404, f"no detections for vehicle {vehicle_id!r}")
    result, rev = found
    return VehicleDetections(**result.model_dump(), revision=rev)
