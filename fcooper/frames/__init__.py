"""Frame directories on disk (docs/formats.md): our own layout, KITTI ``velodyne/`` folders (with
``label_2`` + ``calib``), OPV2V/V2XSet scenarios and the DAIR-V2X cooperative layout, all read
through one :class:`FrameSource` interface.

Whatever the layout, a :class:`Frame` holds ``(N, 4)`` float32 points (x, y, z, intensity;
metres, LiDAR frame x forward / y left / z up) and a pose ``(x, y, z, roll, pitch, yaw)`` of
``T_world_lidar`` (metres/radians, right-handed world); labels are world-frame boxes. Format
conversions (CARLA's left-handed frames) happen inside the readers only. Every malformed or
missing file raises :class:`fcooper.errors.FrameError` naming the file.

Modules: ``records`` (Frame, Label, SceneInfo), ``source`` (the reading interface),
``reader`` (``open_frames``: whichever layout a directory is in), ``layout`` (our own layout,
reader and writers), ``kitti`` (a ``velodyne/`` folder, KITTI labels and calibration),
``opv2v`` (OPV2V/V2XSet scenarios), ``dair`` (DAIR-V2X cooperative: vehicle + roadside unit),
``camera`` (a camera's view: where a layout's labels are complete) and ``points``
(KITTI-style ``.bin`` clouds).

    >>> source = open_frames("scenes/road-0")          # doctest: +SKIP
    >>> frames = source.frames_at(source.indices()[0])  # {vehicle_id: Frame}
"""

from fcooper.frames.camera import CameraView
from fcooper.frames.dair import DairSource
from fcooper.frames.kitti import KittiSource
from fcooper.frames.layout import LayoutSource, write_frame, write_labels, write_scene
from fcooper.frames.opv2v import Opv2vSource
from fcooper.frames.points import read_points_bin, write_points_bin
from fcooper.frames.reader import open_frames
from fcooper.frames.records import Frame, Label, PoseNoise, SceneInfo
from fcooper.frames.source import FrameSource

__all__ = [
    "CameraView",
    "DairSource",
    "Frame",
    "FrameSource",
    "KittiSource",
    "Label",
    "LayoutSource",
    "Opv2vSource",
    "PoseNoise",
    "SceneInfo",
    "open_frames",
    "read_points_bin",
    "write_frame",
    "write_labels",
    "write_points_bin",
    "write_scene",
]
