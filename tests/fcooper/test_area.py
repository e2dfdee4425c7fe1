"""Area fusion: one pass per slot over tiles equals the per-receiver seam where they meet."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from fcooper.area import Area, fuse_area, receptive_radius, tile_detector
from fcooper.codec import WireFrame, decode, encode
from fcooper.edge import FusionSettings, fuse_and_detect
from fcooper.errors import ConfigError, ModelMismatchError
from fcooper.geometry import bev_iou
from fcooper.model import Detector, get_preset
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.sim import SimConfig, simulate_frames
from fcooper.vehicle import extract

from ..conftest import tiny_cloud

MODEL = "tiny:test"
KINDS = ("voxel", "spatial", "points", "boxes")


@pytest.fixture(scope="module")
def det() -> Detector:
    torch.manual_seed(0)
    # Untrained: no score threshold, so that every mode produces boxes to compare.
    return Detector(replace(get_preset("tiny"), score_threshold=0.0)).eval()


def _upload(
    det: Detector,
    vid: str,
    kind: str,
    x: float = 0.0,
    yaw: float = 0.3,
    seed: int = 0,
    sigma: tuple[float, float] | None = None,
) -> WireFrame:
    payload = extract(det, tiny_cloud(seed), kind).payload
    return WireFrame(vid, 0, 0.0, (x, 0.0, 1.7, 0.0, 0.0, yaw), MODEL, payload, sigma)


def _receiver_area(det: Detector, frame: WireFrame) -> Area:
    """An area whose frame and single tile are the receiver's frame and grid."""
    nx, ny, _ = det.config.grid.grid_size
    lo, hi = det.config.grid.range_min, det.config.grid.range_max
    return Area(
        origin=(frame.pose[0], frame.pose[1]),
        yaw=frame.pose[5],
        z=frame.pose[2],
        extent=(lo[0], lo[1], hi[0], hi[1]),
        tile_cells=(nx, ny),
        margin_cells=0,
        kinds=KINDS,  # the area path for every kind, not only the default's voxel and boxes
    )


@pytest.mark.parametrize("kind", KINDS)
def test_one_receiver_is_fuse_and_detect(det: Detector, kind: str) -> None:
    """The receiver's frame and extent as the area: exactly the seam's boxes in its range."""
    me = _upload(det, "car0", kind)
    expected = fuse_and_detect(det, me, model=MODEL)
    got = fuse_area(det, [me], _receiver_area(det, me), model=MODEL).answers["car0"]
    inside = det.config.grid.in_bev_range(expected.detections.boxes)
    assert len(got.detections) > 0
    assert torch.equal(got.detections.boxes, expected.detections.boxes[inside])
    assert torch.equal(got.detections.scores, expected.detections.scores[inside])
    np.testing.assert_allclose(got.world_boxes, expected.world_boxes[inside.numpy()], atol=1e-5)
    assert got.mode == expected.mode and got.fused == ()
    assert len(got.seen_by) == len(got.detections) and set(got.seen_by) <= {("car0",), ()}


def test_half_a_voxel_off_the_lattice_is_moved_back(det: Detector) -> None:
    """An area lattice a fraction of a voxel off the receiver's: every voxel lands in the cell
    its centre falls in, and the boxes come back by that offset (exact for a shift)."""
    me = _upload(det, "car0", "voxel", yaw=0.0)
    expected = fuse_and_detect(det, me, model=MODEL).detections
    # One tile of the receiver's size around its cloud (+-14 m): the area path, no seams.
    area = replace(_receiver_area(det, me), origin=(0.12, -0.2), extent=None)
    got = fuse_area(det, [me], area, model=MODEL).answers["car0"].detections
    # Away from the range's edge, where a box may have no feature under it to say how far.
    kept = expected.boxes[(expected.boxes[:, :2].abs() < 14).all(dim=1)]
    ours = got.boxes[(got.boxes[:, :2].abs() < 14).all(dim=1)]
    assert len(ours) == len(kept) > 10
    match = bev_iou(ours.double().numpy(), kept.double().numpy()).argmax(axis=1)
    np.testing.assert_allclose(ours.numpy(), kept[match].numpy(), atol=1e-4)


