"""What one run of the client does: a frozen, validated :class:`ClientConfig`.

The CLI builds it from its options; everything below reads it. Fusion modes map to the wire's
payload kinds (README.md): ``vff`` -> ``voxel``, ``sff`` -> ``spatial``, ``raw`` ->
``points``, ``late`` -> ``boxes``; ``none`` uploads nothing (the vehicle detects alone).
Invalid values raise :class:`~fcooper.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from fcooper.errors import ConfigError
from fcooper.mounting import leveller
from fcooper.vocabulary import COMPRESSIONS, DTYPES

__all__ = [
    "KIND_OF_MODE",
    "MODES",
    "ClientConfig",
    "channel_ranking",
    "parse_channels",
    "parse_pose_sigma",
]

KIND_OF_MODE: dict[str, str | None] = {
    "vff": "voxel",
    "sff": "spatial",
    "raw": "points",
    "late": "boxes",
    "none": None,
}
MODES: tuple[str, ...] = tuple(KIND_OF_MODE)
CLOCKS = ("wall", "scene")


def channel_ranking(weights: Path | None) -> list[int] | None:
    """The SFF channel ranking ``fcooper rank-channels`` stored in the weights' manifest."""
    from fcooper.model.weights import SHIPPED_WEIGHTS, manifest_path

    manifest = manifest_path(weights or SHIPPED_WEIGHTS)
    if not manifest.is_file():
        return None
    ranking = json.loads(manifest.read_text()).get("channel_ranking")
    return [int(c) for c in ranking] if isinstance(ranking, list) else None


def parse_channels(text: str | None, ranking: list[int] | None) -> tuple[int, ...] | None:
    """SFF channel selection: ``"55-99"`` (a range), ``"top16"`` (the weights' ranking) or
    ``"0,3,7"``; None or ``""`` = all channels."""
    if not text:
        return None
    text = text.strip()
    try:
        if text.startswith("top"):
            k = int(text[3:])
            if not ranking:
                raise ConfigError("channels: top-k needs a channel ranking in the weights manifest")
            if not 1 <= k <= len(ranking):
                raise ConfigError(f"channels: top-k needs 1 <= k <= {len(ranking)}, got {k}")
            return tuple(sorted(ranking[:k]))
        if "-" in text:
            first, last = (int(p) for p in text.split("-", 1))
            if first < 0 or last < first:
                raise ConfigError(f"channels: range {text!r} must be FIRST-LAST with 0 <= FIRST")
            return tuple(range(first, last + 1))
        chosen = tuple(sorted({int(p) for p in text.split(",") if p.strip()}))
    except ValueError:
        raise ConfigError(
            f"channels: {text!r} is not a range (55-99), top-k (top16) or a list (0,3,7)"
        ) from None
    if not chosen or chosen[0] < 0:
        raise ConfigError(f"channels: {text!r} names no valid channel")
    return chosen


def parse_pose_sigma(text: str | None) -> tuple[float, float] | None:
    """``"M,DEG"`` (e.g. ``"0.2,0.5"``): the GPS/IMU accuracy a vehicle reports with its
    poses, metres and degrees; None or ``""``: none given."""
    if not text:
        return None
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        m, deg = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"pose_sigma: expected M,DEG (e.g. 0.2,0.5), got {text!r}") from None
    return (m, deg)


