"""What several edges share through one Redis: replicas behind a balancer, neighbouring RSUs.

One edge process keeps its vehicles in its own store (:mod:`edge_server.store`: decoded frames,
read by fusion at memory speed). With ``redis_url`` set, every edge that names the same Redis
(and ``redis_prefix``) also shares:

1. **the replay order and the rate limit.** :meth:`SharedState.take` runs one Lua script per
   upload, after the frame has decoded and passed the edge's checks and before it is stored:
   atomically, the vehicle's seq must be above the last one any edge took and its capture
   time must not go back (409 ``replay``), a token is taken from its bucket (429), and the
   frame is written and published. A frame one replica took is refused by every other, and a
   vehicle that drives from one RSU's cell into the next keeps its replay state. The replay
   hash ``<prefix>:{<id>}:auth`` has no TTL (as the in-process table, it outlives the store);
   it holds one entry per vehicle ever taken.
2. **the frames.** The same script writes the frame as uploaded (the body, no re-encode,
   behind one header line: origin edge, vehicle, seq, capture time, Content-Encoding, area
   cell) into the hash ``<prefix>:{<id>}:frame`` with the store's TTL, and publishes it on
   the channel of its area cell (``<prefix>:cell:<i>:<j>``, square cells of ``share_cell``
   metres in the world frame). Each edge subscribes to the cells its ``coverage`` reaches
   (plus ``comm_range``; every cell without a coverage) and decodes what others took into
   its own store as a *mirrored* entry: a neighbour in its fusions, never answered for. On
   start and after each reconnection it reads the live frame hashes, so that it misses
   nothing that was published while it was away.
3. **the answers.** The detections an edge answered a vehicle with are published the same
   way, and every edge that mirrors the vehicle stores them: ``GET
   /v1/vehicles/{id}/detections`` (and its long poll) answers on any replica.
4. **one area pass per slot and group.** Before an edge runs the area pass of a capture slot
   for a group of linked vehicles, it takes the pass's lease (:meth:`SharedState.lease`, ``SET
   NX PX``, keyed by the slot's capture-time bin and the group's first vehicle id: the same
   key on every edge that sees the same group). The edge that holds it runs the pass, over
   every vehicle of the group whichever edge took its upload, and publishes every vehicle's
   answer and then the list of frames the pass answered (:meth:`SharedState.passed`); the
   others answer their uploads with those answers instead of a pass of their own, and run one
   only for a frame the pass did not take or when no answer comes in time.

Round trips on an upload's path: the script and, in area fusion, the lease (once per slot and
group on each edge, :mod:`edge_server.passes`); the answer's publication follows the answer.
Redis unreachable or slower than ``redis_timeout``: the upload is refused 503
``shared_state`` with ``Retry-After`` and nothing is recorded; health stays fast (it never
waits on Redis) and the subscription reconnects on its own. Redis's memory is bounded by its
own ``maxmemory`` (the frame hashes expire; ``volatile-ttl`` evicts them first).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import secrets
import socket
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, cast

from redis.asyncio import Redis
from redis.exceptions import RedisError

from edge_server.auth import Claim
from edge_server.errors import RateLimitedError, ReplayError, SharedStateError
from fcooper.codec import WireFrame
from fcooper.signing import HEADERS

__all__ = ["Cells", "Published", "SharedState", "edge_id"]

log = logging.getLogger(__name__)

# KEYS[1] the vehicle's replay and rate hash, KEYS[2] its frame hash; ARGV: seq (decimal, no
# leading zeros: compared as text, a Lua number holds 53 bits of the wire's 63), capture
# time, rate (frames/s, 0: off), burst, frame TTL (ms), channel, message.
_TAKE = """
local function above(a, b)
  if #a ~= #b then return #a > #b end
  return a > b
