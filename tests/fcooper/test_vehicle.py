"""The vehicle side of the seam: one LiDAR frame -> the payload of each kind, stage times."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fcooper.codec import BoxesPayload, PointsPayload, SpatialPayload, VoxelPayload
from fcooper.errors import InputError
from fcooper.model import Detector, get_preset
from fcooper.reducers import foreground_mask
from fcooper.vehicle import extract


@pytest.fixture(scope="module")
def det() -> Detector:
    torch.manual_seed(0)
    return Detector(get_preset("tiny")).eval()


@pytest.fixture(scope="module")
def points() -> np.ndarray:
    rng = np.random.default_rng(0)
    xyz = np.column_stack([rng.uniform(-14, 14, (4000, 2)), rng.uniform(-2.5, 0.5, 4000)])
    return np.column_stack([xyz, rng.uniform(0, 1, 4000)]).astype(np.float32)


def test_each_kind_is_the_detector_cut_at_its_stage(det: Detector, points: np.ndarray) -> None:
    cloud = torch.from_numpy(points)
    with torch.no_grad():
        table = det.voxel_features(det.voxelize(cloud))
        spatial = det.spatial_features([table])[0]
        own = det.detect(spatial[None])[0]

    voxel = extract(det, points, "voxel")
    assert isinstance(voxel.payload, VoxelPayload) and voxel.detections is None
    assert np.array_equal(voxel.payload.features, table.features.numpy())
    assert list(voxel.times) == ["voxelize", "vfe"]

    sff = extract(det, points, "spatial")
    assert isinstance(sff.payload, SpatialPayload)
    assert torch.equal(sff.payload.to_map(dense=True), spatial)
    assert list(sff.times) == ["voxelize", "vfe", "middle"]

    raw = extract(det, torch.from_numpy(points), "points")
    assert isinstance(raw.payload, PointsPayload) and raw.times == {}
    assert np.array_equal(raw.payload.points, points)

    late = extract(det, points, "boxes")
    assert isinstance(late.payload, BoxesPayload) and late.detections is not None
    assert torch.equal(late.detections.boxes, own.boxes)
    assert np.array_equal(late.payload.scores, own.scores.numpy())
    assert all(t >= 0 for t in late.times.values())


def test_channels_and_foreground(det: Detector, points: np.ndarray) -> None:
    picked = extract(det, points, "spatial", channels=[3, 1])
    assert isinstance(picked.payload, SpatialPayload)
    assert picked.payload.channels.tolist() == [3, 1]
    assert picked.payload.features.shape[1] == 2

    whole = extract(det, points, "voxel")
    fg = extract(det, points, "voxel", foreground=True)
    assert isinstance(whole.payload, VoxelPayload) and isinstance(fg.payload, VoxelPayload)
    assert "rpn" in fg.times
    with torch.no_grad():
        mask = foreground_mask(det, det.spatial_features([whole.payload.to_features()])[0])
    coords = whole.payload.coords
    assert len(fg.payload.coords) == int(mask[coords[:, 1], coords[:, 0]].sum())


@pytest.mark.parametrize(
    ("bad", "field"),
    [
        (np.float32(np.nan), "points"),
        (np.float32(np.inf), "points"),
    ],
)
def test_non_finite_points_are_refused(
    det: Detector, points: np.ndarray, bad: np.float32, field: str
) -> None:
    broken = points.copy()
    broken[7, 1] = bad
    with pytest.raises(InputError, match="1 non-finite") as info:
        extract(det, broken, "voxel")
    assert info.value.field == field


def test_bad_options_name_the_field(det: Detector, points: np.ndarray) -> None:
    cases = [
        (dict(kind="pixels"), "kind"),
        (dict(kind="voxel", channels=[0]), "channels"),
        (dict(kind="boxes", foreground=True), "foreground"),
    ]
    for kwargs, field in cases:
        with pytest.raises(InputError) as info:
            extract(det, points, **kwargs)  # type: ignore[arg-type]
        assert info.value.field == field
    with pytest.raises(InputError, match="points"):
        extract(det, points[:, :3], "voxel")
