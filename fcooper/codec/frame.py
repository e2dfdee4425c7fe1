"""The decoded form of a wire frame: a header and one of four payloads (docs/formats.md).

Payloads hold numpy arrays (the codec's own currency); each converts to and from the torch
containers of the detector, so a vehicle writes ``VoxelPayload.from_features(table, grid)`` and
the edge reads ``payload.to_features()``. Payloads from :func:`fcooper.codec.decode` own fresh,
writable, native-endian arrays, sorted by linear key.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt
import torch

from fcooper.codec._fields import describe
from fcooper.errors import CodecError
from fcooper.model.detector import Detections, VoxelFeatures
from fcooper.vocabulary import KINDS
from fcooper.voxel import VoxelGrid

__all__ = [
    "KINDS",
    "WIRE_VERSION",
    "BoxesPayload",
    "Payload",
    "PointsPayload",
    "SpatialPayload",
    "VoxelPayload",
    "WireFrame",
]

WIRE_VERSION = 1

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float32]


@dataclass(frozen=True, eq=False)
class VoxelPayload:
    """VFF (paper §3.1): one C-vector per non-empty voxel.

    coords:   (N, 3) int64 ix, iy, iz in ``grid`` (sender LiDAR frame); each row unique.
    features: (N, C) float32 >= 0, the VFE output (post-ReLU).
    grid:     (nx, ny, nz), the detector grid's size; linear key ``ix + nx * (iy + ny * iz)``.
    """

    coords: IntArray
    features: FloatArray
    grid: tuple[int, int, int]

    kind: ClassVar[str] = "voxel"

    @property
    def elements(self) -> int:
        """The voxels it carries."""
        return len(self.coords)

    @classmethod
    def from_features(cls, table: VoxelFeatures, grid: VoxelGrid) -> VoxelPayload:
        """The payload of a vehicle's voxel table (any device; copied to host memory)."""
        return cls(
            coords=table.coords.detach().cpu().numpy().astype(np.int64),
            features=table.features.detach().cpu().numpy().astype(np.float32),
            grid=grid.grid_size,
        )

    def to_features(self) -> VoxelFeatures:
        """The voxel table ``(V, 3)`` coords, ``(V,)`` keys, ``(V, C)`` features on the CPU.

        Keys are increasing when the payload came from :func:`~fcooper.codec.decode`.
        """
        coords = torch.from_numpy(np.ascontiguousarray(self.coords, dtype=np.int64))
        nx, ny, _ = self.grid
        keys = coords[:, 0] + nx * (coords[:, 1] + ny * coords[:, 2])
        features = torch.from_numpy(np.ascontiguousarray(self.features, dtype=np.float32))
        return VoxelFeatures(coords, keys, features)


