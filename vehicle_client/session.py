"""One run of the client, start to report: what ``vehicle-client --frames DIR --server URL`` does.

:func:`prepare` loads the detector, opens the frame directory, picks the vehicles and
captures, loads the keys, builds the link and negotiates with the edge (``GET /v1/info``);
:func:`run` replays the fleet on the wall clock (:class:`vehicle_client.replay.Fleet`), then
detects alone on the frames that were answered (after the clock, so that the baseline's CPU
never delays an upload), judges both against the labels and assembles the report.

Ctrl-C (SIGINT) and SIGTERM stop the replay cleanly: frames under way are recorded as
``interrupted`` and the report is still written; a second Ctrl-C aborts at once.
Outcomes (the CLI maps them to exit codes): ``ok`` every capture answered; ``incomplete``
some frames skipped, dropped or timed out; ``error`` the run (or a vehicle) was stopped;
``interrupted``.
"""

from __future__ import annotations

import asyncio
import datetime
import json
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from fcooper.errors import ConfigError, FCooperError
from fcooper.frames import FrameSource, open_frames
from fcooper.model.weights import SHIPPED_WEIGHTS, LoadedWeights, display_path, load_detector
from fcooper.mounting import leveller
from fcooper.vehicle import extract
from vehicle_client.config import ClientConfig
from vehicle_client.errors import ClientError, NegotiationError, UnreachableError
from vehicle_client.keys import load_keys
from vehicle_client.link import Link, make_link
from vehicle_client.negotiate import EdgeInfo, check_info
from vehicle_client.replay import Fleet, FrameRecord, Prepared, extract_frame
from vehicle_client.report import REPORT_VERSION, accuracy, frame_json, summarize

__all__ = ["OUTCOMES", "RunResult", "Session", "prepare", "run", "write_report"]

OUTCOMES = ("ok", "incomplete", "error", "interrupted")


@dataclass
class Session:
    """Everything a replay needs, checked before the clock starts."""

    config: ClientConfig
    loaded: LoadedWeights
    source: FrameSource
    vehicles: tuple[str, ...]
    indices: tuple[int, ...]
    rate_hz: float
    keys: dict[str, Ed25519PrivateKey]
    link: Link
    edge: EdgeInfo | None
    prepared: dict[tuple[str, int], Prepared] = field(default_factory=dict)


@dataclass
class RunResult:
    """The report (a JSON-ready dict), the records behind it and how the run ended."""

    report: dict[str, Any]
    records: list[FrameRecord]
    outcome: str
    error: FCooperError | None = None


def _select(source: FrameSource, config: ClientConfig) -> tuple[tuple[str, ...], tuple[int, ...]]:
    known = source.vehicle_ids
    if config.vehicles is not None:
        unknown = [v for v in config.vehicles if v not in known]
        if unknown:
            raise ConfigError(
                f"vehicles: {', '.join(unknown)} not in {source.root} "
                f"(vehicles: {', '.join(known) or 'none'})"
            )
    vehicles = tuple(config.vehicles) if config.vehicles is not None else known
    if not vehicles:
        raise ConfigError(f"frames: {source.root} holds no vehicle folder")
    indices = tuple(i for i in source.indices() if any(i in source.indices(v) for v in vehicles))
    if config.frames_limit is not None:
        indices = indices[: config.frames_limit]
    if not indices:
        raise ConfigError(f"frames: {source.root} holds no frames of {', '.join(vehicles)}")
    return vehicles, indices


def negotiate(config: ClientConfig, loaded: LoadedWeights, signing: bool) -> EdgeInfo:
    """``GET /v1/info`` (unshaped: it is not part of the measurement) and its check."""
    url = f"{config.base_url}/v1/info"
    try:
        response = httpx.get(url, timeout=min(10.0, config.timeout_s))
    except httpx.ConnectError as exc:
        raise UnreachableError(config.base_url, " ".join(str(exc).split()) or "refused") from None
    except httpx.TimeoutException:
        raise UnreachableError(config.base_url, "no answer to GET /v1/info in time") from None
    except httpx.HTTPError as exc:
        raise UnreachableError(config.base_url, " ".join(str(exc).split())) from None
    if response.status_code != 200:
        raise NegotiationError(
            f"GET {url}: {response.status_code} {response.text[:200]} (is this an F-Cooper edge?)"
        )
    try:
        info = response.json()
    except json.JSONDecodeError:
        raise NegotiationError(
            f"GET {url}: the answer is not JSON (is this an F-Cooper edge?)"
        ) from None
    return check_info(
        info,
        loaded,
        kind=config.kind,
        compression=config.compression,
        dtype=config.dtype,
        signing=signing,
    )


def prepare(
    config: ClientConfig, *, on_extract: Callable[[int, int], None] | None = None
) -> Session:
    """Check everything a run needs; raises :class:`FCooperError` subclasses naming the fault."""
    source = open_frames(config.frames)
    source.frame_transform = leveller(config.mounting)  # the vehicle levels before it extracts
    vehicles, indices = _select(source, config)
    keys = (
        {}
        if config.allow_unsigned
        else load_keys(vehicles, key=config.key, keys_dir=config.keys_dir)
    )
    link = make_link(config.link, config.seed)
    loaded = load_detector(config.weights or SHIPPED_WEIGHTS)
    edge = negotiate(config, loaded, signing=bool(keys)) if config.kind is not None else None
    rate = config.rate_hz or source.scene.rate_hz or 1.0
    session = Session(config, loaded, source, vehicles, indices, rate, keys, link, edge)
    if config.precompute:
        todo = [(v, i) for i in indices for v in vehicles if i in source.indices(v)]
        for n, (vid, index) in enumerate(todo):
            session.prepared[vid, index] = extract_frame(loaded, source, config, vid, index)
            if on_extract is not None:
                on_extract(n + 1, len(todo))
    return session