def test_voxels_placed_at_once_are_vff_per_sender(det: Detector) -> None:
    """With tol 0 the pass places every upload's voxels in one step by their moved centres;
    VFF sender by sender (a tol too small to reach a neighbour takes that path) gives the
    same tile and so the same boxes."""
    uploads = [_upload(det, f"car{k}", "voxel", x=6.0 * k, yaw=0.2 * k, seed=k) for k in range(3)]
    area = Area(origin=(0.7, -0.3), yaw=0.1)
    once = fuse_area(det, uploads, area, model=MODEL)
    each = fuse_area(det, uploads, replace(area, tol=1e-9), model=MODEL)
    assert len(once.boxes) > 0 and once.tiles == each.tiles
    np.testing.assert_array_equal(once.boxes, each.boxes)
    np.testing.assert_array_equal(once.scores, each.scores)


def _scene() -> list[WireFrame]:
    """Three VLP-16 vehicles of a test-split road, VFF u8 through the wire, shipped weights."""
    loaded = load_detector(SHIPPED_WEIGHTS)
    config = SimConfig(scenario="multi-lane", vehicles=3, frames=1, lidar="vlp16", seed=20_000)
    _, frames, _ = next(iter(simulate_frames(config)))
    uploads = []
    for seq, (vid, frame) in enumerate(sorted(frames.items())):
        payload = extract(loaded.detector, frame.points, "voxel").payload
        wire = WireFrame(vid, seq, frame.t, tuple(frame.pose), loaded.model_id, payload)
        uploads.append(decode(encode(wire, dtype="u8"), "zstd"))
    return uploads


@pytest.mark.slow
def test_tiles_with_the_receptive_margin_equal_one_grid() -> None:
    """Tiles of the trained grid's size with the exact margin give the boxes of one large
    grid over the whole area, across the tiles' seams."""
    lite = load_detector(SHIPPED_WEIGHTS).detector
    uploads = _scene()
    x, y = np.mean([f.pose[0] for f in uploads]), np.mean([f.pose[1] for f in uploads])
    yaw = uploads[0].pose[5]
    tiles = fuse_area(lite, uploads, Area((x, y), yaw, tile_cells=(128, 128)))
    # One crop over the data, padded by the margin: the grid reaches as far as the tiles'.
    one = fuse_area(lite, uploads, Area((x, y), yaw, margin_cells=receptive_radius(lite)))
    assert len(one.tiles) == 1 and len(tiles.tiles) > 6
    assert len(one.boxes) >= 5 and len(tiles.boxes) == len(one.boxes)
    match = bev_iou(tiles.boxes, one.boxes).argmax(axis=1)
    # Equal but for float rounding: convolutions over other tensor shapes sum in another order,
    # and box voting averages over the boxes it merges (1.4e-4 on a 0.39 score was seen).
    np.testing.assert_allclose(tiles.boxes, one.boxes[match], atol=2e-3)
    np.testing.assert_allclose(tiles.scores, one.scores[match], atol=1e-3)
    assert sorted(match.tolist()) == list(range(len(one.boxes)))
    for vid, answer in tiles.answers.items():  # every car answered, each box seen by someone
        assert len(answer.detections) == len(one.answers[vid].detections)
        assert all(answer.seen_by)
    # With neighbours the receiver's answer is close to its own fusion's, not equal: the area
    # moves the neighbours' voxels with tol 0 and back by their offset, and the refiner reads
    # the direction to each box's nearest sensor, not always the receiver's.
    me = uploads[0]
    grid = lite.config.grid
    extent = (*grid.range_min[:2], *grid.range_max[:2])
    area = Area(me.pose[:2], me.pose[5], me.pose[2], extent, grid.grid_size[:2], 0)
    expected = fuse_and_detect(lite, me, uploads[1:]).detections
    got = fuse_area(lite, uploads, area).answers[me.vehicle_id].detections
    kept = expected.boxes[grid.in_bev_range(expected.boxes)]
    assert len(got) == len(kept)
    iou = bev_iou(got.boxes.double().numpy(), kept.double().numpy())
    assert (iou.max(axis=1) > 0.7).all(), iou.max(axis=1)
    alone = fuse_and_detect(lite, me)
    got = fuse_area(lite, [me], area).answers[me.vehicle_id]
    assert torch.equal(
        got.detections.boxes, alone.detections.boxes[grid.in_bev_range(alone.detections.boxes)]
    )


