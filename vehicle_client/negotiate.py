"""The first call of a run: ``GET /v1/info``, checked against this vehicle (docs/edge.md).

The edge refuses features of another model with 409 (docs/edge.md, the paper's "same model"
assumption); asking first turns that into one clear message before any frame is extracted,
and catches what would otherwise fail frame by frame: a payload kind, compression or dtype the
edge does not take, and a mismatch of signing modes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fcooper.model.weights import LoadedWeights
from vehicle_client.errors import NegotiationError

__all__ = ["EdgeInfo", "check_info"]


@dataclass(frozen=True)
class EdgeInfo:
    """What the run keeps of the edge's answer."""

    model_id: str
    preset: str
    signed: bool
    slot_wait_s: float | None
    max_skew_s: float | None
    warning: str | None
    raw: dict[str, Any]


def _get(info: dict[str, Any], *path: str) -> Any:
    node: Any = info
    for key in path:
        if not isinstance(node, dict) or key not in node:
            raise NegotiationError(f"GET /v1/info: no {'.'.join(path)} in the answer")
        node = node[key]
    return node


def check_info(
    info: dict[str, Any],
    loaded: LoadedWeights,
    *,
    kind: str | None,
    compression: str,
    dtype: str,
    signing: bool,
) -> EdgeInfo:
    """Check the edge's ``/v1/info`` against the local detector and the run's options.

    kind None (mode ``none``) checks the model only. Raises :class:`NegotiationError` saying
    what differs and what to do.
    """
    cfg = loaded.detector.config
    model = _get(info, "model")
    theirs = _get(info, "model", "id")
    if theirs != loaded.model_id:
        raise NegotiationError(
            f"the edge runs model {theirs}, this vehicle {loaded.model_id}: both must load the "
            "same weights (--weights here, --weights of edge-server serve)"
        )
    expected = {
        "grid": list(cfg.grid.grid_size),
        "voxel_channels": cfg.voxel_channels,
        "spatial_channels": cfg.spatial_channels,
    }
    for name, mine in expected.items():
        if model.get(name) != mine:
            raise NegotiationError(
                f"the edge's model {name} is {model.get(name)}, this vehicle's {mine}"
            )
    if kind is not None:
        for name, mine in (("kinds", kind), ("compressions", compression)):
            taken = _get(info, name)
            if mine not in taken:
                raise NegotiationError(f"the edge takes {name} {taken}, not {mine!r}")
        if kind in ("voxel", "spatial") and dtype not in _get(info, "dtypes"):
            raise NegotiationError(f"the edge takes dtypes {_get(info, 'dtypes')}, not {dtype!r}")
    mode = _get(info, "auth", "mode")
    if kind is not None and mode == "signed" and not signing:
        raise NegotiationError(
            "the edge takes signed frames only: pass --key FILE or --keys-dir DIR "
            "(vehicle-client keygen makes keys; the edge enrols them)"
        )
    slots = info.get("slots") or {}
    return EdgeInfo(
        model_id=theirs,
        preset=str(model.get("preset", "")),
        signed=mode == "signed",
        slot_wait_s=slots.get("slot_wait_s"),
        max_skew_s=slots.get("max_skew_s"),
        warning=info.get("auth", {}).get("warning"),
        raw=info,
    )
