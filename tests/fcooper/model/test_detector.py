"""Detector stages: the paper preset's shapes on a reduced range, and a tiny training run."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from fcooper.model import Detector, assign_targets, detection_loss, get_preset
from fcooper.model.middle import scatter_voxels
from fcooper.model.rpn import RPN_STRIDE
from fcooper.voxel import POINT_FEATURES, VoxelGrid


def _cloud(n: int, seed: int, extent: float) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xyz = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([extent, extent, 3.0])
    return torch.cat(
        [xyz + torch.tensor([extent / 2, 0.0, -1.0]), torch.rand(n, 1, generator=g)], 1
    )


def test_paper_preset_shapes_on_reduced_range() -> None:
    paper = get_preset("paper")
    assert paper.grid.grid_size == (352, 400, 10)
    assert paper.voxel_channels == 128 and paper.spatial_channels == 128 and paper.middle_depth == 2
    # Same layers on a 12.8 m x 12.8 m window so the test stays fast.
    cfg = replace(paper, grid=VoxelGrid((0.0, -6.4, -3.0), (12.8, 6.4, 1.0), (0.2, 0.2, 0.4)))
    det = Detector(cfg).eval()
    with torch.no_grad():
        voxels = det.voxelize(_cloud(3000, 0, 12.0))
        table = det.voxel_features(voxels)
        assert table.features.shape == (len(voxels), 128)
        assert (table.features >= 0).all()
        spatial = det.spatial_features([table])
        assert spatial.shape == (1, 128, 64, 64)
        scores, deltas = det.rpn(spatial)
        assert scores.shape == (1, 2, 32, 32) and deltas.shape == (1, 14, 32, 32)
        assert len(det.anchors) == 32 * 32 * 2


def test_empty_cloud_gives_no_detections() -> None:
    det = Detector(get_preset("tiny")).eval()
    with torch.no_grad():
        (out,) = det([torch.zeros((0, 4))])
    assert len(out) == 0 and out.boxes.shape == (0, 7)


@pytest.mark.slow
def test_few_steps_of_training_reduce_the_loss() -> None:
    torch.manual_seed(0)
    cfg = get_preset("tiny")
    det = Detector(cfg)
    # A box-shaped cluster of points where the car is: the model must learn to fire there.
    gt = torch.tensor([[6.0, 2.0, -0.95, 3.9, 1.6, 1.56, 0.3]])
    g = torch.Generator().manual_seed(1)
    car = (torch.rand(400, 3, generator=g) - 0.5) * torch.tensor([3.9, 1.6, 1.56])
    c, s = torch.cos(gt[0, 6]), torch.sin(gt[0, 6])
    car = torch.stack([c * car[:, 0] - s * car[:, 1], s * car[:, 0] + c * car[:, 1], car[:, 2]], 1)
    cloud = torch.cat([car + gt[0, :3], torch.rand(400, 1, generator=g)], 1)
    targets = [assign_targets(det.anchors, gt, cfg)]
    opt = torch.optim.Adam(det.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        table = det.voxel_features(det.voxelize(cloud))
        scores, deltas = det.rpn_outputs(det.spatial_features([table]))
        loss = detection_loss(scores, deltas, targets, cfg)
        opt.zero_grad()
        loss.total.backward()
        opt.step()
        losses.append(loss.total.item())
    assert losses[-1] < 0.5 * losses[0]


def test_without_intensity_nothing_depends_on_it() -> None:
    cloud = _cloud(800, 5, 8.0)
    other = torch.cat([cloud[:, :3], torch.rand(len(cloud), 1)], 1)  # same xyz, new intensity
    torch.manual_seed(0)
    blind = Detector(replace(get_preset("tiny"), intensity=False)).eval()
    torch.manual_seed(0)
    seeing = Detector(get_preset("tiny")).eval()
    with torch.no_grad():
        a, b = (blind.voxel_features(blind.voxelize(c)).features for c in (cloud, other))
        torch.testing.assert_close(a, b)
        c, d = (seeing.voxel_features(seeing.voxelize(c)).features for c in (cloud, other))
        assert not torch.allclose(c, d)  # the default model reads it


def test_spatial_map_is_zero_exactly_where_no_voxel_is() -> None:
    det = Detector(get_preset("tiny")).train()  # BatchNorm shifts make empty cells non-zero
    cloud = _cloud(500, 3, 8.0)
    with torch.no_grad():
        table = det.voxel_features(det.voxelize(cloud))
        (spatial,) = det.spatial_features([table])
        grid_size = det.config.grid.grid_size
        (unmasked,) = det.middle(scatter_voxels([table.features], [table.coords], grid_size))
    nx, _, _ = det.config.grid.grid_size
    occupied = torch.zeros(spatial.shape[1:], dtype=torch.bool)
    occupied.view(-1)[table.coords[:, 1] * nx + table.coords[:, 0]] = True
    assert torch.all(spatial[:, ~occupied] == 0)
    assert torch.any(unmasked[:, ~occupied] != 0)  # the mask is what makes it sparse
    torch.testing.assert_close(spatial[:, occupied], unmasked[:, occupied])


def test_a_columnwise_middle_runs_on_occupied_columns_only_and_gives_the_dense_map() -> None:
    grid = VoxelGrid((-16.0, -16.0, -3.0), (16.0, 16.0, 1.0), (0.5, 0.5, 2.0))
    det = Detector(replace(get_preset("lite"), grid=grid)).eval()
    assert det.middle.pointwise and not Detector(get_preset("tiny")).middle.pointwise
    g = torch.Generator().manual_seed(5)
    for m in det.middle.bev:  # statistics and an affine far from the identity
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g))
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=g))
    with torch.no_grad():
        table = det.voxel_features(det.voxelize(_cloud(800, 4, 10.0)))
        empty = det.voxel_features(det.voxelize(torch.zeros((0, 4))))
        spatial = det.spatial_features([table, empty])
        size = det.config.grid.grid_size
        dense = det.middle(scatter_voxels([table.features], [table.coords], size))[0]
    occupied = torch.zeros(spatial.shape[2:], dtype=torch.bool)
    occupied.view(-1)[table.coords[:, 1] * size[0] + table.coords[:, 0]] = True
    assert torch.any(dense[:, ~occupied] != 0)  # the dense layers would fill empty cells
    assert torch.all(spatial[0][:, ~occupied] == 0) and torch.all(spatial[1] == 0)
    torch.testing.assert_close(spatial[0][:, occupied], dense[:, occupied])


@pytest.mark.parametrize("name", ["paper", "lite", "tiny"])
def test_presets_build_voxelnets_vfe_input_and_stride_two_rpn(name: str) -> None:
    cfg = get_preset(name)
    det = Detector(cfg)
    assert det.vfe.vfe[0].pointwise[0].in_features == POINT_FEATURES == 7
    nx, ny, _ = cfg.grid.grid_size
    assert RPN_STRIDE == 2 and len(det.anchors) == (nx // 2) * (ny // 2) * 2
    # The knobs of negative experiments are gone, not switchable (docs/experiments.md).
    for knob in ("centre_offsets", "sensor_xy", "normalise_inputs", "sparse_spatial"):
        with pytest.raises(TypeError):
            replace(cfg, **{knob: True})
    with pytest.raises(TypeError):
        replace(cfg, output_stride=1)


def test_box_weights_scale_the_regression_term() -> None:
    cfg = get_preset("tiny")
    det = Detector(cfg)
    gt = torch.tensor([[6.0, 2.0, -0.95, 3.9, 1.6, 1.56, 0.3]])
    targets = [assign_targets(det.anchors, gt, cfg)]
    scores, deltas = det.rpn_outputs(
        det.spatial_features([det.voxel_features(det.voxelize(_cloud(500, 1, 12.0)))])
    )
    base = detection_loss(scores, deltas, targets, cfg)
    double = detection_loss(scores, deltas, targets, replace(cfg, box_weights=(2.0,) * 7))
    assert torch.isclose(double.regression, 2 * base.regression)
    assert torch.isclose(double.total - base.total, base.regression)


def test_hard_negatives_are_mined_from_clear_background_only() -> None:
    cfg = get_preset("tiny")
    det = Detector(cfg)
    gt = torch.tensor([[6.0, 2.0, -0.95, 3.9, 1.6, 1.56, 0.3]])
    (t,) = targets = [assign_targets(det.anchors, gt, cfg)]
    margin = (t.labels == 0) & ~t.clear  # negatives that still touch the car
    assert margin.any() and t.clear.any() and not (t.clear & (t.labels != 0)).any()
    deltas = torch.zeros((1, len(det.anchors), 7))
    base = torch.full((1, len(det.anchors)), -6.0)  # every anchor sure it is background
    eq3, mined = (detection_loss(base, deltas, targets, cfg, k) for k in (0, 4))
    assert eq3.hard == 0 and torch.isclose(mined.total, eq3.total, atol=1e-2)  # nothing hard
    near, far = base.clone(), base.clone()
    near[0, torch.nonzero(margin)[:4, 0]] = 6.0  # confident boxes on the car's margin
    far[0, torch.nonzero(t.clear)[:4, 0]] = 6.0  # and on the empty background
    near_loss, far_loss = (detection_loss(s, deltas, targets, cfg, 4) for s in (near, far))
    assert near_loss.hard < 0.01 < 5.0 < far_loss.hard  # the mean BCE of the 4 mined: ~6
    assert torch.isclose(near_loss.negatives, far_loss.negatives)  # eq. 3 cannot tell them apart
    assert far_loss.total - near_loss.total > 5.0
