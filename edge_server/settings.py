"""The edge's configuration: a TOML file, the environment (``FCOOPER_EDGE_*``) and
``edge-server serve`` options, in rising precedence (docs/edge.md, "Settings").

pydantic-settings at the process edge only (STYLE.md habit 2): everything below receives a
validated, frozen :class:`EdgeSettings`. :func:`load_settings` reads all three (the serve
command); :func:`get_settings` reads the environment once; tests build their own
``EdgeSettings(...)`` and hand it to :func:`edge_server.app.create_app`.

List settings (``kinds``, ``compressions``, ``dtypes``) are comma-separated in the environment
and on the command line (``FCOOPER_EDGE_KINDS=voxel,spatial``); ``pose_gate`` is ``"M,DEG"``.
Sizes left unset (``max_decompressed_bytes``, ``max_body_bytes``) are derived from the loaded
detector's grid and channels (:mod:`edge_server.model`), so a frame can never declare more than
this model could ever send.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from contextvars import ContextVar
from functools import lru_cache
from ipaddress import IPv4Network, IPv6Network
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    Field,
    PositiveFloat,
    PositiveInt,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_settings import (
    BaseSettings,
    InitSettingsSource,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from fcooper.errors import ConfigError
from fcooper.vocabulary import COMPRESSIONS, DTYPES, KINDS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["EdgeSettings", "get_settings", "load_settings"]

#: What :func:`load_settings` read from its TOML file, for the settings built inside it.
_FILE_VALUES: ContextVar[dict[str, Any] | None] = ContextVar("edge_file_values", default=None)

_MiB = 1 << 20


def _shipped_weights() -> Path:
    """fcooper.model.weights.SHIPPED_WEIGHTS, found without importing torch (a test pins it)."""
    import fcooper

    return Path(fcooper.__file__).resolve().parent / "weights" / "lite.pt"


def _split(value: Any) -> Any:
    """``"a,b"`` -> ``("a", "b")`` for the environment and the command line."""
    if isinstance(value, str):
        return tuple(part.strip() for part in value.split(",") if part.strip())
    return value


class EdgeSettings(BaseSettings):
    """Every knob of one edge server; units are metres, seconds and bytes."""

    model_config = SettingsConfigDict(env_prefix="FCOOPER_EDGE_", frozen=True, extra="forbid")

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Arguments (options), then the environment, then the TOML file's values, if any."""
        from_file = InitSettingsSource(settings_cls, _FILE_VALUES.get() or {})
        return (init_settings, env_settings, from_file)

    host: str = Field(default="127.0.0.1", description="Address uvicorn binds.")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port (0: any free one).")
    weights: Path = Field(
        default_factory=_shipped_weights, description="Detector weights (default: shipped lite)."
    )
    kinds: Annotated[tuple[str, ...], NoDecode] = Field(
        default=KINDS,
        description="Payload kinds taken: voxel (VFF), spatial (SFF), points, boxes",
    )
    compressions: Annotated[tuple[str, ...], NoDecode] = Field(
        default=COMPRESSIONS, description="Content-Encodings taken."
    )
    dtypes: Annotated[tuple[str, ...], NoDecode] = Field(
        default=DTYPES, description="Feature encodings taken."
    )
    comm_range: float = Field(default=100.0, ge=0, description="Fuse neighbours within (m).")
    max_skew: float = Field(default=0.05, ge=0, description="Fuse frames captured within (s).")
    tol: float = Field(default=0.1, ge=0, description="VFF voxel-boundary tolerance (m).")
    pose_gate: Annotated[tuple[float, float] | None, NoDecode] = Field(
        default=None, description="'M,DEG': do not fuse a frame reporting a worse pose sigma."
    )
    max_neighbours: int = Field(
        default=8, ge=0, description="Fuse at most this many neighbours, the nearest."
    )
    # 0.3 s: with 0.1 s, 30 corridor cars whose uploads spread over 100 ms left some of a
    # slot's uploads for a second pass (1.6 passes per slot, client p99 2.0 s); with 0.3 s one
    # pass takes them all (p99 830 ms; benchmarks/results/load.md). Waiting costs nothing when
    # every expected neighbour comes; the deadline only bounds the wait for one that does not.
    slot_wait: float = Field(
        default=0.3, ge=0, le=10, description="Deadline (s) to wait for a slot's neighbours."
    )
    max_refusions: int = Field(
        default=2, ge=0, description="Re-fusions of a frame for its slot's late neighbours."
    )
    fusion: Literal["area", "receiver"] = Field(
        default="area",
        description="area: one pass per capture slot over the area its vehicles cover; "
        "receiver: one pass per upload in the uploader's frame (docs/edge.md).",
    )
    # auto: on the AVX-512 BF16 EPYC of the benchmarks the 30-car corridor's RPN took 56
    # instead of 164 ms, and the test split's 768 AP figures moved by -0.03 points on average
    # (-0.7 to +0.9 in the smallest groups; docs/edge.md).
    precision: Literal["auto", "fp32", "bf16"] = Field(
        default="auto",
        description="The RPN's inference precision; auto: bf16 where the CPU has AVX-512 BF16 "
        "or on a GPU (docs/edge.md).",
    )
    area_origin: Annotated[tuple[float, float], NoDecode] = Field(
        default=(0.0, 0.0), description="'X,Y': the area frame's origin in the world (m)."
    )
    area_yaw: float = Field(
        default=0.0, description="The area frame's x axis in the world (deg): the main road."
    )
    coverage: PositiveFloat | None = Field(
        default=None,
        description="Refuse frames posed farther than this (m) from --area-origin as "
        "implausible (default: anywhere).",
    )
    ttl: PositiveFloat = Field(default=3.0, description="Forget a vehicle silent this long (s).")
    max_vehicles: PositiveInt = Field(default=256, description="Vehicles stored at once.")
    metrics_ttl: PositiveFloat = Field(
        default=300.0,
        description="Keep a vehicle's metric series this long after its last frame (s).",
    )
    max_store_bytes: PositiveInt = Field(default=256 * _MiB, description="Decoded bytes stored.")
    max_body_bytes: PositiveInt | None = Field(
        default=None, description="Body cap (default: the largest f32 frame, compressed)."
    )
    max_decompressed_bytes: PositiveInt | None = Field(
        default=None, description="Inflated cap (default: the largest f32 frame of the model)."
    )
    max_points: PositiveInt = Field(
        default=250_000, le=1 << 22, description="Points (raw fusion) or boxes in one frame."
    )
    memory_budget_bytes: PositiveInt = Field(
        default=2048 * _MiB, description="Bound on bodies + decoding + store + fusion memory."
    )
    max_in_flight: PositiveInt = Field(
        default=64,
        description="Verified frames being decoded and stored at once (per receiver: until "
        "answered; area fusion: a request waiting for its slot's pass holds no place).",
    )
    body_timeout: PositiveFloat = Field(
        default=2.0, description="Seconds a body may take on top of its size at min_body_rate."
    )
    min_body_rate: PositiveInt = Field(
        default=125_000, description="Bytes/s a body must keep up (else 408; DSRC's 1 Mb/s)."
    )
    max_connections: PositiveInt = Field(
        default=512, description="Open HTTP connections at once; more get 503 (uvicorn)."
    )
    header_bytes: PositiveInt = Field(
        default=16384, description="Bytes of request line + headers at most (h11)."
    )
    header_timeout: PositiveFloat = Field(
        default=5.0, description="Seconds a connection has to send a request's headers."
    )
    decode_workers: PositiveInt = Field(default=2, description="Threads that decode frames.")
    inference_workers: PositiveInt = Field(default=1, description="Threads that fuse, detect.")
    # Off: on the 2-core box, sharing it with the load generator, two A/B runs at 100 cars
    # showed no gain (p99 0.98 s in the server's process against 1.67 s in its own, the host's
    # speed moving 2x between runs; docs/edge.md); it is for boxes with cores to spare.
    inference_process: bool = Field(
        default=False,
        description="Area fusion: run each pass in a process of its own (one per inference "
        "worker), apart from the event loop and the decoding (docs/edge.md).",
    )
    queue_size: int = Field(default=32, ge=0, description="Fusions that may wait; then 503.")
    max_queue_wait: float = Field(
        default=0.5,
        ge=0,
        description="Refuse a frame (503) that would wait longer (s) for a fusion (0: no bound).",
    )
    # None: by the fusion. Per receiver, 1: on 2 cores one torch thread served as many VFF
    # fusions/s as two (18.6 vs 14.8 in slot bursts of 12) at a lower latency, and left the
    # other core to HTTP and decoding. Per area, 2: one slot's pass is one large map, and two
    # threads answered 10 cars of the 300 m corridor at p50 566 / p99 748 ms against 842 /
    # 2340 ms with one (benchmarks/results/load.md).
    torch_threads: PositiveInt | None = Field(
        default=None, description="torch CPU threads (default: 2 for area fusion, else 1)."
    )
    rate_limit_hz: float = Field(
        default=5.0, ge=0, description="Sustained frames/s per vehicle (0: no limit)."
    )
    rate_burst: PositiveInt = Field(default=3, description="Frames a vehicle may send at once.")
    keys_dir: Path | None = Field(default=None, description="Enrolled keys, <vehicle_id>.pub.")
    allow_unsigned: bool = Field(default=False, description="Take unsigned frames (demos only).")
    # Vehicles and edge on one clock (GPS time, the shared clock of docs/formats.md): a capture
    # time more than this from the edge's wall clock is refused, which also bounds how old a
    # frame an edge restarted without its replay file could take once more.
    clock_window: float = Field(
        default=30.0,
        ge=0,
        description="Refuse capture times further (s) from the edge's wall clock (0: off).",
    )
    read_token: SecretStr | None = Field(
        default=None,
        description="Bearer token that reads vehicle positions and detections (any client).",
    )
    read_from: Annotated[tuple[IPv4Network | IPv6Network, ...], NoDecode] = Field(
        default=(IPv4Network("127.0.0.0/8"), IPv6Network("::1/128")),
        description="Networks that read positions and detections without the token.",
    )
    replay_file: Path | None = Field(
        default=None,
        description="Keep each vehicle's last seq and time here across restarts (JSON).",
    )
    redis_url: SecretStr | None = Field(
        default=None,
        description="Share replay state, rate limits, frames and answers with every edge on "
        "this Redis (redis://[:password@]host:port/db; default: this edge alone).",
    )
    redis_prefix: str = Field(
        default="fcooper",
        pattern=r"^[A-Za-z0-9_.-]{1,32}$",
        description="Key and channel prefix in Redis: edges with the same one share.",
    )
    redis_timeout: PositiveFloat = Field(
        default=0.5, description="Seconds a Redis call may take before the upload gets 503."
    )
    share_cell: PositiveFloat = Field(
        default=250.0, description="Side (m) of the area cells frames are published by."
    )
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        default="info", description="Log level of the edge and uvicorn."
    )

    @property
    def threads(self) -> int:
        """The torch threads the edge runs with: ``torch_threads``, else by the fusion."""
        return self.torch_threads or (2 if self.fusion == "area" else 1)

    def body_deadline(self, announced: int | None) -> Callable[[int], float]:
        """Seconds a body may take, given what arrived so far: ``body_timeout`` plus its
        announced size (or, chunked, what came so far plus one more chunk's worth) at
        ``min_body_rate``."""

        def deadline(received: int) -> float:
            size = announced if announced is not None else received + 65536
            return self.body_timeout + size / self.min_body_rate

        return deadline

    @field_validator("kinds", "compressions", "dtypes", "read_from", mode="before")
    @classmethod
    def _lists(cls, value: Any) -> Any:
        return _split(value)

    @field_validator("area_origin", mode="before")
    @classmethod
    def _origin(cls, value: Any) -> Any:
        return _split(value)

    @field_validator("pose_gate", mode="before")
    @classmethod
    def _gate(cls, value: Any) -> Any:
        return _split(value) if value != "" else None

    @model_validator(mode="after")
    def _vocabularies(self) -> EdgeSettings:
        for name, known in (("kinds", KINDS), ("compressions", COMPRESSIONS)):
            chosen = getattr(self, name)
            if not chosen or set(chosen) - set(known):
                raise ValueError(f"{name} must be a non-empty subset of {list(known)}")
        if not self.dtypes or set(self.dtypes) - set(DTYPES):
            raise ValueError(f"dtypes must be a non-empty subset of {list(DTYPES)}")
        if not self.allow_unsigned and self.keys_dir is None:
            raise ValueError("keys_dir is required unless allow_unsigned is set")
        return self


