"""Spatial channel importance (paper §3.2, "some channels contribute more"): rank and select.

A channel's importance is how much the detection loss on held-out samples grows when that
channel of the spatial map is zeroed (the value "not sent" takes in SFF for a receiver that
has no features there). The ranking is stored in the weights' manifest under
``channel_ranking`` (most important first), so that a vehicle can send the top-k
(:func:`fcooper.reducers.top_k`).

:func:`feature_bounds` records the other thing an edge must know about the channels: the largest
value each one takes on held-out scenes (VFF's voxel features and SFF's spatial map; both are
post-ReLU, so at least 0). The manifest keeps them under ``feature_bounds``, and the edge
refuses a frame whose features lie far outside (docs/edge.md, plausibility): a voxel table of
65504s under a neighbour's pose would otherwise erase the neighbour's detections.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from fcooper.codec import SpatialPayload
from fcooper.lab.samples import Sample
from fcooper.model import Detector, assign_targets, detection_loss
from fcooper.vehicle import extract

__all__ = ["feature_bounds", "rank_channels"]


@torch.no_grad()
def rank_channels(
    detector: Detector,
    samples: Sequence[Sample],
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[int], list[float]]:
    """Channels ordered by loss increase when zeroed, and those increases (same order).

    The spatial maps are computed once per sample; each channel costs one RPN pass per sample.
    """
    detector.eval()
    cfg = detector.config
    maps, targets = [], []
    for s in samples:
        payload = extract(detector, s.points, "spatial").payload  # what SFF would ship
        assert isinstance(payload, SpatialPayload)
        maps.append(payload.to_map(dense=True))
        targets.append(
            assign_targets(detector.anchors.cpu(), torch.from_numpy(s.gt_boxes).float(), cfg)
        )

    def loss_of(zeroed: int | None) -> float:
        total = 0.0
        for m, t in zip(maps, targets, strict=True):
            x = m.clone()
            if zeroed is not None:
                x[zeroed] = 0.0
            scores, deltas = detector.rpn_outputs(x[None])
            total += detection_loss(scores, deltas, [t], cfg).total.item()
        return total / max(len(maps), 1)

    base = loss_of(None)
    increase = []
    for c in range(cfg.spatial_channels):
        increase.append(loss_of(c) - base)
        if progress is not None:
            progress(c + 1, cfg.spatial_channels)
    order = sorted(range(cfg.spatial_channels), key=lambda c: (-increase[c], c))
    return order, [increase[c] for c in order]


@torch.no_grad()
def feature_bounds(
    detector: Detector,
    samples: Sequence[Sample],
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, list[float]]:
    """The largest value of every channel over ``samples``: ``voxel`` (C,) of the VFE's output,
    ``spatial`` (S,) of the spatial map, as a vehicle extracts them."""
    detector.eval()
    voxel = torch.zeros(detector.config.vfe[-1])
    spatial = torch.zeros(detector.config.spatial_channels)
    for k, s in enumerate(samples):
        table = detector.voxel_features(detector.voxelize(torch.from_numpy(s.points)))
        if len(table.features):
            voxel = torch.maximum(voxel, table.features.amax(dim=0).cpu())
        spatial_map = detector.spatial_features([table])[0]
        spatial = torch.maximum(spatial, spatial_map.amax(dim=(1, 2)).cpu())
        if progress is not None:
            progress(k + 1, len(samples))
    return {"voxel": voxel.tolist(), "spatial": spatial.tolist()}
