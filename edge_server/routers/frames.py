"""``POST /v1/frames``: one signed vehicle frame in, its fused boxes out.

The order of the checks is the order of their cost: headers (signature headers: 401; key: 403
``forged``, as a forgery; Content-Encoding: 415; Content-Length: 413) and whether the edge
could take a frame now (503), all before the body is read; then the body under its cap (413)
and its deadline (408: a minimum rate, so a stalled sender cannot hold a request open), the
signature and the replay order (403, 409); only then a place in flight and a rate token (503,
429), so that only verified frames ever count against the edge's capacity; then the pipeline
(:mod:`edge_server.pipeline`: decode 400, model 409, ...).
"""

from __future__ import annotations

import time

from fastapi import APIRouter, Request

from edge_server.auth import read_claim
from edge_server.body import check_length, content_encoding, read_body
from edge_server.dependencies import StateDep
from edge_server.pipeline import Upload
from edge_server.schemas import FrameResult

__all__ = ["router"]

router = APIRouter(tags=["frames"])

_ERROR = {"description": 'JSON {"error", "detail", "field"?}'}

_BODY = {
    "requestBody": {
        "required": True,
        "description": "fcooper.codec.encode output, compressed as Content-Encoding says. "
        "Headers X-FCooper-Vehicle, X-FCooper-Seq, X-FCooper-Time (the frame's capture time as "
        "a decimal that reads back to the same float64) and X-FCooper-Signature (base64 "
        "Ed25519 over fcooper.signing.signed_message); the decoded frame must agree.",
        "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
    }
}


@router.post(
    "/v1/frames",
    response_model=FrameResult,
    openapi_extra=_BODY,
    responses={code: _ERROR for code in (400, 401, 403, 408, 409, 413, 415, 429, 503)},
)
async def post_frame(request: Request, state: StateDep) -> FrameResult:
    """Store the frame as its vehicle's latest, wait for its capture slot's neighbours (up to
    ``slot_wait``), fuse and detect."""
    started = time.perf_counter()
    claim = read_claim(request.headers, signed=state.auth.signed)
    key = state.auth.precheck(claim)
    compression = content_encoding(request.headers, state.settings.compressions)
    limit = state.model.max_body_bytes
    length = check_length(request.headers, limit)
    state.pipeline.precheck(claim)
    body = await read_body(request, limit, state.settings.body_deadline(length))
    upload = Upload(claim, key, body, compression, started, time.perf_counter())
    del body  # the upload holds it, and lets it go once stored (FramePipeline.handle)
    async with state.pipeline.inside(claim):
        await state.pipeline.verify(upload)
        async with state.pipeline.admit(claim) as release:
            return await state.pipeline.handle(upload, release)
