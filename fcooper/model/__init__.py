"""The VoxelNet-style detector of the paper §3, one module per stage or part.

``config`` (frozen presets), ``vfe`` (voxel feature encoding), ``middle`` (middle layers ->
spatial map), ``rpn`` (region proposal network), ``anchors`` (anchors and their targets),
``coder`` (box residuals, paper eq. 2), ``loss`` (paper eq. 3), ``nms`` (rotated NMS and box
voting), ``refine`` (box refinement after NMS), ``detector`` (the stages put together) and
``weights`` (checkpoints with their manifest).
"""

from fcooper.model.anchors import AnchorTargets, assign_targets, make_anchors
from fcooper.model.coder import decode_boxes, encode_boxes
from fcooper.model.config import PRESETS, AnchorConfig, DetectorConfig, MiddleLayer, get_preset
from fcooper.model.detector import Detections, Detector, VoxelFeatures
from fcooper.model.loss import LossParts, detection_loss
from fcooper.model.nms import nms_vote, rotated_nms, vote_boxes
from fcooper.model.refine import BoxRefiner

__all__ = [
    "PRESETS",
    "AnchorConfig",
    "AnchorTargets",
    "BoxRefiner",
    "Detections",
    "Detector",
    "DetectorConfig",
    "LossParts",
    "MiddleLayer",
    "VoxelFeatures",
    "assign_targets",
    "decode_boxes",
    "detection_loss",
    "encode_boxes",
    "get_preset",
    "make_anchors",
    "nms_vote",
    "rotated_nms",
    "vote_boxes",
]
