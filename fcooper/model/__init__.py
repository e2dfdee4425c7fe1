"""The VoxelNet-style detector of the paper §3: VFE -> middle -> RPN (+ box refinement), with
anchors, coder, loss."""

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
