"""One frame up, its fused boxes down: encode, sign, ``POST /v1/frames``, retry what is transient.

A retried frame is re-encoded and re-signed under a fresh ``seq``: the edge counts a seq once
it has seen it (a retry with the old one could be refused as a replay), and the capture time
stays the same (it may repeat, never go back). What is retried and what stops a run is
:func:`vehicle_client.errors.action_for`; connection refused ends the frame at once as
``unreachable`` (nothing listens there: an edge restarting, or gone; the replay decides which,
:class:`vehicle_client.replay.Fleet`).
"""

from __future__ import annotations

import asyncio
import itertools
import json
import random
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import httpx
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from fcooper.codec import Payload, WireFrame, encode
from fcooper.signing import upload_headers
from vehicle_client.errors import Action, action_for
from vehicle_client.link import link_times

__all__ = ["Sent", "Uploader", "seq_counter"]

Pose = tuple[float, float, float, float, float, float]

# Backoff after a connection reset: 0.2 s, 0.4 s, 0.8 s ... (+-25 % jitter so a fleet that lost
# one connection together does not retry in lockstep).
_BACKOFF_S = 0.2


def seq_counter() -> Iterator[int]:
    """Seqs from the wall clock in milliseconds, +1 per attempt: they increase within a run
    and across runs against one edge (which refuses a seq that does not increase)."""
    return itertools.count(time.time_ns() // 1_000_000)


@dataclass
class Sent:
    """What became of one frame.

    status:  ``ok`` (answered), ``retry`` (transient, attempts exhausted), ``timeout``,
             ``unreachable`` (connection refused), or the
             :class:`~vehicle_client.errors.Action` value of the refusal
             (``skip_frame``, ``stop_vehicle``, ``stop_fleet``).
    answer:  the edge's JSON (``ok``) or its error JSON (refusals).
    times_ms: ``encode`` (last attempt), ``round_trip`` (its POST to the answer read), the
             link's parts (:func:`~vehicle_client.link.link_times`), ``backoff`` (waits).
    """

    status: str
    seq: int
    attempts: int
    wire_bytes: int = 0
    down_bytes: int = 0
    http_status: int | None = None
    answer: dict[str, Any] = field(default_factory=dict)
    times_ms: dict[str, float] = field(default_factory=dict)
    message: str = ""


class Uploader:
    """Sends one vehicle's frames to the edge through its (shaped) client."""

    def __init__(
        self,
        client: httpx.AsyncClient,
        vehicle_id: str,
        model_id: str,
        *,
        key: Ed25519PrivateKey | None,
        compression: str,
        dtype: str,
        retries: int,
        max_retry_after_s: float,
        seqs: Iterator[int] | None = None,
        rng: random.Random | None = None,
    ) -> None:
        self.client = client
        self.vehicle_id = vehicle_id
        self.model_id = model_id
        self.key = key
        self.compression = compression
        self.dtype = dtype
        self.retries = retries
        self.max_retry_after_s = max_retry_after_s
        self._seqs = seqs if seqs is not None else seq_counter()
        self._rng = rng or random.Random(0)

    def request(
        self,
        payload: Payload,
        seq: int,
        t: float,
        pose: Pose,
        pose_sigma: tuple[float, float] | None = None,
    ) -> tuple[bytes, dict[str, str]]:
        """The body and headers of one frame (``pose_sigma``: the GPS/IMU accuracy reported
        with ``pose``, metres and degrees; None: not reported)."""
        frame = WireFrame(self.vehicle_id, seq, t, pose, self.model_id, payload, pose_sigma)
        body = encode(frame, compression=self.compression, dtype=self.dtype)
        return body, upload_headers(self.key, self.vehicle_id, seq, t, body, self.compression)

    async def send(
        self,
        payload: Payload,
        t: float,
        pose: Pose,
        pose_sigma: tuple[float, float] | None = None,
    ) -> Sent:
        """Upload one frame, retrying transient failures; never raises (the :class:`Sent` says
        what became of it and what to do)."""
        backoff = 0.0
        sent = Sent("retry", -1, 0)
        for attempt in range(self.retries + 1):
            seq = next(self._seqs)
            start = time.perf_counter()
            body, headers = self.request(payload, seq, t, pose, pose_sigma)
            encoded = time.perf_counter()
            sent = Sent("retry", seq, attempt + 1, wire_bytes=len(body))
            sent.times_ms["encode"] = 1e3 * (encoded - start)
            try:
                response = await self.client.post("/v1/frames", content=body, headers=headers)
            except httpx.ConnectError as exc:
                sent.status, sent.message = "unreachable", f"edge unreachable ({_reason(exc)})"
                break
            except httpx.TimeoutException as exc:
                sent.status, sent.message = "timeout", f"no answer in time ({_reason(exc)})"
                return sent
            except httpx.TransportError as exc:
                # Reset or broken mid-exchange: the frame may never have reached the edge.
                sent.message = f"connection broken ({_reason(exc)})"
                wait = _BACKOFF_S * 2**attempt * self._rng.uniform(0.75, 1.25)
            else:
                sent.times_ms["round_trip"] = 1e3 * (time.perf_counter() - encoded)
                sent.times_ms.update(link_times(response))
                sent.http_status = response.status_code
                sent.down_bytes = len(response.content)
                sent.answer = _json(response)
                if response.status_code == 200:
                    sent.status = "ok"
                    break
                error = str(sent.answer.get("error", "http"))
                detail = str(sent.answer.get("detail", response.reason_phrase))
                sent.message = f"{response.status_code} {error}: {detail}"
                action = action_for(response.status_code, error)
                if action is not Action.RETRY:
                    sent.status = action.value
                    break
                wait = min(_retry_after(response), self.max_retry_after_s)
            if attempt == self.retries:
                break
            backoff += wait
            await asyncio.sleep(wait)
        if backoff:
            sent.times_ms["backoff"] = 1e3 * backoff
        return sent


def _retry_after(response: httpx.Response) -> float:
    try:
        return max(0.0, float(response.headers.get("Retry-After", "1")))
    except ValueError:
        return 1.0


def _json(response: httpx.Response) -> dict[str, Any]:
    try:
        data = response.json()
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {"error": "http", "detail": response.text[:200]}
    return data if isinstance(data, dict) else {"error": "http", "detail": str(data)[:200]}


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
