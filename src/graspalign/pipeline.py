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
from .realign import realign_target
from .results import Detection, Grasp, Realignment, Rejection, Target
from .surface import Surface, segment_surface
from .target import SupportPlane, TargetSelection, fit_support_plane, select_target, workspace_mask
from .tbeam import order_candidates, place_tbeams, split_too_wide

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

    def no_target(self, camera: Camera) -> Detection:
        """The result when no object stands above the support: no target, only the support's normal."""
        self.timing["total"] = (time.perf_counter() - self.t0) * 1e3
        return Detection(camera.width, camera.height, None, (), None,
                         support_normal=None if self.plane is None else self.plane.normal, timing_ms=self.timing)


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
    # No ROI and no mask: None, which the kernels read as "every pixel" (no all-true image to write and read).
    allowed = None if roi is None and mask is None else workspace_mask(z.shape, roi, mask)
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
    return _TargetView(z, cam, f, plane, sel, surf, timing, t0)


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
    z, cam, plane, sel, surf, timing = view.z, view.cam, view.plane, view.target, view.surf, view.timing
    if sel is None:
        return view.no_target(camera)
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
        whole = _silhouette(sel, (u, v), box)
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
    return Detection(camera.width, camera.height, target, (), realignment, surface_mask=None if surf is None
                     else surf.mask, support_normal=None if plane is None else plane.normal, timing_ms=timing)
