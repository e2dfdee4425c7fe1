"""Middle layers (paper §3.2, Fig. 3): sparse voxel features -> dense spatial (BEV) map.

The voxel features are scattered into a dense ``(B, C, nz, ny, nx)`` grid, passed through Conv3d
+ BatchNorm + ReLU layers that shrink z, and reshaped to ``(B, C' * nz', ny, nx)`` — the paper's
``64 x 2 x 400 x 352 -> 128 x 400 x 352``; presets sized for a CPU may add Conv2d layers after
the reshape instead of costly Conv3d ones. The result is what SFF ships and fuses.

When every layer works on one BEV column alone (no Conv3d, 1x1 Conv2d: ``lite``), inference
runs the layers on the occupied columns only (:meth:`MiddleLayers.columns`) instead of the
dense grid: the same numbers where there is a voxel, exact zeros elsewhere, at a fraction of
the work (most cells of a BEV grid are empty).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional

from fcooper.model.config import DetectorConfig

__all__ = ["MiddleLayers", "scatter_columns", "scatter_voxels"]


def scatter_voxels(
    features: list[torch.Tensor], coords: list[torch.Tensor], grid_size: tuple[int, int, int]
) -> torch.Tensor:
    """Dense ``(B, C, nz, ny, nx)`` from per-sample voxel features ``(V_b, C)`` at ``(V_b, 3)``
    integer coordinates ``(ix, iy, iz)``; empty voxels are 0 (features are post-ReLU)."""
    nx, ny, nz = grid_size
    channels = features[0].shape[1]
    dense = features[0].new_zeros((len(features), channels, nz * ny * nx))
    for b, (f, c) in enumerate(zip(features, coords, strict=True)):
        flat = (c[:, 2] * ny + c[:, 1]) * nx + c[:, 0]
        dense[b, :, flat] = f.t()
    return dense.view(len(features), channels, nz, ny, nx)


def scatter_columns(
    features: torch.Tensor, coords: torch.Tensor, grid_size: tuple[int, int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """One sample's occupied BEV columns: their flat cells ``iy * nx + ix`` ``(Q,)``, increasing,
    and their stacked voxel features ``(Q, C * nz)`` in the order of the dense grid's z reshape
    (channel ``c`` of layer ``iz`` at ``c * nz + iz``; an empty layer is 0), from ``features
    (V, C)`` at ``coords (V, 3)`` ``(ix, iy, iz)``."""
    nx, _, nz = grid_size
    cells, inverse = torch.unique(coords[:, 1] * nx + coords[:, 0], return_inverse=True)
    stacked = features.new_zeros((len(cells), features.shape[1], nz))
    stacked[inverse, :, coords[:, 2]] = features
    return cells, stacked.view(len(cells), -1)


class MiddleLayers(nn.Module):
    """Conv3d stack of a :class:`DetectorConfig`; output ``(B, S, ny, nx)`` spatial features."""

    def __init__(self, config: DetectorConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = config.voxel_channels
        for layer in config.middle:
            layers += [
                nn.Conv3d(
                    cin, layer.channels, layer.kernel, layer.stride, layer.padding, bias=False
                ),
                nn.BatchNorm3d(layer.channels, eps=1e-3, momentum=0.01),
                nn.ReLU(inplace=True),
            ]
            cin = layer.channels
        self.layers = nn.Sequential(*layers)
        bev: list[nn.Module] = []
        cin = config.reshaped_channels
        for channels in config.bev_middle:
            bev += [
                nn.Conv2d(cin, channels, config.bev_kernel, 1, config.bev_kernel // 2, bias=False),
                nn.BatchNorm2d(channels, eps=1e-3, momentum=0.01),
                nn.ReLU(inplace=True),
            ]
            cin = channels
        self.bev = nn.Sequential(*bev)

    @property
    def pointwise(self) -> bool:
        """Whether each layer reads one BEV column alone (no Conv3d, only 1x1 Conv2d), so that
        :meth:`columns` can run them on the occupied columns only."""
        return not self.layers and all(
            m.kernel_size == (1, 1) for m in self.bev if isinstance(m, nn.Conv2d)
        )

    def columns(self, stacked: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` column by column, for inference (BatchNorm on its running
        statistics) of a :attr:`pointwise` stack: ``(Q, C * nz)`` columns -> ``(Q, S)``."""
        assert self.pointwise and not self.training
        x = stacked
        for m in self.bev:
            if isinstance(m, nn.Conv2d):
                x = functional.linear(x, m.weight.flatten(1))
            elif isinstance(m, nn.BatchNorm2d):
                x = functional.batch_norm(
                    x, m.running_mean, m.running_var, m.weight, m.bias, False, 0.0, m.eps
                )
            else:
                x = m(x)
        return x

    def forward(self, dense: torch.Tensor) -> torch.Tensor:
        """dense: (B, C, nz, ny, nx) -> (B, S, ny, nx), all >= 0."""
        x = self.layers(dense)  # (B, C', nz', ny, nx)
        b, c, d, h, w = x.shape
        return self.bev(x.reshape(b, c * d, h, w))  # (B, S, ny, nx)
