"""The vehicle side of the seam: one LiDAR frame -> the payload a vehicle uploads (paper Fig. 3).

Every vehicle runs the same detector up to the cut its fusion mode asks for:

- ``voxel`` (VFF): voxelize + VFE -> the sparse voxel feature table;
- ``spatial`` (SFF): + middle layers -> the non-empty cells of the BEV map, all channels or a
  selection (``channels``: a range or the ranked top-k, :mod:`fcooper.reducers`);
- ``points`` (raw fusion, Cooper): the cloud itself;
- ``boxes`` (late fusion): the whole detector -> the vehicle's own boxes.

``foreground=True`` (voxel and spatial) keeps only the cells near something the vehicle's own RPN
finds interesting (:func:`fcooper.reducers.foreground_mask`), at the cost of one RPN pass.
Each stage is timed, so the client reports where a vehicle's milliseconds go. The edge side is
:mod:`fcooper.edge`; the service, the client, the benchmarks and evaluation call these two.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from fcooper.codec import KINDS, BoxesPayload, Payload, PointsPayload, SpatialPayload, VoxelPayload
from fcooper.errors import InputError
from fcooper.model import Detections, Detector
from fcooper.reducers import foreground_mask, select_cells, select_voxels

__all__ = ["Extraction", "Stopwatch", "check_points", "extract"]


class Stopwatch:
    """Seconds per named stage, in the order the stages ran (``times`` is a plain dict)."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - start


@dataclass(frozen=True)
class Extraction:
    """What one vehicle frame yields.

    payload:    what the vehicle uploads (wrap it in a :class:`fcooper.codec.WireFrame`).
    detections: the vehicle's own boxes (its LiDAR frame) where they were computed (``boxes``),
                else None.
    times:      seconds per stage that ran: ``voxelize``, ``vfe``, ``middle``, ``rpn`` (own RPN
                for a reducer), ``detect`` (RPN + NMS + refinement, ``boxes``).
    """

    payload: Payload
    detections: Detections | None
    times: dict[str, float]


def check_points(points: object) -> torch.Tensor:
    """``points`` as a float32 ``(N, 4)`` CPU tensor x, y, z, intensity; :class:`InputError`
    (field ``points``) unless it is an ``(N, >= 4)`` array of finite numbers."""
    array = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else points
    array = np.asarray(array)
    if array.ndim != 2 or array.shape[1] < 4 or array.dtype.kind not in "fiu":
        raise InputError(
            "points", f"expected numbers (N, 4) x, y, z, intensity; got {array.dtype} {array.shape}"
        )
    cloud: npt.NDArray[np.float32] = np.ascontiguousarray(array[:, :4], dtype=np.float32)
    bad = int(np.count_nonzero(~np.isfinite(cloud)))
    if bad:
        # A NaN coordinate would otherwise be dropped by voxelisation without a word.
        raise InputError("points", f"{bad} non-finite values in {len(cloud)} points")
    return torch.from_numpy(cloud)


@torch.no_grad()
def extract(
    detector: Detector,
    points: npt.NDArray[np.floating] | torch.Tensor,
    kind: str,
    *,
    channels: Sequence[int] | None = None,
    foreground: bool = False,
) -> Extraction:
    """The ``kind`` payload of one LiDAR frame ``points (N, 4)`` (metres, vehicle LiDAR frame).

    kind:       ``voxel`` | ``spatial`` | ``points`` | ``boxes`` (:data:`fcooper.codec.KINDS`).
    channels:   spatial only: the channel indices sent (None: all S).
    foreground: voxel and spatial only: keep the cells near the vehicle's own RPN's hits.
    Raises :class:`InputError` naming the field for non-finite points or a bad option.
    """
    if kind not in KINDS:
        raise InputError("kind", f"{kind!r} is not one of {list(KINDS)}")
    if channels is not None and kind != "spatial":
        raise InputError("channels", f"channel selection applies to spatial payloads, not {kind}")
    if foreground and kind not in ("voxel", "spatial"):
        raise InputError("foreground", f"applies to voxel or spatial payloads, not {kind}")
    cloud = check_points(points)
    clock = Stopwatch()
    if kind == "points":
        return Extraction(PointsPayload(cloud.numpy()), None, clock.times)
    detector.eval()
    with clock.stage("voxelize"):
        voxels = detector.voxelize(cloud)
    with clock.stage("vfe"):
        table = detector.voxel_features(voxels)
    spatial = None
    if kind != "voxel" or foreground:
        with clock.stage("middle"):
            spatial = detector.spatial_features([table])[0]  # (S, ny, nx)
    if kind == "boxes":
        assert spatial is not None
        with clock.stage("detect"):
            own = detector.detect(spatial[None])[0]
        return Extraction(BoxesPayload.from_detections(own), own, clock.times)
    mask = None
    if foreground:
        assert spatial is not None
        with clock.stage("rpn"):
            mask = foreground_mask(detector, spatial)
    payload: Payload
    if kind == "voxel":
        kept = table if mask is None else select_voxels(table, mask)
        payload = VoxelPayload.from_features(kept, detector.config.grid)
    else:
        assert spatial is not None
        sent = spatial if mask is None else select_cells(spatial, mask)
        payload = SpatialPayload.from_map(sent, channels)
    return Extraction(payload, None, clock.times)
