"""``vehicle_client.upload``: what is retried, what is not, and under which seq (MockTransport)."""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
import pytest

from fcooper.codec import BoxesPayload, decode
from fcooper.frames import Frame, PoseNoise
from fcooper.signing import HEADERS, generate_keys, load_private_key, load_public_key, verify_frame
from vehicle_client.errors import Action, action_for
from vehicle_client.replay import pose_sigma
from vehicle_client.upload import Sent, Uploader

POSE = (1.0, 2.0, 1.7, 0.0, 0.0, 0.5)
PAYLOAD = BoxesPayload(np.zeros((1, 7), np.float32) + 1, np.array([0.9], np.float32))
ANSWER = {"vehicle_id": "car0", "boxes": [], "scores": [], "fused": [], "times_ms": {"total": 5}}


def _send(
    handler: Callable[[httpx.Request], httpx.Response], retries: int = 3, **kw: object
) -> tuple[Sent, list[httpx.Request]]:
    seen: list[httpx.Request] = []

    def record(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return handler(request)

    async def go() -> Sent:
        transport = httpx.MockTransport(record)
        async with httpx.AsyncClient(transport=transport, base_url="http://edge") as client:
            uploader = Uploader(
                client,
                "car0",
                "lite:0",
                key=kw.get("key"),  # type: ignore[arg-type]
                compression="zstd",
                dtype="u8",
                retries=retries,
                max_retry_after_s=0.01,
                seqs=itertools.count(100),
            )
            return await uploader.send(PAYLOAD, 12.0, POSE, kw.get("pose_sigma"))  # type: ignore[arg-type]

    return asyncio.run(go()), seen


def _replies(*responses: httpx.Response | Exception) -> Callable[[httpx.Request], httpx.Response]:
    queue = list(responses)

    def handler(request: httpx.Request) -> httpx.Response:
        item = queue.pop(0)
        if isinstance(item, Exception):
            raise item
        return item

    return handler


def _error(status: int, code: str, **headers: str) -> httpx.Response:
    return httpx.Response(status, json={"error": code, "detail": f"{code}!"}, headers=headers)


def test_a_signed_frame_carries_its_headers(tmp_path: Path) -> None:
    pair = generate_keys(tmp_path / "car0.key")
    sent, seen = _send(
        _replies(httpx.Response(200, json=ANSWER)), key=load_private_key(pair.private)
    )
    assert sent.status == "ok" and sent.attempts == 1 and sent.seq == 100
    h = seen[0].headers
    assert h[HEADERS.vehicle] == "car0" and h[HEADERS.seq] == "100" and h[HEADERS.time] == "12.0"
    assert h["content-encoding"] == "zstd" and sent.wire_bytes == len(seen[0].content)
    verify_frame(
        load_public_key(pair.public), h[HEADERS.signature], "car0", 100, 12.0, seen[0].content
    )
    assert sent.times_ms["round_trip"] >= 0 and sent.answer == ANSWER


@pytest.mark.parametrize("sigma", [None, (0.3, 0.5)])
def test_the_pose_sigma_goes_on_the_wire(sigma: tuple[float, float] | None) -> None:
    sent, seen = _send(_replies(httpx.Response(200, json=ANSWER)), pose_sigma=sigma)
    frame = decode(seen[0].content, compression="zstd")
    assert sent.status == "ok" and frame.pose_sigma == sigma and frame.pose == POSE


def test_the_sigma_sent_is_the_flag_else_the_recorded_noise() -> None:
    noise = PoseNoise(0.2, 1.0, np.zeros(6))
    frame = Frame("car0", 0, 0.0, np.zeros((1, 4), np.float32), np.zeros(6), noise)
    assert pose_sigma(frame, (0.5, 0.1)) == (0.5, 0.1)
    assert pose_sigma(frame, None) == (0.2, 1.0)
    assert pose_sigma(Frame("car0", 0, 0.0, frame.points, frame.pose), None) is None


@pytest.mark.parametrize(
    ("status", "status_code"),
    [
        (429, "rate_limited"),
        (503, "saturated"),
        (503, "shared_state"),
        (502, "http"),
        (504, "http"),
    ],
)
def test_429_503_and_a_balancers_502_504_are_retried_under_a_fresh_seq(
    status: int, status_code: str
) -> None:
    sent, seen = _send(
        _replies(
            _error(status, status_code, **{"Retry-After": "1"}), httpx.Response(200, json=ANSWER)
        )
    )
    assert sent.status == "ok" and sent.attempts == 2
    assert [r.headers[HEADERS.seq] for r in seen] == ["100", "101"]
    assert sent.times_ms["backoff"] == pytest.approx(10.0)  # Retry-After capped at 0.01 s


def test_a_connection_reset_is_retried() -> None:
    reset = httpx.RemoteProtocolError("Server disconnected without sending a response.")
    sent, seen = _send(_replies(reset, httpx.Response(200, json=ANSWER)))
    assert sent.status == "ok" and len(seen) == 2


@pytest.mark.parametrize(
    ("status", "code", "action"),
    [
        (400, "codec", Action.SKIP_FRAME),
        (409, "replay", Action.SKIP_FRAME),
        (413, "too_large", Action.SKIP_FRAME),
        (401, "unknown_vehicle", Action.STOP_VEHICLE),
        (403, "forged", Action.STOP_VEHICLE),
        (409, "model", Action.STOP_FLEET),
        (415, "encoding", Action.STOP_FLEET),
    ],
)
def test_4xx_are_never_retried(status: int, code: str, action: Action) -> None:
    assert action_for(status, code) is action
    sent, seen = _send(_replies(_error(status, code)))
    assert len(seen) == 1 and sent.status == action.value
    assert sent.message == f"{status} {code}: {code}!" and sent.http_status == status


def test_retries_run_out() -> None:
    sent, seen = _send(_replies(*[_error(503, "saturated")] * 3), retries=2)
    assert sent.status == "retry" and len(seen) == 3 and "503 saturated" in sent.message


def test_connection_refused_ends_the_frame_as_unreachable_at_once() -> None:
    sent, seen = _send(_replies(httpx.ConnectError("[Errno 111] Connection refused")))
    assert sent.status == "unreachable" and len(seen) == 1 and sent.http_status is None
    assert sent.message == "edge unreachable ([Errno 111] Connection refused)"
    # A restart mid-exchange: the reset is retried, the next attempt finds nothing listening.
    sent, seen = _send(_replies(httpx.ReadError("reset"), httpx.ConnectError("refused")))
    assert sent.status == "unreachable" and len(seen) == 2


def test_a_timeout_skips_the_frame() -> None:
    sent, seen = _send(_replies(httpx.ReadTimeout("timed out")))
    assert sent.status == "timeout" and len(seen) == 1