end
local last = redis.call('HMGET', KEYS[1], 'seq', 't', 'tokens', 'at')
if last[1] and not above(ARGV[1], last[1]) then return {'seq', last[1]} end
if last[2] and tonumber(ARGV[2]) < tonumber(last[2]) then return {'t', last[2]} end
local rate, burst = tonumber(ARGV[3]), tonumber(ARGV[4])
local now = redis.call('TIME')
local at = tonumber(now[1]) + tonumber(now[2]) / 1e6
local tokens = burst
if rate > 0 then
  if last[3] then
    tokens = math.min(burst, tonumber(last[3]) + (at - tonumber(last[4])) * rate)
  end
  if tokens < 1 then return {'rate', tostring((1 - tokens) / rate)} end
  tokens = tokens - 1
end
redis.call('HSET', KEYS[1], 'seq', ARGV[1], 't', ARGV[2], 'tokens', tostring(tokens),
  'at', tostring(at))
redis.call('DEL', KEYS[2])
redis.call('HSET', KEYS[2], 'seq', ARGV[1], 'frame', ARGV[7])
redis.call('PEXPIRE', KEYS[2], ARGV[5])
redis.call('PUBLISH', ARGV[6], ARGV[7])
return {'ok', ''}
"""

# KEYS[1] the frame hash; ARGV: seq, channel, message. The answer is kept only beside the
# frame it answers (a newer frame's hash has another seq).
_ANSWER = """
if redis.call('HGET', KEYS[1], 'seq') ~= ARGV[1] then return 0 end
redis.call('HSET', KEYS[1], 'answer', ARGV[3])
redis.call('PUBLISH', ARGV[2], ARGV[3])
return 1
"""


def edge_id() -> str:
    """A name for this edge process, unique among replicas (host, pid, random)."""
    return f"{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(3)}"


@dataclass(frozen=True)
class Cells:
    """The square area cells of ``size`` metres on the world's ground plane, and which of them
    an edge covering a disk (``origin``, ``radius``; None: everywhere) subscribes to."""

    size: float
    origin: tuple[float, float] = (0.0, 0.0)
    radius: float | None = None

    def of(self, x: float, y: float) -> tuple[int, int]:
        return math.floor(x / self.size), math.floor(y / self.size)

    def covered(self) -> set[tuple[int, int]] | None:
        """Every cell that reaches into the disk; None for everywhere."""
        if self.radius is None:
            return None
        (i0, j0), (i1, j1) = (
            self.of(self.origin[0] - self.radius, self.origin[1] - self.radius),
            self.of(self.origin[0] + self.radius, self.origin[1] + self.radius),
        )
        cells = set()
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                # The cell's nearest point to the origin.
                nx = min(max(self.origin[0], i * self.size), (i + 1) * self.size)
                ny = min(max(self.origin[1], j * self.size), (j + 1) * self.size)
                if math.hypot(nx - self.origin[0], ny - self.origin[1]) <= self.radius:
                    cells.add((i, j))
        return cells


@dataclass(frozen=True)
class Published:
    """One message from another edge: a frame it took (``body`` as uploaded) or the answer it
    gave (``body``: the FrameResult's JSON)."""

    kind: str  # "frame" | "answer" | "pass" (vehicle_id: the pass's key; body: JSON [[id, seq]])
    origin: str
    vehicle_id: str
    seq: int
    compression: str
    body: bytes

    @classmethod
    def parse(cls, message: bytes) -> Published:
        head, _, body = message.partition(b"\n")
        fields = json.loads(head)
        return cls(
            str(fields["kind"]),
            str(fields["origin"]),
            str(fields["vehicle"]),
            int(fields["seq"]),
            str(fields.get("compression", "")),
            body,
        )


def _message(fields: dict[str, Any], body: bytes) -> bytes:
    return json.dumps(fields, separators=(",", ":")).encode() + b"\n" + body


_WARN_EVERY_S = 10.0  # Redis away: one warning per this many seconds, not one per request


class SharedState:
    """One edge's side of the shared Redis (module docstring). Event loop only."""

    def __init__(
        self,
        client: Redis,
        *,
        prefix: str,
        cells: Cells,
        ttl: float,
        rate: float,
        burst: int,
        origin: str | None = None,
    ) -> None:
        self._client = client
        self._prefix = prefix
        self.cells = cells
        self._ttl_ms = max(1, round(ttl * 1e3))
        self._rate = rate
        self._burst = burst
        self.origin = origin or edge_id()
        self._take = client.register_script(_TAKE)
        self._answer = client.register_script(_ANSWER)
        self.connected = False  # the subscription is up (readiness, never a round trip)
        self._warned = -_WARN_EVERY_S

    def _failed(self, what: str, exc: BaseException) -> SharedStateError:
        """A Redis call failed: ``what`` it cost and Redis's own words in the log (at most one
        warning every :data:`_WARN_EVERY_S` seconds); the client's 503, naming only the
        error's kind."""
        now = time.monotonic()
        if now - self._warned >= _WARN_EVERY_S:
            self._warned = now
            log.warning("shared state (Redis): %s: %s: %s", what, type(exc).__name__, exc)
        kind = type(exc).__name__
        return SharedStateError(f"the shared state (Redis) is unavailable: {kind}", 1.0)

    @classmethod
    def connect(cls, url: str, timeout: float, **kwargs: Any) -> SharedState:
        """A client for ``url`` (no round trip yet) whose every call gives up after
        ``timeout`` seconds."""
        client = Redis.from_url(
            url,
            socket_timeout=timeout,
            socket_connect_timeout=timeout,
            health_check_interval=10,
        )
        return cls(client, **kwargs)

    async def close(self) -> None:
        await self._client.aclose()

    def _keys(self, vehicle_id: str) -> tuple[str, str]:
        # The hash tag {id} keeps a vehicle's two keys in one slot of a Redis cluster.
        base = f"{self._prefix}:{{{vehicle_id}}}"
        return f"{base}:auth", f"{base}:frame"

    def _channel(self, cell: tuple[int, int]) -> str:
        return f"{self._prefix}:cell:{cell[0]}:{cell[1]}"

    async def take(self, claim: Claim, frame: WireFrame, body: bytes, compression: str) -> None:
        """Advance the vehicle's shared replay order, take a shared rate token and publish the
        frame, atomically (one round trip); :class:`ReplayError`, :class:`RateLimitedError`
        or :class:`SharedStateError` (503) and nothing recorded otherwise."""
        cell = self.cells.of(frame.pose[0], frame.pose[1])
        head = {
            "kind": "frame",
            "origin": self.origin,
            "vehicle": claim.vehicle_id,
            "seq": claim.seq,
            "t": claim.t,
            "compression": compression,
            "cell": list(cell),
        }
        args: list[str | int | float | bytes] = [
            str(claim.seq),
            repr(claim.t),
            self._rate,
            self._burst,
            self._ttl_ms,
            self._channel(cell),
            _message(head, body),
        ]
        try:
            verdict, value = await self._take(keys=self._keys(claim.vehicle_id), args=args)
        except (RedisError, OSError) as exc:
            raise self._failed(f"frame of {claim.vehicle_id} refused", exc) from None
        verdict, value = verdict.decode(), value.decode()
        if verdict == "seq":
            raise ReplayError(
                f"seq {claim.seq} of {claim.vehicle_id} is not above its last {value} "
                "(taken by this or another edge)",
                HEADERS.seq,
            )
        if verdict == "t":
            raise ReplayError(
                f"capture time {claim.t} of {claim.vehicle_id} goes back from {value} "
                "(taken by this or another edge)",
                HEADERS.time,
            )
        if verdict == "rate":
            raise RateLimitedError(
                f"vehicle {claim.vehicle_id} sends faster than {self._rate:g} frames/s "
                f"(burst {self._burst}) across the edges",
                float(value),
            )

    async def answered(self, frame: WireFrame, answer_json: bytes) -> None:
        """Publish the answer this edge gave to ``frame`` (best effort: logged when Redis is
        away; the upload was answered already)."""
        head = {
            "kind": "answer",
            "origin": self.origin,
            "vehicle": frame.vehicle_id,
            "seq": frame.seq,
        }
        cell = self.cells.of(frame.pose[0], frame.pose[1])
        try:
            await self._answer(
                keys=[self._keys(frame.vehicle_id)[1]],
                args=[str(frame.seq), self._channel(cell), _message(head, answer_json)],
            )
        except (RedisError, OSError) as exc:
            self._failed(f"answer to {frame.vehicle_id} not shared", exc)

    async def lease(self, key: str, seconds: float) -> bool:
        """Whether this edge now holds the pass lease ``key`` (for ``seconds``); True too when
        Redis does not answer: without coordination every edge runs its own pass."""
        try:
            taken = await self._client.set(
                f"{self._prefix}:pass:{key}", self.origin, nx=True, px=max(1, round(seconds * 1e3))
            )
        except (RedisError, OSError) as exc:
            self._failed(f"pass {key} run without a lease", exc)
            return True
        return bool(taken)

    async def passed(self, key: str, x: float, y: float, frames: list[tuple[str, int]]) -> None:
        """Publish that the pass ``key`` (at world ``x, y``) answered ``frames`` (best effort)."""
        head = {"kind": "pass", "origin": self.origin, "vehicle": key, "seq": 0}
        body = json.dumps(frames).encode()
        try:
            await self._client.publish(self._channel(self.cells.of(x, y)), _message(head, body))
        except (RedisError, OSError) as exc:
            self._failed(f"pass {key} not shared", exc)

    async def follow(self, receive: Callable[[Published], Awaitable[None]]) -> None:
        """Until cancelled: hand ``receive`` every frame and answer another edge publishes in
        the covered cells, the live ones first (read once subscribed, so that nothing falls
        between); reconnect after a failure, reading the live ones again."""
        delay = 0.1
        covered = self.cells.covered()
        while True:
            pubsub = self._client.pubsub(ignore_subscribe_messages=True)
            try:
                if covered is None:
                    await pubsub.psubscribe(f"{self._prefix}:cell:*")
                else:
                    await pubsub.subscribe(*(self._channel(c) for c in sorted(covered)))
                for message in await self._live(covered):
                    await self._hand(message, receive)
                if not self.connected:
                    log.info("following the shared state as %s", self.origin)
                self.connected, delay = True, 0.1
                while True:
                    got = await pubsub.get_message(timeout=1.0)
                    if got is not None:
                        await self._hand(cast(bytes, got["data"]), receive)
            except (RedisError, OSError) as exc:
                if self.connected:
                    self._failed("subscription lost, reconnecting", exc)
                self.connected = False
                await asyncio.sleep(delay)
                delay = min(2 * delay, 2.0)
            finally:
                with contextlib.suppress(RedisError, OSError):
                    await pubsub.aclose()

    async def _live(self, covered: set[tuple[int, int]] | None) -> list[bytes]:
        """The frames and answers of every live frame hash in the covered cells."""
        keys = [k async for k in self._client.scan_iter(f"{self._prefix}:{{*}}:frame", 512)]
        if not keys:
            return []
        pipe = self._client.pipeline(transaction=False)
        for key in keys:
            pipe.hmget(key, "frame", "answer")
        out: list[bytes] = []
        for frame, answer in await pipe.execute():
            if frame is None:  # expired between the scan and the read
                continue
            cell = tuple(json.loads(frame.partition(b"\n")[0]).get("cell", ()))
            if covered is None or cell in covered:
                out.extend(m for m in (frame, answer) if m is not None)
        return out

    async def _hand(self, message: bytes, receive: Callable[[Published], Awaitable[None]]) -> None:
        try:
            published = Published.parse(message)
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("unreadable message in the shared state ignored: %r", exc)
            return
        if published.origin != self.origin:
            await receive(published)
