"""``vehicle-client``: emulated connected vehicles for the F-Cooper edge (README.md).

A run replays a frame directory on the wall clock — one vehicle folder is one car, several are
a fleet sharing one emulated radio channel — and for every capture extracts the payload with the
shipped model through :func:`fcooper.vehicle.extract`, encodes and signs it, uploads it through
the link (:mod:`netem`) and reads the fused boxes back; the report says per frame and per stage
where the time and the bytes went, and how the fused boxes compare with the car's own.
It imports :mod:`fcooper` and :mod:`netem`, never the edge: the two meet on the wire only.

Modules: ``config`` (what a run does), ``keys`` (key pairs, ``keygen``), ``negotiate``
(``GET /v1/info`` against the local model), ``link`` (the shared channel and each vehicle's
transport), ``upload`` (one frame: encode, sign, POST, retries), ``replay`` (the fleet on the
clock, frame records), ``report`` (summary, stages, AP), ``session`` (prepare, run, write the
report), ``render`` (rich tables), ``errors`` (the client's errors and what each refusal does)
and ``cli`` (the console entry).

    >>> session = prepare(ClientConfig(Path("scene"), "http://127.0.0.1:8000"))  # doctest: +SKIP
    >>> result = run(session)                       # result.report: the JSON report
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vehicle_client.config import MODES, ClientConfig
    from vehicle_client.errors import ClientError, NegotiationError, RefusedError, UnreachableError
    from vehicle_client.session import RunResult, Session, prepare, run, write_report

__all__ = [
    "MODES",
    "ClientConfig",
    "ClientError",
    "NegotiationError",
    "RefusedError",
    "RunResult",
    "Session",
    "UnreachableError",
    "prepare",
    "run",
    "write_report",
]

# Where each export lives: imported on first use, so that ``vehicle-client --help`` and
# ``keygen`` start without torch (the run modules need it).
_HOMES = {
    "MODES": "config",
    "ClientConfig": "config",
    "ClientError": "errors",
    "NegotiationError": "errors",
    "RefusedError": "errors",
    "UnreachableError": "errors",
    "RunResult": "session",
    "Session": "session",
    "prepare": "session",
    "run": "session",
    "write_report": "session",
}


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        return getattr(importlib.import_module(f"vehicle_client.{_HOMES[name]}"), name)
    raise AttributeError(f"module 'vehicle_client' has no attribute {name!r}")
