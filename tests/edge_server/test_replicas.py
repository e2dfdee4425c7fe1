"""Two real ``edge-server`` replicas on one real Redis behind a real nginx
(:mod:`fcooper.lab.services`): vehicles upload through the balancer, one replica is killed
mid-run, and no frame it answered 200 is lost.

Skipped, saying why, where redis-server or nginx is not installed (.ci/run installs both).
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from prometheus_client.parser import text_string_to_metric_families
from redis import Redis

from fcooper.lab.services import RedisServer, ServiceMissingError, nginx
from vehicle_client.upload import Sent, Uploader

from ..conftest import EdgeStarter
from .conftest import Fleet

VEHICLES = ("car0", "car1", "car2")


@contextmanager
def _balancer(workdir: Path, upstreams: list[str]) -> Iterator[str]:
    try:
        with nginx(workdir, upstreams) as url:
            yield url
    except ServiceMissingError as exc:
        pytest.skip(str(exc))


def _pid(log: list[str]) -> int:
    found = next(m for line in log if (m := re.search(r"server process \[(\d+)\]", line)))
    return int(found.group(1))


async def _drive(
    url: str, fleet: Fleet, keys: dict[str, Ed25519PrivateKey], frames: int, kill: int, pid: int
) -> dict[str, list[Sent]]:
    """Every vehicle uploads ``frames`` frames at 5 Hz through the balancer; the replica
    ``pid`` is killed (SIGKILL) after the ``kill``-th."""
    sent: dict[str, list[Sent]] = {vid: [] for vid in VEHICLES}
    async with httpx.AsyncClient(base_url=url, timeout=10.0) as client:
        uploaders = [
            Uploader(
                client,
                vid,
                fleet.loaded.model_id,
                key=keys[vid],
                compression="zstd",
                dtype="f32",
                retries=4,
                max_retry_after_s=0.2,
            )
            for vid in VEHICLES
        ]
        for i in range(frames):
            if i == kill:
                os.kill(pid, signal.SIGKILL)
            pose = (0.0, 0.0, 1.7, 0.0, 0.0, 0.0)
            answers = await asyncio.gather(
                *(
                    u.send(fleet.payload(), 0.2 * i, (5.0 * n, *pose[1:]))
                    for n, u in enumerate(uploaders)
                )
            )
            for vid, answer in zip(VEHICLES, answers, strict=True):
                sent[vid].append(answer)
            await asyncio.sleep(0.2)
    return sent


def test_a_replica_killed_mid_run_loses_no_accepted_frame(
    serve_edge: EdgeStarter,
    redis_server: RedisServer,
    tiny_weights: Path,
    keys: tuple[Path, dict[str, Ed25519PrivateKey]],
    fleet: Fleet,
    tmp_path: Path,
) -> None:
    options = ("--weights", str(tiny_weights), "--redis-url", redis_server.url)
    options += ("--fusion", "receiver", "--slot-wait", "0.5")
    with (
        serve_edge(keys[0], *options) as (one, _),
        serve_edge(keys[0], *options, killable=True) as (two, two_log),
        _balancer(tmp_path, [one, two]) as balancer,
    ):
        sent = asyncio.run(_drive(balancer, fleet, keys[1], 12, 4, _pid(two_log)))
        # Every frame was answered in the end, and not all by the survivor: the other
        # replica answered some before it was killed.
        answered = [s for runs in sent.values() for s in runs]
        assert all(s.status == "ok" for s in answered), sent
        assert _frames_taken(httpx.get(f"{one}/metrics").text) < len(answered)
        # No frame answered 200 is lost: the survivor and Redis hold each vehicle's last.
        stored = {v["vehicle_id"]: v["seq"] for v in httpx.get(f"{one}/v1/vehicles").json()}
        last = {vid: runs[-1].seq for vid, runs in sent.items()}
        assert stored == last
        redis = Redis.from_url(redis_server.url)
        assert {vid: int(redis.hget(f"fcooper:{{{vid}}}:auth", "seq")) for vid in VEHICLES} == last
        # Each vehicle's answers fused the other two, whichever replica took them.
        summary = {
            vid: [(s.attempts, s.message[:60], s.answer.get("fused")) for s in runs]
            for vid, runs in sent.items()
        }
        assert all(len(runs[-1].answer["fused"]) == 2 for runs in sent.values()), summary
        assert all(len(runs[1].answer["fused"]) == 2 for runs in sent.values()), summary


def _frames_taken(metrics: str) -> int:
    """The frames this replica took itself (fcooper_vehicle_frames_total, every series)."""
    return round(
        sum(
            sample.value
            for family in text_string_to_metric_families(metrics)
            if family.name == "fcooper_vehicle_frames"
            for sample in family.samples
            if sample.name == "fcooper_vehicle_frames_total"
        )
    )
