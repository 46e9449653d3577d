"""Heaps: grasps on the objects of a pile that offer one, instead of giving up on the pile's top.

The paper's protocol detects on the nearest object (z_min) only and realigns the camera when it offers no
grasp. In a heap the z_min object is often the one that cannot be grasped (a box wider than the gripper
every way, a sphere, a part wedged between others) while its neighbours can. :func:`detect_heap` detects on
the z_min object, then on the next-highest objects with every object already tried masked out, and ranks
the grasps by height and score; the realignment is kept only when no object tried offers a grasp.

Objects of a heap touch, so the pixels above the support form one connected pile. An object tried is
masked out as its *segment*: the parts of the pile cut apart by depth edges (:func:`depth_edges`: a jump
between neighbouring pixels, or lost depth, which borders every object in a structured-light image) that
its top surface overlaps, grown by a few pixels. Camera optical frame, metres.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .camera import Camera
from .results import Detection, Grasp, Realignment
from .target import SupportPlane, TargetConfig, height_map

__all__ = ["HeapConfig", "depth_edges", "detect_heap", "interleave", "object_segments", "tried_region"]


@dataclass(frozen=True)
class HeapConfig:
    """How many objects of a heap are tried.

    Attributes:
        objects: grasps are collected from up to this many objects (the z_min object first, then the
            next-highest); 1 = the paper's single target.
        max_targets: at most this many targets are tried (objects without a grasp count too).
        extra_top_k: grasps kept per object after the first.
        edge_threshold: a depth jump of this much between neighbouring pixels separates objects (m at 1 m
            distance; scaled by ``max(1, z)^2`` like the sensor noise).
        grow_px: an object tried is masked out grown by this many pixels.
        same_object_radius: and with a disc of this radius (m) around its seed and grasp centres.
    """

    objects: int = 3
    max_targets: int = 6
    extra_top_k: int = 2
    edge_threshold: float = 0.005
    grow_px: int = 3
    same_object_radius: float = 0.015


def depth_edges(z: np.ndarray, threshold: float) -> np.ndarray:
    """Bool ``(H, W)``: pixels whose 3x3 neighbourhood spans more than ``threshold * max(1, z)^2`` metres of
    depth, or holds an invalid (0) pixel. ``z``: float32 depth (m), 0 invalid."""
    k = np.ones((3, 3), np.uint8)
    hi = cv2.dilate(z, k)
    lo = cv2.erode(z, k)
    zz = np.maximum(z, 1.0)
    return (hi - lo > np.float32(threshold) * zz * zz) | (lo <= 0)


def object_segments(z: np.ndarray, cam: Camera, plane: SupportPlane | None, allowed: np.ndarray | None,
                    target: TargetConfig, threshold: float) -> np.ndarray:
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


def tried_region(det: Detection, segments: np.ndarray, grow_px: int, radius_px: int = 0) -> np.ndarray:
    """Bool ``(H, W)``: the object a detection targeted, to be masked out: the segments under its seed pixel
    and under its grasps' centres (each looked up in a 5x5 window: a centre may sit on a depth edge), grown
    by ``grow_px``, with a disc of ``radius_px`` around each of those pixels (a thin object broken into several
    segments). Without any such segment, its top surface (``det.surface_mask``) or the seed's window.
    The whole silhouette that a fallback grasp may report as ``surface_mask`` is not used: in a heap it is
    the pile."""
    shape = segments.shape
    h, w = shape
    pts = [det.target.pixel] if det.target is not None else []
    pts += [(round(g.pixel[0]), round(g.pixel[1])) for g in det.grasps]
    labs: set[int] = set()
    for u, v in pts:
        win = segments[max(0, v - 2):min(h, v + 3), max(0, u - 2):min(w, u + 3)]
        vals = win[win > 0]
        if vals.size:
            labs.add(int(np.bincount(vals).argmax()))
    if labs:
        region = np.isin(segments, np.fromiter(labs, np.int32))
    elif det.surface_mask is not None and det.surface_mask.shape == shape and det.surface_mask.any():
        region = det.surface_mask.copy()
    else:
        region = np.zeros(shape, bool)
    for u, v in pts[:1]:  # the seed itself, whatever the segments
        region[max(0, v - 2):v + 3, max(0, u - 2):u + 3] = True
    if radius_px > 0:
        discs = np.zeros(shape, np.uint8)
        for u, v in pts:
            cv2.circle(discs, (int(u), int(v)), int(radius_px), 1, -1)
        region |= discs.view(bool)
    if grow_px > 0:
        k = np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8)
        region = cv2.dilate(region.view(np.uint8), k).view(bool)
    return region


def interleave(per_object: list[tuple[Grasp, ...]], top_k: int) -> tuple[Grasp, ...]:
    """The ``top_k`` grasps of several objects: each object's best (objects in the order given: by height,
    the z_min object first) before any object's second best, and so on; within an object by score."""
    ranked = [sorted(gs, key=lambda g: -g.score) for gs in per_object]
    out: list[Grasp] = []
    r = 0
    while len(out) < top_k and any(r < len(gs) for gs in ranked):
        out += [gs[r] for gs in ranked if r < len(gs)]
        r += 1
    return tuple(out[:top_k])