def test_a_focused_pass_gives_the_full_passs_boxes_in_the_window_of_its_vehicles() -> None:
    """A late upload's pass (``focus``) covers its detection range plus the receptive radius:
    there it finds what a pass over everything finds, and answers whom its window covers."""
    lite = load_detector(SHIPPED_WEIGHTS).detector
    uploads = _scene()
    me = uploads[1].vehicle_id
    full = fuse_area(lite, uploads)
    focused = fuse_area(lite, uploads, focus={me})
    assert set(focused.answers) == {me} and len(full.answers) == 3
    got, want = focused.answers[me].detections, full.answers[me].detections
    assert len(want) >= 3 and len(got) == len(want)
    match = bev_iou(got.boxes.double().numpy(), want.boxes.double().numpy()).argmax(axis=1)
    # another crop's shape: convolutions sum in another order (as between tiles and one grid)
    np.testing.assert_allclose(got.boxes.numpy(), want.boxes.numpy()[match], atol=2e-3)
    assert sorted(match.tolist()) == list(range(len(want)))
    # the result holds the window's boxes only: no more than the full pass's
    assert 0 < len(focused.boxes) <= len(full.boxes)
    assert focused.answers[me].fused == full.answers[me].fused
    assert fuse_area(lite, uploads, focus=set()).answers == {}  # nobody to answer


def test_every_vehicles_footprint_at_once_is_each_ones_in_its_own_frame() -> None:
    from fcooper.area._pass import _on_footprints
    from fcooper.footprint import Footprint, on_footprint
    from fcooper.geometry import invert, pose_to_matrix, transform_boxes

    rng = np.random.default_rng(4)
    poses = [
        pose_to_matrix(np.array([x, y, 1.7, 0.0, 0.0, yaw]))
        for x, y, yaw in rng.uniform((-20, -5, -3), (20, 5, 3), (6, 3))
    ]
    mine = np.array([[0.4, 0.2, -0.9, 4.2, 1.8, 1.5, 0.2]])  # each vehicle's own box ...
    boxes = np.concatenate(
        [transform_boxes(mine, T) for T in poses]
        + [np.column_stack([rng.uniform(-25, 25, (60, 2)), np.full((60, 1), 0.8),
                            rng.uniform(3.5, 5.0, (60, 1)), rng.uniform(1.6, 2.0, (60, 1)),
                            np.full((60, 1), 1.5), rng.uniform(-3, 3, (60, 1))])]
    )  # fmt: skip  # ... and 60 others around them
    footprint = Footprint(4.6, 1.9, ahead=-0.5)
    own = _on_footprints(boxes, poses, footprint)
    assert own is not None and own.shape == (len(boxes), len(poses))
    for v, T in enumerate(poses):
        local = transform_boxes(boxes, invert(T))
        assert own[:, v].tolist() == on_footprint(local, footprint).tolist()
    assert all(own[v, v] for v in range(len(poses)))
    assert _on_footprints(boxes, poses, None) is None


def test_seen_by_names_the_uploads_under_a_box(det: Detector) -> None:
    near, far = _upload(det, "near", "voxel"), _upload(det, "far", "voxel", x=40.0, seed=1)
    result = fuse_area(det, [near, far], Area(), model=MODEL)  # their data 12 m apart
    assert len(result.boxes) == len(result.seen_by) > 0
    xs = result.boxes[:, 0]
    for x, seen in zip(xs, result.seen_by, strict=True):
        assert seen in (("near",), ("far",), ())
        if seen:
            assert (seen == ("near",)) == (x < 20)
    assert result.answers["near"].fused == ("far",) and result.answers["far"].fused == ("near",)
    mine = result.answers["near"].detections.boxes  # the area's boxes in its range, its frame
    assert 0 < len(mine) < len(result.boxes) and det.config.grid.in_bev_range(mine).all()


