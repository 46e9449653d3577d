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

import numpy as np

from .camera import Camera
from .config import DetectConfig
from .contour import Contour, ContourConfig, extract_contour
from .depthprep import MAX_DEPTH, prepare_depth, prepare_view
from .grasp_search import TargetGrasps, add_times, grasps_on_target
from .gripper import Gripper
from .realign import realign_target
from .results import Detection, Grasp, Realignment, Target
from .surface import Surface, segment_surface
from .target import SupportPlane, TargetSelection, fit_support_plane, select_target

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
        normal = None if self.plane is None else self.plane.normal
        return Detection(camera.width, camera.height, None, (), support_normal=normal, timing_ms=self.timing)


def _target_view(
    depth: np.ndarray,
    camera: Camera,
    roi: Box | None,
    mask: np.ndarray | None,
    cfg: DetectConfig,
    scale: float,
    seed_px: tuple[int, int] | None,
    surface: bool = True,
) -> _TargetView:
    """prepare -> workspace -> support plane -> target (z_min) -> top surface (unless ``surface`` is off),
    timed per stage."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    z, allowed, cam, seed_px = prepare_view(depth, camera, roi, mask, cfg.fill_holes_px, scale, seed_px)
    t1 = time.perf_counter()
    timing["prepare"] = (t1 - t0) * 1e3
    plane = fit_support_plane(z, cam, allowed, cfg.target)
    t2 = time.perf_counter()
    timing["support"] = (t2 - t1) * 1e3
    selection = select_target(z, cam, plane, allowed, cfg.target, prefer_px=seed_px)
    t3 = time.perf_counter()
    timing["target"] = (t3 - t2) * 1e3
    surf = None
    if selection is not None and surface:
        surf = segment_surface(z, cam, selection.seed_px, selection.component, cfg.surface, bbox=selection.bbox)
        timing["surface"] = (time.perf_counter() - t3) * 1e3
    return _TargetView(z, cam, float(scale), plane, selection, surf, timing, t0)


def detect(
    depth: np.ndarray,
    camera: Camera,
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
    cfg = config or _DEFAULT_CONFIG
    view = _target_view(depth, camera, roi, mask, cfg, float(cfg.downsample), seed_px)
    selection, surf = view.target, view.surf
    if selection is None:
        return view.no_target(camera)
    u, v = selection.seed_px
    seed_point = view.cam.backproject_pixel(u, v, view.z[v, u])
    found = grasps_on_target(view.z, view.cam, view.plane, selection, surf, seed_point, gripper or Gripper(), cfg)
    timing = view.timing
    add_times(timing, found.timing)
    best = tuple(sorted(found.grasps, key=lambda g: -g.score)[: cfg.top_k])
    realignment = None
    want = realign_if(best[0] if best else None) if realign_if is not None else not best and cfg.realign_on_failure
    if want:
        t_r = time.perf_counter()

        def contour_of() -> Contour | None:  # the top's contour as traced for the grasps, when configured alike
            if surf is None:
                return None
            return found.top_contour if cfg.contour == ContourConfig() else extract_contour(surf.mask)

        realignment = realign_target(
            view.z, view.cam, (u, v), selection.component, contour_of, cfg.planes, selection.bbox
        )
        timing["realign"] = (time.perf_counter() - t_r) * 1e3
    return _detection(camera, view, seed_point, best, realignment, found)


def _detection(
    camera: Camera,
    view: _TargetView,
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
    depth: np.ndarray,
    camera: Camera,
    roi: Box | None = None,
    mask: np.ndarray | None = None,
    config: DetectConfig | None = None,
) -> Detection:
    """The end tool realignment (paper 3.2) as a :class:`Detection` without grasps: target + realignment.

    Selects the target exactly like :func:`detect`, then fits planes around its z_min point whether or
    not a grasp would exist; ``realignment`` is ``None`` only when no valid plane exists.
    """
    return _realign_detection(depth, camera, roi, mask, config, with_surface=True)


def realign(
    depth: np.ndarray,
    camera: Camera,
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
    view = _target_view(depth, camera, roi, mask, cfg, 1.0, None, surface=with_surface)  # full resolution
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
    return Detection(
        camera.width,
        camera.height,
        target,
        (),
        realignment,
        surface_mask=None if surf is None else surf.mask,
        support_normal=None if plane is None else plane.normal,
        timing_ms=timing,
    )
