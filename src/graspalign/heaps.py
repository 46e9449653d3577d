"""Heaps: grasps on the objects of a pile that offer one, instead of giving up on the pile's top.

The paper's protocol detects on the nearest object (z_min) only and realigns the camera when it offers no
grasp. In a heap the z_min object is often the one that cannot be grasped (a box wider than the gripper
every way, a sphere, a part wedged between others) while its neighbours can. :func:`detect_heap` detects on
the z_min object, then on the next-highest objects with every object already tried masked out. The
*primary* object is the highest that offers a grasp (the z_min object when it offers any); its grasps are
searched as on the z_min object, and its best grasp comes first. Up to ``objects - 1`` further objects that
offer a grasp add *alternatives*: their search stops after ``alternative_stop`` accepted grasps (they are
alternatives, and each costs about one more detection). The grasps are ranked each object's best before any
second best, the objects by height; the realignment is kept only when no object tried offers a grasp.

Objects of a heap touch, so the pixels above the support form one connected pile. An object tried is
masked out as its *segment*: the parts of the pile cut apart by depth edges (:func:`depth_edges`: a jump
between neighbouring pixels, or lost depth, which borders every object in a structured-light image) that
its top surface overlaps, grown by a few pixels. Camera optical frame, metres.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from .camera import Camera
from .results import Detection, Grasp, Realignment
from .target import SupportPlane, TargetConfig, height_map
from .tbeam import TBeamConfig

__all__ = ["HeapConfig", "add_discs", "depth_edges", "detect_heap", "interleave", "object_region", "object_segments"]


@dataclass(frozen=True)
class HeapConfig:
    """How many objects of a heap are tried.

    Attributes:
        rescue: when the z_min object offers no grasp, the next-highest objects are tried (up to
            ``max_targets``) before a realignment; off = the paper's protocol (realign on the z_min object).
        objects: grasps are collected from up to this many objects (the primary one, see the module
            docstring, and alternatives on others among the top_k; the primary's best stays first); 1 = only
            the primary object's. Each further object costs about one more detection.
        max_targets: at most this many targets are tried (objects without a grasp count too).
        extra_top_k: grasps kept per alternative object.
        alternative_stop: an alternative object's candidate evaluation stops once this many grasps are
            accepted (the primary object's at ``top_k + 3``).
        alternative_tbeam: the T-beam placements on an alternative object (fewer again, evaluated in batches
            of 8).
        edge_threshold: a depth jump of this much between neighbouring pixels separates objects (m at 1 m
            distance; scaled by ``max(1, z)^2`` like the sensor noise).
        grow_px: an object tried is masked out grown by this many pixels.
        same_object_radius: and with a disc of this radius (m) around its seed and grasp centres.
        tbeam: the T-beam placements on the further objects (fewer than on the z_min object: they offer
            alternatives, and each object's search costs as much as the first).
    """

    rescue: bool = True
    objects: int = 1
    max_targets: int = 6
    extra_top_k: int = 1
    alternative_stop: int = 2
    edge_threshold: float = 0.005
    grow_px: int = 3
    same_object_radius: float = 0.015
    tbeam: TBeamConfig = field(default_factory=lambda: TBeamConfig(fractions=(0.5, 0.25, 0.75), sweep_directions=6))
    alternative_tbeam: TBeamConfig = field(default_factory=lambda: TBeamConfig(fractions=(0.5,), sweep_directions=4))


def depth_edges(z: np.ndarray, threshold: float) -> np.ndarray:
    """Bool ``(H, W)``: pixels whose 3x3 neighbourhood spans more than ``threshold * max(1, z)^2`` metres of
    depth, or holds an invalid (0) pixel. ``z``: float32 depth (m), 0 invalid."""
    k = np.ones((3, 3), np.uint8)
    hi = cv2.dilate(z, k)
    lo = cv2.erode(z, k)
    zz = np.maximum(z, 1.0)
    return (hi - lo > np.float32(threshold) * zz * zz) | (lo <= 0)


def object_segments(
    z: np.ndarray,
    cam: Camera,
    plane: SupportPlane | None,
    allowed: np.ndarray | None,
    target: TargetConfig,
    threshold: float,
) -> np.ndarray:
    """Int32 ``(H, W)`` labels (0: none) of the parts of the regions above the support (``target.min_height``)
    inside ``allowed`` that depth edges cut apart (8-connected)."""
    h = height_map(z, cam, plane)
    with np.errstate(invalid="ignore"):
        above = h > target.min_height
    if allowed is not None:
        above &= allowed
    above &= ~depth_edges(z, threshold)
    _, labels = cv2.connectedComponents(above.view(np.uint8), connectivity=8)
    return labels


def object_region(
    z: np.ndarray,
    camera: Camera,
    component: np.ndarray,
    bbox: tuple[int, int, int, int] | None,
    surface: np.ndarray | None,
    pixels: list[tuple[int, int]],
    heap: HeapConfig,
) -> np.ndarray:
    """Bool ``(H, W)``: the object a target belongs to, to be masked out once tried.

    The target's above-support ``component`` (in a heap: the whole pile) is cut by :func:`depth_edges` into
    segments; the object is the segments holding at least a tenth of its top ``surface`` or lying under one
    of ``pixels`` (the seed and the grasp centres, each looked up in a 5x5 window: a centre may sit on an
    edge), with the surface itself and a disc of ``heap.same_object_radius`` around each pixel (a thin
    object broken into several segments), grown by ``heap.grow_px``. Computed inside ``bbox`` ``(x0, y0, x1,
    y1)`` (which holds the component) and its margin only.
    """
    H, W = z.shape
    u0, v0 = pixels[0] if pixels else (W // 2, H // 2)
    zt = float(z[v0, u0]) if z[v0, u0] > 0 else 1.0
    radius = _radius_px(heap.same_object_radius, camera, zt, H, W) if pixels else 0
    m = radius + heap.grow_px + 2
    bx0, by0, bx1, by1 = (int(b) for b in bbox) if bbox is not None else (0, 0, W, H)
    x0, y0, x1, y1 = max(0, bx0 - m), max(0, by0 - m), min(W, bx1 + m), min(H, by1 + m)
    zb = z[y0:y1, x0:x1]
    comp = component[y0:y1, x0:x1] & ~depth_edges(zb, heap.edge_threshold)
    n, lab = cv2.connectedComponents(comp.view(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    surf = None
    if surface is not None:
        surf = surface[y0:y1, x0:x1]
        counts = np.bincount(lab[surf], minlength=n)
        keep |= counts >= 0.1 * max(1, int(counts.sum()))
    for u, v in pixels:
        win = lab[max(0, v - y0 - 2) : max(0, v - y0 + 3), max(0, u - x0 - 2) : max(0, u - x0 + 3)]
        vals = win[win > 0]
        if vals.size:
            keep[int(np.bincount(vals).argmax())] = True
    keep[0] = False
    region = keep[lab]
    if surf is not None:
        region |= surf
    if radius > 0:
        discs = region.view(np.uint8)
        for u, v in pixels:
            cv2.circle(discs, (int(u - x0), int(v - y0)), int(radius), 1, -1)
    if heap.grow_px > 0:
        k = np.ones((2 * heap.grow_px + 1, 2 * heap.grow_px + 1), np.uint8)
        region = cv2.dilate(region.view(np.uint8), k).view(bool)
    out = np.zeros((H, W), bool)
    out[y0:y1, x0:x1] = region
    return out


def _radius_px(radius: float, camera: Camera, z: float, h: int, w: int) -> int:
    """``radius`` (m) at depth ``z`` (m) in pixels, at most the image's size (absurd focal lengths)."""
    r = radius * math.sqrt(camera.fx * camera.fy) / z
    return int(min(max(r, 0.0), float(max(h, w)))) if math.isfinite(r) else max(h, w)


def add_discs(
    region: np.ndarray, camera: Camera, z: np.ndarray, pixels: list[tuple[int, int]], heap: HeapConfig
) -> np.ndarray:
    """``region`` (bool ``(H, W)``, modified in place and returned) with a disc of ``heap.same_object_radius``
    (at the depth of the first pixel) around each pixel: further grasp centres on an object already masked."""
    if not pixels:
        return region
    u0, v0 = pixels[0]
    zt = float(z[v0, u0]) if z[v0, u0] > 0 else 1.0
    r = _radius_px(heap.same_object_radius, camera, zt, *region.shape) + heap.grow_px
    discs = region.view(np.uint8)
    for u, v in pixels:
        cv2.circle(discs, (int(u), int(v)), int(r), 1, -1)
    return region


def interleave(per_object: list[tuple[Grasp, ...]], top_k: int) -> tuple[Grasp, ...]:
    """The ``top_k`` grasps of several objects: each object's best (objects in the order given: by height,
    the z_min object first) before any object's second best, and so on; within an object in the order given
    (best first, :func:`graspalign.grasp_search.rank_grasps`)."""
    ranked = [list(gs) for gs in per_object]
    out: list[Grasp] = []
    r = 0
    while len(out) < top_k and any(r < len(gs) for gs in ranked):
        out += [gs[r] for gs in ranked if r < len(gs)]
        r += 1
    return tuple(out[:top_k])


DetectOne = Callable[[np.ndarray, int, int | None], tuple[Detection, np.ndarray | None]]


def detect_heap(
    detect_one: DetectOne,
    allowed: np.ndarray | None,
    heap: HeapConfig,
    top_k: int,
    first: Detection,
    first_region: Callable[[], np.ndarray],
    realign_first: Callable[[], Realignment | None] | None = None,
) -> Detection:
    """Grasps on up to ``heap.objects`` objects of a heap (see the module docstring).

    Args:
        detect_one: ``detect_one(mask, top_k, stop) -> (Detection, region)``: the detection (without a
            realignment) of the highest object inside the bool ``(H, W)`` ``mask`` (the pipeline's
            single-target detection, same support plane), its candidate evaluation stopping once ``stop``
            grasps are accepted (``None``: ``top_k + 3``), and that object's :func:`object_region` (``None``
            when there is no target).
        allowed: bool ``(H, W)`` workspace, or ``None`` for every pixel.
        heap: how many objects to try.
        top_k: grasps returned.
        first: the detection of the z_min object; ``first_region()`` its :func:`object_region`.
        realign_first: the realignment of the z_min object, called when no object tried offers a grasp and
            ``first`` has none (``None``: keep ``first.realignment``).
    Returns:
        ``first`` when it is the only object, when it offers grasps and ``heap.objects <= 1``, or when it offers
        none and ``heap.rescue`` is off; else a :class:`Detection` whose grasps
        come from several objects (:func:`interleave`), whose target, surface and contour are those of the
        best grasp's (the primary) object, and whose realignment is the first object's when it had a grasp
        (the caller asked for it then) or when no object offers one.
    """
    if first.target is None or (heap.objects <= 1 if first.grasps else not heap.rescue):
        return first
    t0 = time.perf_counter()
    tried = first_region()
    dets = [first]
    with_grasps = 1 if first.grasps else 0
    # The primary object: the z_min one when it offers grasps, else the next-highest that does (searched
    # alike). Then alternatives, objects in all: up to max_targets tried when the z_min object offers none,
    # else at most one target more than needed.
    budget = min(heap.max_targets, heap.objects + 1) if first.grasps else heap.max_targets
    while with_grasps < max(1, heap.objects) and len(dets) < budget:
        mask = ~tried if allowed is None else allowed & ~tried
        primary = with_grasps == 0
        d, region = detect_one(mask, top_k if primary else heap.extra_top_k, None if primary else heap.alternative_stop)
        if d.target is None or region is None:
            break
        dets.append(d)
        with_grasps += bool(d.grasps)
        tried = tried | region
    per_object = [d.grasps for d in dets if d.grasps]
    grasps = interleave(per_object, top_k)
    realignment = first.realignment
    if not grasps and realign_first is not None:
        realignment = realign_first()
    elif not first.grasps and grasps:
        realignment = None  # another object offers a grasp: no realignment
    best_det = next((d for d in dets if grasps and d.grasps and d.grasps[0] is grasps[0]), first)
    timing = dict(first.timing_ms)
    timing["heap"] = (time.perf_counter() - t0) * 1e3
    timing["heap_targets"] = float(len(dets))
    timing["total"] = first.timing_ms.get("total", 0.0) + timing["heap"]
    rejections = tuple(r for d in dets for r in d.rejections)
    return replace(
        best_det,
        grasps=grasps,
        realignment=realignment,
        rejections=rejections,
        timing_ms=timing,
        support_normal=first.support_normal,
    )
