"""Points -> voxels (VoxelNet §2.1.1, paper §3): grouping, random sampling and point augmentation.

A :class:`VoxelGrid` divides a LiDAR-frame box ``[x0, x1) x [y0, y1) x [z0, z1)`` into voxels of
``(vx, vy, vz)`` metres. A voxel's integer coordinate is ``(ix, iy, iz)`` and its *linear key*
``ix + nx * (iy + ny * iz)`` — the key the per-vehicle hash tables of VFF use (README.md, the seam).

:func:`voxelize` is vectorised end to end (one sort, one unique, scatters); it never loops over
points or voxels in Python.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["POINT_FEATURES", "VoxelGrid", "VoxelSet", "voxelize"]

# Per-point input of the VFE: x, y, z, r, and the offsets to the voxel's point mean (VoxelNet).
POINT_FEATURES = 7


@dataclass(frozen=True)
class VoxelGrid:
    """The voxel grid of a detector, in the LiDAR frame (metres)."""

    range_min: tuple[float, float, float]
    range_max: tuple[float, float, float]
    voxel_size: tuple[float, float, float]

    def __post_init__(self) -> None:
        for axis in range(3):
            if self.voxel_size[axis] <= 0 or self.range_max[axis] <= self.range_min[axis]:
                raise ValueError(f"empty or inverted voxel grid on axis {'xyz'[axis]}: {self}")

    @property
    def grid_size(self) -> tuple[int, int, int]:
        """Voxels along x, y, z: ``(nx, ny, nz)``, rounded to the nearest integer."""
        return tuple(  # type: ignore[return-value]
            round((self.range_max[a] - self.range_min[a]) / self.voxel_size[a]) for a in range(3)
        )

    @property
    def num_voxels(self) -> int:
        nx, ny, nz = self.grid_size
        return nx * ny * nz

    def keys(self, coords: torch.Tensor) -> torch.Tensor:
        """Linear keys ``(V,)`` int64 of integer coordinates ``coords (V, 3)`` (ix, iy, iz)."""
        nx, ny, _ = self.grid_size
        c = coords.long()
        return c[:, 0] + nx * (c[:, 1] + ny * c[:, 2])

    def coords(self, keys: torch.Tensor) -> torch.Tensor:
        """Integer coordinates ``(V, 3)`` (ix, iy, iz) of linear ``keys (V,)``; inverse of keys."""
        nx, ny, _ = self.grid_size
        k = keys.long()
        return torch.stack([k % nx, (k // nx) % ny, k // (nx * ny)], dim=1)

    def in_bev_range(self, xy: torch.Tensor) -> torch.Tensor:
        """Bool ``(N,)``: which of the points ``xy (N, 2+)`` (x, y first, metres) lie inside the
        grid's x, y range (lower bound inclusive, upper exclusive, as voxelisation keeps them)."""
        x, y = xy[:, 0], xy[:, 1]
        lo, hi = self.range_min, self.range_max
        return (x >= lo[0]) & (x < hi[0]) & (y >= lo[1]) & (y < hi[1])

    def centres(self, coords: torch.Tensor) -> torch.Tensor:
        """Voxel centres ``(V, 3)`` in metres (LiDAR frame) of ``coords (V, 3)``."""
        lo = torch.tensor(self.range_min, dtype=torch.float32, device=coords.device)
        size = torch.tensor(self.voxel_size, dtype=torch.float32, device=coords.device)
        return lo + (coords.float() + 0.5) * size


@dataclass(frozen=True)
class VoxelSet:
    """Non-empty voxels of one cloud.

    coords:     (V, 3) int64 ix, iy, iz in the grid.
    keys:       (V,) int64 linear keys, strictly increasing.
    points:     (V, T, F) float32 x, y, z, r, x - mx, y - my, z - mz (F = 7,
                :data:`POINT_FEATURES`; metres, LiDAR frame, ``m`` the mean of the voxel's
                kept points); zero-padded beyond ``num_points``.
    num_points: (V,) int64 points kept per voxel, 1..T.
    """

    coords: torch.Tensor
    keys: torch.Tensor
    points: torch.Tensor
    num_points: torch.Tensor

    def __len__(self) -> int:
        return int(self.keys.shape[0])


def voxelize(
    points: torch.Tensor,
    grid: VoxelGrid,
    max_points: int,
    generator: torch.Generator | None = None,
) -> VoxelSet:
    """Group ``points (N, 4)`` x, y, z, r (LiDAR frame, metres) into the voxels of ``grid``.

    Points outside the grid are dropped. A voxel with more than ``max_points`` (T) points keeps
    a random T of them (VoxelNet's random sampling, seeded by ``generator``; without one the
    first T in input order are kept, which is deterministic). Each kept point is augmented with
    its offset to the mean of its voxel's kept points (VoxelNet's 7-d input). Returns tensors on
    the input's device.
    """
    if points.ndim != 2 or points.shape[1] < 4:
        raise ValueError(f"points must be (N, 4) x, y, z, r; got {tuple(points.shape)}")
    device = points.device
    pts = points[:, :4].float()
    lo = torch.tensor(grid.range_min, dtype=torch.float32, device=device)
    size = torch.tensor(grid.voxel_size, dtype=torch.float32, device=device)
    dims = torch.tensor(grid.grid_size, dtype=torch.long, device=device)

    idx = torch.floor((pts[:, :3] - lo) / size).long()  # (N, 3)
    inside = ((idx >= 0) & (idx < dims)).all(dim=1)
    pts, idx = pts[inside], idx[inside]
    if generator is not None:
        order = torch.randperm(len(pts), generator=generator, device="cpu").to(device)
        pts, idx = pts[order], idx[order]
    keys = grid.keys(idx)
    # A stable sort keeps the (shuffled) input order inside each voxel, so the first T of each
    # voxel are a uniform random sample of its points.
    keys, order = torch.sort(keys, stable=True)
    pts = pts[order]
    unique_keys, inverse, counts = torch.unique_consecutive(
        keys, return_inverse=True, return_counts=True
    )
    starts = torch.cumsum(counts, 0) - counts  # (V,) first sorted position of each voxel
    slot = torch.arange(len(keys), device=device) - starts[inverse]  # rank inside the voxel
    keep = slot < max_points
    num_voxels = len(unique_keys)

    buf = torch.zeros((num_voxels, max_points, 4), dtype=torch.float32, device=device)
    buf[inverse[keep], slot[keep]] = pts[keep]
    num_points = torch.clamp(counts, max=max_points)
    mean = buf[:, :, :3].sum(dim=1) / num_points[:, None].float()  # (V, 3) over kept points
    mask = (torch.arange(max_points, device=device)[None, :] < num_points[:, None])[..., None]
    offsets = (buf[:, :, :3] - mean[:, None, :]) * mask
    return VoxelSet(
        coords=grid.coords(unique_keys),
        keys=unique_keys,
        points=torch.cat([buf, offsets], dim=2),  # (V, T, 4) x, y, z, r + (V, T, 3) offsets
        num_points=num_points,
    )
