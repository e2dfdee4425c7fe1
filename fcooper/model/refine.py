"""Box refinement: a second look at each detected box through the maps around it.

Not in VoxelNet or the paper, and off in the ``paper`` preset. The RPN regresses a car from the
features at one anchor cell, whose receptive field is centred on the car: it places the end
nearer the sensor well but hardly reads the far end (docs/experiments.md). The refiner
samples the spatial map (0.5 m cells in ``lite``) and, with ``refine_rpn_features``, the RPN's
concatenated block features on a grid of points fixed in each box's own frame, covering the car
and a margin, and an MLP turns those samples into residuals of the box against itself:

    du = ((xg - xb) cos yb + (yg - yb) sin yb) / lb     (along the box)
    dv = (-(xg - xb) sin yb + (yg - yb) cos yb) / wb    (across it)
    dz = (zg - zb) / hb,  dl = log(lg / lb), dw = log(wg / wb), dh = log(hg / hb),
    dyaw = yaw_g - yaw_b wrapped to [-pi/2, pi/2)

The output layer starts at zero, so an untrained refiner returns the boxes unchanged. It runs on
the kept boxes only (after NMS and voting), so it adds a few milliseconds to the RPN's part.
The per-point linear reduction commutes with bilinear sampling, so each map is reduced first
(:meth:`BoxRefiner.project`, once for all passes) and only ``refine_channels`` are sampled:
on an area tile's large maps, gathering every channel at every point cost more than the MLP.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional

from fcooper.model.anchors import AnchorTargets
from fcooper.model.coder import decode_boxes, wrap_half_pi
from fcooper.model.config import DetectorConfig
from fcooper.voxel import VoxelGrid

__all__ = [
    "BoxRefiner",
    "decode_refinement",
    "encode_refinement",
    "refinement_loss",
    "sample_box_grid",
]

# The sampling grid in the box frame: GRID_ALONG x GRID_ACROSS points, GRID_STEP apart, centred
# on the box (its size does not scale the grid: the MLP sees metres around the box).
GRID_ALONG = 13  # +-3.0 m: a 3.9 m car and 1 m beyond each end
GRID_ACROSS = 7  # +-1.5 m
GRID_STEP = 0.5
HIDDEN = 128


def encode_refinement(gt: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Residuals ``(N, 7)`` of ``gt (N, 7)`` against ``boxes (N, 7)`` in the boxes' frames."""
    dx, dy = gt[:, 0] - boxes[:, 0], gt[:, 1] - boxes[:, 1]
    c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    return torch.stack(
        [
            (dx * c + dy * s) / boxes[:, 3],
            (-dx * s + dy * c) / boxes[:, 4],
            (gt[:, 2] - boxes[:, 2]) / boxes[:, 5],
            torch.log(gt[:, 3] / boxes[:, 3]),
            torch.log(gt[:, 4] / boxes[:, 4]),
            torch.log(gt[:, 5] / boxes[:, 5]),
            wrap_half_pi(gt[:, 6] - boxes[:, 6]),
        ],
        dim=1,
    )