DetectOne = Callable[[np.ndarray, int, bool], Detection]


def detect_heap(detect_one: DetectOne, z: np.ndarray, camera: Camera, allowed: np.ndarray | None,
                plane: SupportPlane | None, heap: HeapConfig, target: TargetConfig, top_k: int, first: Detection,
                realign_first: Callable[[], Realignment | None] | None = None) -> Detection:
    """Grasps on up to ``heap.objects`` objects of a heap (see the module docstring).

    Args:
        detect_one: ``detect_one(mask, top_k, realign) -> Detection``: the detection of the highest object
            inside the bool ``(H, W)`` ``mask`` (the pipeline's single-target detection, same support plane),
            with its realignment when ``realign`` and it offers no grasp.
        z: float32 ``(H, W)`` prepared depth (m), 0 invalid.
        camera: its camera.
        allowed: bool ``(H, W)`` workspace, or ``None`` for every pixel.
        plane: the support plane of the view.
        heap: how many objects to try.
        target: the target selection's parameters (``min_height``).
        top_k: grasps returned.
        first: the detection of the z_min object.
        realign_first: the realignment of the z_min object, called when no object tried offers a grasp and
            ``first`` has none (``None``: keep ``first.realignment``).
    Returns:
        ``first`` when it is the only object or ``heap.objects <= 1``; else a :class:`Detection` whose grasps
        come from several objects (:func:`interleave`), whose target, surface and contour are those of the
        best grasp's object, and whose realignment is the first object's when it had a grasp (the caller
        asked for it then) or when no object offers one.
    """
    if heap.objects <= 1 or first.target is None:
        return first
    t0 = time.perf_counter()
    segments = object_segments(z, camera, plane, allowed, target, heap.edge_threshold)
    # The disc: heap.same_object_radius (m) in pixels at the first target's depth.
    zt = float(first.target.point[2])
    radius = round(heap.same_object_radius * math.sqrt(camera.fx * camera.fy) / zt) if zt > 0 else 0
    tried = tried_region(first, segments, heap.grow_px, radius)
    dets = [first]
    with_grasps = 1 if first.grasps else 0
    # When the z_min object offers grasps, alternatives come from the next objects-1 targets; when it offers
    # none, targets are tried until one does (at most max_targets), then alternatives as above.
    while with_grasps < heap.objects and len(dets) < (heap.max_targets if not with_grasps else
                                                      len([d for d in dets if not d.grasps]) + heap.objects):
        mask = ~tried if allowed is None else allowed & ~tried
        d = detect_one(mask, heap.extra_top_k, False)
        if d.target is None:
            break
        dets.append(d)
        with_grasps += bool(d.grasps)
        tried |= tried_region(d, segments, heap.grow_px, radius)
    grasps = interleave([d.grasps for d in dets if d.grasps], top_k)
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
    return replace(best_det, grasps=grasps, realignment=realignment, rejections=rejections, timing_ms=timing,
                   support_normal=first.support_normal)
