"""Box refinement: its coder, the box-frame sampling grid, identity at start, and learning."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from fcooper.errors import ConfigError
from fcooper.model import Detector, encode_boxes, get_preset
from fcooper.model.anchors import assign_targets
from fcooper.model.refine import (
    GRID_ACROSS,
    GRID_ALONG,
    GRID_STEP,
    decode_refinement,
    encode_refinement,
    refinement_loss,
    sample_box_grid,
)


def _boxes(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.cat(
        [
            (torch.rand(n, 2, generator=g) - 0.5) * 20,
            torch.full((n, 1), -0.95),
            torch.rand(n, 3, generator=g) * 2 + 1,
            (torch.rand(n, 1, generator=g) - 0.5) * 2 * math.pi,
        ],
        dim=1,
    )


def test_refinement_coder_by_hand_and_round_trip() -> None:
    box = torch.tensor([[10.0, 0.0, -1.0, 4.0, 2.0, 1.5, math.pi / 2]])  # pointing along +y
    gt = torch.tensor([[10.5, 1.0, -1.0, 4.0, 2.0, 1.5, math.pi / 2]])
    d = encode_refinement(gt, box)[0]
    # 1 m along the box (its +y) is 0.25 of its length; 0.5 m in +x is 0.25 of its width to the
    # box's right, i.e. -0.25 across.
    torch.testing.assert_close(d, torch.tensor([0.25, -0.25, 0, 0, 0, 0, 0.0]), atol=1e-6, rtol=0)

    boxes = _boxes(50, 0)
    g = torch.Generator().manual_seed(1)
    truth = boxes.clone()
    truth[:, :3] += torch.randn(50, 3, generator=g) * 0.3
    truth[:, 3:6] *= 1 + (torch.rand(50, 3, generator=g) - 0.5) * 0.4
    truth[:, 6] += (torch.rand(50, generator=g) - 0.5) * 0.5
    back = decode_refinement(encode_refinement(truth, boxes), boxes)
    torch.testing.assert_close(back, truth, atol=1e-4, rtol=1e-5)


def test_sampling_grid_reads_the_map_where_the_box_frame_says() -> None:
    grid = get_preset("tiny").grid  # [-16, 16] m, 0.5 m cells, 64 x 64
    nx, ny, _ = grid.grid_size
    # Channel 0 holds each cell centre's x, channel 1 its y: bilinear sampling between cell
    # centres reads back the sampled point's own coordinates.
    xs = grid.range_min[0] + (torch.arange(nx) + 0.5) * grid.voxel_size[0]
    ys = grid.range_min[1] + (torch.arange(ny) + 0.5) * grid.voxel_size[1]
    maps = torch.stack([xs.expand(ny, nx), ys[:, None].expand(ny, nx)])  # (2, H=y, W=x)
    box = torch.tensor([[3.0, -2.0, -1.0, 4.0, 1.6, 1.5, 0.4]])
    samples = sample_box_grid(maps, box, grid)  # (1, 2, P)
    assert samples.shape == (1, 2, GRID_ALONG * GRID_ACROSS)
    u = (torch.arange(GRID_ALONG) - (GRID_ALONG - 1) / 2) * GRID_STEP
    v = (torch.arange(GRID_ACROSS) - (GRID_ACROSS - 1) / 2) * GRID_STEP
    uu, vv = torch.meshgrid(u, v, indexing="ij")
    c, s = math.cos(0.4), math.sin(0.4)
    expected_x = (3.0 + uu * c - vv * s).reshape(-1)
    expected_y = (-2.0 + uu * s + vv * c).reshape(-1)
    torch.testing.assert_close(samples[0, 0], expected_x, atol=1e-4, rtol=0)
    torch.testing.assert_close(samples[0, 1], expected_y, atol=1e-4, rtol=0)
    # Outside the map every sample reads 0.
    far = torch.tensor([[40.0, 40.0, -1.0, 4.0, 1.6, 1.5, 0.0]])
    assert sample_box_grid(maps, far, grid).abs().max() == 0


def test_untrained_refiner_keeps_the_boxes() -> None:
    cfg = replace(get_preset("tiny"), refine_channels=4)
    det = Detector(cfg).eval()
    assert det.refiner is not None
    boxes = _boxes(5, 2)
    maps = [torch.rand(cfg.spatial_channels, 64, 64)]
    with torch.no_grad():
        torch.testing.assert_close(det.refiner.refine(maps, boxes)[:, :6], boxes[:, :6])
        assert det.refiner(maps, boxes[:0]).shape == (0, 7)
    # The RPN's features join the sampled maps when the preset asks for them.
    with_rpn = Detector(replace(cfg, refine_rpn_features=True))
    assert with_rpn.refiner is not None
    first = with_rpn.refiner.reduce[0]
    assert isinstance(first, torch.nn.Linear)
    assert first.in_features == cfg.spatial_channels + with_rpn.rpn.feature_channels


def test_refiner_reduces_the_maps_before_sampling_them_as_it_would_the_samples() -> None:
    cfg = replace(get_preset("tiny"), refine_channels=4, refine_rpn_features=True)
    det = Detector(cfg).eval()
    refiner = det.refiner
    assert refiner is not None
    g = torch.Generator().manual_seed(3)
    for p in refiner.parameters():  # an output layer of zeros would hide every difference
        p.data.copy_(torch.randn(p.shape, generator=g) * 0.3)
    nx, ny, _ = cfg.grid.grid_size
    u = det.rpn.feature_channels
    maps = [
        torch.rand(cfg.spatial_channels, ny, nx, generator=g),
        torch.rand(u, ny // 2, nx // 2, generator=g),
    ]
    boxes = _boxes(6, 4)
    boxes[0, :2] = torch.tensor([15.5, -15.0])  # half its grid outside the map
    with torch.no_grad():
        samples = torch.cat([sample_box_grid(m, boxes, cfg.grid) for m in maps], dim=1)
        reduced = refiner.reduce(samples.transpose(1, 2)).reshape(len(boxes), -1)
        direct = refiner.out(refiner.mlp(torch.cat([reduced, refiner._box_inputs(boxes, None)], 1)))
        # the same sums in another order: float32 rounding apart
        torch.testing.assert_close(refiner(maps, boxes), direct, rtol=1e-4, atol=1e-4)
        twice = refiner.refine(maps, refiner.refine(maps, boxes))
        torch.testing.assert_close(refiner.refine(maps, boxes, passes=2), twice)


def test_refiner_learns_where_the_car_ends() -> None:
    """The RPN's boxes are 0.5 m short of the car at its far end; the spatial map shows where
    the car is. A few hundred steps teach the refiner to move and lengthen the box."""
    torch.manual_seed(0)
    cfg = replace(get_preset("tiny"), refine_channels=4)
    det = Detector(cfg)
    assert det.refiner is not None
    grid = cfg.grid
    nx, ny, _ = grid.grid_size
    xs = grid.range_min[0] + (torch.arange(nx) + 0.5) * grid.voxel_size[0]
    ys = grid.range_min[1] + (torch.arange(ny) + 0.5) * grid.voxel_size[1]
    gt = torch.tensor([[4.0, 3.0, -0.95, 4.4, 1.6, 1.56, 0.0]])
    inside = (xs[None, :] - 4.0).abs().le(2.2) & (ys[:, None] - 3.0).abs().le(0.8)
    maps = [inside.float()[None].expand(cfg.spatial_channels, ny, nx).contiguous()]
    targets = assign_targets(det.anchors, gt, cfg)
    pos = targets.labels == 1
    # What the RPN says at every positive anchor: the car's near end right, 3.9 m long.
    said = torch.zeros_like(targets.deltas)
    short = gt.clone()
    short[0, 0] -= 0.25
    short[0, 3] = 3.9
    said[pos] = encode_boxes(short.expand(int(pos.sum()), 7), det.anchors[pos])
    opt = torch.optim.Adam(det.refiner.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(200):
        loss = refinement_loss(det.refiner, [maps], said[None], [targets], det.anchors, cfg, g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.1 * losses[0]
    with torch.no_grad():
        refined = det.refiner.refine(maps, short)
    assert abs(refined[0, 0].item() - 4.0) < 0.05 and abs(refined[0, 3].item() - 4.4) < 0.05


def test_detect_runs_the_refiner_on_the_kept_boxes() -> None:
    torch.manual_seed(0)
    # Threshold 0: an untrained RPN scores about 1 % everywhere.
    plain = Detector(replace(get_preset("tiny"), score_threshold=0.0, refine_channels=0)).eval()
    refined = Detector(replace(plain.config, refine_channels=4)).eval()
    missing, unexpected = refined.load_state_dict(plain.state_dict(), strict=False)
    assert all(k.startswith("refiner.") for k in missing) and not unexpected
    g = torch.Generator().manual_seed(3)
    cloud = torch.cat([(torch.rand(4000, 3, generator=g) - 0.5) * 24, torch.rand(4000, 1)], 1)
    with torch.no_grad():
        spatial = plain.spatial_features([plain.voxel_features(plain.voxelize(cloud))])
        before = plain.detect(spatial)[0]
        same = refined.detect(spatial)[0]  # the refiner starts as the identity
        assert len(before) > 0
        torch.testing.assert_close(same.boxes[:, :6], before.boxes[:, :6])
        assert refined.refiner is not None
        torch.nn.init.normal_(refined.refiner.out.bias, std=0.1)
        moved = refined.detect(spatial)[0]
        maps = refined.rpn_maps(spatial)[2][0]
        twice = replace(refined.config, refine_passes=2)
        two_passes = Detector(twice).eval()
        two_passes.load_state_dict(refined.state_dict())
        moved_twice = two_passes.detect(spatial)[0]
        again = refined.refiner.refine(maps, refined.refiner.refine(maps, before.boxes))
    torch.testing.assert_close(moved.scores, before.scores)
    assert (moved.boxes[:, :2] - before.boxes[:, :2]).abs().max() > 1e-3
    # refine_passes runs the refiner again on its own boxes.
    torch.testing.assert_close(moved_twice.boxes, again)
    with pytest.raises(ConfigError, match="refine_passes"):
        replace(twice, refine_passes=0)
