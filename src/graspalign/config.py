"""All detection parameters in one frozen dataclass: the pipeline's own switches and each step's config."""

from __future__ import annotations

from dataclasses import dataclass, field

from .collision import CollisionConfig
from .contour import ContourConfig
from .heaps import HeapConfig
from .planes import PlaneConfig
from .surface import SurfaceConfig
from .target import TargetConfig
from .tbeam import TBeamConfig
from .workspace import WorkspaceConfig

__all__ = ["DetectConfig"]


@dataclass(frozen=True)
class DetectConfig:
    """All detection parameters; the defaults reproduce the paper where it gives numbers.

    Attributes:
        top_k: number of grasps returned, best first.
        candidate_batch: T-beam placements evaluated per batch; evaluation stops once ``stop_after`` grasps
            are accepted (placements are ordered by antipodality and centrality first).
        stop_after: grasps accepted before the evaluation stops (``None``: ``top_k + 3``; a heap's alternative
            objects stop earlier, ``HeapConfig.alternative_stop``).
        fill_holes_px: invalid pixels with a valid neighbour within this radius are filled with the farthest
            neighbouring depth (Kinect shadows lie on the background side of an edge); 0 disables.
        downsample: image scale factor in (0, 1] applied before detection (the paper downsampled; 1 = off).
        realign_on_failure: compute a realignment when no grasp is found.
        silhouette_fallback: when the top surface offers no grasp, try the object's whole silhouette
            (beyond the paper; off = the paper's top-surface-only detection, for ablations).
        local_tops: in the silhouette fallback, a placement whose own top lies lower than the silhouette's
            highest point is measured from a support-parallel plane through its own top (a tilted can, a
            bottle lying below a leaning box), so that the fingers reach ``finger_depth`` below the part they
            close on rather than below the highest point (beyond the paper).
        ring_walls: a region with a hole a finger fits in (a tape roll lying flat, a ring) gets its T-beams on
            the hole's edges too (``graspalign.contour.extract_contour(hole_min_px=...)``): pinches of the
            wall with one finger in the hole (beyond the paper).
        slab_sides: when the target offers no grasp and the realigned-around top is wider than the gripper every
            way, face a side face of it instead (a tilted slab's raised edge, :func:`graspalign.realign.side_plane`),
            or, with no side face in view (a slab lying flat on other objects), look at its most raised edge from
            the side (:func:`graspalign.realign.raised_edge`); beyond the paper.
        slab_first: in a heap, when the z_min object is such a slab and other objects offer grasps, the
            detection also carries the realignment facing the slab's raised side (``Realignment.slab_first``),
            which :func:`graspalign.loop.grasp_loop` takes before those grasps: a slab tilted up on its
            neighbours falls flat when they are lifted, and lying flat it offers no grasp at all (beyond the
            paper; needs ``slab_sides`` and ``realign_on_failure``; off = the other objects' grasps at once).
        deep_first: grasps that only pinch (reach less than ``min_depth +``
            :data:`graspalign.grasp_search.SHALLOW_PINCH` below the top) rank after every deeper grasp
            (:func:`graspalign.grasp_search.rank_grasps`; beyond the paper); off = by score only.
        unknown_inside_top: the collision check takes invalid pixels inside the convex hull of the top
            surface as that surface (beyond the paper). Invalid depth is otherwise free space, as it must be
            for the projector shadows that border every object; but a patch of lost depth that bites into
            an object (specular, dark or IR-absorbing material) would then look like room for a finger
            beside a narrower object. Off = every invalid pixel is free space, for ablations.
        auto_workspace: with no ROI and no mask, find the workspace in the image (:mod:`graspalign.workspace`:
            the support, container walls, robot parts and other regions entering from the image border
            excluded); off = the whole image, as before.
        workspace: the automatic workspace's parameters.
        heap: how many objects of a heap are tried (:mod:`graspalign.heaps`): grasps from the next-highest
            objects when the z_min object offers none, before a realignment, and alternatives on other
            objects (by default from up to three objects); ``HeapConfig(rescue=False, objects=1)`` = the paper's
            single target.
    """

    top_k: int = 5
    candidate_batch: int = 12
    stop_after: int | None = None
    fill_holes_px: int = 2
    downsample: float = 1.0
    realign_on_failure: bool = True
    silhouette_fallback: bool = True
    local_tops: bool = True
    ring_walls: bool = True
    slab_sides: bool = True
    slab_first: bool = True
    deep_first: bool = True
    unknown_inside_top: bool = True
    auto_workspace: bool = True
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    heap: HeapConfig = field(default_factory=HeapConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    contour: ContourConfig = field(default_factory=ContourConfig)
    tbeam: TBeamConfig = field(default_factory=TBeamConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    planes: PlaneConfig = field(default_factory=PlaneConfig)
