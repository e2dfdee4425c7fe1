"""The reading interface every frame-directory format implements (docs/formats.md)."""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

from fcooper.errors import FrameError
from fcooper.frames.camera import CameraView
from fcooper.frames.records import Frame, Label, SceneInfo

__all__ = ["FrameSource"]

log = logging.getLogger(__name__)


class FrameSource(ABC):
    """A directory of frames from one or more vehicles, in any supported layout.

    Attributes:
        root: the directory that was opened.
        scene: what the directory holds (``scene.json``, or made up for imported data).
        vehicle_ids: the vehicles, sorted.

    Frames are identified by ``(vehicle_id, index)``; frames of different vehicles with the same
    index were captured together (one scene step). Indices need not be contiguous. Points come
    back in the vehicle's LiDAR frame and poses/labels in the world frame of docs/formats.md,
    whatever the layout on disk; reading is lazy (one file pair per :meth:`read`).

    Subclasses pass the index table to ``__init__`` and implement :meth:`_read` and
    :meth:`labels`; layouts whose labels cover only part of the scene override :meth:`view`.

    :attr:`frame_transform`, when set, is applied to every frame read (the mounting's
    levelling, :func:`fcooper.mounting.leveller`: points and pose move together, so labels and
    alignment stay exact).

    The receiver's own car: where a layout labels its connected vehicles, the label whose id
    equals a vehicle id is that vehicle's car (our layout; OPV2V, whose CAV ids are CARLA actor
    ids), and a warning is logged once per vehicle when no label matches it. KITTI and
    DAIR-V2X never label the sensor car (:attr:`labels_own_cars` is False there).
    """

    #: Whether this layout's labels include each connected vehicle's own car (id == vehicle id).
    labels_own_cars: bool = True

    root: Path
    scene: SceneInfo
    vehicle_ids: tuple[str, ...]
    frame_transform: Callable[[Frame], Frame] | None = None

    def __init__(self, root: Path, scene: SceneInfo, frames: Mapping[str, Iterable[int]]) -> None:
        self.root = root
        self.scene = scene
        self._frames = {vid: tuple(sorted(set(ix))) for vid, ix in frames.items()}
        self._members = {vid: frozenset(ix) for vid, ix in self._frames.items()}
        self.vehicle_ids = tuple(sorted(self._frames))
        self._all = tuple(sorted(set().union(*self._members.values())))
        self._warned: set[str] = set()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(root={str(self.root)!r}, vehicles={len(self.vehicle_ids)}, "
            f"frames={sum(len(ix) for ix in self._frames.values())})"
        )

    def indices(self, vehicle_id: str | None = None) -> tuple[int, ...]:
        """Sorted frame indices of ``vehicle_id``, or of all vehicles together when ``None``."""
        if vehicle_id is None:
            return self._all
        self._check_vehicle(vehicle_id)
        return self._frames[vehicle_id]

    def read(self, vehicle_id: str, index: int) -> Frame:
        """Load one frame: ``(N, 4)`` float32 points in its LiDAR frame, pose in the world frame.

        Raises: :class:`FrameError` if there is no such frame or its files are malformed.
        """
        self._check_vehicle(vehicle_id)
        if index not in self._members[vehicle_id]:
            raise FrameError(self.root, f"vehicle {vehicle_id!r} has no frame {index}")
        return self._transformed(self._read(vehicle_id, index))

    def frames_at(self, index: int) -> dict[str, Frame]:
        """Every vehicle's frame with this index, keyed by vehicle id (sorted; maybe empty)."""
        return {
            vid: self._transformed(self._read(vid, index))
            for vid in self.vehicle_ids
            if index in self._members[vid]
        }

    def _transformed(self, frame: Frame) -> Frame:
        return frame if self.frame_transform is None else self.frame_transform(frame)

    @abstractmethod
    def labels(self, index: int) -> list[Label] | None:
        """Ground truth of scene step ``index`` (world frame), or ``None`` where there is none."""

    def has_labels(self, index: int) -> bool:
        """Whether step ``index`` has ground truth (:meth:`labels` is not ``None``); layouts
        answer without parsing where they can."""
        return self.labels(index) is not None

    def view(self, index: int) -> CameraView | None:
        """Where the labels of step ``index`` are complete (world frame): a camera's view for
        KITTI and DAIR-V2X, ``None`` (everywhere) for our layout and OPV2V."""
        return None

    def _check_own_labels(self, index: int, labels: Sequence[Label]) -> None:
        """Warn (once per vehicle) when no label of step ``index`` is a vehicle's own car, where
        the layout labels them (:attr:`labels_own_cars`); evaluation then cannot tell the
        receiver's car from a car it should find."""
        if not self.labels_own_cars:
            return
        ids = {label.id for label in labels}
        for vid in self.vehicle_ids:
            if index in self._members[vid] and vid not in ids and vid not in self._warned:
                self._warned.add(vid)
                log.warning(
                    "%s: no label of frame %d has the id of vehicle %r, so its own car is not"
                    " known (label id == vehicle id); a detection of it would count as false",
                    self.root,
                    index,
                    vid,
                )

    @abstractmethod
    def _read(self, vehicle_id: str, index: int) -> Frame:
        """Load a frame known to exist in the index table."""

    def _check_vehicle(self, vehicle_id: str) -> None:
        if vehicle_id not in self._frames:
            known = ", ".join(self.vehicle_ids) or "none"
            raise FrameError(self.root, f"no vehicle {vehicle_id!r} (vehicles: {known})")
