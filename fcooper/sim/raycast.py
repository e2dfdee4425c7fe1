"""Embree ray casting over one triangle soup (the only place that talks to embreex).

trimesh's ``RayMeshIntersector`` wraps the same embreex scene but recomputes hit distances in
Python and rescales every query; a LiDAR frame only needs the first hit, its distance and the
triangle, which Embree reports directly (``output=1``), so we call embreex ourselves. Rays that
pass through a surface (glass, foliage) are cast again from just beyond it by
:func:`fcooper.sim.scan.scan`. There is deliberately no fallback: trimesh's pure-Python engine
is ~1000x slower, and a simulator that silently takes minutes per frame is worse than one that
says what to install.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fcooper.errors import SimError

__all__ = ["Hits", "RayCaster"]

log = logging.getLogger(__name__)

# embreex reports "no hit" as tfar = 1e37 and primID = -1.
_NO_HIT = -1


def _embree() -> tuple[Any, Any]:
    """The embreex scene and mesh constructors, or a SimError saying how to get them."""
    try:
        from embreex import mesh_construction, rtcore_scene
    except ImportError as exc:
        raise SimError(
            "the LiDAR simulator needs the Embree ray engine: pip install embreex "
            f"(import failed: {exc})"
        ) from exc
    return rtcore_scene.EmbreeScene, mesh_construction.TriangleMesh


@dataclass(frozen=True)
class Hits:
    """First hits of a batch of ``R`` rays.

    distance: (R,) float64 metres along each (unit) ray; ``inf`` where nothing was hit.
    face:     (R,) int64 index of the triangle hit, ``-1`` where nothing was hit.

    The triangle's normal, material and owner come from the mesh
    (:meth:`fcooper.sim.world.World.cast`).
    """

    distance: npt.NDArray[np.float64]
    face: npt.NDArray[np.int64]


class RayCaster:
    """An Embree BVH over ``vertices (V, 3)`` and ``faces (F, 3)``, world frame, metres.

    The BVH is built once here (a few ms for the ~10^4-10^5 triangles of a scene) and shared by
    every scan of the time step.
    """

    def __init__(self, vertices: npt.ArrayLike, faces: npt.ArrayLike) -> None:
        scene_type, mesh_type = _embree()
        v = np.ascontiguousarray(vertices, dtype=np.float32)
        f = np.ascontiguousarray(faces, dtype=np.int32)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise SimError(f"need vertices (V, 3) and faces (F>0, 3), got {v.shape}, {f.shape}")
        self.n_faces = len(f)
        self._scene = scene_type()
        mesh_type(self._scene, v, f)
        log.debug("embree scene: %d vertices, %d triangles", len(v), len(f))

    def cast(self, origins: npt.ArrayLike, directions: npt.ArrayLike) -> Hits:
        """First hit of each ray: ``origins (R, 3)``, unit ``directions (R, 3)``, world frame.

        All rays go to Embree in one call; there is no Python loop over rays.
        """
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        if o.shape != d.shape or o.ndim != 2 or o.shape[1] != 3:
            raise SimError(f"origins and directions must both be (R, 3), got {o.shape}, {d.shape}")
        if len(o) == 0:
            return Hits(np.zeros(0), np.zeros(0, dtype=np.int64))
        out = self._scene.run(o, d, output=1)
        face = np.asarray(out["primID"], dtype=np.int64)
        hit = face != _NO_HIT
        distance = np.where(hit, np.asarray(out["tfar"], dtype=np.float64), np.inf)
        return Hits(distance=distance, face=face)
