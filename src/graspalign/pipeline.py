"""The grasp pipeline of the paper's Fig. 1: view -> target -> surface -> contour -> T-beam -> collision ->
grasps, or, when there is none, -> planes -> realignment -> a new view.

``detect`` and ``realign`` are pure functions of one depth image; ``grasp_loop`` closes the loop over a
caller-supplied ``view(pose) -> depth`` that can move the camera.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from . import _native
from ._linalg import dot3
from .camera import Camera, cached_rays
from .collision import CollisionConfig, evaluate_candidates
from .contour import Contour, ContourConfig, extract_contour
from .errors import InputError
from .gripper import Gripper
from .heaps import HeapConfig, detect_heap, object_region
from .planes import PlaneConfig, PlaneSet, find_planes
from .realign import choose_plane
from .realign import realign as _realign_plane
from .results import Detection, Grasp, Realignment, Rejection, Target
from .surface import Surface, SurfaceConfig, segment_surface
from .target import SupportPlane, TargetConfig, TargetSelection, fit_support_plane, select_target, workspace_mask
from .tbeam import TBeamConfig, place_tbeams
from .workspace import Workspace, WorkspaceConfig, find_workspace

__all__ = [
    "DetectConfig",
    "LoopResult",
    "View",
    "centre_pose",
    "detect",
    "grasp_loop",
    "prepare_depth",
    "realign",
    "realign_detection",
]


@dataclass(frozen=True)
class DetectConfig:
    """All detection parameters; the defaults reproduce the paper where it gives numbers.

    Attributes:
        top_k: number of grasps returned, best first.
        candidate_batch: T-beam placements evaluated per batch; evaluation stops once top_k + 3 grasps are
            accepted (placements are ordered by antipodality and centrality first).
        fill_holes_px: invalid pixels with a valid neighbour within this radius are filled with the farthest
            neighbouring depth (Kinect shadows lie on the background side of an edge); 0 disables.
        downsample: image scale factor in (0, 1] applied before detection (the paper downsampled; 1 = off).
        realign_on_failure: compute a realignment when no grasp is found.
        silhouette_fallback: when the top surface offers no grasp, try the object's whole silhouette
            (beyond the paper; off = the paper's top-surface-only detection, for ablations).
        unknown_inside_top: the collision check takes invalid pixels inside the convex hull of the top
            surface as that surface (beyond the paper). Invalid depth is otherwise free space, as it must be
            for the projector shadows that border every object; but a patch of lost depth that bites into
            an object (specular, dark or IR-absorbing material) would then look like room for a finger
            beside a narrower object. Off = every invalid pixel is free space, for ablations.
        auto_workspace: with no ROI and no mask, find the workspace in the image (:mod:`workspace`: the
            support, container walls, robot parts and other regions entering from the image border excluded);
            off = the whole image, as before.
        workspace: the automatic workspace's parameters.
        heap: how many objects of a heap are tried (:mod:`heaps`): grasps from the next-highest objects
            when the z_min object offers none, before a realignment, and alternatives on other objects.
    """

    top_k: int = 5
    candidate_batch: int = 12
    fill_holes_px: int = 2
    downsample: float = 1.0
    realign_on_failure: bool = True
    silhouette_fallback: bool = True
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


_DEFAULT_CONFIG = DetectConfig()  # frozen all the way down: one instance serves every call without a config

MAX_DEPTH = 100.0  # m: larger values are invalid pixels (e.g. a wrong depth scale turning mm into m x 1000)
# The largest float32 below MAX_DEPTH: OpenCV's THRESH_TOZERO_INV zeroes values above its threshold, and
# ``z > _BELOW_MAX_DEPTH`` is ``z >= MAX_DEPTH`` for float32 z.
_BELOW_MAX_DEPTH = float(np.nextafter(np.float32(MAX_DEPTH), np.float32(0.0)))


def prepare_depth(depth: np.ndarray, camera: Camera | None = None) -> np.ndarray:
    """Validate a depth image and return it as float32 ``(H, W)`` metres with 0 for every invalid pixel.

    Accepts ``(H, W)`` or ``(H, W, 1)`` of any real dtype; NaN, inf, negative values and values beyond
    ``MAX_DEPTH`` (100 m) become 0.
    Raises:
        InputError: wrong shape, non-numeric dtype, size mismatch with ``camera``, no valid pixel.
    """
    return _prepare(_check_depth(depth, camera))[0]


def _check_depth(depth: np.ndarray, camera: Camera | None) -> np.ndarray:
    """The 2-D real array of a depth input, or :class:`InputError` (see :func:`prepare_depth`)."""
    try:
        d = np.asarray(depth)
    except (ValueError, TypeError) as exc:
        raise InputError(f"depth is not an array: {exc}") from None
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise InputError(f"depth must be an HxW (or HxWx1) array, got shape {d.shape}")
    if d.shape[0] < 2 or d.shape[1] < 2:
        raise InputError(f"depth image {d.shape[1]}x{d.shape[0]} is too small")
    if d.dtype.kind not in "fiu" or d.dtype.kind == "b":
        raise InputError(f"depth must be a real numeric array, got dtype {d.dtype}")
    if camera is not None and d.shape != (camera.height, camera.width):
        raise InputError(f"depth image is {d.shape[1]}x{d.shape[0]} but the camera is {camera.width}x{camera.height}")
    return d


def _prepare(d: np.ndarray, fill_radius: int = 0) -> tuple[np.ndarray, bool]:
    """:func:`prepare_depth` of a checked 2-D real array, with its holes already filled by the C kernel as
    :func:`_fill_holes` would when the flag is true (else unfilled, and ``fill_radius`` not applied)."""
    with np.errstate(invalid="ignore", over="ignore"):
        # Validity is judged on the float32 value (a float64 just below MAX_DEPTH may round up to it).
        z = d if d.dtype == np.float32 and d.flags.c_contiguous else np.ascontiguousarray(d, dtype=np.float32)
    c_mod = _native.cfront
    if c_mod is not None:
        # One pass instead of three: keep 0 < z < MAX_DEPTH (float32 comparisons, false for NaN), else +0.0;
        # then fill the holes in the same call while they are few (see _C_FILL_MAX_VISITS).
        out = np.empty(z.shape, np.float32) if z is d else z
        h, w = z.shape
        r = max(0, fill_radius)
        max_holes = int(_C_FILL_MAX_VISITS * z.size) // (2 * r + 1) ** 2 if r else 0
        valid, holes, filled = c_mod.clean(z, out, h, w, r, max_holes)
        if not valid:
            raise InputError("depth image has no valid pixel (all zero, NaN, inf or negative)")
        return out, bool(filled or not holes)
    # Zero every pixel that is not in (0, MAX_DEPTH) with three in-place OpenCV passes instead of numpy's
    # masks and boolean assignment. The first pass also makes the copy when the input is already float32.
    z = cv2.threshold(z, _BELOW_MAX_DEPTH, 0.0, cv2.THRESH_TOZERO_INV, dst=None if z is d else z)[1]  # >= MAX, +inf
    cv2.patchNaNs(z, 0.0)  # before the next pass: OpenCV's comparisons do not treat NaN consistently
    cv2.threshold(z, 0.0, 0.0, cv2.THRESH_TOZERO, dst=z)  # negative, -inf, -0.0 -> +0.0
    if not z.max() > 0:  # z >= 0 and NaN-free here, so the max is the cheapest test
        raise InputError("depth image has no valid pixel (all zero, NaN, inf or negative)")
    return z, False


# The C hole filler visits (2 r + 1)^2 pixels per hole; OpenCV's dilation is cheaper beyond this many
# window visits per image pixel (it is separable and vectorised).
_C_FILL_MAX_VISITS = 2.0


def _fill_holes(z: np.ndarray, radius: int) -> np.ndarray:
    """Fill each invalid (0) pixel of a :func:`prepare_depth` image (>= 0, no NaN) with the largest depth
    within ``radius`` pixels (m); returns ``z`` itself when nothing is to be filled, else a new array."""
    if radius <= 0 or z.min() > 0:  # z >= 0, so a positive minimum means no hole
        return z
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    out = cv2.dilate(z, k)  # max over the window: invalid (0) never wins against a valid depth
    # Put the valid pixels back into the (fresh) dilation: OpenCV's masked copy (a uint8 view of the bool
    # mask) is several times faster than numpy's boolean assignment or copyto(where=).
    cv2.copyTo(z, (z != 0).view(np.uint8), out)
    return out


def _component_at(mask: np.ndarray, px: tuple[int, int]) -> np.ndarray:
    """The 8-connected part of ``mask`` that contains pixel ``px`` (or the largest part)."""
    _, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    k = lab[px[1], px[0]]
    if k == 0:
        k = int(np.bincount(lab[lab > 0]).argmax()) if (lab > 0).any() else 0
    return lab == k


def _unknown_as_top(z: np.ndarray, cam: Camera, surf: Surface, box: tuple[int, int, int, int]) -> np.ndarray:
    """``z`` with every invalid (0) pixel inside the convex hull of the top surface set to the depth of
    the surface's plane along that pixel's ray (m): the depth image the collision check reads. ``box`` =
    ``(x0, y0, x1, y1)`` holds the surface (its mask is 0 elsewhere). Returns ``z`` itself when there is
    no such pixel (the usual case: the hole filling closes small gaps)."""
    x0, y0, x1, y1 = box
    if np.count_nonzero(z[y0:y1, x0:x1]) == (y1 - y0) * (x1 - x0):  # no invalid pixel in the box
        return z
    cnts, _ = cv2.findContours(surf.mask[y0:y1, x0:x1].view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not cnts:
        return z
    hull = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(np.concatenate(cnts)), 1)
    vv, uu = np.nonzero(hull.view(bool) & (z[y0:y1, x0:x1] <= 0))
    if vv.size == 0:
        return z
    uu, vv = uu + x0, vv + y0
    rx, ry = cached_rays(cam)
    n, c = surf.normal, surf.point
    with np.errstate(divide="ignore", invalid="ignore"):
        t = float(n @ c) / (n[0] * rx[uu] + n[1] * ry[vv] + n[2])  # the ray p = t (x, y, 1) meets the plane
    out = z.copy()
    out[vv, uu] = np.where((t > 0) & (t < MAX_DEPTH), t, 0.0)
    return out


def _scale_grasp_pixels(grasps: tuple[Grasp, ...], f: float) -> tuple[Grasp, ...]:
    return tuple(replace(g, pixel=((g.pixel[0] + 0.5) / f - 0.5, (g.pixel[1] + 0.5) / f - 0.5)) for g in grasps)


@dataclass(frozen=True)
class _Front:
    """The stages every entry point shares: validated depth, support plane, target, top surface."""

    z: np.ndarray
    cam: Camera
    scale: float
    plane: SupportPlane | None
    sel: TargetSelection | None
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


def _with_workspace(det: Detection, fr: _Front) -> Detection:
    """``det`` saying what its workspace was (the overlay draws a found one's outline at full resolution)."""
    ws = fr.workspace
    if ws is None:
        return det
    mask = ws.mask if ws.source == "auto" and fr.scale == 1.0 else None
    return replace(det, workspace=ws.to_json(), workspace_mask=mask)


def _front(depth: np.ndarray, camera: Camera, roi: tuple[int, int, int, int] | None, mask: np.ndarray | None,
           cfg: DetectConfig, downsample: float, seed_px: tuple[int, int] | None, surface: bool = True) -> _Front:
    """prepare -> workspace -> support plane -> target (z_min) -> top surface (unless ``surface`` is off),
    timed per stage."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    r = cfg.fill_holes_px
    # At full resolution the C kernel fills the holes while it validates (else _fill_holes after resizing).
    full = type(downsample) in (int, float) and downsample == 1.0 and type(r) is int
    z, filled = _prepare(_check_depth(depth, camera), r if full else 0)
    # No ROI and no mask: None, which the kernels read as "every pixel" (no all-true image to write and read),
    # or the workspace found in the image (below, after the resizing and hole filling).
    allowed = None if roi is None and mask is None else workspace_mask(z.shape, roi, mask)
    source = "mask" if mask is not None else "roi" if roi is not None else "auto" if cfg.auto_workspace else None
    f = float(downsample)
    if not (0.0 < f <= 1.0):
        raise InputError(f"downsample must be in (0, 1], got {f}")
    cam = camera
    if f < 1.0:
        cam = camera.scaled(f)
        z = cv2.resize(z, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
        if allowed is not None:
            allowed = cv2.resize(allowed.astype(np.uint8), (cam.width, cam.height),
                                 interpolation=cv2.INTER_NEAREST).astype(bool)
        if seed_px is not None:
            seed_px = (round((seed_px[0] + 0.5) * f - 0.5), round((seed_px[1] + 0.5) * f - 0.5))
    if not filled:
        z = _fill_holes(z, r)
    t1 = time.perf_counter()
    timing["prepare"] = (t1 - t0) * 1e3
    ws = None
    if source == "auto":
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
    return _Front(z, cam, f, plane, sel, surf, timing, t0, ws, allowed)


def _front_on(fr: _Front, mask: np.ndarray, cfg: DetectConfig) -> _Front:
    """The front end of another target of the same view: the highest object inside ``mask`` (bool ``(H, W)``),
    with the same depth and support plane (a heap's next object, :mod:`heaps`)."""
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    sel = select_target(fr.z, fr.cam, fr.plane, mask, cfg.target)
    t1 = time.perf_counter()
    timing["target"] = (t1 - t0) * 1e3
    surf = None
    if sel is not None:
        surf = segment_surface(fr.z, fr.cam, sel.seed_px, sel.component, cfg.surface, bbox=sel.bbox)
        timing["surface"] = (time.perf_counter() - t1) * 1e3
    return _Front(fr.z, fr.cam, fr.scale, fr.plane, sel, surf, timing, t0, fr.workspace, mask)


def detect(depth: np.ndarray, camera: Camera, gripper: Gripper | None = None,
           roi: tuple[int, int, int, int] | None = None, mask: np.ndarray | None = None,
           config: DetectConfig | None = None, seed_px: tuple[int, int] | None = None, *,
           realign_if: Callable[[Grasp | None], bool] | None = None) -> Detection:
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
    fr = _front(depth, camera, roi, mask, cfg, float(cfg.downsample), seed_px)
    if fr.sel is None:
        return fr.no_target(camera)
    heap = cfg.heap.objects > 1 and fr.scale == 1.0
    want = realign_if or (lambda g: g is None and cfg.realign_on_failure)
    # In a heap the realignment waits until no object offers a grasp.
    det = _detect_on(fr, camera, grip, cfg, (lambda g: g is not None and want(g)) if heap else realign_if)
    if heap:
        def region_of(f: _Front, grasps: tuple[Grasp, ...] = ()) -> np.ndarray:
            assert f.sel is not None
            pts = [f.sel.seed_px] + [(round(g.pixel[0]), round(g.pixel[1])) for g in grasps]
            return object_region(f.z, f.cam, f.sel.component, f.sel.bbox, None if f.surf is None else f.surf.mask,
                                 pts, cfg.heap)

        def detect_one(mask: np.ndarray, top_k: int, realign: bool) -> tuple[Detection, np.ndarray | None]:
            c = cfg if top_k == cfg.top_k else replace(cfg, top_k=top_k)
            fo = _front_on(fr, mask, cfg)
            if fo.sel is None:
                return fo.no_target(camera), None
            # The silhouette fallback on this object's segments, not on the whole pile it touches.
            obj = region_of(fo)
            d = _detect_on(fo, camera, grip, c, None if realign else _never, silhouette=obj & fo.sel.component)
            return d, (region_of(fo, d.grasps) if d.grasps else obj)

        def realign_first() -> Realignment | None:
            if not want(None):
                return None
            t = time.perf_counter()
            sel = fr.sel
            assert sel is not None
            got = _realign_target(fr.z, fr.cam, sel.seed_px, sel.component,
                                  lambda: None if fr.surf is None else extract_contour(fr.surf.mask),
                                  cfg.planes, sel.bbox)
            fr.timing["realign"] = (time.perf_counter() - t) * 1e3
            return got

        det = detect_heap(detect_one, fr.allowed, cfg.heap, cfg.top_k, det, region_of(fr, det.grasps), realign_first)
    return _with_workspace(det, fr)


def _never(_: Grasp | None) -> bool:
    return False


def _detect_on(fr: _Front, camera: Camera, grip: Gripper, cfg: DetectConfig,
               realign_if: Callable[[Grasp | None], bool] | None, silhouette: np.ndarray | None = None) -> Detection:
    """:func:`detect` on the target of a front end (``fr.sel`` not ``None``); ``silhouette`` (bool ``(H, W)``
    inside the target's box) replaces the target's component in the silhouette fallback (a heap's object)."""
    z, cam, f, plane, sel, surf, timing = fr.z, fr.cam, fr.scale, fr.plane, fr.sel, fr.surf, fr.timing
    t0 = fr.t0
    support_n = None if plane is None else plane.normal
    assert sel is not None
    u, v = sel.seed_px
    seed_point = cam.backproject_pixel(u, v, z[v, u])
    grasps: list[Grasp] = []
    rejections: list[Rejection] = []
    contour_px = None
    surface_mask = None
    n_surface = 0
    support_fn = plane.height if plane is not None else None
    top_contour: list[Contour | None] = []  # the top surface's contour, reused by the realignment
    x0, y0, x1, y1 = sel.bbox if sel.bbox is not None else (0, 0, cam.width, cam.height)
    # The depth the collision check reads (the image itself unless lost depth lies inside the top's outline).
    z_free = _unknown_as_top(z, cam, surf, (x0, y0, x1, y1)) if surf is not None and cfg.unknown_inside_top else z

    def search(region: np.ndarray, normal: np.ndarray, point: np.ndarray, top: bool = False
               ) -> tuple[list[Grasp], np.ndarray | None]:
        t_a = time.perf_counter()
        contour = extract_contour(region, cfg.contour)
        if top:
            top_contour.append(contour)
        t_b = time.perf_counter()
        timing["contour"] = timing.get("contour", 0.0) + (t_b - t_a) * 1e3
        if contour is None:
            return [], None
        cands, missed = place_tbeams(contour, cfg.tbeam)
        t_c = time.perf_counter()
        timing["tbeam"] = timing.get("tbeam", 0.0) + (t_c - t_b) * 1e3
        rejections.extend(Rejection(p, a, "no_antipodal") for p, a in missed)
        # Moments of the target's box only (the region is empty outside it); binary moments are integer
        # sums, so shifting them back to image coordinates is exact.
        m = cv2.moments(region[y0:y1, x0:x1].view(np.uint8), binaryImage=True)
        if m["m00"] <= 0:
            return [], None
        centroid = ((m["m10"] + x0 * m["m00"]) / m["m00"], (m["m01"] + y0 * m["m00"]) / m["m00"])
        area = m["m00"]
        # Evaluate the most promising placements first (antipodal, central) in batches and stop once
        # enough grasps are found: the metric evaluation is the expensive stage.
        if cands:
            cen = np.array([c.center for c in cands])
            off = np.linalg.norm(cen - np.array(centroid), axis=1) / max(1.0, float(np.sqrt(area)))
            order = np.argsort(-(np.array([c.antipodality for c in cands]) - 0.5 * off), kind="stable")
            cands = [cands[i] for i in order]
        # The paper's T-beam test: antipodal edges farther apart than the opened gripper do not fit.
        px_m = float(point[2]) / np.sqrt(cam.fx * cam.fy)
        wide = [c for c in cands if c.width_px * px_m > grip.max_opening + 0.005]
        rejections.extend(Rejection(c.center, float(np.arctan2(c.direction[1], c.direction[0])), "too_wide")
                          for c in wide)
        cands = [c for c in cands if c.width_px * px_m <= grip.max_opening + 0.005]
        found: list[Grasp] = []
        batch = max(8, cfg.candidate_batch)
        for b0 in range(0, len(cands), batch):
            got, rej = evaluate_candidates(z_free, cam, cands[b0:b0 + batch], normal, point, centroid, grip, support_fn,
                                           cfg.collision)
            found += got
            rejections.extend(rej)
            if len(found) >= cfg.top_k + 3:
                break
        timing["collision"] = timing.get("collision", 0.0) + (time.perf_counter() - t_c) * 1e3
        return found, contour.vertices

    if surf is not None:
        surface_mask = surf.mask
        n_surface = surf.pixels
        grasps, contour_px = search(surf.mask, surf.normal, surf.point, top=True)
    if not grasps and plane is not None and cfg.silhouette_fallback:
        # Beyond the paper: when the top surface offers no grasp (a small knob, a curved or uneven top),
        # grasp the object's whole silhouette, measured from a support-parallel plane at its top.
        comp = np.zeros_like(sel.component)  # labelled inside the target's box: same part, less image
        part = sel.component if silhouette is None else silhouette
        comp[y0:y1, x0:x1] = _component_at(part[y0:y1, x0:x1], (u - x0, v - y0))
        found, cpx = search(comp, plane.normal, seed_point)
        if found:
            grasps, contour_px, surface_mask, n_surface = found, cpx, comp, int(np.count_nonzero(comp))
    grasps.sort(key=lambda g: -g.score)
    top = tuple(grasps[: cfg.top_k])
    h_seed = float(plane.height(seed_point)) if plane is not None else float("nan")
    target = Target(pixel=(u, v), point=seed_point, surface_pixels=n_surface, height=h_seed)
    realignment = None
    want = realign_if(top[0] if top else None) if realign_if is not None else not top and cfg.realign_on_failure
    if want:
        t7 = time.perf_counter()
        def contour_of() -> Contour | None:
            if top_contour and cfg.contour == ContourConfig():
                return top_contour[0]
            return None if surf is None else extract_contour(surf.mask)

        realignment = _realign_target(z, cam, (u, v), sel.component, contour_of, cfg.planes, sel.bbox)
        timing["realign"] = (time.perf_counter() - t7) * 1e3
    if f < 1.0:
        top = _scale_grasp_pixels(top, f)
        target = Target(pixel=(round((u + 0.5) / f - 0.5), round((v + 0.5) / f - 0.5)), point=seed_point,
                        surface_pixels=n_surface, height=h_seed)
        if contour_px is not None:
            contour_px = (contour_px + 0.5) / f - 0.5
        surface_mask = None
        rejections = []
    timing["total"] = (time.perf_counter() - t0) * 1e3
    return Detection(camera.width, camera.height, target, top, realignment, tuple(rejections), contour_px,
                     surface_mask, support_n, timing)


def realign_detection(depth: np.ndarray, camera: Camera, roi: tuple[int, int, int, int] | None = None,
                      mask: np.ndarray | None = None, config: DetectConfig | None = None) -> Detection:
    """The end tool realignment (paper 3.2) as a :class:`Detection` without grasps: target + realignment.

    Selects the target exactly like :func:`detect`, then fits planes around its z_min point whether or
    not a grasp would exist; ``realignment`` is ``None`` only when no valid plane exists.
    """
    return _realign_detection(depth, camera, roi, mask, config, with_surface=True)


def _realign_detection(depth: np.ndarray, camera: Camera, roi: tuple[int, int, int, int] | None,
                       mask: np.ndarray | None, config: DetectConfig | None, with_surface: bool) -> Detection:
    """:func:`realign_detection`; without ``with_surface`` the top surface is segmented only when the
    realignment needs it (no plane at the seed), and the result then reports no surface."""
    cfg = config or _DEFAULT_CONFIG
    fr = _front(depth, camera, roi, mask, cfg, 1.0, None, surface=with_surface)  # full resolution for the planes
    z, plane, sel, surf, timing, t0 = fr.z, fr.plane, fr.sel, fr.surf, fr.timing, fr.t0
    support_n = None if plane is None else plane.normal
    if sel is None:
        return fr.no_target(camera)
    u, v = sel.seed_px
    point = camera.backproject_pixel(u, v, z[v, u])
    height = float(plane.height(point)) if plane is not None else float("nan")
    target = Target((u, v), point, 0 if surf is None else surf.pixels, height)
    t3 = time.perf_counter()

    def contour_of() -> Contour | None:
        s = surf if with_surface else segment_surface(z, camera, sel.seed_px, sel.component, cfg.surface,
                                                        bbox=sel.bbox)
        return None if s is None else extract_contour(s.mask, bbox=sel.bbox)  # the mask is 0 outside the box

    realignment = _realign_target(z, camera, (u, v), sel.component, contour_of, cfg.planes, sel.bbox)
    timing["realign"] = (time.perf_counter() - t3) * 1e3
    timing["total"] = (time.perf_counter() - t0) * 1e3
    return _with_workspace(Detection(camera.width, camera.height, target, (), realignment,
                                     surface_mask=None if surf is None else surf.mask, support_normal=support_n,
                                     timing_ms=timing), fr)


def realign(depth: np.ndarray, camera: Camera, gripper: Gripper | None = None,
            roi: tuple[int, int, int, int] | None = None, mask: np.ndarray | None = None,
            config: DetectConfig | None = None) -> Realignment | None:
    """The end tool realignment of paper 3.2 for the nearest object of a depth image, or ``None``.

    ``gripper`` is accepted for symmetry with :func:`detect` (planes do not depend on it). The top surface
    is segmented only when the planes around the seed find no neighbouring face (same result as
    :func:`realign_detection`, which always reports the surface).
    """
    return _realign_detection(depth, camera, roi, mask, config, with_surface=False).realignment


def _new_side_counts(z: np.ndarray, cam: Camera, component: np.ndarray, found: PlaneSet,
                     box: tuple[int, int, int, int], seen: tuple[int, int, int, int], r: int) -> np.ndarray:
    """Per pixel of ``box = (x0, y0, x1, y1)``, the number of the target's new "side" pixels in the
    ``(2 r + 1)^2`` window around it: valid ``component`` pixels farther than ``found.threshold`` from every
    plane found, outside the already searched window ``seen = (u0, v0, u1, v1)`` (inclusive-exclusive).
    Float32 ``(y1 - y0, x1 - x0)`` of exact integers (the component lies inside ``box``)."""
    x0, y0, x1, y1 = box
    xs, ys = cached_rays(cam)
    u0, v0, u1, v1 = seen
    zb = z[y0:y1, x0:x1]
    side = (zb > 0) & component[y0:y1, x0:x1]
    # Per plane n . p - n . c with p = z (x, y, 1): one multiply-add per pixel from row/column tables.
    for n0, n1, n2, nc in _plane_rows(found).tolist():
        ray = (n0 * xs[x0:x1])[None, :] + (n1 * ys[y0:y1] + n2)[:, None]
        side &= np.abs(zb * ray - nc) >= found.threshold
    side[max(0, v0 - y0):max(0, v1 - y0), max(0, u0 - x0):max(0, u1 - x0)] = False
    k = 2 * r + 1  # window sums by an unnormalised box filter; outside the box there is no side pixel
    return cv2.boxFilter(side.view(np.uint8), cv2.CV_32F, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)


def _plane_rows(found: PlaneSet) -> np.ndarray:
    """``(k, 4)`` float64 rows ``(n0, n1, n2, n . c)`` of the planes found."""
    return np.array([[*p.normal.tolist(), dot3(p.normal, p.point)] for p in found.planes]).reshape(-1, 4)


def _edge_window_counts(z: np.ndarray, cam: Camera, component: np.ndarray, found: PlaneSet,
                        box: tuple[int, int, int, int], anchor: tuple[int, int], r: int, near: float, need: int
                        ) -> Callable[[int, int], float] | None:
    """The new side pixels (:func:`_new_side_counts`, the seed window around ``anchor`` seen) in the window of
    a pixel ``(u, v)`` of ``box``, as a function; ``None`` when no ``component`` pixel at least ``near`` from
    ``anchor`` along a row or a column has ``need`` of them, so that no edge window can qualify. The C kernel
    decides from a summed-area table of the side pixels without forming the count image."""
    x0, y0, x1, y1 = box
    au, av = anchor
    c_mod = _native.cfront
    if (c_mod is not None and z.dtype == np.float32 and z.flags.c_contiguous and component.dtype == bool
            and component.flags.c_contiguous and x1 > x0 and y1 > y0):
        xs, ys = cached_rays(cam)
        pl = _plane_rows(found)
        bw, bh = x1 - x0, y1 - y0
        sat = np.empty((bh + 1, bw + 1), np.int32)
        if not c_mod.side_windows(z, component.view(np.uint8), z.shape[1], x0, y0, bw, bh,
                                  np.ascontiguousarray(xs[x0:x1]), np.ascontiguousarray(ys[y0:y1]), pl, len(pl),
                                  float(found.threshold), au - r, av - r, au + r + 1, av + r + 1, r, au, av,
                                  float(near), int(need), sat):
            return None

        def window_sum(u: int, v: int) -> float:
            i, j = v - y0, u - x0
            ia, ib, ja, jb = max(0, i - r), min(bh, i + r + 1), max(0, j - r), min(bw, j + r + 1)
            return float(sat[ib, jb] - sat[ia, jb] - sat[ib, ja] + sat[ia, ja])
        return window_sum
    counts = _new_side_counts(z, cam, component, found, box, (au - r, av - r, au + r + 1, av + r + 1), r)
    # The most any edge window could see: around a target pixel not too close to the seed.
    far = (np.abs(np.arange(x0, x1) - au) >= near)[None, :] | (np.abs(np.arange(y0, y1) - av) >= near)[:, None]
    far &= component[y0:y1, x0:x1]
    if not far.any() or float(counts[far].max()) < need:
        return None
    return lambda u, v: float(counts[v - y0, u - x0])


def _realign_target(z: np.ndarray, cam: Camera, seed: tuple[int, int], component: np.ndarray,
                    contour_of: Callable[[], Contour | None], planes: PlaneConfig,
                    bbox: tuple[int, int, int, int] | None = None) -> Realignment | None:
    """Realignment around the z_min seed, restricted to the target's pixels (paper Fig. 5: no floor points).

    Beyond the paper: when the seed lies inside a flat top whose window sees no neighbouring face, the planes
    are searched again around points just inside the top's boundary (the middles of its longest edges, moved
    inwards by half the window's half-width), where the neighbouring faces meet it; the realignment with most
    inliers wins. An edge window is searched only where it can see something the seed window did not: its centre
    at least a quarter of the window's half-width from the seed's (7.5 px at 640x480; a smaller shift re-draws
    the seed window's RANSAC on nearly the same pixels, which in the evaluation only found planes bridging a
    gear's hub and body), and a plane's minimum support of new "side" pixels in it: target pixels off every
    plane the seed window found, outside the seed window. When no target pixel meets both, the top's contour is
    not traced at all. (A seed window without any plane leaves every edge window to be searched.)
    ``contour_of()`` gives the top surface's contour (default :class:`ContourConfig`) or ``None``; ``bbox`` (x0,
    y0, x1, y1) contains ``component`` (default: the image).
    """
    found = find_planes(z, cam, seed, planes, mask=component, pixels=False)
    best = choose_plane(found)
    if best is not None:
        return best
    h, w = z.shape
    box = bbox if bbox is not None else (0, 0, w, h)
    r = max(1, math.ceil(planes.window_px * cam.width / planes.reference_width) - 1)  # planes' window
    need = max(3, math.ceil(planes.min_support * (2 * r + 1) ** 2))  # a plane's minimum support
    inset = 0.5 * planes.window_px * cam.width / planes.reference_width
    near = 0.5 * inset  # an edge window this close to the seed's shares >= 87 % of its rows and columns
    au, av = found.anchor_px if found.anchor_px is not None else seed
    counts = None
    if found.planes:
        counts = _edge_window_counts(z, cam, component, found, box, (au, av), r, near, need)
        if counts is None:
            return None
    contour = contour_of()
    if contour is None:
        return None
    found_r = []
    mids = contour.midpoints
    for i in np.argsort(-contour.lengths)[:4]:
        p = mids[i] - inset * contour.normals[i]
        pu, pv = round(float(p[0])), round(float(p[1]))
        if not (0 <= pu < cam.width and 0 <= pv < cam.height and component[pv, pu]):
            continue
        if counts is not None and (max(abs(pu - au), abs(pv - av)) < near or counts(pu, pv) < need):
            continue
        got = _realign_plane(z, cam, (pu, pv), planes, surface_mask=component)
        if got is not None:
            found_r.append(got)
    return max(found_r, key=lambda q: q.plane.inliers) if found_r else None


View = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class LoopResult:
    """Outcome of :func:`grasp_loop`.

    Attributes:
        grasp: the chosen grasp, expressed in the INITIAL camera frame, or ``None``.
        grasp_pose: 4x4 pose of that grasp in the initial camera frame, or ``None``.
        views: ``(camera pose in the initial camera frame, Detection)`` for every view taken.
        reorientations: number of realignments performed.
        grasp_view: index into ``views`` of the view whose detection gave ``grasp``, or ``None``.
    """

    grasp: Grasp | None
    grasp_pose: np.ndarray | None
    views: tuple[tuple[np.ndarray, Detection], ...]
    reorientations: int
    grasp_view: int | None = None


def centre_pose(point: np.ndarray, standoff: float | None = None) -> np.ndarray:
    """Pose (in the current camera frame) of a camera with the same orientation whose optical axis passes
    through ``point`` at distance ``standoff`` (default: the point's current depth): paper Fig. 1b."""
    p = np.asarray(point, dtype=np.float64)
    d = float(p[2]) if standoff is None else float(standoff)
    t = np.eye(4)
    t[:3, 3] = p - np.array([0.0, 0.0, d])
    return t


def _grasp_in(grasp: Grasp, pose: np.ndarray) -> Grasp:
    r = pose[:3, :3]
    return replace(grasp, position=r @ grasp.position + pose[:3, 3], rotation=r @ grasp.rotation,
                   contacts=grasp.contacts @ r.T + pose[:3, 3])


def _risky(g: Grasp, min_depth: float, max_tilt_deg: float) -> bool:
    """A grasp worth improving on: a shallow pinch, or an approach far off the camera's axis (the camera
    then did not see the approach corridor)."""
    return g.depth < min_depth or float(np.degrees(np.arccos(np.clip(g.approach[2], -1.0, 1.0)))) > max_tilt_deg


def grasp_loop(view: View, camera: Camera, gripper: Gripper | None = None, *, max_reorientations: int = 3,
               centre: bool = True, standoff: float | None = None, config: DetectConfig | None = None,
               roi: tuple[int, int, int, int] | None = None,
               workspace: Callable[[np.ndarray], np.ndarray | None] | None = None,
               risky_depth: float = 0.010, risky_tilt_deg: float = 15.0) -> LoopResult:
    """detect -> (realign -> detect)* for a caller that can move the camera.

    ``view(pose)`` must return a depth image taken from ``pose``, a 4x4 camera pose in the initial camera
    frame. With ``centre`` the camera first moves to put the nearest object on its optical axis at
    ``standoff`` metres (default: its current distance), as in the paper's Fig. 1b. ``roi`` applies to the
    first view only; ``workspace(pose)``, when given, returns the allowed-pixel mask of every view (e.g. the
    inside of a bin, whose walls must never be the target).

    Beyond the paper, the camera is also realigned when the best grasp is risky (shallower than
    ``risky_depth`` or approaching more than ``risky_tilt_deg`` off the optical axis); after a realignment
    the detection targets the plane the camera was aimed at (the image centre). The chosen grasp is the
    latest non-risky one of any view, else the latest one.
    """
    if max_reorientations < 0:
        raise InputError(f"max_reorientations must be >= 0, got {max_reorientations}")
    views: list[tuple[np.ndarray, Detection]] = []
    safe: tuple[Grasp, int] | None = None
    latest: tuple[Grasp, int] | None = None
    aim = (round(camera.cx), round(camera.cy))
    on_failure = (config or _DEFAULT_CONFIG).realign_on_failure

    def look(pose: np.ndarray, first: bool = False, seed: tuple[int, int] | None = None) -> tuple[Detection, bool]:
        nonlocal safe, latest
        mask = workspace(pose) if workspace is not None else None
        depth = view(pose)
        # A risky grasp also gets a realignment, on the same target (the aimed one after a realignment).
        d = detect(depth, camera, gripper, roi=roi if first else None, mask=mask, config=config, seed_px=seed,
                   realign_if=lambda g: on_failure if g is None else _risky(g, risky_depth, risky_tilt_deg))
        views.append((pose, d))
        risky = d.best is not None and _risky(d.best, risky_depth, risky_tilt_deg)
        if d.best is not None:
            latest = (_grasp_in(d.best, pose), len(views) - 1)
            if not risky:
                safe = latest
        return d, risky

    pose = np.eye(4)
    det, risky = look(pose, first=True)
    if det.target is not None and centre:
        pose = pose @ centre_pose(det.target.point, standoff)
        det, risky = look(pose)
    k = 0
    while (det.best is None or risky) and det.realignment is not None and k < max_reorientations:
        pose = pose @ det.realignment.camera_pose
        det, risky = look(pose, seed=aim)
        k += 1
    pick = safe or latest
    if pick is None:
        return LoopResult(None, None, tuple(views), k)
    return LoopResult(pick[0], pick[0].pose(), tuple(views), k, grasp_view=pick[1])