@lru_cache(maxsize=1)
def get_settings() -> EdgeSettings:
    """The settings from the environment, read once per process."""
    return EdgeSettings()


def load_settings(config: Path | None = None, **options: Any) -> EdgeSettings:
    """The settings of ``edge-server serve``: ``options`` (the command line's, None = not
    given) over the ``FCOOPER_EDGE_*`` environment over the TOML file ``config`` (keys are
    the field names, ``slot_wait = 0.3``; lists as TOML arrays or comma-separated strings) over
    the defaults. A file that cannot be read or parsed, a key that is no setting, or a bad value
    that came from the file raises :class:`~fcooper.errors.ConfigError` naming the file."""
    given = {k: v for k, v in options.items() if v is not None}
    if config is None:
        return EdgeSettings(**given)
    try:
        values = tomllib.loads(config.read_text())
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{config}: cannot be read ({error})") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{config}: not TOML ({error})") from None
    unknown = sorted(set(values) - set(EdgeSettings.model_fields))
    if unknown:
        raise ConfigError(
            f"{config}: {unknown[0]!r} is no edge setting (`edge-server serve --help` lists them)"
        )
    token = _FILE_VALUES.set(values)
    try:
        return EdgeSettings(**given)
    except ValidationError as error:
        first = error.errors()[0]
        name = str(first["loc"][0]) if first["loc"] else ""
        from_file = name in values and name not in given
        if from_file and f"FCOOPER_EDGE_{name.upper()}" not in os.environ:
            message = first["msg"].removeprefix("Value error, ")
            raise ConfigError(f"{config}: {name}: {message}") from None
        raise
    finally:
        _FILE_VALUES.reset(token)
