"""Frozen detector configurations and the shipped presets (docs/experiments.md, "The presets").

One model definition, configured by a :class:`DetectorConfig`; every size that a layer needs is
derived from it (grid size from range and voxel size, spatial channels from the middle layers),
never hard-coded in a layer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fcooper.errors import ConfigError
from fcooper.voxel import VoxelGrid

__all__ = ["PRESETS", "AnchorConfig", "DetectorConfig", "MiddleLayer", "get_preset"]


@dataclass(frozen=True)
class MiddleLayer:
    """One Conv3d of the middle layers: output channels, kernel, stride and padding as (z, y, x)."""

    channels: int
    kernel: tuple[int, int, int] = (3, 3, 3)
    stride: tuple[int, int, int] = (1, 1, 1)
    padding: tuple[int, int, int] = (1, 1, 1)


@dataclass(frozen=True)
class AnchorConfig:
    """Car anchors (VoxelNet §3.1): one size, two yaws, at every RPN output cell.

    ``z`` is the anchor centre height in the LiDAR frame (ground at about -1.7 m for a roof
    sensor, so a 1.56 m car's centre sits near -0.95 m).
    """

    size: tuple[float, float, float] = (3.9, 1.6, 1.56)  # l, w, h (m)
    z: float = -0.95
    yaws: tuple[float, ...] = (0.0, 1.5707963267948966)
    pos_iou: float = 0.6
    neg_iou: float = 0.45


@dataclass(frozen=True)
class DetectorConfig:
    """Everything that fixes the detector's tensors.

    The stages and their outputs (``B`` = batch):

    - VFE: ``(V, T, 7)`` augmented points (VoxelNet's x, y, z, r and offsets to the voxel mean)
      -> voxel features ``(V, C)``, ``C = vfe[-1]``;
    - middle: dense ``(B, C, nz, ny, nx)`` -> Conv3d layers ``middle`` -> reshape to
      ``(B, C' * nz', ny, nx)`` (the paper's 64 x 2 -> 128) -> optional Conv2d layers
      ``bev_middle`` -> spatial map ``(B, S, ny, nx)``, exactly 0 in BEV columns without a voxel
      (so "missing = 0" holds for SFF: docs/experiments.md, "The presets");
    - RPN: ``(B, S, ny, nx)`` -> score ``(B, A, ny/2, nx/2)`` and boxes ``(B, 7A, ny/2, nx/2)``
      (anchors every two voxels, as in VoxelNet: :data:`fcooper.model.rpn.RPN_STRIDE`).
    """

    name: str
    grid: VoxelGrid
    max_points: int  # T: points kept per voxel
    vfe: tuple[int, ...]  # VFE-1, VFE-2 outputs, then the FCN (last = voxel feature size C)
    middle: tuple[MiddleLayer, ...]
    bev_middle: tuple[int, ...]  # Conv2d output channels after the z reshape (may be empty)
    rpn_blocks: tuple[tuple[int, int], ...]  # per block: (channels, convs after the strided one)
    rpn_up: int  # channels of each upsampled block before concatenation
    bev_kernel: int = 3  # kernel of the bev_middle Conv2d layers
    # Whether the VFE reads the points' intensity r; False feeds it 0 (xyz only), so nothing the
    # detector computes depends on a sensor's or a simulator's reflectance (issue #16).
    intensity: bool = True
    anchors: AnchorConfig = field(default_factory=AnchorConfig)
    # Paper eq. 3: alpha weighs the negatives' BCE, beta the positives'.
    alpha: float = 1.0
    beta: float = 1.5
    # Regression term: per-residual weights (x, y, z, l, w, h, yaw) and the SmoothL1 knee in
    # residual units (VoxelNet/SECOND: 1/9, i.e. sigma = 3; a centre residual of 1/9 is 0.48 m
    # for the car anchor, below which the loss is quadratic and its pull on the centre weak).
    box_weights: tuple[float, ...] = (1.0,) * 7
    smooth_l1_beta: float = 1.0 / 9.0
    score_threshold: float = 0.3
    nms_iou: float = 0.1  # cars never overlap in BEV; VoxelNet-style NMS is strict
    max_detections: int = 100
    # Box voting after NMS (0 = off): each kept box becomes the score-weighted mean of the
    # candidates overlapping it at BEV IoU >= vote_iou (fcooper.model.nms.vote_boxes).
    vote_iou: float = 0.0
    # Box refinement after NMS (fcooper.model.refine; 0 = off, as in VoxelNet): the maps are
    # sampled on a grid in each kept box's frame, reduced to this many channels per point, and
    # an MLP regresses the box against itself. With refine_rpn_features the RPN's block
    # features are sampled too, not only the spatial map.
    refine_channels: int = 0
    refine_rpn_features: bool = False
    refine_weight: float = 1.0  # of the refinement's SmoothL1 term in the training loss
    # Times the refiner runs at inference, each pass on the boxes of the one before (it is
    # trained on the RPN's boxes, i.e. for the first pass).
    refine_passes: int = 1

    def __post_init__(self) -> None:
        if self.max_points < 1 or not self.vfe or not self.rpn_blocks:
            raise ConfigError(f"preset {self.name!r}: T, vfe and rpn_blocks must be set")
        if len(self.box_weights) != 7 or self.smooth_l1_beta <= 0:
            raise ConfigError(
                f"preset {self.name!r}: box_weights needs 7 values and smooth_l1_beta > 0"
            )
        if self.refine_channels < 0 or self.refine_passes < 1:
            raise ConfigError(
                f"preset {self.name!r}: refine_channels must be >= 0 and refine_passes >= 1"
            )
        nx, ny, _ = self.grid.grid_size
        stride = 2 ** len(self.rpn_blocks)
        if nx % stride or ny % stride:
            raise ConfigError(
                f"preset {self.name!r}: grid {nx} x {ny} must divide by the RPN's total stride "
                f"{stride}"
            )

    @property
    def voxel_channels(self) -> int:
        """C: size of one voxel feature (what VFF ships)."""
        return self.vfe[-1]

    @property
    def middle_depth(self) -> int:
        """Voxels along z after the middle layers (2 in the paper)."""
        depth = self.grid.grid_size[2]
        for layer in self.middle:
            depth = (depth + 2 * layer.padding[0] - layer.kernel[0]) // layer.stride[0] + 1
        if depth < 1:
            raise ConfigError(f"preset {self.name!r}: middle layers collapse z below one voxel")
        return depth

    @property
    def reshaped_channels(self) -> int:
        """Channels after folding z into channels: ``C' * nz'``."""
        last = self.middle[-1].channels if self.middle else self.voxel_channels
        return last * self.middle_depth

    @property
    def spatial_channels(self) -> int:
        """S: channels of the spatial map (what SFF ships; 128 in the paper)."""
        return self.bev_middle[-1] if self.bev_middle else self.reshaped_channels

    @property
    def num_anchors_per_cell(self) -> int:
        return len(self.anchors.yaws)


def _paper() -> DetectorConfig:
    """The exact VoxelNet sizes of the paper §3 and §4.3 (128 x 400 x 352 spatial map)."""
    return DetectorConfig(
        name="paper",
        grid=VoxelGrid((0.0, -40.0, -3.0), (70.4, 40.0, 1.0), (0.2, 0.2, 0.4)),
        max_points=35,
        vfe=(32, 128, 128),
        middle=(
            MiddleLayer(64, stride=(2, 1, 1), padding=(1, 1, 1)),
            MiddleLayer(64, stride=(1, 1, 1), padding=(0, 1, 1)),
            MiddleLayer(64, stride=(2, 1, 1), padding=(1, 1, 1)),
        ),
        bev_middle=(),
        rpn_blocks=((128, 3), (128, 5), (256, 5)),
        rpn_up=256,
    )


def _lite() -> DetectorConfig:
    """Sized for the 2-core CPU budgets (docs/benchmarks.md; measurements in docs/experiments.md).

    360 degrees around the vehicle (cooperation needs the sides and the back too), 0.5 m BEV
    cells, two 2 m z-layers, at most 8 points per voxel. A dense Conv3d over the grid costs 5x
    a Conv2d of the same work on this CPU (74 vs 14 ms measured), so the middle layer folds z
    into channels and mixes them with a 1x1 Conv2d (what a (2, 1, 1) Conv3d would do); the
    three stages stay separate. The RPN is kept shallow because training on 2 CPU cores is
    bound by convolution backward passes (about 4x the forward pass). A box refiner after NMS
    reads the spatial map and the RPN's features around each kept box, twice (it took the single
    vehicle's validation AP@0.7 from 72.6 to 88.8 on HDL-64E).
    """
    return DetectorConfig(
        name="lite",
        grid=VoxelGrid((-32.0, -32.0, -3.0), (32.0, 32.0, 1.0), (0.5, 0.5, 2.0)),
        max_points=8,
        intensity=False,
        vfe=(16, 32, 32),
        middle=(),
        bev_middle=(64,),
        bev_kernel=1,
        rpn_blocks=((64, 1), (64, 2), (128, 2)),
        rpn_up=64,
        box_weights=(4.0, 4.0, 1.0, 1.0, 1.0, 1.0, 1.0),
        smooth_l1_beta=0.01,
        vote_iou=0.5,
        refine_channels=16,
        refine_rpn_features=True,
        refine_passes=2,
    )


def _tiny() -> DetectorConfig:
    """A few-second model for tests: small grid, few channels, same three stages."""
    return DetectorConfig(
        name="tiny",
        grid=VoxelGrid((-16.0, -16.0, -3.0), (16.0, 16.0, 1.0), (0.5, 0.5, 2.0)),
        max_points=8,
        vfe=(8, 16, 16),
        middle=(MiddleLayer(16, kernel=(1, 3, 3), padding=(0, 1, 1)),),
        bev_middle=(16,),
        rpn_blocks=((16, 1), (16, 1), (32, 1)),
        rpn_up=16,
        refine_channels=4,
    )


PRESETS = {"paper": _paper, "lite": _lite, "tiny": _tiny}


def get_preset(name: str) -> DetectorConfig:
    """The preset called ``name`` (``paper``, ``lite`` or ``tiny``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
