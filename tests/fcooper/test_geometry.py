"""Tests for fcooper.geometry: poses, transforms, boxes, rotated IoU (checked against shapely)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from fcooper import geometry as g

angles = st.floats(-math.pi, math.pi, allow_nan=False)
small = st.floats(-1.4, 1.4, allow_nan=False)  # pitch away from gimbal lock
coord = st.floats(-100, 100, allow_nan=False)


@given(coord, coord, coord, angles, small, angles)
def test_pose_round_trip(
    x: float, y: float, z: float, roll: float, pitch: float, yaw: float
) -> None:
    pose = np.array([x, y, z, roll, pitch, yaw])
    back = g.matrix_to_pose(g.pose_to_matrix(pose))
    np.testing.assert_allclose(back[:3], pose[:3], atol=1e-9)
    # Compare rotations, not angles (angles wrap).
    np.testing.assert_allclose(g.pose_to_matrix(back), g.pose_to_matrix(pose), atol=1e-9)


def test_rotation_order_is_z_y_x() -> None:
    def rx(a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])

    def ry(a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])

    def rz(a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    r, p, y = 0.3, -0.2, 1.1
    np.testing.assert_allclose(g.rotation_matrix(r, p, y), rz(y) @ ry(p) @ rx(r), atol=1e-12)


def test_yaw_turns_x_axis_towards_y() -> None:
    T = g.pose_to_matrix([1.0, 2.0, 0.0, 0.0, 0.0, math.pi / 2])
    pts = np.array([[1.0, 0.0, 0.0, 0.5]], dtype=np.float32)
    out = g.transform_points(pts, T)
    np.testing.assert_allclose(out, [[1.0, 3.0, 0.0, 0.5]], atol=1e-6)
    assert out.dtype == np.float32


def test_matrix_to_pose_gimbal_lock() -> None:
    pose = np.array([0, 0, 0, 0.0, math.pi / 2, 0.4])
    back = g.matrix_to_pose(g.pose_to_matrix(pose))
    np.testing.assert_allclose(g.pose_to_matrix(back), g.pose_to_matrix(pose), atol=1e-9)


@given(coord, coord, angles, small, angles)
def test_invert(x: float, y: float, roll: float, pitch: float, yaw: float) -> None:
    T = g.pose_to_matrix([x, y, 1.0, roll, pitch, yaw])
    np.testing.assert_allclose(g.invert(T) @ T, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(g.invert(T), np.linalg.inv(T), atol=1e-9)


def test_relative_transform_maps_sender_points_to_receiver() -> None:
    T_world_r = g.pose_to_matrix([10, 0, 1.7, 0, 0, 0])
    T_world_s = g.pose_to_matrix([10, 20, 1.7, 0, 0, -math.pi / 2])  # 20 m north, facing south
    T_r_s = g.relative_transform(T_world_r, T_world_s)
    # A point 5 m ahead of the sender is 15 m north of the receiver.
    p = g.transform_points(np.array([[5.0, 0.0, 0.0]]), T_r_s)
    np.testing.assert_allclose(p, [[0.0, 15.0, 0.0]], atol=1e-9)
    # Same point through the world frame.
    w = g.transform_points(np.array([[5.0, 0.0, 0.0]]), T_world_s)
    np.testing.assert_allclose(g.transform_points(w, g.invert(T_world_r)), p, atol=1e-9)


def test_transform_boxes_round_trip_and_yaw() -> None:
    boxes = np.array([[5.0, 1.0, -0.8, 4.0, 1.8, 1.5, 0.2], [-3.0, 7.0, -0.9, 10.0, 2.5, 3.2, 3.0]])
    T = g.pose_to_matrix([3, -2, 0.5, 0, 0, 0.7])
    moved = g.transform_boxes(boxes, T)
    np.testing.assert_allclose(moved[:, 6], g.wrap_angle(boxes[:, 6] + 0.7))
    back = g.transform_boxes(moved, g.invert(T))
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], atol=1e-9)
    np.testing.assert_allclose(np.cos(back[:, 6] - boxes[:, 6]), 1.0, atol=1e-12)
    assert boxes[0, 0] == 5.0  # input not mutated


def test_box_corners() -> None:
    box = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.0, math.pi / 2]])
    c = g.box_corners(box)[0]
    assert c.shape == (8, 3)
    # Heading +y: front-left is at +2 m along y, 1 m towards -x.
    np.testing.assert_allclose(c[0], [0.0, 4.0, 2.5], atol=1e-12)
    np.testing.assert_allclose(c[4], [0.0, 4.0, 3.5], atol=1e-12)
    np.testing.assert_allclose(c.mean(axis=0), box[0, :3], atol=1e-12)
    # Counter-clockwise in BEV: positive shoelace area.
    xy = c[:4, :2]
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    assert area == pytest.approx(8.0)


def _box(
    x: float, y: float, length: float, w: float, yaw: float, z: float = 0.0, h: float = 1.5
) -> list[float]:
    return [x, y, z, length, w, h, yaw]


def test_iou_identical_disjoint_rotated_touching() -> None:
    a = np.array([_box(0, 0, 4, 2, 0.3)])
    assert g.bev_iou(a, a)[0, 0] == pytest.approx(1.0)
    assert g.iou_3d(a, a)[0, 0] == pytest.approx(1.0)
    assert g.bev_iou(a, [_box(50, 50, 4, 2, 0)])[0, 0] == 0.0
    # A 4x2 box against itself rotated 90 deg about the same centre: overlap is the 2x2 core.
    sq = np.array([_box(0, 0, 4, 2, 0)])
    rot = np.array([_box(0, 0, 4, 2, math.pi / 2)])
    assert g.bev_iou(sq, rot)[0, 0] == pytest.approx(4.0 / (8 + 8 - 4))
    # A square rotated by 90 deg is the same square.
    square = np.array([_box(1, 1, 2, 2, 0)])
    assert g.bev_iou(square, [_box(1, 1, 2, 2, math.pi / 2)])[0, 0] == pytest.approx(1.0)
    # Touching along an edge, and at a single corner: zero.
    assert g.bev_iou(sq, [_box(4, 0, 4, 2, 0)])[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert g.bev_iou(sq, [_box(4, 2, 4, 2, 0)])[0, 0] == pytest.approx(0.0, abs=1e-9)
    # Half-overlapping along x.
    assert g.bev_iou(sq, [_box(2, 0, 4, 2, 0)])[0, 0] == pytest.approx(4.0 / 12.0)


def test_iou_3d_height_overlap() -> None:
    a = np.array([_box(0, 0, 4, 2, 0, z=0.0, h=2.0)])
    b = np.array([_box(0, 0, 4, 2, 0, z=1.0, h=2.0)])  # half the height overlaps
    assert g.bev_iou(a, b)[0, 0] == pytest.approx(1.0)
    assert g.iou_3d(a, b)[0, 0] == pytest.approx(8.0 / (16 + 16 - 8))
    c = np.array([_box(0, 0, 4, 2, 0, z=5.0, h=2.0)])
    assert g.iou_3d(a, c)[0, 0] == 0.0


def test_iou_empty_inputs() -> None:
    assert g.bev_iou(np.zeros((0, 7)), np.zeros((3, 7))).shape == (0, 3)
    assert g.iou_3d(np.zeros((2, 7)), np.zeros((0, 7))).shape == (2, 0)


def _shapely_iou(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = Polygon(g.bev_corners(a)[0]), Polygon(g.bev_corners(b)[0])
    # GEOS's floating overlay can return an empty intersection for boxes whose edges coincide
    # up to rounding (a box nested in another of the same width); a snapped overlay cannot.
    inter = shapely.intersection(pa, pb, grid_size=1e-9).area
    return inter / (pa.area + pb.area - inter)


box_st = st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(0.5, 6), st.floats(0.5, 3), angles)


@settings(max_examples=300, deadline=None)
@given(box_st, box_st)
@example((-1.5, 0.0, 2.3125, 0.75, -2.484375), (-1.5, 0.0, 0.75, 0.75, -2.484375))  # nested
def test_bev_iou_matches_shapely(ba: tuple[float, ...], bb: tuple[float, ...]) -> None:
    a = np.array([_box(*ba)])
    b = np.array([_box(*bb)])
    assert g.bev_iou(a, b)[0, 0] == pytest.approx(_shapely_iou(a, b), abs=1e-6)


def test_bev_iou_matrix_matches_pairwise() -> None:
    rng = np.random.default_rng(0)
    n, m = 30, 20
    a = np.column_stack(
        [
            rng.uniform(-8, 8, (n, 2)),
            np.zeros(n),
            rng.uniform(1, 5, (n, 2)),
            np.ones(n),
            rng.uniform(-4, 4, n),
        ]
    )
    b = np.column_stack(
        [
            rng.uniform(-8, 8, (m, 2)),
            np.zeros(m),
            rng.uniform(1, 5, (m, 2)),
            np.ones(m),
            rng.uniform(-4, 4, m),
        ]
    )
    iou = g.bev_iou(a, b)
    ref = np.array([[_shapely_iou(a[i : i + 1], b[j : j + 1]) for j in range(m)] for i in range(n)])
    np.testing.assert_allclose(iou, ref, atol=1e-6)
    assert (iou > 0).sum() > 10  # the case is not trivially disjoint
    # A set with itself (NMS): each pair clipped once, the same matrix.
    own = g.bev_iou(a)
    np.testing.assert_allclose(own, g.bev_iou(a, a), atol=1e-12)
    assert (own == own.T).all() and (np.diag(own) == 1.0).all() and ((own > 0).sum() > n + 10)
    assert g.bev_iou(np.zeros((0, 7))).shape == (0, 0)


def test_near_pairs_are_every_pair_of_overlapping_circles_and_their_iou_the_matrixs() -> None:
    rng = np.random.default_rng(7)
    n = 200
    a = np.column_stack(
        [
            rng.uniform(0, 60, n).round(0),  # equal x: the sweep's ties
            rng.uniform(-4, 4, n),
            np.zeros(n),
            rng.uniform(0, 5, (n, 2)),
            np.ones(n),
            rng.uniform(-4, 4, n),
        ]
    )
    a[:3, 3:5] = 0.0  # boxes of no size still pair with those covering their centre
    i, j = g.bev_near_pairs(a)
    r = 0.5 * np.hypot(a[:, 3], a[:, 4])
    dist = np.hypot(a[:, None, 0] - a[None, :, 0], a[:, None, 1] - a[None, :, 1])
    want = set(zip(*np.nonzero(np.triu(dist < r[:, None] + r[None, :], 1)), strict=True))
    assert len(want) > n and set(zip(i.tolist(), j.tolist(), strict=True)) == want
    assert len(set(zip(i.tolist(), j.tolist(), strict=True))) == len(i)  # each pair once
    np.testing.assert_array_equal(g.bev_iou_pairs(a, i, j), g.bev_iou(a)[i, j])
    assert [len(x) for x in g.bev_near_pairs(a[:1])] == [0, 0]


def test_points_in_boxes() -> None:
    boxes = np.array([_box(0, 0, 4, 2, math.pi / 2, z=0, h=2)])  # 2 m wide along x, 4 m along y
    pts = np.array([[0, 1.9, 0], [0.9, 0, 0.9], [1.5, 0, 0], [0, 0, 1.5], [0, -2.0, -1.0]])
    inside = g.points_in_boxes(pts, boxes)
    assert inside.shape == (1, 5)
    assert inside[0].tolist() == [True, True, False, False, True]


def test_paired_bev_iou_is_the_diagonal_of_the_pairwise_one() -> None:
    rng = np.random.default_rng(5)
    a = np.column_stack(
        [rng.uniform(-3, 3, (50, 3)), rng.uniform(1, 5, (50, 3)), rng.uniform(-3, 3, 50)]
    )
    b = a + np.column_stack(
        [rng.normal(0, 0.5, (50, 3)), np.zeros((50, 3)), rng.normal(0, 0.3, 50)]
    )
    np.testing.assert_allclose(g.bev_iou_paired(a, b), np.diag(g.bev_iou(a, b)), atol=1e-12)
    assert g.bev_iou_paired(np.zeros((0, 7)), np.zeros((0, 7))).shape == (0,)
