"""Voxel feature encoding (VoxelNet §2.1.1; paper §3.1 "voxel features"): VFE-1, VFE-2, FCN.

Each VFE layer maps every point of a voxel through Linear + BatchNorm + ReLU, max-pools over the
voxel's points and concatenates that aggregate back onto every point. A final FCN and a max over
the points give one C-vector per voxel — the features VFF ships.

Only real points are computed: the padded ``(V, T, F)`` input is flattened to its ``P`` valid
points with their voxel index, and the per-voxel max is a scatter-reduce. Padding therefore
never biases BatchNorm statistics, and nothing is spent on it.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["VoxelFeatureEncoder"]


def _voxel_max(x: torch.Tensor, voxel: torch.Tensor, num_voxels: int) -> torch.Tensor:
    """Per-voxel max ``(V, c)`` of point features ``x (P, c)``; every voxel has >= 1 point."""
    out = x.new_zeros((num_voxels, x.shape[1]))
    return out.scatter_reduce(0, voxel[:, None].expand_as(x), x, reduce="amax", include_self=False)


class _PointwiseLayer(nn.Sequential):
    """Linear + BatchNorm1d + ReLU over flat point features ``(P, cin) -> (P, cout)``."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(
            nn.Linear(cin, cout, bias=False),
            nn.BatchNorm1d(cout, eps=1e-3, momentum=0.01),
            nn.ReLU(inplace=True),
        )


class _VFELayer(nn.Module):
    """VFE layer: point-wise features concatenated with their voxel's max (cout = 2 x half)."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        if cout % 2:
            raise ValueError(f"VFE output channels must be even, got {cout}")
        self.pointwise = _PointwiseLayer(cin, cout // 2)

    def forward(self, x: torch.Tensor, voxel: torch.Tensor, num_voxels: int) -> torch.Tensor:
        """x: (P, cin), voxel: (P,) index of each point's voxel -> (P, cout)."""
        pw = self.pointwise(x)  # (P, cout/2)
        agg = _voxel_max(pw, voxel, num_voxels)  # (V, cout/2)
        return torch.cat([pw, agg[voxel]], dim=1)


class VoxelFeatureEncoder(nn.Module):
    """The stacked VFE + FCN: ``(V, T, F)`` augmented points -> ``(V, C)`` voxel features."""

    def __init__(self, channels: tuple[int, ...], in_features: int) -> None:
        super().__init__()
        *vfe, fcn = channels
        layers = []
        cin = in_features
        for cout in vfe:
            layers.append(_VFELayer(cin, cout))
            cin = cout
        self.vfe = nn.ModuleList(layers)
        self.fcn = _PointwiseLayer(cin, fcn)

    def forward(self, points: torch.Tensor, num_points: torch.Tensor) -> torch.Tensor:
        """points: (V, T, F) float32, num_points: (V,) in 1..T -> features (V, C), all >= 0."""
        num_voxels, T = points.shape[:2]
        mask = torch.arange(T, device=points.device)[None, :] < num_points[:, None]  # (V, T)
        voxel = torch.arange(num_voxels, device=points.device)[:, None].expand(-1, T)[mask]  # (P,)
        x = points[mask]  # (P, F)
        for layer in self.vfe:
            x = layer(x, voxel, num_voxels)
        return _voxel_max(self.fcn(x), voxel, num_voxels)
