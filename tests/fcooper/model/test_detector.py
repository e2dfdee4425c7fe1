"""Detector stages: the paper preset's shapes on a reduced range, and a tiny training run."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from fcooper.errors import ConfigError
from fcooper.model import Detector, assign_targets, detection_loss, get_preset
from fcooper.voxel import VoxelGrid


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


def test_spatial_map_is_zero_exactly_where_no_voxel_is() -> None:
    det = Detector(get_preset("tiny")).train()  # BatchNorm shifts make empty cells non-zero
    cloud = _cloud(500, 3, 8.0)
    with torch.no_grad():
        table = det.voxel_features(det.voxelize(cloud))
        (spatial,) = det.spatial_features([table])
        dense = Detector(replace(get_preset("tiny"), sparse_spatial=False)).train()
        dense.load_state_dict(det.state_dict())
        (unmasked,) = dense.spatial_features([table])
    nx, _, _ = det.config.grid.grid_size
    occupied = torch.zeros(spatial.shape[1:], dtype=torch.bool)
    occupied.view(-1)[table.coords[:, 1] * nx + table.coords[:, 0]] = True
    assert torch.all(spatial[:, ~occupied] == 0)
    assert torch.any(unmasked[:, ~occupied] != 0)  # the mask is what makes it sparse
    torch.testing.assert_close(spatial[:, occupied], unmasked[:, occupied])


def test_centre_offsets_widen_the_vfe_input() -> None:
    lite = get_preset("lite")
    assert not lite.centre_offsets  # VoxelNet's 7-d input (README "The detector")
    det = Detector(replace(lite, centre_offsets=True)).eval()
    voxels = det.voxelize(_cloud(300, 4, 10.0))
    assert voxels.points.shape[2] == 10
    with torch.no_grad():
        assert det.voxel_features(voxels).features.shape == (len(voxels), 32)


def test_output_stride_one_puts_an_anchor_on_every_cell() -> None:
    cfg = replace(get_preset("tiny"), output_stride=1)
    det = Detector(cfg).eval()
    nx, ny, _ = cfg.grid.grid_size
    with torch.no_grad():
        spatial = det.spatial_features([det.voxel_features(det.voxelize(_cloud(2000, 0, 12.0)))])
        scores, deltas = det.rpn(spatial)
        assert scores.shape == (1, 2, ny, nx) and deltas.shape == (1, 14, ny, nx)
        assert len(det.anchors) == ny * nx * 2
        assert torch.allclose(det.anchors[:2, :2], torch.tensor([[-15.75, -15.75]] * 2))
        (out,) = det([_cloud(2000, 0, 12.0)])
    assert out.boxes.shape[1] == 7
    with pytest.raises(ConfigError, match="output_stride"):
        replace(cfg, output_stride=4)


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


def test_normalised_inputs_only_rescale_the_first_vfe_layer() -> None:
    """With ``normalise_inputs`` the VFE sees each feature divided by its typical magnitude:
    scaling the first layer's columns by that magnitude gives back the detector in metres."""
    torch.manual_seed(0)
    metres = Detector(get_preset("tiny")).eval()
    unit = Detector(replace(get_preset("tiny"), normalise_inputs=True)).eval()
    unit.load_state_dict(metres.state_dict())
    assert not torch.equal(unit.input_factor, metres.input_factor)
    with torch.no_grad():
        unit.vfe.vfe[0].pointwise[0].weight.div_(unit.input_factor)
        cloud = _cloud(3000, 1, 30.0) - torch.tensor([15.0, 0.0, 0.0, 0.0])
        maps = [d.spatial_features([d.voxel_features(d.voxelize(cloud))]) for d in (metres, unit)]
    assert maps[0].abs().sum() > 0
    torch.testing.assert_close(maps[0], maps[1], atol=1e-4, rtol=1e-4)
