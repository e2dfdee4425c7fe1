"""Fusion with hand-made voxel tables and BEV maps (paper §3.1-3.2; README.md, the seam)."""

from __future__ import annotations

import math

import numpy as np
import torch

from fcooper.fusion import late_boxes, raw_points, sff, vff, vff_connections
from fcooper.geometry import pose_to_matrix
from fcooper.model import Detections, VoxelFeatures
from fcooper.voxel import VoxelGrid

GRID = VoxelGrid((0.0, 0.0, 0.0), (8.0, 8.0, 8.0), (1.0, 1.0, 1.0))  # 8 x 8 x 8 unit voxels
BEV = VoxelGrid((0.0, 0.0, 0.0), (8.0, 8.0, 2.0), (1.0, 1.0, 2.0))  # 8 x 8 cells


def _table(coords: list[list[int]], feats: list[list[float]]) -> VoxelFeatures:
    c = torch.tensor(coords, dtype=torch.long)
    keys = GRID.keys(c)
    order = torch.argsort(keys)
    return VoxelFeatures(c[order], keys[order], torch.tensor(feats, dtype=torch.float32)[order])


def _shift(dx: float, dy: float = 0.0, dz: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return pose_to_matrix([dx, dy, dz, 0.0, 0.0, yaw])


def test_identity_pose_gives_elementwise_max() -> None:
    r = _table([[1, 1, 1], [2, 2, 2]], [[1.0, 5.0], [0.0, 2.0]])
    s = _table([[1, 1, 1], [3, 3, 3]], [[4.0, 1.0], [7.0, 7.0]])
    out = vff(r, [(s, np.eye(4))], GRID, tol=0.1)
    assert out.table.coords.tolist() == [[1, 1, 1], [2, 2, 2], [3, 3, 3]]
    torch.testing.assert_close(
        out.table.features, torch.tensor([[4.0, 5.0], [0.0, 2.0], [7.0, 7.0]])
    )
    assert out.dropped == 0


def test_cases_a_b_c_d_connect_1_2_4_8_voxels() -> None:
    coords = torch.tensor([[0, 0, 0]])  # centre (0.5, 0.5, 0.5) in the sender frame
    # Move the centre to (3.5, 3.5, 3.5) + offsets that sit 0.05 m from 0, 1, 2, 3 boundaries.
    for offset, expected in (
        ((0, 0, 0), 1),
        ((0.45, 0, 0), 2),
        ((0.45, -0.45, 0), 4),
        ((0.45, -0.45, 0.45), 8),
    ):
        T = _shift(3.0 + offset[0], 3.0 + offset[1], 3.0 + offset[2])
        source, target = vff_connections(coords, T, GRID, tol=0.1)
        assert len(target) == expected, offset
        assert (source == 0).all()
    # Case (d): the 8 voxels around the corner at (4, 3, 4).
    _, target = vff_connections(coords, _shift(3.45, 2.55, 3.45), GRID, tol=0.1)
    assert sorted(map(tuple, target.tolist())) == sorted(
        (x, y, z) for x in (3, 4) for y in (2, 3) for z in (3, 4)
    )
    # Outside the tolerance: one voxel only.
    _, target = vff_connections(coords, _shift(3.35, 3.0, 3.0), GRID, tol=0.1)
    assert target.tolist() == [[3, 3, 3]]
    # tol 0: the voxel the centre falls in, however near a boundary; outside the grid dropped.
    many = torch.tensor([[0, 0, 0], [7, 0, 0]])
    source, target = vff_connections(many, _shift(3.45, 2.55, -0.45), GRID, tol=0.0)
    assert source.tolist() == [0] and target.tolist() == [[3, 3, 0]]


def test_sender_maxout_into_every_connected_voxel() -> None:
    r = _table([[4, 3, 3]], [[1.0]])
    s = _table([[0, 0, 0]], [[9.0]])
    out = vff(r, [(s, _shift(3.45, 3.0, 3.0))], GRID, tol=0.1)  # touches (3,3,3) and (4,3,3)
    assert out.table.coords.tolist() == [[3, 3, 3], [4, 3, 3]]
    assert out.table.features.flatten().tolist() == [9.0, 9.0]


def test_sender_order_does_not_matter_and_no_senders_is_identity() -> None:
    g = torch.Generator().manual_seed(0)
    r = _table([[1, 1, 1], [5, 5, 5]], torch.rand(2, 3, generator=g).tolist())
    a = _table([[1, 1, 1], [2, 5, 1]], torch.rand(2, 3, generator=g).tolist())
    b = _table([[0, 4, 4], [6, 6, 2]], torch.rand(2, 3, generator=g).tolist())
    ta, tb = _shift(0.3, 0.2, 0.0, 0.4), _shift(-0.5, 1.0, 0.0, -1.0)
    ab = vff(r, [(a, ta), (b, tb)], GRID, 0.1).table
    ba = vff(r, [(b, tb), (a, ta)], GRID, 0.1).table
    assert torch.equal(ab.keys, ba.keys) and torch.equal(ab.features, ba.features)
    alone = vff(r, [], GRID, 0.1)
    assert alone.table is r and alone.dropped == 0


def test_sender_outside_the_grid_is_dropped_and_counted() -> None:
    r = _table([[1, 1, 1]], [[1.0]])
    s = _table([[0, 0, 0], [1, 0, 0]], [[5.0], [6.0]])
    out = vff(r, [(s, _shift(100.0, 0.0, 0.0))], GRID, 0.1)
    assert out.dropped == 2
    assert out.table.keys.tolist() == r.keys.tolist()


def test_vff_90_degree_rotation_lands_where_geometry_says() -> None:
    s = _table([[2, 0, 0]], [[3.0]])  # centre (2.5, 0.5, 0.5)
    # Sender at (4, 1) in the receiver frame, turned +90 deg: its x axis is the receiver's y.
    out = vff(_table([[7, 7, 7]], [[0.0]]), [(s, _shift(4.0, 1.0, 0.0, math.pi / 2))], GRID, 0.1)
    # (2.5, 0.5) -> (4 - 0.5, 1 + 2.5) = (3.5, 3.5)
    assert [3, 3, 0] in out.table.coords.tolist()


def _bev(cells: dict[tuple[int, int], list[float]], channels: int) -> torch.Tensor:
    m = torch.zeros(channels, 8, 8)
    for (iy, ix), values in cells.items():
        m[:, iy, ix] = torch.tensor(values)
    return m


def test_sff_overlap_and_non_overlap() -> None:
    recv = _bev({(1, 1): [1.0, 1.0], (1, 2): [5.0, 0.0]}, 2)
    send = _bev({(1, 0): [3.0, 3.0], (1, 1): [2.0, 2.0], (6, 6): [9.0, 9.0]}, 2)
    fused = sff(recv, [(send, _shift(1.0))], BEV)  # sender is 1 m ahead: its cell x -> x + 1
    assert fused[:, 1, 1].tolist() == [3.0, 3.0]  # overlap: max(1, 3)
    assert fused[:, 1, 2].tolist() == [5.0, 2.0]  # overlap, per channel
    assert fused[:, 6, 7].tolist() == [9.0, 9.0]  # only the sender has it
    assert fused[:, 6, 6].tolist() == [0.0, 0.0]
    assert recv[:, 1, 1].tolist() == [1.0, 1.0]  # input untouched
    assert torch.equal(sff(recv, [], BEV), recv)


def test_sff_90_degree_rotation_and_outside() -> None:
    send = _bev({(0, 2): [4.0]}, 1)  # cell centre (2.5, 0.5)
    fused = sff(torch.zeros(1, 8, 8), [(send, _shift(4.0, 1.0, 0.0, math.pi / 2))], BEV)
    assert torch.nonzero(fused[0]).tolist() == [[3, 3]]  # (3.5, 3.5): iy 3, ix 3
    far = sff(torch.zeros(1, 8, 8), [(send, _shift(50.0))], BEV)
    assert far.abs().sum() == 0


def test_sff_channel_selection_keeps_receiver_values() -> None:
    recv = _bev({(2, 2): [1.0, 1.0, 1.0]}, 3)
    sent = torch.tensor([2])
    send = _bev({(2, 2): [8.0]}, 1)  # only channel 2 was sent
    fused = sff(recv, [(send, np.eye(4))], BEV, channels=sent)
    assert fused[:, 2, 2].tolist() == [1.0, 1.0, 8.0]


def test_raw_points_and_late_boxes() -> None:
    recv = np.array([[1.0, 0.0, 0.0, 0.5]], dtype=np.float32)
    send = np.array([[1.0, 0.0, 0.0, 0.7]], dtype=np.float32)
    merged = raw_points(recv, [(send, _shift(10.0, 0.0, 0.0, math.pi))])
    np.testing.assert_allclose(merged, [[1, 0, 0, 0.5], [9, 0, 0, 0.7]], atol=1e-5)

    car = [10.0, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0]
    mine = Detections(torch.tensor([car]), torch.tensor([0.6]))
    # The sender, 10 m ahead and facing back, sees the same car at its origin, plus another.
    theirs = Detections(
        torch.tensor(
            [[0.0, 0.0, -1.0, 4.0, 1.8, 1.5, math.pi], [-5.0, 3.0, -1.0, 4.0, 1.8, 1.5, 0.0]]
        ),
        torch.tensor([0.9, 0.8]),
    )
    area = VoxelGrid((-20.0, -20.0, -3.0), (20.0, 20.0, 1.0), (0.5, 0.5, 2.0))
    fused = late_boxes(mine, [(theirs, _shift(10.0, 0.0, 0.0, math.pi))], area, iou_threshold=0.1)
    torch.testing.assert_close(fused.scores, torch.tensor([0.9, 0.8]))
    torch.testing.assert_close(fused.boxes[1, :2], torch.tensor([15.0, -3.0]), atol=1e-5, rtol=0)
    # With voting, the receiver's box of the shared car (0.3 m behind the sender's) pulls the
    # kept one by its share of the scores, 0.6 / 1.5.
    mine = Detections(torch.tensor([[9.7, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0]]), torch.tensor([0.6]))
    voted = late_boxes(mine, [(theirs, _shift(10.0, 0.0, 0.0, math.pi))], area, 0.1, vote_iou=0.5)
    torch.testing.assert_close(voted.scores, torch.tensor([0.9, 0.8]))
    torch.testing.assert_close(voted.boxes[0, 0], torch.tensor(10.0 - 0.3 * 0.6 / 1.5))
    torch.testing.assert_close(voted.boxes[1, :2], torch.tensor([15.0, -3.0]), atol=1e-5, rtol=0)
    # A sender's box outside the receiver's range is dropped, as no other mode could report it.
    ahead = late_boxes(mine, [(theirs, _shift(25.0, 0.0, 0.0, math.pi))], area, 0.1)
    torch.testing.assert_close(ahead.boxes[:, 0], torch.tensor([9.7]))


def test_vff_is_differentiable_and_maxout_in_place_equal() -> None:
    """Fused training goes back through VFF's maxout (out of place when a feature needs a
    gradient; in place, one part at a time, otherwise: the same table)."""
    r = _table([[4, 3, 3], [1, 1, 1]], [[1.0], [5.0]])
    s = _table([[0, 0, 0]], [[9.0]])
    s.features.requires_grad_(True)
    out = vff(r, [(s, _shift(3.45, 3.0, 3.0))], GRID, tol=0.1)
    out.table.features.sum().backward()
    assert s.features.grad is not None and s.features.grad.tolist() == [[2.0]]  # two cells
    with torch.no_grad():
        again = vff(r, [(s, _shift(3.45, 3.0, 3.0))], GRID, tol=0.1)
    assert torch.equal(again.table.features, out.table.features.detach())
