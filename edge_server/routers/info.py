"""``GET /v1/info``: what a client needs to negotiate with this edge (model, grid, codecs,
limits, auth mode, slot settings) and the bounds an operator checks (memory, store)."""

from __future__ import annotations

from dataclasses import asdict

from fastapi import APIRouter

from edge_server.auth import UNSIGNED_WARNING
from edge_server.dependencies import EdgeState, StateDep
from edge_server.schemas import AuthInfo, Info, MemoryInfo, ModelInfo, SlotInfo, StoreInfo
from fcooper.signing import HEADERS

__all__ = ["router"]

router = APIRouter(tags=["info"])


def _model(state: EdgeState) -> ModelInfo:
    cfg, grid = state.model.config, state.model.config.grid
    return ModelInfo(
        id=state.model.model_id,
        preset=cfg.name,
        sha256=state.model.loaded.sha256,
        grid=list(grid.grid_size),
        range_min=list(grid.range_min),
        range_max=list(grid.range_max),
        voxel_size=list(grid.voxel_size),
        voxel_channels=cfg.voxel_channels,
        spatial_channels=cfg.spatial_channels,
        precision=state.model.loaded.detector.rpn.precision,
    )


def _auth(state: EdgeState) -> AuthInfo:
    s = state.settings
    return AuthInfo(
        mode="unsigned" if s.allow_unsigned else "signed",
        algorithm="Ed25519",
        headers=asdict(HEADERS),
        signed_message="b'fcooper-frame-v2\\0POST /v1/frames\\0' | u8 len(id) | id | >u64 seq | "
        ">f8 t | u8 len(encoding) | Content-Encoding | sha256(body) (fcooper.signing)",
        replay="per vehicle, seq must increase and t must not go back",
        clock_window_s=s.clock_window or None,
        warning=UNSIGNED_WARNING if s.allow_unsigned else None,
    )


@router.get("/v1/info", response_model=Info)
async def info(state: StateDep) -> Info:
    s, m, stats = state.settings, state.model, state.store.stats()
    return Info(
        model=_model(state),
        kinds=list(s.kinds),
        compressions=list(s.compressions),
        dtypes=list(m.limits.dtypes),
        limits={
            "max_body_bytes": m.max_body_bytes,
            **{k: v for k, v in asdict(m.limits).items() if isinstance(v, int)},
        },
        memory=MemoryInfo(**asdict(m.memory), total=m.memory.total),
        store=StoreInfo(
            vehicles=stats.vehicles,
            bytes=stats.bytes,
            max_vehicles=stats.max_vehicles,
            max_bytes=stats.max_bytes,
            ttl_s=stats.ttl,
        ),
        auth=_auth(state),
        slots=SlotInfo(
            slot_wait_s=s.slot_wait,
            max_skew_s=s.max_skew,
            comm_range_m=s.comm_range,
            tol_m=s.tol,
            pose_gate=None if s.pose_gate is None else list(s.pose_gate),
            max_refusions=s.max_refusions,
            max_neighbours=s.max_neighbours,
        ),
        inference={
            "workers": s.inference_workers,
            "torch_threads": s.threads,
            "queue_size": s.queue_size,
            "max_queue_wait_s": s.max_queue_wait,
            "max_in_flight": s.max_in_flight,
            "decode_workers": s.decode_workers,
        },
        rate_limit={"frames_per_s": s.rate_limit_hz, "burst": s.rate_burst},
    )
