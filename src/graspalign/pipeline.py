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
from dataclasses import replace
from typing import Any

import numpy as np

from .camera import Camera
from .config import DetectConfig
from .contour import Contour, ContourConfig, extract_contour
from .depth_io import DepthImage, depth_and_camera
from .depthprep import MAX_DEPTH, prepare_depth
from .grasp_search import SupportFlattened, TargetGrasps, add_times, grasps_on_target, rank_grasps
from .gripper import Gripper
from .heaps import add_discs, detect_heap
from .realign import realign_target, surface_on_plane
from .results import Detection, Grasp, Plane, Realignment, Target
from .surface import Surface, segment_surface
from .targetview import TargetView, target_view, with_workspace

__all__ = ["MAX_DEPTH", "DetectConfig", "detect", "prepare_depth", "realign", "realign_detection"]

_LOOP_NAMES = ("LoopResult", "View", "centre_pose", "grasp_loop")  # moved to graspalign.loop, still found here


def __getattr__(name: str) -> Any:
    if name in _LOOP_NAMES:  # imported on first use: graspalign.loop imports this module
        from . import loop

        return getattr(loop, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_DEFAULT_CONFIG = DetectConfig()  # frozen all the way down: one instance serves every call without a config
_DEFAULT_GRIPPER = Gripper()  # frozen, validated once (its checks cost ~7 us a call)

Box = tuple[int, int, int, int]  # (x0, y0, x1, y1) pixels, inclusive-exclusive


def detect(
    depth: np.ndarray | DepthImage,
    camera: Camera | None = None,
    gripper: Gripper | None = None,
    roi: Box | None = None,
    mask: np.ndarray | None = None,
    config: DetectConfig | None = None,
    seed_px: tuple[int, int] | None = None,
    *,
    realign_if: Callable[[Grasp | None], bool] | None = None,
) -> Detection:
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
    depth, camera = depth_and_camera(depth, camera, "detect")  # a DepthImage too; type and intrinsics checked
    cfg = config or _DEFAULT_CONFIG
    view = target_view(depth, camera, roi, mask, cfg, float(cfg.downsample), seed_px)
    grip = gripper or _DEFAULT_GRIPPER
    if view.target is None:
        return view.no_target(camera)
    heap = (cfg.heap.objects > 1 or cfg.heap.rescue) and view.scale == 1.0
    if not heap:
        return with_workspace(_detect_found(view, camera, grip, cfg, realign_if)[0], view)
    # A heap: the next-highest objects too, each with the objects already tried masked out; the realignment
    # waits until no object offers a grasp, unless the z_min object is a leaning slab (DetectConfig.slab_first).
    want = realign_if or (lambda g: g is None and cfg.realign_on_failure)
    # The objects share the view's depth and support plane: the support is flattened once for all of them.
    flat = None if view.plane is None else SupportFlattened(view.z, view.cam, view.plane, cfg.collision.support_noise)
    first, first_found = _detect_found(view, camera, grip, cfg, lambda g: g is not None and want(g), flat=flat)

    def detect_one(allowed: np.ndarray, top_k: int, stop: int | None) -> tuple[Detection, np.ndarray | None]:
        tv = view.on(allowed, cfg)
        if tv.target is None:
            return tv.no_target(camera), None
        # The silhouette fallback on this object's segments, not on the whole pile it touches.
        obj = tv.object_region([], cfg.heap)
        if stop is None:  # the primary object
            c = replace(cfg, top_k=top_k, tbeam=cfg.heap.tbeam)
        else:  # an alternative: fewer placements, the first grasps found
            c = replace(cfg, top_k=top_k, tbeam=cfg.heap.alternative_tbeam, stop_after=stop, candidate_batch=8)
        d = _detect_found(tv, camera, grip, c, _never, obj & tv.target.component, flat)[0]
        return d, add_discs(obj, tv.cam, tv.z, [_px(g) for g in d.grasps], cfg.heap)

    def realign_z_min(
        max_opening: float | None, sides_only: bool = False, top_fits: Callable[[Plane], bool] | None = None
    ) -> Realignment | None:
        # realign.realign_target around the z_min object's seed, on its top as traced for the grasps.
        sel = view.target
        assert sel is not None  # callers check
        return realign_target(
            view.z,
            view.cam,
            sel.seed_px,
            sel.component,
            lambda: _top_contour(first_found, view.surf, cfg),
            cfg.planes,
            sel.bbox,
            max_opening=max_opening,
            sides_only=sides_only,
            top_fits=top_fits,
            edge_top=None if sides_only else _surface_fits(view.surf, view.z, view.cam, cfg, EDGE_TOP_POINTS),
        )

    def realign_first() -> Realignment | None:
        if not want(None) or view.target is None:
            return None
        t_r = time.perf_counter()
        # no object offered a grasp
        got = realign_z_min(max_opening=grip.max_opening if cfg.slab_sides else None)
        view.timing["realign"] = (time.perf_counter() - t_r) * 1e3
        return got

    def leaning_slab(best: Grasp) -> bool:
        # Worth facing the z_min object's raised side first: the grasps are on another object, in a view
        # not aimed at something already (an aimed view's target is what the camera was turned to).
        if not (cfg.slab_first and cfg.slab_sides and cfg.realign_on_failure) or view.target is None:
            return False
        u, v = _px(best)
        mask = None if view.surf is None else view.surf.mask
        on_top = mask is not None and 0 <= v < mask.shape[0] and 0 <= u < mask.shape[1] and bool(mask[v, u])
        return seed_px is None and not on_top

    def slab_side() -> Realignment | None:
        # The z_min object's side face when its top is too wide for the jaw every way (realign.side_plane).
        got = realign_z_min(
            max_opening=grip.max_opening,
            sides_only=True,
            # one slab's top, not an outline merged from several objects' surfaces
            top_fits=_surface_fits(view.surf, view.z, view.cam, cfg),
        )
        return None if got is None else replace(got, slab_first=True)

    first_region = lambda: view.object_region([_px(g) for g in first.grasps], cfg.heap)  # noqa: E731
    det = detect_heap(detect_one, view.allowed, cfg.heap, cfg.top_k, first, first_region, realign_first)
    if det.best is not None and det.realignment is None and leaning_slab(det.best):
        t_s = time.perf_counter()
        slab = slab_side()
        ms = (time.perf_counter() - t_s) * 1e3
        timing = {**det.timing_ms, "slab_first": ms, "total": det.timing_ms.get("total", 0.0) + ms}
        det = replace(det, realignment=slab, timing_ms=timing)
    return with_workspace(det, view)


# A raised edge's top is judged on at most this many of its pixels (a fraction: a few thousand pin it to 1-2 %).
EDGE_TOP_POINTS = 4096


def _surface_fits(
    surf: Surface | None, z: np.ndarray, cam: Camera, cfg: DetectConfig, max_points: int | None = None
) -> Callable[[Plane], bool]:
    """Whether a plane is the traced top ``surf``'s own (:func:`realign.surface_on_plane`, ``max_points`` as
    there)."""
    return lambda top: surf is not None and surface_on_plane(top, z, cam, surf.mask, cfg.planes, max_points=max_points)


def _never(_: Grasp | None) -> bool:
    return False


def _px(g: Grasp) -> tuple[int, int]:
    """A grasp's centre pixel ``(u, v)``, rounded."""
    return round(g.pixel[0]), round(g.pixel[1])


def _top_contour(found: TargetGrasps, surf: Surface | None, cfg: DetectConfig) -> Contour | None:
    """The top's contour as traced for the grasps (when configured alike), for the realignment."""
    if surf is None:
        return None
    return found.top_contour if cfg.contour == ContourConfig() else extract_contour(surf.mask)


def _detect_found(
    view: TargetView,
    camera: Camera,
    grip: Gripper,
    cfg: DetectConfig,
    realign_if: Callable[[Grasp | None], bool] | None,
    silhouette: np.ndarray | None = None,
    flat: SupportFlattened | None = None,
) -> tuple[Detection, TargetGrasps]:
    """:func:`detect` on the target of a view (``view.target`` not ``None``), and what the grasp search found;
    ``silhouette`` (bool ``(H, W)``) replaces the target's above-support component in the silhouette fallback
    (a heap's object); ``flat``: the view's support flattening, shared between its targets."""
    selection, surf = view.target, view.surf
    assert selection is not None
    u, v = selection.seed_px
    seed_point = view.cam.backproject_pixel(u, v, view.z[v, u])
    found = grasps_on_target(
        view.z, view.cam, view.plane, selection, surf, seed_point, grip, cfg, silhouette=silhouette, flat=flat
    )
    timing = view.timing
    add_times(timing, found.timing)
    best = tuple(rank_grasps(found.grasps, grip, cfg)[: cfg.top_k])
    realignment = None
    want = realign_if(best[0] if best else None) if realign_if is not None else not best and cfg.realign_on_failure
    if want:
        t_r = time.perf_counter()
        realignment = realign_target(
            view.z,
            view.cam,
            (u, v),
            selection.component,
            lambda: _top_contour(found, surf, cfg),
            cfg.planes,
            selection.bbox,
            # a slab's side only when its top offers nothing (a risky grasp's realignment keeps the paper's)
            max_opening=grip.max_opening if cfg.slab_sides and not best else None,
            edge_top=_surface_fits(surf, view.z, view.cam, cfg, EDGE_TOP_POINTS),
        )
        timing["realign"] = (time.perf_counter() - t_r) * 1e3
    return _detection(camera, view, seed_point, best, realignment, found), found


def _detection(
    camera: Camera,
    view: TargetView,
    seed_point: np.ndarray,
    best: tuple[Grasp, ...],
    realignment: Realignment | None,
    found: TargetGrasps,
) -> Detection:
    """:func:`detect`'s result in the input image's pixels (the masks and rejections are not scaled back)."""
    assert view.target is not None
    (u, v), f = view.target.seed_px, view.scale
    outline, mask, rejections = found.outline, found.surface_mask, found.rejections
    if f < 1.0:
        best = tuple(replace(g, pixel=((g.pixel[0] + 0.5) / f - 0.5, (g.pixel[1] + 0.5) / f - 0.5)) for g in best)
        u, v = round((u + 0.5) / f - 0.5), round((v + 0.5) / f - 0.5)
        outline = None if outline is None else (outline + 0.5) / f - 0.5
        mask, rejections = None, []
    plane = view.plane
    height = float(plane.height(seed_point)) if plane is not None else float("nan")
    target = Target(pixel=(u, v), point=seed_point, surface_pixels=found.surface_pixels, height=height)
    view.timing["total"] = (time.perf_counter() - view.t0) * 1e3
    normal = None if plane is None else plane.normal
    return Detection(
        camera.width, camera.height, target, best, realignment, tuple(rejections), outline, mask, normal, view.timing
    )


def realign_detection(
    depth: np.ndarray | DepthImage,
    camera: Camera | None = None,
    roi: Box | None = None,
    mask: np.ndarray | None = None,
    config: DetectConfig | None = None,
) -> Detection:
    """The end tool realignment (paper 3.2) as a :class:`Detection` without grasps: target + realignment.

    Selects the target exactly like :func:`detect`, then fits planes around its z_min point whether or
    not a grasp would exist; ``realignment`` is ``None`` only when no valid plane exists.
    """
    depth, camera = depth_and_camera(depth, camera, "realign_detection")  # as in detect
    return _realign_detection(depth, camera, roi, mask, config, with_surface=True)


def realign(
    depth: np.ndarray | DepthImage,
    camera: Camera | None = None,
    gripper: Gripper | None = None,
    roi: Box | None = None,
    mask: np.ndarray | None = None,
    config: DetectConfig | None = None,
) -> Realignment | None:
    """The end tool realignment of paper 3.2 for the nearest object of a depth image, or ``None``.

    ``gripper`` is accepted for symmetry with :func:`detect` (planes do not depend on it). The top surface
    is segmented only when the planes around the seed find no neighbouring face (same result as
    :func:`realign_detection`, which always reports the surface).
    """
    depth, camera = depth_and_camera(depth, camera, "realign")  # as in detect
    return _realign_detection(depth, camera, roi, mask, config, with_surface=False).realignment


def _realign_detection(
    depth: np.ndarray,
    camera: Camera,
    roi: Box | None,
    mask: np.ndarray | None,
    config: DetectConfig | None,
    with_surface: bool,
) -> Detection:
    """:func:`realign_detection`; without ``with_surface`` the top surface is segmented only when the
    realignment needs it (no plane at the seed), and the result then reports no surface."""
    cfg = config or _DEFAULT_CONFIG
    view = target_view(depth, camera, roi, mask, cfg, 1.0, None, surface=with_surface)  # full resolution
    z, plane, selection, surf, timing = view.z, view.plane, view.target, view.surf, view.timing
    if selection is None:
        return view.no_target(camera)
    u, v = selection.seed_px
    point = camera.backproject_pixel(u, v, z[v, u])
    height = float(plane.height(point)) if plane is not None else float("nan")
    target = Target((u, v), point, 0 if surf is None else surf.pixels, height)
    t_r = time.perf_counter()

    def contour_of() -> Contour | None:
        s = (
            surf
            if with_surface
            else segment_surface(z, camera, selection.seed_px, selection.component, cfg.surface, bbox=selection.bbox)
        )
        return None if s is None else extract_contour(s.mask, bbox=selection.bbox)  # the mask is 0 outside the box

    realignment = realign_target(z, camera, (u, v), selection.component, contour_of, cfg.planes, selection.bbox)
    timing["realign"] = (time.perf_counter() - t_r) * 1e3
    timing["total"] = (time.perf_counter() - view.t0) * 1e3
    det = Detection(
        camera.width,
        camera.height,
        target,
        (),
        realignment,
        surface_mask=None if surf is None else surf.mask,
        support_normal=None if plane is None else plane.normal,
        timing_ms=timing,
    )
    return with_workspace(det, view)