@dataclass(frozen=True)
class ClientConfig:
    """One replay of a frame directory against one edge.

    frames:        the frame directory (docs/formats.md); each vehicle folder is one car.
    server:        the edge's base URL (``http://127.0.0.1:8000``).
    mode:          one of :data:`MODES`.
    channels:      SFF only: channel indices sent (None: all).
    foreground:    VFF/SFF: only the cells near the vehicle's own RPN's hits; None (the
                   default): on for VFF and SFF. Measured (benchmarks/results/payload.md,
                   end_to_end.md): 4-6x fewer bytes for at most 0.6 AP, and on dsrc-6 the
                   uplink 179 -> 19 ms for 38 ms more extraction on the car.
    compression:   ``zstd`` | ``gzip``; dtype: ``f32`` | ``f16`` | ``u8`` (features).
    rate_hz:       captures per second on the wall clock (None: the directory's ``rate_hz``).
    link:          a netem preset; ``ideal`` sends unshaped. seed: the link's RNG seed.
    key / keys_dir: a private key (one vehicle) or ``<keys_dir>/<vehicle>.key`` per vehicle.
    allow_unsigned: send without signatures (only to an edge that takes them).
    report:        where the JSON report goes (None: nowhere).
    frames_limit:  replay at most this many captures; vehicles: only these ids (None: all).
    precompute:    extract every frame before the clock starts (for fleets a CPU cannot
                   extract live); then the replay only encodes, signs and uploads.
    clock:         ``wall``: capture time = the wall-clock instant of the capture (a GPS
                   clock; re-runs against one edge keep time moving forward); ``scene``: the
                   times recorded in the directory.
    mounting:      how each cloud is levelled before voxelising (:func:`fcooper.mounting.leveller`:
                   ``off``, ``auto``, or ``HEIGHT[,PITCH,ROLL]`` from the rig's calibration).
    pose_sigma:    the GPS/IMU accuracy (metres, degrees) sent with every pose, for the edge's
                   pose gate; None: each frame's recorded pose-noise sigmas where the
                   directory has them (simulated scenes), else none.
    timeout_s:     give up on one answer after this; retries: attempts after the first for
                   transient failures; max_retry_after_s caps the edge's ``Retry-After``.
    outage_s:      how long the edge may refuse connections mid-run (a restart) before the
                   run stops; the captures meanwhile are lost as ``unreachable``.
    """

    frames: Path
    server: str
    mode: str = "vff"
    channels: tuple[int, ...] | None = None
    foreground: bool | None = None
    compression: str = "zstd"
    dtype: str = "u8"
    rate_hz: float | None = None
    link: str = "dsrc-6"
    seed: int = 0
    key: Path | None = None
    keys_dir: Path | None = None
    allow_unsigned: bool = False
    report: Path | None = None
    frames_limit: int | None = None
    vehicles: tuple[str, ...] | None = None
    precompute: bool = False
    clock: str = "wall"
    timeout_s: float = 10.0
    retries: int = 3
    max_retry_after_s: float = 5.0
    outage_s: float = 30.0
    weights: Path | None = None
    pose_sigma: tuple[float, float] | None = None
    mounting: str = "off"

    def __post_init__(self) -> None:
        leveller(self.mounting)  # ConfigError naming the field for a bad value
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.channels is not None and self.mode != "sff":
            raise ConfigError(f"channels: channel selection applies to sff, not {self.mode}")
        if self.foreground and self.mode not in ("vff", "sff"):
            raise ConfigError(f"foreground applies to vff or sff, not {self.mode}")
        if self.foreground is None:
            object.__setattr__(self, "foreground", self.mode in ("vff", "sff"))
        if self.compression not in COMPRESSIONS:
            raise ConfigError(
                f"compression must be one of {', '.join(COMPRESSIONS)}, got {self.compression!r}"
            )
        if self.dtype not in DTYPES:
            raise ConfigError(f"dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")
        if self.rate_hz is not None and not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"rate_hz must be a finite number > 0, got {self.rate_hz}")
        if self.frames_limit is not None and self.frames_limit < 1:
            raise ConfigError(f"frames_limit must be >= 1, got {self.frames_limit}")
        if self.key is not None and self.keys_dir is not None:
            raise ConfigError("key: give --key or --keys-dir, not both")
        if self.allow_unsigned and (self.key is not None or self.keys_dir is not None):
            raise ConfigError("allow_unsigned: unsigned frames take no key")
        if self.clock not in CLOCKS:
            raise ConfigError(f"clock must be one of {', '.join(CLOCKS)}, got {self.clock!r}")
        if not (self.timeout_s > 0 and math.isfinite(self.timeout_s)):
            raise ConfigError(f"timeout_s must be > 0, got {self.timeout_s}")
        if self.retries < 0:
            raise ConfigError(f"retries must be >= 0, got {self.retries}")
        if not (self.outage_s >= 0 and math.isfinite(self.outage_s)):
            raise ConfigError(f"outage_s must be a finite number >= 0, got {self.outage_s}")
        if self.pose_sigma is not None and not all(
            math.isfinite(v) and v >= 0 for v in self.pose_sigma
        ):
            raise ConfigError(f"pose_sigma must be finite and >= 0, got {self.pose_sigma}")
        if not self.server.startswith(("http://", "https://")):
            raise ConfigError(f"server must be an http:// or https:// URL, got {self.server!r}")

    @property
    def kind(self) -> str | None:
        """The payload kind uploaded (None for mode ``none``)."""
        return KIND_OF_MODE[self.mode]

    @property
    def base_url(self) -> str:
        return self.server.rstrip("/")
