"""Area fusion: one detector pass per capture slot over the area the vehicles cover.

Per-receiver fusion (:func:`fcooper.edge.fuse_and_detect`) runs the middle layers, the RPN,
NMS and the refiner once per vehicle, each in its own frame: three cars 20 m apart fuse almost
the same features three times. An edge perceives its *area* instead (docs/edge.md, "Area
fusion"). A capture slot, from its uploads to each vehicle's answer:

1. **Tiles.** The area frame is fixed in the world (:class:`Area`: origin, heading, extent;
   an RSU aligns it with its main road). By default one *crop* per cluster of uploads covers
   their data (bounding box on the RPN's stride lattice; uploads farther apart than the
   receptive radius are separate clusters). With ``tile_cells``, a lattice of tiles fixed in
   the area frame: tile ``(i, j)`` has a *core* of ``core_x x core_y`` around its centre
   ``(i core_x, j core_y)`` and a grid of ``core + 2 margin`` cells; the margin is at least
   the RPN's receptive field plus the refiner's reach (:func:`receptive_radius`), so a box
   centred in a core is computed from the same features as in one grid over the whole area.
   Cores are whole RPN strides: every tile is a window of one cell and anchor lattice.
2. **Placement.** Every upload's elements (voxels, BEV cells, points) are moved once into the
   area frame and assigned to each tile whose grid they fall in (:func:`_tile_members`); a
   tile with no element is never run.
3. **Fusion, per tile.** The tile is a receiver with nothing of its own: each upload's
   elements in it are fused in by the paper's maxout (VFF, SFF) or concatenated (raw), each
   voxel or cell into the one cell its moved centre falls in (``Area.tol``), then middle
   layers, RPN, NMS/voting and refiner run once (:func:`fcooper.edge.fuse`,
   :func:`fcooper.edge.finish`) on a detector that shares the trained weights and has the
   tile's grid (:func:`tile_detector`); the refiner reads each box's direction to its nearest
   sensor. Each box is then moved by the mean offset between the features under it and the
   cells they were put in (:func:`_shifted`). Late fusion has no map: every upload's boxes
   are moved into the area frame and merged by one NMS and vote.
4. **Deduplication.** A tile keeps the boxes centred in its core, unbounded towards tiles that
   did not run; boxes near a seam that overlap another tile's (at the detector's NMS IoU)
   keep the higher score.
5. **Answers.** Each vehicle's answer is the area's boxes centred inside its own detection
   range (the detector's BEV range in its LiDAR frame, as evaluation counts), in its frame and
   the world's, each with ``seen_by``: the uploads with features under the box
   (:class:`AreaAnswer`).

A vehicle whose pose sigma fails the pose gate is not fused in, and is answered as
:func:`fuse_and_detect` would; one outside the area's extent is fused in (its data inside the
area) and answered per receiver too. One slot's uploads are the caller's choice (the edge's
slot board); a frame of another model, grid or channel count raises
:class:`ModelMismatchError` as it would per receiver.
"""

from fcooper.area._pass import AreaAnswer, AreaResult, fuse_area
from fcooper.area._tiles import MAX_CROP_CELLS, Area, receptive_radius, tile_detector

__all__ = [
    "MAX_CROP_CELLS",
    "Area",
    "AreaAnswer",
    "AreaResult",
    "fuse_area",
    "receptive_radius",
    "tile_detector",
]
