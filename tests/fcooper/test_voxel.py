"""Tests for fcooper.voxel: grouping, the T cap with seeded sampling, augmentation, keys."""

from __future__ import annotations

import pytest
import torch

from fcooper.voxel import POINT_FEATURES, VoxelGrid, voxelize

GRID = VoxelGrid((0.0, -2.0, -1.0), (4.0, 2.0, 1.0), (1.0, 1.0, 1.0))  # 4 x 4 x 2 voxels


def test_grid_size_and_keys_round_trip() -> None:
    assert GRID.grid_size == (4, 4, 2)
    coords = torch.tensor([[0, 0, 0], [3, 3, 1], [1, 2, 1]])
    keys = GRID.keys(coords)
    assert keys.tolist() == [0, 3 + 4 * (3 + 4 * 1), 1 + 4 * (2 + 4 * 1)]
    assert torch.equal(GRID.coords(keys), coords)
    assert torch.allclose(GRID.centres(coords[:1]), torch.tensor([[0.5, -1.5, -0.5]]))


def test_voxelize_groups_and_augments() -> None:
    pts = torch.tensor(
        [
            [0.2, -1.8, -0.9, 0.1],  # voxel (0, 0, 0)
            [0.6, -1.4, -0.5, 0.3],  # voxel (0, 0, 0)
            [3.5, 1.5, 0.5, 0.9],  # voxel (3, 3, 1)
            [9.0, 0.0, 0.0, 0.5],  # outside x
            [1.0, 0.0, 1.0, 0.5],  # z == upper bound: outside (half-open range)
        ]
    )
    v = voxelize(pts, GRID, max_points=4)
    assert len(v) == 2
    assert v.keys.tolist() == sorted(v.keys.tolist())
    assert v.coords.tolist() == [[0, 0, 0], [3, 3, 1]]
    assert v.num_points.tolist() == [2, 1]
    assert v.points.shape == (2, 4, 7) and POINT_FEATURES == 7  # VoxelNet's input
    first = v.points[0]
    torch.testing.assert_close(first[:2, :4], pts[:2])
    mean = pts[:2, :3].mean(dim=0)
    torch.testing.assert_close(first[:2, 4:], pts[:2, :3] - mean)
    assert torch.all(first[2:] == 0)  # padding
    torch.testing.assert_close(v.points[1, 0, 4:], torch.zeros(3))


def test_cap_keeps_a_seeded_random_subset() -> None:
    pts = torch.cat(
        [torch.rand(50, 3) * 0.9 + torch.tensor([0.05, -1.95, -0.95]), torch.rand(50, 1)], 1
    )
    a = voxelize(pts, GRID, 5, torch.Generator().manual_seed(1))
    b = voxelize(pts, GRID, 5, torch.Generator().manual_seed(1))
    c = voxelize(pts, GRID, 5, torch.Generator().manual_seed(2))
    assert a.num_points.tolist() == [5]
    assert torch.equal(a.points, b.points)
    assert not torch.equal(a.points, c.points)
    # The kept points are real input points.
    kept = a.points[0, :, :4]
    assert all(any(torch.equal(k, p) for p in pts) for k in kept)
    # Without a generator, the first T in input order are kept.
    d = voxelize(pts, GRID, 5)
    torch.testing.assert_close(d.points[0, :, :4], pts[:5])


def test_empty_and_bad_input() -> None:
    v = voxelize(torch.zeros((0, 4)), GRID, 3)
    assert len(v) == 0 and v.points.shape == (0, 3, 7)
    with pytest.raises(ValueError, match="N, 4"):
        voxelize(torch.zeros((5, 3)), GRID, 3)
    with pytest.raises(ValueError, match="empty or inverted"):
        VoxelGrid((0, 0, 0), (0, 1, 1), (1, 1, 1))