def decode_refinement(deltas: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Refined boxes ``(N, 7)`` from residuals ``deltas (N, 7)``; mirrors :func:`encode_refinement`
    (size residuals clamped to +-1, i.e. at most a factor e, so a wild output stays a car)."""
    u, v = deltas[:, 0] * boxes[:, 3], deltas[:, 1] * boxes[:, 4]
    c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    size = torch.exp(deltas[:, 3:6].clamp(-1.0, 1.0)) * boxes[:, 3:6]
    return torch.stack(
        [
            boxes[:, 0] + u * c - v * s,
            boxes[:, 1] + u * s + v * c,
            boxes[:, 2] + deltas[:, 2] * boxes[:, 5],
            size[:, 0],
            size[:, 1],
            size[:, 2],
            boxes[:, 6] + deltas[:, 6],
        ],
        dim=1,
    )


def sample_box_grid(maps: torch.Tensor, boxes: torch.Tensor, grid: VoxelGrid) -> torch.Tensor:
    """Bilinear samples of ``maps (C, H, W)`` (covering the grid's x, y range, row = y) at the
    ``P = GRID_ALONG x GRID_ACROSS`` points of each box's frame -> ``(N, C, P)`` (along-major);
    points outside the map read 0 (an empty cell of a sparse map)."""
    u = (torch.arange(GRID_ALONG, device=boxes.device) - (GRID_ALONG - 1) / 2) * GRID_STEP
    v = (torch.arange(GRID_ACROSS, device=boxes.device) - (GRID_ACROSS - 1) / 2) * GRID_STEP
    uu, vv = torch.meshgrid(u, v, indexing="ij")  # (Ga, Gc)
    c, s = torch.cos(boxes[:, 6])[:, None, None], torch.sin(boxes[:, 6])[:, None, None]
    x = boxes[:, 0, None, None] + uu * c - vv * s  # (N, Ga, Gc)
    y = boxes[:, 1, None, None] + uu * s + vv * c
    lo, hi = grid.range_min, grid.range_max
    norm = torch.stack(
        [(x - lo[0]) / (hi[0] - lo[0]) * 2 - 1, (y - lo[1]) / (hi[1] - lo[1]) * 2 - 1], dim=-1
    )  # (N, Ga, Gc, 2): grid_sample's (x = width, y = height) in [-1, 1]
    sampled = functional.grid_sample(
        maps[None], norm.view(1, len(boxes), -1, 2), align_corners=False
    )  # (1, C, N, Ga * Gc)
    return sampled[0].permute(1, 0, 2)


class BoxRefiner(nn.Module):
    """One sample's maps and boxes -> refinement residuals.

    ``in_channels`` is the spatial map's channels, plus the RPN's concatenated block features
    with ``refine_rpn_features`` (each map sampled at its own resolution). Per grid point a
    shared linear layer reduces the samples to ``refine_channels``; an MLP over all points, the
    box's size against the anchor and the direction of the sensor in the box frame gives the 7
    residuals.
    """

    def __init__(self, config: DetectorConfig, in_channels: int) -> None:
        super().__init__()
        self.grid = config.grid
        self.anchor_size = config.anchors.size
        self.reach = max(abs(v) for v in (*config.grid.range_min[:2], *config.grid.range_max[:2]))
        width = config.refine_channels
        self.reduce = nn.Sequential(nn.Linear(in_channels, width), nn.ReLU(inplace=True))
        self.mlp = nn.Sequential(
            nn.Linear(width * GRID_ALONG * GRID_ACROSS + 5, HIDDEN),
            nn.ReLU(inplace=True),
            nn.Linear(HIDDEN, HIDDEN),
            nn.ReLU(inplace=True),
        )
        self.out = nn.Linear(HIDDEN, 7)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def _box_inputs(self, boxes: torch.Tensor, sensors: torch.Tensor | None) -> torch.Tensor:
        """(N, 5): log length and width against the anchor's, the range of the box centre
        (in units of the trained grid's reach) and the unit vector to the sensor in the box
        frame; the sensor is at the frame's origin, or at ``sensors (N, 2)``."""
        la, wa, _ = self.anchor_size
        offset = boxes[:, :2] if sensors is None else boxes[:, :2] - sensors.to(boxes)
        rng = torch.linalg.norm(offset, dim=1).clamp(min=1e-3)
        bearing = torch.atan2(-offset[:, 1], -offset[:, 0]) - boxes[:, 6]
        return torch.stack(
            [
                torch.log(boxes[:, 3] / la),
                torch.log(boxes[:, 4] / wa),
                rng / self.reach,
                torch.cos(bearing),
                torch.sin(bearing),
            ],
            dim=1,
        )

    @property
    def _reduction(self) -> nn.Linear:
        """The per-point linear layer of ``reduce`` (Linear, ReLU: kept as trained)."""
        layer = self.reduce[0]
        assert isinstance(layer, nn.Linear)
        return layer

    def project(self, maps: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """Each map ``(C_i, H_i, W_i)`` through its columns of the reduction's weight (no
        bias) -> ``(refine_channels, H_i, W_i)``: sampling these and summing is sampling the
        maps and reducing the samples (bilinear sampling is linear, an outside point 0)."""
        weight = self._reduction.weight  # (width, sum C_i)
        out, start = [], 0
        for m in maps:
            c = m.shape[0]
            w = weight[:, start : start + c]
            if m.dtype == weight.dtype and m.is_contiguous():
                part = w @ m.reshape(c, -1)
            else:  # bfloat16 channels-last RPN features (fcooper.model.rpn): by rows
                part = (m.permute(1, 2, 0).reshape(-1, c).to(weight.dtype) @ w.t()).t()
            out.append(part.reshape(-1, *m.shape[1:]))
            start += c
        assert start == weight.shape[1], "maps do not match the refiner's input channels"
        return out

    def forward(
        self,
        maps: Sequence[torch.Tensor],
        boxes: torch.Tensor,
        grid: VoxelGrid | None = None,
        sensors: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """maps: ``(C_i, H_i, W_i)`` of one sample, each covering ``grid``'s x, y range (the
        trained grid's by default; an area tile's may be larger); boxes: (N, 7) in its frame;
        sensors: (N, 2) where each box's sensor sits in that frame (None: the origin) ->
        residuals (N, 7)."""
        return self._residuals(self.project(maps), boxes, grid, sensors)

    def _residuals(
        self,
        projected: Sequence[torch.Tensor],
        boxes: torch.Tensor,
        grid: VoxelGrid | None,
        sensors: torch.Tensor | None,
    ) -> torch.Tensor:
        """:meth:`forward` from the :meth:`project` ed maps."""
        if len(boxes) == 0:
            return boxes.new_zeros((0, 7))
        fixed = boxes.detach()
        grid = grid or self.grid
        samples = sum(sample_box_grid(m, fixed, grid) for m in projected)  # (N, width, P)
        reduced = functional.relu(samples + self._reduction.bias[:, None])
        reduced = reduced.transpose(1, 2).reshape(len(boxes), -1)  # (N, P * width)
        hidden = self.mlp(torch.cat([reduced, self._box_inputs(fixed, sensors)], dim=1))
        return self.out(hidden)

    def refine(
        self,
        maps: Sequence[torch.Tensor],
        boxes: torch.Tensor,
        grid: VoxelGrid | None = None,
        sensors: torch.Tensor | None = None,
        passes: int = 1,
    ) -> torch.Tensor:
        """Refined ``boxes (N, 7)`` (arguments as :meth:`forward`) after ``passes`` rounds, each
        on the previous round's boxes (the maps projected once); yaw kept in [-pi, pi)."""
        projected = self.project(maps)
        for _ in range(passes):
            deltas = self._residuals(projected, boxes, grid, sensors)
            boxes = decode_refinement(deltas, boxes)
            boxes[:, 6] = torch.remainder(boxes[:, 6] + math.pi, 2 * math.pi) - math.pi
        return boxes


def refinement_loss(
    refiner: BoxRefiner,
    maps: Sequence[Sequence[torch.Tensor]],
    deltas: torch.Tensor,
    targets: Sequence[AnchorTargets],
    anchors: torch.Tensor,
    config: DetectorConfig,
    generator: torch.Generator,
    per_sample: int = 32,
) -> torch.Tensor:
    """SmoothL1 of the refiner on RPN boxes, averaged over them (0 without positives).

    The boxes are what the RPN makes of positive anchors (``deltas (B, K, 7)`` decoded, not
    differentiated through), at most ``per_sample`` per sample drawn with ``generator``; the
    goal is each one's ground-truth box, weighted and kneed as the RPN's regression
    (``box_weights``, ``smooth_l1_beta``).
    """
    weights = torch.tensor(config.box_weights, dtype=deltas.dtype, device=deltas.device)
    terms, count = [], 0
    for sample_maps, d, t in zip(maps, deltas, targets, strict=True):
        pos = torch.nonzero(t.labels == 1).squeeze(1)
        if len(pos) == 0:
            continue
        pos = pos[torch.randperm(len(pos), generator=generator)[:per_sample]]
        a = anchors[pos]
        boxes = decode_boxes(d[pos].detach(), a)
        goal = encode_refinement(decode_boxes(t.deltas[pos].to(a.device), a), boxes)
        residual = functional.smooth_l1_loss(
            refiner(sample_maps, boxes), goal, reduction="none", beta=config.smooth_l1_beta
        )
        terms.append((residual * weights).sum())
        count += len(pos)
    if not terms:
        return deltas.new_zeros(())
    return torch.stack(terms).sum() / count