@dataclass(frozen=True, eq=False)
class SpatialPayload:
    """SFF (paper §3.2): the non-empty cells of a BEV map ``(S, H, W)``, some channels of it.

    cells:        (N, 2) int64 ix, iy (column < W = nx, row < H = ny); each row unique.
    features:     (N, K) float32 >= 0, the map's values at those cells in the sent channels.
    channels:     (K,) int64 indices into the map's S channels, unique, in sending order
                  (a range such as 55-99 or a ranked top-k; README.md, the seam).
    grid:         (nx, ny) = (W, H); linear key ``ix + nx * iy``, as in :func:`fcooper.fusion.sff`.
    num_channels: S, the channels of the full map.

    A cell is left out when all K sent values are 0: features are post-ReLU, so "missing" and 0
    are the same to maxout and nothing is lost.
    """

    cells: IntArray
    features: FloatArray
    channels: IntArray
    grid: tuple[int, int]
    num_channels: int

    kind: ClassVar[str] = "spatial"

    @property
    def elements(self) -> int:
        """The BEV cells it carries."""
        return len(self.cells)

    @classmethod
    def from_map(
        cls, spatial_map: torch.Tensor, channels: Sequence[int] | torch.Tensor | None = None
    ) -> SpatialPayload:
        """The non-zero cells of ``spatial_map (S, H, W)`` in ``channels`` (default: all S).

        The map may live on any device; the cells are found there and only they are copied.
        """
        if spatial_map.ndim != 3:
            raise CodecError("spatial_map", f"must be (S, H, W), got {tuple(spatial_map.shape)}")
        S, H, W = spatial_map.shape
        m = spatial_map.detach()
        sent = (
            torch.arange(S)
            if channels is None
            else torch.as_tensor(channels, dtype=torch.long).reshape(-1).cpu()
        )
        if len(sent) and (int(sent.min()) < 0 or int(sent.max()) >= S):
            raise CodecError(
                "channels", f"indices must be in 0..{S - 1}, got {describe(sent.tolist())}"
            )
        values = m[sent.to(m.device)].reshape(len(sent), H * W)  # (K, H*W)
        flat = torch.nonzero((values != 0).any(dim=0)).reshape(-1)  # (N,) = iy * W + ix
        features = values[:, flat].T.float().cpu()  # (N, K)
        flat = flat.cpu()
        cells = torch.stack([flat % W, flat // W], dim=1)  # (N, 2) ix, iy
        return cls(
            cells=cells.numpy().astype(np.int64),
            features=np.ascontiguousarray(features.numpy()),
            channels=sent.numpy().astype(np.int64),
            grid=(W, H),
            num_channels=S,
        )

    def to_map(self, *, dense: bool = False) -> torch.Tensor:
        """The BEV map on the CPU, float32, 0 where no cell was sent.

        ``dense=False``: ``(K, H, W)``, the sent channels in order: what :func:`fcooper.fusion.sff`
        takes with ``channels=torch.from_numpy(payload.channels)``. ``dense=True``: ``(S, H, W)``
        with unsent channels 0, which maxout leaves to the receiver's own values.
        """
        W, H = self.grid
        K = len(self.channels)
        cells = torch.from_numpy(np.ascontiguousarray(self.cells, dtype=np.int64))
        flat = cells[:, 1] * W + cells[:, 0]  # (N,)
        out = torch.zeros((K, H * W), dtype=torch.float32)
        out[:, flat] = torch.from_numpy(np.ascontiguousarray(self.features, dtype=np.float32)).T
        if not dense:
            return out.reshape(K, H, W)
        full = torch.zeros((self.num_channels, H * W), dtype=torch.float32)
        full[torch.from_numpy(np.asarray(self.channels, dtype=np.int64))] = out
        return full.reshape(self.num_channels, H, W)


@dataclass(frozen=True, eq=False)
class PointsPayload:
    """Raw fusion (Cooper): ``points (N, 4)`` float32 x, y, z, intensity (m, sender LiDAR frame)."""

    points: FloatArray

    kind: ClassVar[str] = "points"

    @property
    def elements(self) -> int:
        """The points it carries."""
        return len(self.points)


@dataclass(frozen=True, eq=False)
class BoxesPayload:
    """Late fusion: a vehicle's own detections.

    boxes:  (N, 7) float32 x, y, z, l, w, h, yaw (m, rad; sender LiDAR frame, box centre).
    scores: (N,) float32 in [0, 1].
    """

    boxes: FloatArray
    scores: FloatArray

    kind: ClassVar[str] = "boxes"

    @property
    def elements(self) -> int:
        """The boxes it carries."""
        return len(self.boxes)

    @classmethod
    def from_detections(cls, detections: Detections) -> BoxesPayload:
        return cls(
            boxes=detections.boxes.detach().cpu().numpy().astype(np.float32),
            scores=detections.scores.detach().cpu().numpy().astype(np.float32),
        )

    def to_detections(self) -> Detections:
        return Detections(
            torch.from_numpy(np.ascontiguousarray(self.boxes, dtype=np.float32)),
            torch.from_numpy(np.ascontiguousarray(self.scores, dtype=np.float32)),
        )


Payload = VoxelPayload | SpatialPayload | PointsPayload | BoxesPayload


@dataclass(frozen=True, eq=False)
class WireFrame:
    """One vehicle's upload (docs/formats.md); the wire version is :data:`WIRE_VERSION`.

    vehicle_id: ``[A-Za-z0-9_.-]``, 1-64 characters.
    seq:        frame counter, >= 0, increasing per vehicle (the edge checks the order).
    t:          capture time, seconds on the shared clock (docs/formats.md).
    pose:       x, y, z, roll, pitch, yaw of the sender's LiDAR in the world frame (m, rad).
    model:      the detector that produced the features: preset and weights hash, e.g.
                ``"lite:0123abcd"``; printable ASCII without spaces, 1-128 characters.
    pose_sigma: the sender's reported GPS/IMU accuracy of ``pose``: position (m) and orientation
                (degrees), each finite and in 0..1e6, for the edge to gate neighbours on;
                None = not reported (the key is then left off the wire).
    """

    vehicle_id: str
    seq: int
    t: float
    pose: tuple[float, float, float, float, float, float]
    model: str
    payload: Payload
    pose_sigma: tuple[float, float] | None = None

    @property
    def kind(self) -> str:
        """``voxel`` | ``spatial`` | ``points`` | ``boxes``, from the payload's type."""
        return self.payload.kind
