"""The edge side of the seam: neighbour selection with reasons, checks, fusion, stage times."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from fcooper.codec import SpatialPayload, VoxelPayload, WireFrame
from fcooper.edge import FusionSettings, fuse_and_detect, select_neighbours
from fcooper.errors import ConfigError, InputError, ModelMismatchError
from fcooper.geometry import bev_iou, invert, pose_to_matrix, transform_boxes
from fcooper.model import Detector, get_preset
from fcooper.model.weights import SHIPPED_WEIGHTS, load_detector
from fcooper.vehicle import extract

from ..conftest import neighbour_only_cars, tiny_cloud

MODEL = "tiny:test"


@pytest.fixture(scope="module")
def det() -> Detector:
    torch.manual_seed(0)
    # Untrained: no score threshold, so that every mode produces boxes to compare.
    return Detector(replace(get_preset("tiny"), score_threshold=0.0)).eval()


def _upload(
    det: Detector,
    vid: str,
    kind: str = "voxel",
    x: float = 0.0,
    t: float = 0.0,
    sigma: tuple[float, float] | None = None,
    seed: int = 0,
) -> WireFrame:
    payload = extract(det, tiny_cloud(seed), kind).payload
    return WireFrame(vid, 0, t, (x, 0.0, 1.7, 0.0, 0.0, 0.3), MODEL, payload, sigma)


def test_alone_it_is_the_detector(det: Detector) -> None:
    cloud = torch.from_numpy(tiny_cloud(0))
    with torch.no_grad():
        expected = det([cloud])[0]
    for kind in ("voxel", "spatial", "points"):
        result = fuse_and_detect(det, _upload(det, "car0", kind), [], model=MODEL)
        assert torch.equal(result.detections.boxes, expected.boxes), kind
        assert torch.equal(result.detections.scores, expected.scores), kind
        assert result.fused == () and result.skipped == ()


def test_stage_times_and_world_frame(det: Detector) -> None:
    stages = {
        "voxel": ["fuse", "middle", "rpn", "nms", "refine"],
        "spatial": ["fuse", "rpn", "nms", "refine"],
        "points": ["fuse", "voxelize", "vfe", "middle", "rpn", "nms", "refine"],
        "boxes": ["fuse"],
    }
    for kind, expected in stages.items():
        me = _upload(det, "car0", kind)
        result = fuse_and_detect(det, me, [_upload(det, "car1", kind, x=4.0, seed=1)])
        assert list(result.times) == expected, kind
        assert result.fused == ("car1",)
        assert result.mode == {"voxel": "vff", "spatial": "sff", "points": "raw"}.get(kind, "late")
        back = transform_boxes(result.world_boxes, invert(pose_to_matrix(me.pose)))
        np.testing.assert_allclose(back, result.detections.boxes.double().numpy(), atol=1e-4)


def test_every_skip_has_its_reason(det: Detector) -> None:
    me = _upload(det, "car0", sigma=(0.1, 0.2))
    others = [
        _upload(det, "car0"),
        _upload(det, "sff", "spatial"),
        replace(_upload(det, "other-model"), model="lite:0123"),
        _upload(det, "gps", sigma=(0.6, 0.2)),
        _upload(det, "far", x=150.0),
        _upload(det, "old", t=-0.5),
        _upload(det, "ok", x=20.0, sigma=(0.2, 0.9)),
        _upload(det, "unreported", x=10.0),
    ]
    settings = FusionSettings(pose_gate=(0.3, 1.0))
    kept, skipped = select_neighbours(det, me, others, settings, MODEL)
    assert [f.vehicle_id for f in kept] == ["ok", "unreported"]
    assert [(s.vehicle_id, s.reason) for s in skipped] == [
        ("car0", "own_id"),
        ("sff", "kind"),
        ("other-model", "model"),
        ("gps", "pose_gate"),
        ("far", "range"),
        ("old", "skew"),
    ]
    assert "150.0 m" in skipped[4].detail and "500 ms before" in skipped[5].detail
    lost = replace(me, pose_sigma=(2.0, 0.0))  # the receiver's own pose is not trusted
    kept, skipped = select_neighbours(det, lost, others[6:], settings, MODEL)
    assert kept == [] and {s.reason for s in skipped} == {"pose_gate"}
    # The result says the same.
    result = fuse_and_detect(det, me, others, settings, model=MODEL)
    assert result.fused == ("ok", "unreported") and len(result.skipped) == 6


def test_max_neighbours_keeps_the_nearest_in_the_given_order(det: Detector) -> None:
    me = _upload(det, "car0")
    others = [_upload(det, f"car{k}", x=float(x)) for k, x in ((1, 30), (2, 5), (3, 60), (4, 12))]
    kept, skipped = select_neighbours(det, me, others, FusionSettings(max_neighbours=2), MODEL)
    assert [f.vehicle_id for f in kept] == ["car2", "car4"]
    assert [(s.vehicle_id, s.reason) for s in skipped] == [("car1", "limit"), ("car3", "limit")]
    assert "30.0 m away" in skipped[0].detail and "2 nearest of 4" in skipped[0].detail
    kept, skipped = select_neighbours(det, me, others, FusionSettings(max_neighbours=0), MODEL)
    assert kept == [] and len(skipped) == 4
    assert len(select_neighbours(det, me, others, FusionSettings(), MODEL)[0]) == 4
    with pytest.raises(ConfigError, match="max_neighbours"):
        FusionSettings(max_neighbours=-1)


def test_another_model_grid_or_channel_count_is_refused(det: Detector) -> None:
    me = _upload(det, "car0")
    with pytest.raises(ModelMismatchError) as info:
        fuse_and_detect(det, replace(me, model="lite:abcd"), [], model=MODEL)
    assert info.value.field == "model"
    assert isinstance(me.payload, VoxelPayload)
    wrong_grid = replace(me, payload=replace(me.payload, grid=(128, 128, 2)))
    with pytest.raises(ModelMismatchError, match="grid"):
        fuse_and_detect(det, wrong_grid, [])
    wider = replace(me.payload, features=np.zeros((len(me.payload.coords), 99), np.float32))
    with pytest.raises(ModelMismatchError, match="channels"):
        fuse_and_detect(det, replace(me, payload=wider), [])
    sff = _upload(det, "car0", "spatial")
    assert isinstance(sff.payload, SpatialPayload)
    with pytest.raises(ModelMismatchError, match="channels"):
        fuse_and_detect(det, replace(sff, payload=replace(sff.payload, num_channels=3)), [])


def test_non_finite_frames_are_refused_before_fusion(det: Detector) -> None:
    me = _upload(det, "car0")
    neighbour = _upload(det, "car1", x=3.0, seed=1)
    nan_pose = replace(me, pose=(np.nan, 0.0, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(InputError) as info:
        fuse_and_detect(det, nan_pose, [neighbour])
    assert info.value.field == "pose"
    with pytest.raises(InputError, match="pose_sigma"):
        fuse_and_detect(det, replace(me, pose_sigma=(np.inf, 0.0)), [neighbour])
    assert isinstance(neighbour.payload, VoxelPayload)
    feats = neighbour.payload.features.copy()
    feats[0, 0] = np.nan
    broken = replace(neighbour, payload=replace(neighbour.payload, features=feats))
    with pytest.raises(InputError, match="car1") as info:
        fuse_and_detect(det, me, [broken])
    assert info.value.field == "feats"


@pytest.mark.slow
def test_a_car_only_the_neighbour_sees_is_found_with_it() -> None:
    """The shipped weights on a simulated test scene: VFF and SFF find cars that only the
    neighbour's LiDAR hit, which the receiver alone does not."""
    loaded = load_detector(SHIPPED_WEIGHTS)
    frames, hidden = neighbour_only_cars()
    me, other = frames["car0"], frames["car1"]

    def found(kind: str, neighbours: list[WireFrame]) -> int:
        det = loaded.detector
        up = [
            WireFrame(f.vehicle_id, 0, f.t, tuple(f.pose), loaded.model_id, p)  # type: ignore[arg-type]
            for f, p in ((f, extract(det, f.points, kind).payload) for f in (me, *neighbours))
        ]
        result = fuse_and_detect(det, up[0], up[1:], model=loaded.model_id)
        boxes = result.detections.boxes[result.detections.scores >= 0.5].double().numpy()
        return int((bev_iou(hidden, boxes).max(axis=1, initial=0) >= 0.5).sum())

    for kind in ("voxel", "spatial"):
        assert found(kind, []) == 0, kind
        assert found(kind, [other]) >= 1, kind
