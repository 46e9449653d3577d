"""The grasp search of paper 3.1 on one target: contour -> double T-beams -> collision check, on the top
surface and, beyond the paper, on the object's whole silhouette when the top offers no grasp.

Everything in the camera optical frame (x right, y down, z forward), metres; regions are bool ``(H, W)``
masks, pixels ``(u, v)``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .camera import Camera, cached_rays
from .collision import evaluate_candidates, support_as_plane, unknown_as_top
from .config import DetectConfig
from .contour import Contour, extract_contour
from .gripper import Gripper
from .results import Grasp, Rejection
from .surface import Surface
from .target import SupportPlane, TargetSelection
from .tbeam import BeamCandidate, order_candidates, place_tbeams, split_too_wide

__all__ = ["SHALLOW_PINCH", "SupportFlattened", "TargetGrasps", "add_times", "grasps_on_target", "rank_grasps"]

# A top surface whose grasps all reach less than this beyond the gripper's minimum depth offers only pinches;
# the whole silhouette is searched too, and its grasps replace the top's when they reach this much deeper (m).
SHALLOW_PINCH = 0.004


@dataclass(frozen=True)
class _RegionGrasps:
    """What :func:`_grasps_in_region` found: accepted grasps (unsorted), the region's contour (``None``: none),
    its vertices when its placements were evaluated, the rejected placements, and stage times (ms)."""

    grasps: list[Grasp]
    contour: Contour | None
    outline: np.ndarray | None
    rejections: list[Rejection]
    timing: dict[str, float]


def _grasps_in_region(
    z_free: np.ndarray,
    cam: Camera,
    region: np.ndarray,
    normal: np.ndarray,
    point: np.ndarray,
    box: tuple[int, int, int, int],
    grip: Gripper,
    support_height: Callable[[np.ndarray], np.ndarray] | None,
    cfg: DetectConfig,
    local_top: bool = False,
) -> _RegionGrasps:
    """contour -> T-beams -> collision check on one region (a bool mask, empty outside ``box``) whose grasps
    approach along ``-normal`` from the plane through ``point``; ``z_free`` is the depth the collision check
    reads. With ``local_top``, a placement whose own top lies lower (:func:`_local_drops`) is measured from a
    parallel plane through that top instead."""
    timing: dict[str, float] = {}
    t_a = time.perf_counter()
    contour = extract_contour(region, cfg.contour, bbox=box)  # searched in the box only (same contour)
    t_b = time.perf_counter()
    timing["contour"] = (t_b - t_a) * 1e3
    if contour is None:
        return _RegionGrasps([], None, None, [], timing)
    beams = contour
    if cfg.ring_walls:
        # Holes a finger fits in (a disc of its thickness and the minimum gap on both sides): their walls
        # can be pinched. The polygon run around them places the T-beams only; the outline stays the outer one.
        px_per_m = np.sqrt(cam.fx * cam.fy) / max(float(point[2]), 1e-3)
        side = (grip.finger_thickness + 2 * cfg.collision.min_gap) * px_per_m
        ring = extract_contour(region, cfg.contour, bbox=box, hole_min_px=np.pi / 4 * side * side)
        if ring is not None and len(ring.boundary) > len(contour.boundary):
            beams = ring
    cands, missed = place_tbeams(beams, cfg.tbeam)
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
    rejections += [Rejection(c.centre, float(np.arctan2(c.direction[1], c.direction[0])), "too_wide") for c in wide]
    found: list[Grasp] = []
    enough = cfg.top_k + 3 if cfg.stop_after is None else max(1, cfg.stop_after)
    batch = max(8, cfg.candidate_batch)
    for b0 in range(0, len(cands), batch):
        part = cands[b0 : b0 + batch]
        drops = _local_drops(z_free, cam, part, normal, point, grip) if local_top else np.zeros(len(part))
        for drop in np.unique(drops)[::-1]:  # one evaluation per plane, the highest (drop 0) first
            group = [c for c, d in zip(part, drops, strict=True) if d == drop]
            got, rej = evaluate_candidates(
                z_free, cam, group, normal, point - drop * normal, centroid, grip, support_height, cfg.collision
            )
            found += got
            rejections += rej
        if len(found) >= enough:
            break
    timing["collision"] = (time.perf_counter() - t_c) * 1e3
    return _RegionGrasps(found, contour, contour.vertices, rejections, timing)


# The parallel planes a silhouette placement may be measured from lie this far apart below the plane through
# its highest point (m); a placement is measured from the lowest one above its own top. Placements on one
# plane share an evaluation, and each evaluation costs about 0.4 ms: finer steps would buy a few mm of
# grasp depth at the price of the 10 ms detection budget on a heap's merged silhouette.
LOCAL_TOP_STEP = 0.012


def _local_drops(
    z: np.ndarray, cam: Camera, cands: list[BeamCandidate], normal: np.ndarray, point: np.ndarray, grip: Gripper
) -> np.ndarray:
    """How far (m, along ``normal``, rounded down to a multiple of :data:`LOCAL_TOP_STEP`) each placement's
    own top lies below the plane through ``point``: the second-highest reading between its two edges, over
    the pad width across the closing line. A silhouette is measured from its highest point; on a tilted can,
    a low part far from that point, or a lower neighbour merged into the silhouette (a bottle under a
    leaning box), the fingers would otherwise stop at the part's crest (a pinch of a few millimetres) or
    above it, while the gripper could reach ``finger_depth`` below it."""
    if not cands:
        return np.zeros(0)
    cen = np.array([c.centre for c in cands], dtype=np.float64)  # (C, 2)
    dirs = np.array([c.direction for c in cands], dtype=np.float64)
    half = np.array([c.width_px for c in cands], dtype=np.float64) / 2.0
    perp = np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)
    pad_px = 0.5 * grip.finger_width * cam.fx / max(float(point[2]), 1e-3)
    t = np.linspace(-1.0, 1.0, 21)[None, :, None] * half[:, None, None]  # along the closing line, edge to edge
    o = np.linspace(-1.0, 1.0, 3)[None, None, :] * pad_px  # across it, the pad width
    u = cen[:, 0, None, None] + t * dirs[:, 0, None, None] + o * perp[:, 0, None, None]
    v = cen[:, 1, None, None] + t * dirs[:, 1, None, None] + o * perp[:, 1, None, None]
    ui = np.clip(np.rint(u).astype(np.intp), 0, cam.width - 1).reshape(len(cands), -1)
    vi = np.clip(np.rint(v).astype(np.intp), 0, cam.height - 1).reshape(len(cands), -1)
    zz = z[vi, ui].astype(np.float64)
    xs, ys = cached_rays(cam)
    h = zz * (normal[0] * xs[ui] + normal[1] * ys[vi] + normal[2]) - float(normal @ point)  # over the plane
    h[zz <= 0] = -np.inf
    top = np.sort(h, axis=1)[:, -2]  # the second highest: one speck of noise does not set the top
    drop = np.where(np.isfinite(top), -top, 0.0)
    return np.floor(np.maximum(drop, 0.0) / LOCAL_TOP_STEP) * LOCAL_TOP_STEP


def _silhouette(selection: TargetSelection, seed: tuple[int, int], box: tuple[int, int, int, int]) -> np.ndarray:
    """The target's whole silhouette: the 8-connected part of its above-support component that holds the
    ``seed`` pixel (else the largest part), labelled inside ``box`` (same part, less image)."""
    x0, y0, x1, y1 = box
    _, lab = cv2.connectedComponents(selection.component[y0:y1, x0:x1].astype(np.uint8), connectivity=8)
    k = lab[seed[1] - y0, seed[0] - x0]
    if k == 0:
        k = int(np.bincount(lab[lab > 0]).argmax()) if (lab > 0).any() else 0
    out = np.zeros_like(selection.component)
    out[y0:y1, x0:x1] = lab == k
    return out


def _under_top(grasps: list[Grasp], outline: np.ndarray | None, depth: float) -> list[Grasp]:
    """The ``grasps`` at least ``depth`` (m) deep whose centre pixel lies inside the top's ``outline``
    (vertices ``(N, 2)``, px): a silhouette grasp under the top holds the same object, not a neighbour merged
    into the silhouette."""
    if outline is None or len(outline) < 3:
        return []
    poly = np.asarray(outline, np.float32).reshape(-1, 1, 2)
    return [
        g
        for g in grasps
        if g.depth >= depth and cv2.pointPolygonTest(poly, (float(g.pixel[0]), float(g.pixel[1])), False) >= 0
    ]


class SupportFlattened:
    """The depth image with the support's noise flattened (:func:`collision.support_as_plane`), shared by the
    targets of one view (a heap's objects: same depth, same support plane) instead of flattened per target.

    ``flattened(reach)`` returns the depth flattened at least inside ``reach = (x0, y0, x1, y1)``; it grows a
    cached box to the union of the boxes asked for, flattening only the strips it gains. ``support_as_plane``
    is pixelwise and idempotent (a flattened pixel is set to the same plane depth again), so every pixel of
    ``reach`` holds what flattening the original depth in ``reach`` alone gives; the collision check reads
    only ``reach``. A mutable cache of one view, not a result.
    """

    def __init__(self, z: np.ndarray, cam: Camera, plane: SupportPlane, tol: float) -> None:
        self._z, self._cam, self._plane, self._tol = z, cam, plane, tol
        self._flat = z
        self._box: tuple[int, int, int, int] | None = None

    def matches(self, z: np.ndarray, plane: SupportPlane | None, tol: float) -> bool:
        """Whether this cache flattens ``z`` onto ``plane`` with ``tol`` (the same objects, not equal copies)."""
        return z is self._z and plane is self._plane and tol == self._tol

    def flattened(self, reach: tuple[int, int, int, int]) -> np.ndarray:
        """The depth (float32 ``(H, W)``, m) with the support flattened inside ``reach`` (and the boxes asked
        for before)."""
        b = self._box
        if b is not None and b[0] <= reach[0] and b[1] <= reach[1] and b[2] >= reach[2] and b[3] >= reach[3]:
            return self._flat
        n = self._plane
        if b is None:
            strips, box = [reach], reach
        else:  # only the strips of the union box not flattened yet (above, below, left, right of the cached one)
            box = (min(b[0], reach[0]), min(b[1], reach[1]), max(b[2], reach[2]), max(b[3], reach[3]))
            x0, y0, x1, y1 = box
            strips = [(x0, y0, x1, b[1]), (x0, b[3], x1, y1), (x0, b[1], b[0], b[3]), (b[2], b[1], x1, b[3])]
        for strip in strips:  # support_as_plane returns empty boxes unchanged
            self._flat = support_as_plane(self._flat, self._cam, n.normal, n.offset, strip, self._tol)
        self._box = box
        return self._flat


def rank_grasps(grasps: list[Grasp] | tuple[Grasp, ...], grip: Gripper, cfg: DetectConfig) -> list[Grasp]:
    """Grasps best first: by score; with ``cfg.deep_first`` the pinches (reaching less than ``grip.min_depth +``
    :data:`SHALLOW_PINCH` below the top) after every deeper grasp.

    A pinch holds a few mm of an edge: on a thin part lying flat or a rounded rim the pads close above the
    widest line and the part squeezes out of them while lifted, where a grasp reaching deeper holds it."""
    if not cfg.deep_first:
        return sorted(grasps, key=lambda g: -g.score)
    pinch = grip.min_depth + SHALLOW_PINCH
    return sorted(grasps, key=lambda g: (g.depth < pinch, -g.score))


def _grown(box: tuple[int, int, int, int], cam: Camera, z: float, grip: Gripper) -> tuple[int, int, int, int]:
    """``box`` grown, at depth ``z`` (m), by the reach of the fingers and palm beyond a grasp centre inside
    it (half the stroke, a finger, the largest centre shift and margin), clipped to the image."""
    reach = grip.max_opening / 2.0 + grip.finger_thickness + max(grip.palm_size) / 2.0 + 0.03
    r = int(np.ceil(reach * max(cam.fx, cam.fy) / max(z, 1e-3)))
    x0, y0, x1, y1 = box
    return max(0, x0 - r), max(0, y0 - r), min(cam.width, x1 + r), min(cam.height, y1 + r)


def add_times(timing: dict[str, float], stages: dict[str, float]) -> None:
    """Add the stage times ``stages`` (ms) to ``timing`` (in place; new stages last)."""
    for k, ms in stages.items():
        timing[k] = timing.get(k, 0.0) + ms


@dataclass(frozen=True)
class TargetGrasps:
    """What :func:`grasps_on_target` found: grasps (unsorted), the outline and mask of the region they were
    found on, its pixel count, the rejected placements, the top surface's contour and stage times (ms)."""

    grasps: list[Grasp]
    outline: np.ndarray | None
    surface_mask: np.ndarray | None
    surface_pixels: int
    rejections: list[Rejection]
    top_contour: Contour | None
    timing: dict[str, float]


def grasps_on_target(
    z: np.ndarray,
    cam: Camera,
    plane: SupportPlane | None,
    selection: TargetSelection,
    surf: Surface | None,
    seed_point: np.ndarray,
    grip: Gripper,
    cfg: DetectConfig,
    *,
    silhouette: np.ndarray | None = None,
    flat: SupportFlattened | None = None,
) -> TargetGrasps:
    """The grasps of paper 3.1 on the target's top surface ``surf`` (``None``: not found) in the prepared
    depth ``z``; beyond the paper, when the top surface offers none (a small knob, a curved or uneven top), on
    the object's whole silhouette, measured from a support-parallel plane at its top (``seed_point``, m).
    ``silhouette`` (bool ``(H, W)``) replaces the target's above-support component there (a heap's object,
    :mod:`graspalign.heaps`). ``flat`` shares the support's flattening between the targets of one view (the
    same result)."""
    box = selection.bbox if selection.bbox is not None else (0, 0, cam.width, cam.height)
    t_free = time.perf_counter()
    # The depth the collision check reads (the image itself unless lost depth lies inside the top's outline).
    tol = cfg.collision.support_noise
    shared = flat is not None and plane is not None and flat.matches(z, plane, tol)
    z_free = z
    if plane is not None:
        # The support's noise flattened where the fingers can reach (the box grown by the jaw's half-span
        # and the palm): a reading a few mm above the table is the table, not room-stealing material.
        reach = _grown(box, cam, float(seed_point[2]), grip)
        if shared:  # flattened once per view; only valid pixels change, so lost depth is filled after it
            assert flat is not None
            z_free = flat.flattened(reach)
    filled = unknown_as_top(z_free, cam, surf, box) if surf is not None and cfg.unknown_inside_top else z_free
    if plane is not None and (filled is not z_free or not shared):
        z_free = support_as_plane(filled, cam, plane.normal, plane.offset, reach, tol)  # the filled pixels too
    else:
        z_free = filled
    support_height = plane.height if plane is not None else None
    grasps: list[Grasp] = []
    outline, surface_mask, n_surface, top_contour = None, None, 0, None
    rejections: list[Rejection] = []
    timing: dict[str, float] = {"free": (time.perf_counter() - t_free) * 1e3}  # the depth the check reads
    if surf is not None:
        top = _grasps_in_region(z_free, cam, surf.mask, surf.normal, surf.point, box, grip, support_height, cfg)
        grasps, outline, top_contour = top.grasps, top.outline, top.contour
        rejections, surface_mask, n_surface = top.rejections, surf.mask, surf.pixels
        add_times(timing, top.timing)
    # Only shallow pinches on the top (a small top over a wider body: padlock, figure): the whole outline may
    # hold the object lower down, nearer its mass.
    top_depth = max((g.depth for g in grasps), default=0.0)
    shallow = bool(grasps) and top_depth < grip.min_depth + SHALLOW_PINCH
    if (not grasps or shallow) and plane is not None and cfg.silhouette_fallback:
        comp = selection if silhouette is None else replace(selection, component=silhouette)
        whole = _silhouette(comp, selection.seed_px, box)
        sil = _grasps_in_region(
            z_free, cam, whole, plane.normal, seed_point, box, grip, support_height, cfg, local_top=cfg.local_tops
        )
        timing = dict(timing)
        add_times(timing, sil.timing)
        rejections = rejections + sil.rejections
        deeper = _under_top(sil.grasps, outline, top_depth + SHALLOW_PINCH) if shallow else sil.grasps
        if deeper:
            grasps, outline, surface_mask, n_surface = deeper, sil.outline, whole, int(np.count_nonzero(whole))
    return TargetGrasps(grasps, outline, surface_mask, n_surface, rejections, top_contour, timing)