def test_a_vehicle_apart_from_everyone_is_answered_in_its_own_frame(det: Detector) -> None:
    alone = _upload(det, "alone", "voxel", x=300.0, seed=3)
    pair = [_upload(det, "a", "voxel"), _upload(det, "b", "voxel", x=6.0, seed=1)]
    result = fuse_area(det, [*pair, alone], model=MODEL)
    expected = fuse_and_detect(det, alone, model=MODEL)
    assert torch.equal(result.answers["alone"].detections.boxes, expected.detections.boxes)
    assert result.tiles == ((0,),) and "per_receiver" in result.times
    assert set(result.answers["a"].fused) == {"b"}


def test_who_cannot_join_is_answered_per_receiver(det: Detector) -> None:
    settings = FusionSettings(pose_gate=(0.5, 1.0))
    shaky = _upload(det, "shaky", "voxel", sigma=(2.0, 0.1))
    away = _upload(det, "away", "voxel", x=500.0, seed=1)
    calm = _upload(det, "calm", "voxel", x=3.0, seed=2)
    area = Area(extent=(-50.0, -50.0, 50.0, 50.0))
    result = fuse_area(det, [shaky, away, calm], area, settings, model=MODEL)
    assert set(result.answers) == {"shaky", "away", "calm"}
    alone = fuse_and_detect(det, shaky, [away, calm], settings, model=MODEL)
    assert torch.equal(result.answers["shaky"].detections.boxes, alone.detections.boxes)
    assert {s.reason for s in result.answers["shaky"].skipped} == {"pose_gate"}
    assert result.answers["away"].skipped[0].reason in ("range", "pose_gate")
    assert "shaky" not in result.answers["calm"].fused


def test_a_frame_of_another_model_is_refused(det: Detector) -> None:
    frame = replace(_upload(det, "car0", "voxel"), model="tiny:other")
    with pytest.raises(ModelMismatchError):
        fuse_area(det, [frame], model=MODEL)


def test_bad_areas_are_refused(det: Detector) -> None:
    with pytest.raises(ConfigError, match="extent"):
        Area(extent=(1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ConfigError, match="finite"):
        Area(origin=(float("nan"), 0.0))
    with pytest.raises(ConfigError, match="divisible"):
        fuse_area(det, [_upload(det, "car0", "voxel")], Area(tile_cells=(60, 64)), model=MODEL)


def test_receptive_radius_bounds_the_rpn(det: Detector) -> None:
    """No input cell beyond the radius changes an output cell's features."""
    S = det.config.spatial_channels
    spatial = torch.rand(1, S, 128, 128, requires_grad=True)
    det.rpn.features(spatial)[0, :, 32, 32].sum().backward()
    assert spatial.grad is not None
    support = spatial.grad[0].abs().sum(0).nonzero()
    centre = 32 * 2  # the output cell's input cells are 64 and 65
    reach = int(max((support - centre).abs().max(), (support - centre - 1).abs().min()))
    rpn_only = receptive_radius(det) - 7  # tiny has a refiner: 7 cells of sampling reach
    assert reach <= rpn_only


def test_tile_detector_shares_the_weights(det: Detector) -> None:
    tile = tile_detector(det, (128, 96))
    assert tile.config.grid.grid_size[:2] == (128, 96)
    assert tile.rpn is det.rpn and tile.vfe is det.vfe
    assert tile_detector(det, (128, 96)) is tile and tile_detector(det, (64, 64)) is det


def test_a_cluster_too_long_for_one_crop_runs_on_tiles(
    det: Detector, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two vehicles 40 m apart are one cluster (one crop); past the crop bound the cluster
    runs on a lattice of tiles that size, named (cluster, i, j), and everyone is answered.
    (Boxes equal to a padded crop's: the lite test above, on tiles of the trained size.)"""
    uploads = [_upload(det, "a", "voxel", yaw=0.0), _upload(det, "b", "voxel", x=40.0, seed=1)]
    quiet = Detector(replace(det.config, score_threshold=0.5)).eval()  # untrained: no boxes
    assert fuse_area(quiet, uploads, model=MODEL).tiles == ((0,),)
    monkeypatch.setattr("fcooper.area._tiles.MAX_CROP_CELLS", 128)
    tiled = fuse_area(quiet, uploads, model=MODEL)
    assert len(tiled.tiles) > 1 and all(len(t) == 3 and t[0] == 0 for t in tiled.tiles)
    assert set(tiled.answers) == {"a", "b"}
