"""The detector, exposed stage by stage (paper Fig. 3) because VFF and SFF cut in between.

    points (N, 4) --voxelize--> VoxelSet --voxel_features--> VoxelFeatures (V, C)   <- VFF ships
        --spatial_features--> spatial map (B, S, H, W)                               <- SFF ships
        --rpn_maps--> scores, residuals --postprocess--> Detections     decode, NMS, voting
        --refine--> Detections                          box refinement if the preset has it
    (``detect`` = rpn_maps + postprocess + refine, for callers that need not time them)

All tensors are in the LiDAR frame of the vehicle the features are expressed in (the receiver's
after fusion). The detector takes its device from its parameters; inputs are moved to it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from fcooper.model.anchors import make_anchors
from fcooper.model.coder import decode_boxes
from fcooper.model.config import DetectorConfig
from fcooper.model.middle import MiddleLayers, scatter_columns, scatter_voxels
from fcooper.model.nms import nms_vote
from fcooper.model.refine import BoxRefiner
from fcooper.model.rpn import RPN, resolve_precision
from fcooper.model.vfe import VoxelFeatureEncoder
from fcooper.voxel import POINT_FEATURES, VoxelSet, voxelize

__all__ = ["Detections", "Detector", "VoxelFeatures"]


@dataclass(frozen=True)
class VoxelFeatures:
    """A vehicle's voxel feature table (the VFF payload).

    coords:   (V, 3) int64 ix, iy, iz in the detector's grid (LiDAR frame).
    keys:     (V,) int64 linear keys (see :class:`fcooper.voxel.VoxelGrid`), increasing.
    features: (V, C) float32, post-ReLU (>= 0).
    """

    coords: torch.Tensor
    keys: torch.Tensor
    features: torch.Tensor

    def __len__(self) -> int:
        return int(self.keys.shape[0])


@dataclass(frozen=True)
class Detections:
    """boxes: (N, 7) x, y, z, l, w, h, yaw (LiDAR frame, metres/radians); scores: (N,) in [0, 1]."""

    boxes: torch.Tensor
    scores: torch.Tensor

    def __len__(self) -> int:
        return int(self.scores.shape[0])


class Detector(nn.Module):
    """VoxelNet-style detector configured by a :class:`DetectorConfig`."""

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        self.config = config
        self.vfe = VoxelFeatureEncoder(config.vfe, POINT_FEATURES)
        self.middle = MiddleLayers(config)
        self.rpn = RPN(config)
        self.refiner: BoxRefiner | None = None
        if config.refine_channels > 0:
            sampled = config.spatial_channels
            if config.refine_rpn_features:
                sampled += self.rpn.feature_channels
            self.refiner = BoxRefiner(config, sampled)
        self.anchors: torch.Tensor
        self.register_buffer("anchors", make_anchors(config), persistent=False)

    @property
    def device(self) -> torch.device:
        return self.anchors.device

    def set_precision(self, name: str) -> str:
        """The RPN blocks' inference precision: ``fp32``, ``bf16`` or ``auto``
        (:func:`fcooper.model.rpn.resolve_precision`); returns the one set. Training runs in
        float32 whatever is set (docs/edge.md, "Precision": speed and AP of both)."""
        self.rpn.precision = resolve_precision(name, self.device)
        return self.rpn.precision

    def voxelize(self, points: torch.Tensor, generator: torch.Generator | None = None) -> VoxelSet:
        """points: (N, 4) x, y, z, r, LiDAR frame -> the non-empty voxels of the grid (r read
        as 0 where the config has no ``intensity``)."""
        cfg = self.config
        if not cfg.intensity:
            points = torch.cat([points[:, :3], torch.zeros_like(points[:, 3:4])], dim=1)
        return voxelize(points.to(self.device), cfg.grid, cfg.max_points, generator)

    def voxel_features(self, voxels: VoxelSet) -> VoxelFeatures:
        """VFE-1, VFE-2, FCN: one C-vector per non-empty voxel."""
        if len(voxels) == 0:
            empty = torch.zeros((0, self.config.voxel_channels), device=self.device)
            return VoxelFeatures(voxels.coords, voxels.keys, empty)
        features = self.vfe(voxels.points, voxels.num_points)
        return VoxelFeatures(voxels.coords, voxels.keys, features)

    def spatial_features(self, tables: Sequence[VoxelFeatures]) -> torch.Tensor:
        """Middle layers over a batch of voxel tables -> spatial maps ``(B, S, ny, nx)``, exactly 0
        in the cells of BEV columns without a voxel: the map is as sparse as the cloud
        (BatchNorm's shift would otherwise give empty cells a constant non-zero vector), and
        "missing = 0" holds for SFF (docs/experiments.md, "The presets"). In inference with
        a column-wise middle (``lite``), only the occupied columns are computed
        (:meth:`MiddleLayers.columns`): the same map."""
        grid_size = self.config.grid.grid_size
        if not self.training and self.middle.pointwise:
            return self._column_features(tables)
        dense = scatter_voxels([t.features for t in tables], [t.coords for t in tables], grid_size)
        spatial = self.middle(dense)
        nx, ny, _ = grid_size
        occupied = spatial.new_zeros((len(tables), ny * nx))
        for b, t in enumerate(tables):
            occupied[b, t.coords[:, 1] * nx + t.coords[:, 0]] = 1.0
        return spatial * occupied.view(len(tables), 1, ny, nx)

    def _column_features(self, tables: Sequence[VoxelFeatures]) -> torch.Tensor:
        """:meth:`spatial_features` of a pointwise middle, on the occupied columns only."""
        nx, ny, _ = grid_size = self.config.grid.grid_size
        size = (len(tables), ny * nx, self.config.spatial_channels)
        rows = self.rpn.precision != "fp32"  # channels-last: what a bf16 RPN reads
        out = torch.zeros(size if rows else (size[0], size[2], size[1]), device=self.device)
        for b, t in enumerate(tables):
            if len(t):
                cells, stacked = scatter_columns(t.features, t.coords, grid_size)
                columns = self.middle.columns(stacked)  # (Q, S)
                if rows:
                    out[b].index_copy_(0, cells, columns)
                else:  # from a contiguous source: 5x faster than indexed assignment
                    out[b].index_copy_(1, cells, columns.t().contiguous())
        if rows:
            return out.view(len(tables), ny, nx, -1).permute(0, 3, 1, 2)
        return out.view(len(tables), -1, ny, nx)

    def rpn_outputs(self, spatial: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Spatial maps ``(B, S, H, W)`` -> score logits ``(B, K)`` and residuals ``(B, K, 7)``,
        K = H/s * W/s * A in the anchors' order (s = 2, :data:`fcooper.model.rpn.RPN_STRIDE`)."""
        scores, deltas, _ = self.rpn_maps(spatial)
        return scores, deltas

    def rpn_maps(
        self, spatial: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, list[list[torch.Tensor]]]:
        """:meth:`rpn_outputs` and, per sample, the maps the box refiner samples (the spatial map
        ``(S, H, W)``, then the RPN's features ``(U, H/s, W/s)`` if the preset asks for them)."""
        features = self.rpn.features(spatial)
        scores, deltas = self.rpn.heads(features)  # (B, H, W, A), (B, H, W, 7A)
        b, h, w, a = scores.shape
        scores = scores.reshape(b, h * w * a)
        deltas = deltas.reshape(b, h * w * a, 7)
        with_rpn = self.config.refine_rpn_features
        maps = [[spatial[i], features[i]] if with_rpn else [spatial[i]] for i in range(b)]
        return scores, deltas, maps

    def postprocess(self, scores: torch.Tensor, deltas: torch.Tensor) -> list[Detections]:
        """Score logits ``(B, K)`` and residuals ``(B, K, 7)`` (:meth:`rpn_maps`) -> per sample
        the boxes decoded against the anchors, score threshold, rotated NMS and box voting (if
        ``vote_iou``): at most ``max_detections`` boxes, LiDAR frame, highest score first."""
        out = []
        cfg = self.config
        for s, d in zip(torch.sigmoid(scores), deltas, strict=True):
            keep = torch.nonzero(s >= cfg.score_threshold).squeeze(1)
            keep = keep[torch.argsort(s[keep], descending=True, stable=True)][
                : 4 * cfg.max_detections
            ]
            boxes = decode_boxes(d[keep], self.anchors[keep])
            out.append(
                Detections(*nms_vote(boxes, s[keep], cfg.nms_iou, cfg.vote_iou, cfg.max_detections))
            )
        return out

    def detect(self, spatial: torch.Tensor) -> list[Detections]:
        """:meth:`rpn_maps`, :meth:`postprocess` and :meth:`refine` in one call, per map (the
        seam, :mod:`fcooper.edge`, calls them one by one to time each)."""
        scores, deltas, maps = self.rpn_maps(spatial)
        kept = self.postprocess(scores, deltas)
        return [
            Detections(self.refine(m, d.boxes), d.scores) for m, d in zip(maps, kept, strict=True)
        ]

    def refine(
        self,
        maps: Sequence[torch.Tensor],
        boxes: torch.Tensor,
        sensors: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The preset's ``refine_passes`` of the box refiner over one sample's ``boxes (N, 7)``
        (``maps`` as :meth:`rpn_maps` gives them, on this detector's grid); the boxes as they
        are without a refiner. ``sensors (N, 2)``: where each box's sensor sits (the refiner
        reads the direction to it); None: the frame's origin, the vehicle's own LiDAR."""
        if self.refiner is not None:
            grid = self.config.grid
            boxes = self.refiner.refine(maps, boxes, grid, sensors, self.config.refine_passes)
        return boxes

    def forward(self, clouds: Sequence[torch.Tensor]) -> list[Detections]:
        """Single-vehicle detection of each cloud ``(N_b, 4)`` (no fusion)."""
        tables = [self.voxel_features(self.voxelize(c)) for c in clouds]
        return self.detect(self.spatial_features(tables))
