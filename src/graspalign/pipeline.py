"""The grasp pipeline of the paper's Fig. 1 on one view: depth -> target -> surface -> contour -> T-beam ->
collision -> grasps, or, when there is none, -> planes -> realignment (the new view's pose).

``detect`` and ``realign`` are pure functions of one depth image; :mod:`graspalign.loop` closes the loop
over a caller-supplied ``view(pose) -> depth`` that can move the camera. Each step's logic lives in its own
module (``depthprep``, ``target``, ``surface``, ``contour``, ``tbeam``, ``collision``, ``planes``,
``realign``); this module only sequences them and times the stages.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from .camera import Camera
from .collision import evaluate_candidates, unknown_as_top
from .config import DetectConfig
from .contour import Contour, ContourConfig, extract_contour
from .depthprep import MAX_DEPTH, check_depth, clean_depth, downsample, fill_holes, prepare_depth
from .errors import InputError
from .gripper import Gripper
from .heaps import add_discs, detect_heap, object_region
from .realign import realign_target
from .results import Detection, Grasp, Realignment, Rejection, Target
from .surface import Surface, segment_surface
from .target import SupportPlane, TargetSelection, fit_support_plane, select_target, workspace_mask
from .tbeam import order_candidates, place_tbeams, split_too_wide
from .workspace import Workspace, find_workspace

__all__ = ["MAX_DEPTH", "DetectConfig", "detect", "prepare_depth", "realign", "realign_detection"]

_LOOP_NAMES = ("LoopResult", "View", "centre_pose", "grasp_loop")  # moved to graspalign.loop, still found here


def __getattr__(name: str) -> Any:
    if name in _LOOP_NAMES:  # imported on first use: graspalign.loop imports this module
        from . import loop

        return getattr(loop, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_DEFAULT_CONFIG = DetectConfig()  # frozen all the way down: one instance serves every call without a config

Box = tuple[int, int, int, int]  # (x0, y0, x1, y1) pixels, inclusive-exclusive


@dataclass(frozen=True)
class _TargetView:
    """The stages every entry point shares: validated depth, support plane, target, top surface."""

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
        return _with_workspace(Detection(camera.width, camera.height, None, (), None,
                                         support_normal=None if self.plane is None else self.plane.normal,
                                         timing_ms=self.timing), self)


def _with_workspace(det: Detection, view: _TargetView) -> Detection:
    """``det`` saying what its workspace was (the overlay draws a found one's outline at full resolution)."""
    ws = view.workspace
    if ws is None:
        return det
    mask = ws.mask if ws.source == "auto" and view.scale == 1.0 else None
    return replace(det, workspace=ws.to_json(), workspace_mask=mask)


def _target_view(depth: np.ndarray, camera: Camera, roi: Box | None, mask: np.ndarray | None, cfg: DetectConfig,
                 scale: float, seed_px: tuple[int, int] | None, surface: bool = True) -> _TargetView:
    """prepare -> workspace -> support plane -> target (z_min) -> top surface (unless ``surface`` is off),
    timed per stage."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    r = cfg.fill_holes_px
    # At full resolution the C kernel fills the holes while it validates (else fill_holes after resizing).
    full = type(scale) in (int, float) and scale == 1.0 and type(r) is int
    z, filled = clean_depth(check_depth(depth, camera), r if full else 0)
    # No ROI and no mask: None, which the kernels read as "every pixel" (no all-true image to write and read),
    # or the workspace found in the image (below, after the resizing and hole filling).
    allowed = None if roi is None and mask is None else workspace_mask(z.shape, roi, mask)
    source = "mask" if mask is not None else "roi" if roi is not None else "auto" if cfg.auto_workspace else None
    f = float(scale)
    if not (0.0 < f <= 1.0):
        raise InputError(f"downsample must be in (0, 1], got {f}")
    cam = camera
    if f < 1.0:
        z, allowed, cam = downsample(z, allowed, camera, f)
        if seed_px is not None:
            seed_px = (round((seed_px[0] + 0.5) * f - 0.5), round((seed_px[1] + 0.5) * f - 0.5))
    if not filled:
        z = fill_holes(z, r)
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
    t2 = time.perf_counter()
    timing["support"] = (t2 - t1) * 1e3
    sel = select_target(z, cam, plane, allowed, cfg.target, prefer_px=seed_px)
    t3 = time.perf_counter()
    timing["target"] = (t3 - t2) * 1e3
    surf = None
    if sel is not None and surface:
        surf = segment_surface(z, cam, sel.seed_px, sel.component, cfg.surface, bbox=sel.bbox)
        timing["surface"] = (time.perf_counter() - t3) * 1e3
    return _TargetView(z, cam, f, plane, sel, surf, timing, t0, ws, allowed)


def _target_view_on(view: _TargetView, mask: np.ndarray, cfg: DetectConfig) -> _TargetView:
    """Another target of the same view: the highest object inside ``mask`` (bool ``(H, W)``), with the same
    depth and support plane (a heap's next object, :mod:`graspalign.heaps`)."""
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    sel = select_target(view.z, view.cam, view.plane, mask, cfg.target)
    t1 = time.perf_counter()
    timing["target"] = (t1 - t0) * 1e3
    surf = None
    if sel is not None:
        surf = segment_surface(view.z, view.cam, sel.seed_px, sel.component, cfg.surface, bbox=sel.bbox)
        timing["surface"] = (time.perf_counter() - t1) * 1e3
    return _TargetView(view.z, view.cam, view.scale, view.plane, sel, surf, timing, t0, view.workspace, mask)


@dataclass(frozen=True)
class _RegionGrasps:
    """What :func:`_grasps_in_region` found: accepted grasps (unsorted), the region's contour (``None``: none),
    its vertices when its placements were evaluated, the rejected placements, and stage times (ms)."""

    grasps: list[Grasp]
    contour: Contour | None
    outline: np.ndarray | None
    rejections: list[Rejection]
    timing: dict[str, float]


def _grasps_in_region(z_free: np.ndarray, cam: Camera, region: np.ndarray, normal: np.ndarray, point: np.ndarray,
                      box: Box, grip: Gripper, support_height: Callable[[np.ndarray], np.ndarray] | None,
                      cfg: DetectConfig) -> _RegionGrasps:
    """contour -> T-beams -> collision check on one region (a bool mask, empty outside ``box``) whose grasps
    approach along ``-normal`` from the plane through ``point``; ``z_free`` is the depth the collision check
    reads."""
    timing: dict[str, float] = {}
    t_a = time.perf_counter()
    contour = extract_contour(region, cfg.contour)
    t_b = time.perf_counter()
    timing["contour"] = (t_b - t_a) * 1e3
    if contour is None:
        return _RegionGrasps([], None, None, [], timing)
    cands, missed = place_tbeams(contour, cfg.tbeam)
    t_c = time.perf_counter()
    timing["tbeam"] = (t_c - t_b) * 1e3
    rejections = [Rejection(p, a, "no_antipodal") for p, a in missed]
    # Moments of the target's box only (the region is empty outside it); binary moments are integer
    # sums, so shifting them back to image coordinates is exact.
    x0, y0, x1, y1 = box
    m = cv2.moments(region[y0:y1, x0:x1].view(np.uint8), binaryImage=True)
    if m["m00"] <= 0:
        return _RegionGrasps([], contour, None, rejections, timing)
    centroid = ((m["m10"] + x0 * m["m00"]) / m["m00"], (m["m01"] + y0 * m["m00"]) / m["m00"])
    # Evaluate the most promising placements first in batches and stop once enough grasps are found: the
    # metric evaluation is the expensive stage.
    cands = order_candidates(cands, centroid, m["m00"])
    cands, wide = split_too_wide(cands, float(point[2]) / np.sqrt(cam.fx * cam.fy), grip.max_opening + 0.005)
    rejections += [Rejection(c.center, float(np.arctan2(c.direction[1], c.direction[0])), "too_wide") for c in wide]
    found: list[Grasp] = []
    batch = max(8, cfg.candidate_batch)
    for b0 in range(0, len(cands), batch):
        got, rej = evaluate_candidates(z_free, cam, cands[b0:b0 + batch], normal, point, centroid, grip,
                                       support_height, cfg.collision)
        found += got
        rejections += rej
        if len(found) >= cfg.top_k + 3:
            break
    timing["collision"] = (time.perf_counter() - t_c) * 1e3
    return _RegionGrasps(found, contour, contour.vertices, rejections, timing)


def _silhouette(sel: TargetSelection, seed: tuple[int, int], box: Box) -> np.ndarray:
    """The target's whole silhouette: the 8-connected part of its above-support component that holds the
    ``seed`` pixel (else the largest part), labelled inside ``box`` (same part, less image)."""
    x0, y0, x1, y1 = box
    _, lab = cv2.connectedComponents(sel.component[y0:y1, x0:x1].astype(np.uint8), connectivity=8)
    k = lab[seed[1] - y0, seed[0] - x0]
    if k == 0:
        k = int(np.bincount(lab[lab > 0]).argmax()) if (lab > 0).any() else 0
    out = np.zeros_like(sel.component)
    out[y0:y1, x0:x1] = lab == k
    return out


def _add_times(timing: dict[str, float], stages: dict[str, float]) -> None:
    for k, ms in stages.items():
        timing[k] = timing.get(k, 0.0) + ms


def detect(depth: np.ndarray, camera: Camera, gripper: Gripper | None = None, roi: Box | None = None,
           mask: np.ndarray | None = None, config: DetectConfig | None = None, seed_px: tuple[int, int] | None = None,
           *, realign_if: Callable[[Grasp | None], bool] | None = None) -> Detection:
    """Detect parallel-jaw grasps on the nearest object of a depth image (paper 3.1).

    Args:
        depth: ``(H, W)`` depth in metres along the optical axis; 0/NaN/inf invalid.
        camera: intrinsics matching the image size.
        gripper: finger geometry (default: Robotiq 2F-85).
        roi: ``(x0, y0, x1, y1)`` pixels, inclusive-exclusive: the workspace.
        mask: bool/nonzero ``(H, W)``: allowed pixels (combined with ``roi``).
        config: detection parameters.
        seed_px: ``(u, v)``: detect on the object under this pixel, from this seed, instead of the
            highest one (used after a realignment, which aims the camera at the chosen plane).
        realign_if: ``realign_if(best grasp or None)`` says whether to compute the realignment (on the
            same target); default: when there is no grasp and ``config.realign_on_failure``.
    Returns:
        A :class:`Detection`; grasps in the camera optical frame, best first; ``realignment`` filled when no
        grasp was found (or ``realign_if`` asked for it) and a plane exists.
    """
    cfg = config or _DEFAULT_CONFIG
    grip = gripper or Gripper()
    view = _target_view(depth, camera, roi, mask, cfg, float(cfg.downsample), seed_px)
    if view.target is None:
        return view.no_target(camera)
    heap = (cfg.heap.objects > 1 or cfg.heap.rescue) and view.scale == 1.0
    if not heap:
        return _with_workspace(_detect_on(view, camera, grip, cfg, realign_if), view)
    # A heap: the next-highest objects too, each with the objects already tried masked out; the realignment
    # waits until no object offers a grasp.
    want = realign_if or (lambda g: g is None and cfg.realign_on_failure)
    first = _detect_on(view, camera, grip, cfg, lambda g: g is not None and want(g))

    def region_of(tv: _TargetView, grasps: tuple[Grasp, ...] = ()) -> np.ndarray:
        assert tv.target is not None
        pts = [tv.target.seed_px] + [(round(g.pixel[0]), round(g.pixel[1])) for g in grasps]
        return object_region(tv.z, tv.cam, tv.target.component, tv.target.bbox,
                             None if tv.surf is None else tv.surf.mask, pts, cfg.heap)

    def detect_one(allowed: np.ndarray, top_k: int, realign: bool) -> tuple[Detection, np.ndarray | None]:
        tv = _target_view_on(view, allowed, cfg)
        if tv.target is None:
            return tv.no_target(camera), None
        # The silhouette fallback on this object's segments, not on the whole pile it touches.
        obj = region_of(tv)
        c = replace(cfg, top_k=top_k, tbeam=cfg.heap.tbeam)
        d = _detect_on(tv, camera, grip, c, None if realign else _never, silhouette=obj & tv.target.component)
        return d, add_discs(obj, tv.cam, tv.z, [(round(g.pixel[0]), round(g.pixel[1])) for g in d.grasps], cfg.heap)

    def realign_first() -> Realignment | None:
        sel, surf = view.target, view.surf
        if not want(None) or sel is None:
            return None
        t_r = time.perf_counter()
        got = realign_target(view.z, view.cam, sel.seed_px, sel.component,
                             lambda: None if surf is None else extract_contour(surf.mask), cfg.planes, sel.bbox)
        view.timing["realign"] = (time.perf_counter() - t_r) * 1e3
        return got

    det = detect_heap(detect_one, view.allowed, cfg.heap, cfg.top_k, first, lambda: region_of(view, first.grasps),
                      realign_first)
    return _with_workspace(det, view)


def _never(_: Grasp | None) -> bool:
    return False


def _detect_on(view: _TargetView, camera: Camera, grip: Gripper, cfg: DetectConfig,
               realign_if: Callable[[Grasp | None], bool] | None, silhouette: np.ndarray | None = None) -> Detection:
    """:func:`detect` on the target of a view (``view.target`` not ``None``); ``silhouette`` (bool ``(H, W)``)
    replaces the target's above-support component in the silhouette fallback (a heap's object)."""
    z, cam, plane, sel, surf, timing = view.z, view.cam, view.plane, view.target, view.surf, view.timing
    assert sel is not None
    u, v = sel.seed_px
    seed_point = cam.backproject_pixel(u, v, z[v, u])
    box = sel.bbox if sel.bbox is not None else (0, 0, cam.width, cam.height)
    # The depth the collision check reads (the image itself unless lost depth lies inside the top's outline).
    z_free = unknown_as_top(z, cam, surf, box) if surf is not None and cfg.unknown_inside_top else z
    support_height = plane.height if plane is not None else None
    top = None if surf is None else _grasps_in_region(z_free, cam, surf.mask, surf.normal, surf.point, box, grip,
                                                      support_height, cfg)
    rejections = [] if top is None else list(top.rejections)
    grasps, outline = ([], None) if top is None else (top.grasps, top.outline)
    surface_mask, n_surface = (None, 0) if surf is None else (surf.mask, surf.pixels)
    if top is not None:
        _add_times(timing, top.timing)
    if not grasps and plane is not None and cfg.silhouette_fallback:
        # Beyond the paper: when the top surface offers no grasp (a small knob, a curved or uneven top),
        # grasp the object's whole silhouette, measured from a support-parallel plane at its top.
        whole = _silhouette(sel if silhouette is None else replace(sel, component=silhouette), (u, v), box)
        sil = _grasps_in_region(z_free, cam, whole, plane.normal, seed_point, box, grip, support_height, cfg)
        _add_times(timing, sil.timing)
        rejections += sil.rejections
        if sil.grasps:
            grasps, outline, surface_mask, n_surface = sil.grasps, sil.outline, whole, int(np.count_nonzero(whole))
    best = tuple(sorted(grasps, key=lambda g: -g.score)[: cfg.top_k])
    h_seed = float(plane.height(seed_point)) if plane is not None else float("nan")
    realignment = None
    want = realign_if(best[0] if best else None) if realign_if is not None else not best and cfg.realign_on_failure
    if want:
        t_r = time.perf_counter()

        def contour_of() -> Contour | None:  # the top's contour as traced for the grasps, when configured alike
            if top is not None and cfg.contour == ContourConfig():
                return top.contour
            return None if surf is None else extract_contour(surf.mask)

        realignment = realign_target(z, cam, (u, v), sel.component, contour_of, cfg.planes, sel.bbox)
        timing["realign"] = (time.perf_counter() - t_r) * 1e3
    f = view.scale
    if f < 1.0:  # back to the input image's pixels; the masks and rejections are not scaled back
        best = tuple(replace(g, pixel=((g.pixel[0] + 0.5) / f - 0.5, (g.pixel[1] + 0.5) / f - 0.5)) for g in best)
        u, v = round((u + 0.5) / f - 0.5), round((v + 0.5) / f - 0.5)
        outline = None if outline is None else (outline + 0.5) / f - 0.5
        surface_mask, rejections = None, []
    target = Target(pixel=(u, v), point=seed_point, surface_pixels=n_surface, height=h_seed)
    timing["total"] = (time.perf_counter() - view.t0) * 1e3
    return Detection(camera.width, camera.height, target, best, realignment, tuple(rejections), outline,
                     surface_mask, None if plane is None else plane.normal, timing)


def realign_detection(depth: np.ndarray, camera: Camera, roi: Box | None = None, mask: np.ndarray | None = None,
                      config: DetectConfig | None = None) -> Detection:
    """The end tool realignment (paper 3.2) as a :class:`Detection` without grasps: target + realignment.

    Selects the target exactly like :func:`detect`, then fits planes around its z_min point whether or
    not a grasp would exist; ``realignment`` is ``None`` only when no valid plane exists.
    """
    return _realign_detection(depth, camera, roi, mask, config, with_surface=True)


def realign(depth: np.ndarray, camera: Camera, gripper: Gripper | None = None, roi: Box | None = None,
            mask: np.ndarray | None = None, config: DetectConfig | None = None) -> Realignment | None:
    """The end tool realignment of paper 3.2 for the nearest object of a depth image, or ``None``.

    ``gripper`` is accepted for symmetry with :func:`detect` (planes do not depend on it). The top surface
    is segmented only when the planes around the seed find no neighbouring face (same result as
    :func:`realign_detection`, which always reports the surface).
    """
    return _realign_detection(depth, camera, roi, mask, config, with_surface=False).realignment


def _realign_detection(depth: np.ndarray, camera: Camera, roi: Box | None, mask: np.ndarray | None,
                       config: DetectConfig | None, with_surface: bool) -> Detection:
    """:func:`realign_detection`; without ``with_surface`` the top surface is segmented only when the
    realignment needs it (no plane at the seed), and the result then reports no surface."""
    cfg = config or _DEFAULT_CONFIG
    view = _target_view(depth, camera, roi, mask, cfg, 1.0, None, surface=with_surface)  # full resolution
    z, plane, sel, surf, timing = view.z, view.plane, view.target, view.surf, view.timing
    if sel is None:
        return view.no_target(camera)
    u, v = sel.seed_px
    point = camera.backproject_pixel(u, v, z[v, u])
    height = float(plane.height(point)) if plane is not None else float("nan")
    target = Target((u, v), point, 0 if surf is None else surf.pixels, height)
    t_r = time.perf_counter()

    def contour_of() -> Contour | None:
        s = surf if with_surface else segment_surface(z, camera, sel.seed_px, sel.component, cfg.surface,
                                                        bbox=sel.bbox)
        return None if s is None else extract_contour(s.mask, bbox=sel.bbox)  # the mask is 0 outside the box

    realignment = realign_target(z, camera, (u, v), sel.component, contour_of, cfg.planes, sel.bbox)
    timing["realign"] = (time.perf_counter() - t_r) * 1e3
    timing["total"] = (time.perf_counter() - view.t0) * 1e3
    return _with_workspace(Detection(camera.width, camera.height, target, (), realignment,
                                     surface_mask=None if surf is None else surf.mask,
                                     support_normal=None if plane is None else plane.normal, timing_ms=timing),
                           view)
