"""The front end every entry point shares: validated depth -> workspace -> support plane -> target (z_min)
-> top surface, timed per stage, and what a heap's further targets reuse of it.

:func:`target_view` runs these stages once per image for :func:`pipeline.detect`, :func:`pipeline.realign`
and :func:`pipeline.realign_detection`; :meth:`TargetView.on` selects another target of the same view (a
heap's next object, :mod:`graspalign.heaps`) with the same depth and support plane. Camera optical frame,
metres; masks are bool ``(H, W)``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .camera import Camera
from .config import DetectConfig
from .depthprep import prepare_view
from .heaps import HeapConfig, object_region
from .results import Detection
from .surface import Surface, segment_surface
from .target import SupportPlane, TargetSelection, fit_support_plane, select_target
from .workspace import Workspace, find_workspace, lowest_support

__all__ = ["TargetView", "target_view", "with_workspace"]

Box = tuple[int, int, int, int]  # (x0, y0, x1, y1) pixels, inclusive-exclusive


@dataclass(frozen=True)
class TargetView:
    """The stages every entry point shares: validated depth, support plane, target, top surface.

    Attributes:
        z: the prepared float32 depth (m), 0 invalid, at ``scale`` of the input's resolution.
        cam: its camera.
        scale: the downsampling factor applied (1: full resolution).
        plane: the support plane (``None``: not found).
        target: the selected target (``None``: nothing stands above the support).
        surf: its top surface (``None``: not segmented or not found).
        timing: stage times (ms), filled in further by the entry point.
        t0: ``time.perf_counter()`` at the start.
        workspace: what the workspace was (``None``: the whole image, not found automatically).
        allowed: the allowed pixels targets were selected in (``None``: every pixel).
    """

    z: np.ndarray
    cam: Camera
    scale: float
    plane: SupportPlane | None
    target: TargetSelection | None
    surf: Surface | None
    timing: dict[str, float]
    t0: float
    workspace: Workspace | None = None
    allowed: np.ndarray | None = None

    def no_target(self, camera: Camera) -> Detection:
        """The result when no object stands above the support: no target, only the support's normal."""
        self.timing["total"] = (time.perf_counter() - self.t0) * 1e3
        normal = None if self.plane is None else self.plane.normal
        det = Detection(camera.width, camera.height, None, (), support_normal=normal, timing_ms=self.timing)
        return with_workspace(det, self)

    def on(self, mask: np.ndarray, cfg: DetectConfig) -> TargetView:
        """Another target of the same view: the highest object inside ``mask`` (bool ``(H, W)``), with the same
        depth and support plane (a heap's next object, :mod:`graspalign.heaps`)."""
        t0 = time.perf_counter()
        timing: dict[str, float] = {}
        sel = select_target(self.z, self.cam, self.plane, mask, cfg.target)
        t1 = time.perf_counter()
        timing["target"] = (t1 - t0) * 1e3
        surf = None
        if sel is not None:
            surf = segment_surface(self.z, self.cam, sel.seed_px, sel.component, cfg.surface, bbox=sel.bbox)
            timing["surface"] = (time.perf_counter() - t1) * 1e3
        return TargetView(self.z, self.cam, self.scale, self.plane, sel, surf, timing, t0, self.workspace, mask)

    def object_region(self, pixels: list[tuple[int, int]], heap: HeapConfig) -> np.ndarray:
        """The target's :func:`heaps.object_region` (bool ``(H, W)``): its segments under its seed, its top
        surface and ``pixels`` (grasp centres ``(u, v)``); the target must exist."""
        assert self.target is not None
        t = self.target
        mask = None if self.surf is None else self.surf.mask
        return object_region(self.z, self.cam, t.component, t.bbox, mask, [t.seed_px, *pixels], heap)


def with_workspace(det: Detection, view: TargetView) -> Detection:
    """``det`` saying what its workspace was (the overlay draws a found one's outline at full resolution)."""
    ws = view.workspace
    if ws is None:
        return det
    mask = ws.mask if ws.source == "auto" and view.scale == 1.0 else None
    return replace(det, workspace=ws.to_json(), workspace_mask=mask)


def target_view(
    depth: np.ndarray,
    camera: Camera,
    roi: Box | None,
    mask: np.ndarray | None,
    cfg: DetectConfig,
    scale: float,
    seed_px: tuple[int, int] | None,
    surface: bool = True,
) -> TargetView:
    """prepare -> workspace -> support plane -> target (z_min) -> top surface (unless ``surface`` is off),
    timed per stage."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    z, allowed, cam, seed_px = prepare_view(depth, camera, roi, mask, cfg.fill_holes_px, scale, seed_px)
    # No ROI and no mask: the workspace found in the image (below), when configured.
    source = "mask" if mask is not None else "roi" if roi is not None else "auto" if cfg.auto_workspace else None
    t1 = time.perf_counter()
    timing["prepare"] = (t1 - t0) * 1e3
    ws = None
    if source == "auto":  # the workspace's support plane is the one fitted on the whole image
        ws = find_workspace(z, cam, cfg.target, cfg.workspace, keep_px=seed_px)
        allowed, plane = ws.mask, ws.support
        t_ws = time.perf_counter()
        timing["workspace"] = (t_ws - t1) * 1e3
        t1 = t_ws
    else:
        if source is not None:
            ws = Workspace(source, None, roi=roi)
        plane = fit_support_plane(z, cam, allowed, cfg.target)
        if plane is not None and cfg.target.lowest_support:
            plane = lowest_support(z, cam, plane, cfg.target, allowed=allowed)
    t2 = time.perf_counter()
    timing["support"] = (t2 - t1) * 1e3
    selection = select_target(z, cam, plane, allowed, cfg.target, prefer_px=seed_px, thin_walls=cfg.target.thin_walls)
    t3 = time.perf_counter()
    timing["target"] = (t3 - t2) * 1e3
    surf = None
    if selection is not None and surface:
        surf = segment_surface(z, cam, selection.seed_px, selection.component, cfg.surface, bbox=selection.bbox)
        timing["surface"] = (time.perf_counter() - t3) * 1e3
    return TargetView(z, cam, float(scale), plane, selection, surf, timing, t0, ws, allowed)
