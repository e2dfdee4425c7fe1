"""``open_frames``: open a frame directory in whichever supported layout it is."""

from __future__ import annotations

from pathlib import Path

from fcooper.errors import FrameError
from fcooper.frames.dair import DairSource, is_dair
from fcooper.frames.kitti import KittiSource, find_velodyne
from fcooper.frames.layout import LayoutSource, is_layout
from fcooper.frames.opv2v import Opv2vSource, is_opv2v
from fcooper.frames.source import FrameSource

__all__ = ["open_frames"]


def open_frames(root: Path | str) -> FrameSource:
    """Open ``root`` as a :class:`FrameSource`, detecting its layout, first match wins:

    1. our own layout (docs/formats.md): ``root/scene.json``;
    2. KITTI: ``root`` is, or contains, a ``velodyne/`` folder of ``*.bin`` files;
    3. DAIR-V2X cooperative: ``root/cooperative/data_info.json`` beside ``vehicle-side/``;
    4. OPV2V: sub-folders ``<cav_id>/`` holding ``<timestamp>.pcd`` (+ ``.yaml``).

    Raises: :class:`FrameError` naming ``root`` when it is missing, not a directory or matches
    no layout, or naming the first malformed file found while indexing.
    """
    path = Path(root)
    if not path.exists():
        raise FrameError(path, "no such directory")
    if not path.is_dir():
        raise FrameError(path, "not a directory")
    if is_layout(path):
        return LayoutSource(path)
    velodyne = find_velodyne(path)
    if velodyne is not None:
        return KittiSource(path, velodyne)
    if is_dair(path):
        return DairSource(path)
    if is_opv2v(path):
        return Opv2vSource(path)
    raise FrameError(
        path,
        "no recognisable frame layout: expected scene.json (own layout), a velodyne/ folder of"
        " *.bin files (KITTI), cooperative/data_info.json (DAIR-V2X) or"
        " <cav_id>/<timestamp>.pcd + .yaml folders (OPV2V)",
    )