async def _replay(fleet: Fleet) -> bool:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    installed = []

    def first_signal(signum: int) -> None:
        stop.set()
        # The next Ctrl-C takes the default path (KeyboardInterrupt): a way out of a hang.
        loop.remove_signal_handler(signum)

    for signum in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(signum, first_signal, signum)
            installed.append(signum)
        except (NotImplementedError, RuntimeError, ValueError):  # not the main thread
            pass
    try:
        return await fleet.run(stop)
    finally:
        for signum in installed:
            loop.remove_signal_handler(signum)


def _alone(session: Session, records: list[FrameRecord]) -> None:
    """The vehicle's own detections on every answered frame that has none yet."""
    det = session.loaded.detector
    for r in records:
        if r.status == "ok" and r.alone_boxes is None:
            frame = session.source.read(r.vehicle_id, r.index)
            own = extract(det, frame.points, "boxes").detections
            assert own is not None
            r.alone_boxes = own.boxes.double().tolist()
            r.alone_scores = own.scores.double().tolist()


def run(
    session: Session,
    *,
    on_fleet: Callable[[Fleet], None] | None = None,
    on_message: Callable[[str], None] | None = None,
    on_frame: Callable[[FrameRecord], None] | None = None,
    command: str = "",
) -> RunResult:
    """Replay, detect alone, judge, report. Never raises for what happened on the wire: the
    result's ``error`` holds the error that stopped the run."""
    config = session.config
    fleet = Fleet(
        config,
        session.loaded,
        session.source,
        session.vehicles,
        session.indices,
        session.rate_hz,
        session.keys,
        session.link,
        prepared=session.prepared,
        on_message=on_message,
        on_frame=on_frame,
    )
    if on_fleet is not None:
        on_fleet(fleet)
    started = datetime.datetime.now(datetime.timezone.utc)
    clock = time.perf_counter()
    error: FCooperError | None = None
    interrupted = False
    try:
        interrupted = asyncio.run(_replay(fleet))
    except ClientError as exc:
        error = exc
    except KeyboardInterrupt:
        interrupted = True
    duration = time.perf_counter() - clock
    records = sorted(fleet.records, key=lambda r: (r.index, r.vehicle_id))
    for r in records:
        if r.status == "pending":
            r.status = "interrupted"
    if not interrupted:
        _alone(session, records)
    outcome = _outcome(records, interrupted, error)
    report = _report(session, records, started, duration, outcome, error, interrupted, command)
    return RunResult(report, records, outcome, error)


def _outcome(records: list[FrameRecord], interrupted: bool, error: FCooperError | None) -> str:
    if interrupted:
        return "interrupted"
    if error is not None or any(r.status in ("stop_vehicle", "stop_fleet") for r in records):
        return "error"
    if any(r.status not in ("ok", "local") for r in records):
        return "incomplete"
    return "ok"


def _report(
    session: Session,
    records: list[FrameRecord],
    started: datetime.datetime,
    duration: float,
    outcome: str,
    error: FCooperError | None,
    interrupted: bool,
    command: str,
) -> dict[str, Any]:
    c, scene, edge = session.config, session.source.scene, session.edge
    return {
        "version": REPORT_VERSION,
        "command": command,
        "started": started.isoformat(timespec="seconds"),
        "duration_s": round(duration, 3),
        "outcome": outcome,
        "interrupted": interrupted,
        "error": None if error is None else str(error),
        "frames_dir": str(session.source.root),
        "scene": {
            "name": scene.name,
            "lidar": scene.lidar,
            "rate_hz": scene.rate_hz,
            "scenario": scene.scenario,
            "seed": scene.seed,
        },
        "server": c.base_url,
        "edge": None
        if edge is None
        else {
            "model": edge.model_id,
            "preset": edge.preset,
            "signed": edge.signed,
            "slot_wait_s": edge.slot_wait_s,
            "max_skew_s": edge.max_skew_s,
        },
        "model": session.loaded.model_id,
        "weights": display_path(c.weights or SHIPPED_WEIGHTS),
        "options": {
            "mode": c.mode,
            "kind": c.kind,
            "channels": None if c.channels is None else list(c.channels),
            "foreground": c.foreground,
            "compression": c.compression,
            "dtype": c.dtype,
            "rate_hz": session.rate_hz,
            "clock": c.clock,
            "precompute": c.precompute,
            "signed": bool(session.keys),
            "mounting": c.mounting,
        },
        "link": {"profile": session.link.profile, "shaped": session.link.shaped, "seed": c.seed},
        "vehicles": list(session.vehicles),
        "summary": summarize(records, session.vehicles),
        "accuracy": accuracy(
            records, session.source, session.loaded.detector.config.grid, session.vehicles
        ),
        "frames": [frame_json(r) for r in records],
    }


def write_report(report: dict[str, Any], path: Path) -> Path:
    """Write the report as JSON (atomically: a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    tmp.replace(path)
    return path
