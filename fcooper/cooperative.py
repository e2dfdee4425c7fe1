"""Cooperative detection for one receiver from frames on disk: the seam, end to end, offline.

What the edge runs per receiver, and what evaluation runs (paper Fig. 3): every vehicle's frame
goes through :func:`fcooper.vehicle.extract`, is encoded and decoded as a real wire frame
(:mod:`fcooper.codec`), and the edge's :func:`fcooper.edge.fuse_and_detect` fuses the
receiver's payload with its neighbours'. So the AP evaluation publishes is the AP of the code
that serves. Modes:

- ``none``: the receiver's own voxel features only;
- ``vff`` / ``sff`` / ``raw`` / ``late``: voxel features / spatial maps / points / boxes of
  every vehicle, fused at the edge.

The neighbours' payloads may be reduced as a vehicle would (``channels``, ``foreground``); the
receiver's own payload is always whole — a vehicle that wants its own detections from the edge
uploads all it has. Each vehicle reports the pose it *believes* (``Frame.pose``) and, where the
frame knows it, its GPS/IMU sigma (``Frame.pose_noise``) for the edge's pose gate.
"""

from __future__ import annotations

from collections.abc import Sequence

from fcooper.area import Area, fuse_area
from fcooper.codec import WireFrame, decode, encode
from fcooper.edge import EdgeResult, FusionSettings, fuse_and_detect
from fcooper.errors import ConfigError
from fcooper.frames import Frame
from fcooper.model import Detections, Detector
from fcooper.vehicle import extract

__all__ = ["FUSION_MODES", "CooperativeDetector", "FusionSettings"]

FUSION_MODES = ("none", "vff", "sff", "raw", "late")
_KIND = {"none": "voxel", "vff": "voxel", "sff": "spatial", "raw": "points", "late": "boxes"}


class CooperativeDetector:
    """A :class:`Detector` plus the fusion modes, for one receiver and its neighbours.

    settings:   the edge's fusion settings (tolerance, range, skew, pose gate).
    channels:   SFF channels the neighbours send (None: all).
    foreground: neighbours send only the cells near their own RPN's hits (VFF, SFF).
    dtype:      feature encoding on the wire (``f32`` is exact; ``f16``, ``u8`` as a vehicle
                would send); ``codec=False`` hands the payloads over without encoding them,
                where the codec would only cost time.
    model_id:   the ``model`` field of the frames (``LoadedWeights.model_id``; default
                ``<preset>:offline``), checked by the edge.
    area:       answer as an area edge does (:func:`fcooper.area.fuse_area` over the
                receiver's and its neighbours' uploads, its answer taken); None: per receiver
                (:func:`fcooper.edge.fuse_and_detect`).
    """

    def __init__(
        self,
        detector: Detector,
        settings: FusionSettings | None = None,
        *,
        channels: Sequence[int] | None = None,
        foreground: bool = False,
        dtype: str = "f32",
        codec: bool = True,
        model_id: str | None = None,
        area: Area | None = None,
    ) -> None:
        self.detector = detector.eval()
        self.settings = settings or FusionSettings()
        self.channels = None if channels is None else tuple(channels)
        self.foreground = foreground
        self.dtype = dtype
        self.codec = codec
        self.model_id = model_id or f"{detector.config.name}:offline"
        self.area = area

    def upload(self, frame: Frame, kind: str, *, whole: bool = False) -> WireFrame:
        """What ``frame``'s vehicle uploads for ``kind``, as the edge receives it (decoded);
        ``whole`` ignores the reducers (the receiver's own upload)."""
        reduce = not whole and kind in ("voxel", "spatial")
        extraction = extract(
            self.detector,
            frame.points,
            kind,
            channels=self.channels if reduce and kind == "spatial" else None,
            foreground=reduce and self.foreground,
        )
        noise = frame.pose_noise
        wire = WireFrame(
            frame.vehicle_id,
            0,
            frame.t,
            tuple(float(p) for p in frame.pose),  # type: ignore[arg-type]
            self.model_id,
            extraction.payload,
            None if noise is None else (noise.sigma_m, noise.sigma_deg),
        )
        if not self.codec:
            return wire
        return decode(encode(wire, dtype=self.dtype), "zstd")

    def run(self, receiver: Frame, others: Sequence[Frame], mode: str) -> EdgeResult:
        """The edge's full answer for ``receiver`` under fusion ``mode``."""
        if mode not in FUSION_MODES:
            raise ConfigError(
                f"unknown fusion mode {mode!r}; choose one of {', '.join(FUSION_MODES)}"
            )
        kind = _KIND[mode]
        own = self.upload(receiver, kind, whole=True)
        neighbours = [] if mode == "none" else [self.upload(f, kind) for f in others]
        if self.area is not None:
            uploads = [own, *neighbours]
            result = fuse_area(
                self.detector, uploads, self.area, self.settings, model=self.model_id
            )
            return result.answers[own.vehicle_id]
        return fuse_and_detect(self.detector, own, neighbours, self.settings, model=self.model_id)

    def detect(self, receiver: Frame, others: Sequence[Frame], mode: str) -> Detections:
        """Detections in the receiver's LiDAR frame for fusion ``mode``."""
        return self.run(receiver, others, mode).detections
