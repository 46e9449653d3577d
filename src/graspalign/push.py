"""A push when no grasp is offered: slide the object in the way so that the next view offers one.

In a heap the detector can find no grasp although graspable objects remain: a box wider than the gripper
lies on a tool or across the tops of cans, a box leans on a neighbour. A parallel-jaw robot then pushes,
as non-prehensile manipulation does (push-grasping, singulation): the closed fingers come down beside the
object that offered no grasp and slide it along the support, uncovering what it lay on.

:func:`plan_push` chooses the push from one depth image of the scene, seen from above:

1. the support plane (:func:`target.fit_support_plane`, the lowest large plane) and a height grid on it
   (``cell`` m squares; the highest point seen over each, cells in a shadow take their neighbours' heights,
   cells no pixel sees are unknown and never entered);
2. the object to push: the cells under ``target_mask`` (the top surface the detector chose), else the
   highest object's upper half;
3. for each of ``directions`` horizontal directions, the closed fingers (closing axis along the push)
   start ``clearance`` behind the object's back edge on the line through its centre, at a height
   ``contact_below_top`` under the back edge's top (at most half of it, at least ``min_push_height``):
   the fingers must come down there without touching anything and the palm must clear everything along the
   stroke; the stroke runs the object's extent plus ``room`` past the edge (at most ``max_travel``),
   shortened where the palm would meet something;
4. the direction whose swept object lands on the fewest cells of other objects or of the unknown (a cell
   outside ``allowed``, the workspace, counts ``outside_weight``) and whose stroke comes nearest to vacating
   the object's footprint; then the shortest stroke.

Camera optical frame, metres. Pure: arrays in, a frozen :class:`Push` (or ``None``) out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ._validate import finite_real
from .camera import Camera
from .errors import InputError
from .gripper import Gripper
from .results import Detection
from .target import SupportPlane, TargetConfig, fit_support_plane, workspace_mask
from .workspace import lowest_support

__all__ = ["Push", "PushConfig", "plan_push", "plan_target_push"]

_GRID_REACH = 0.40  # m around the object's top beyond the longest stroke: the hand's start and the palm's sweep


@dataclass(frozen=True)
class PushConfig:
    """Parameters of :func:`plan_push` (metres unless said).

    Attributes:
        cell: side of the height grid's squares on the support plane.
        stride: pixel subsampling of the depth image.
        min_height: a cell higher than this above the support holds an object.
        directions: horizontal push directions tried (evenly spaced).
        clearance: gap between the fingers and the object's back edge where the push starts.
        contact_below_top: push this far below the top of the object's back edge (at most half its height).
        min_push_height: lowest fingertip height above the support.
        room: the stroke runs this far beyond the object's extent, so that what it lay on is uncovered with
            room for a finger beside it.
        max_travel: longest stroke past the object's back edge.
        outside_weight: a landing cell outside ``allowed`` counts this much against a direction (a cell of
            another object or of the unknown counts 1).
        min_travel: a shorter stroke past the edge (the palm would meet something) is no push.
        margin: heights under the descending fingers and the palm must stay this far below them.
        avoid_angle_deg: a direction this close to one in ``plan_push(avoid=...)`` is not tried (degrees).
    """

    cell: float = 0.004
    stride: int = 2
    min_height: float = 0.010
    directions: int = 16
    clearance: float = 0.015
    contact_below_top: float = 0.020
    min_push_height: float = 0.008
    room: float = 0.03
    max_travel: float = 0.20
    outside_weight: float = 0.5
    min_travel: float = 0.04
    margin: float = 0.005
    avoid_angle_deg: float = 35.0

    def __post_init__(self) -> None:
        for name in ("cell", "min_height", "clearance", "contact_below_top", "min_push_height", "max_travel"):
            v = finite_real(getattr(self, name))
            if v is None or v <= 0:
                raise InputError(f"push config '{name}' must be a positive number, got {getattr(self, name)!r}")
        for name in ("min_travel", "margin", "room", "outside_weight"):
            v = finite_real(getattr(self, name))
            if v is None or v < 0:
                raise InputError(f"push config '{name}' must be a number >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.stride, int) or self.stride < 1:
            raise InputError(f"push config 'stride' must be an integer >= 1, got {self.stride!r}")
        if not isinstance(self.directions, int) or self.directions < 1:
            raise InputError(f"push config 'directions' must be an integer >= 1, got {self.directions!r}")
        if self.min_travel > self.max_travel:
            raise InputError("push config 'min_travel' must not exceed 'max_travel'")


@dataclass(frozen=True)
class Push:
    """One planned push, camera frame.

    Attributes:
        start: (3,) the closed fingertips' midpoint where the stroke begins (m), ``height`` above the support.
        direction: (3,) unit push direction, in the support plane.
        travel: stroke length from ``start`` (m).
        height: fingertip height above the support during the stroke (m).
        normal: (3,) support normal, towards the camera.
        target_height: top of the pushed object above the support (m).
        blocked: fraction of the pushed object's landing cells taken by other objects, unknown or outside the
            workspace.
        pixel: ``(u, v)`` of the pushed object's highest point seen.
    """

    start: np.ndarray
    direction: np.ndarray
    travel: float
    height: float
    normal: np.ndarray
    target_height: float
    blocked: float
    pixel: tuple[int, int]

    @property
    def end(self) -> np.ndarray:
        return self.start + self.travel * self.direction

    def pose(self) -> np.ndarray:
        """(4, 4) hand pose at the start, camera frame: columns (closing axis = push direction, jaw axis,
        approach = into the support), origin ``start``."""
        a = -self.normal
        c = self.direction
        T = np.eye(4)
        T[:3, 0] = c
        T[:3, 1] = np.cross(a, c)
        T[:3, 2] = a
        T[:3, 3] = self.start
        return T

    def to_json(self) -> dict[str, Any]:
        return {
            "start": [round(float(x), 5) for x in self.start],
            "direction": [round(float(x), 5) for x in self.direction],
            "travel": round(self.travel, 4),
            "height": round(self.height, 4),
            "target_height": round(self.target_height, 4),
            "blocked": round(self.blocked, 3),
            "pixel": [int(self.pixel[0]), int(self.pixel[1])],
        }


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane of normal ``n`` (right-handed with it)."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ n) * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _rect_max(grid: np.ndarray, cx: float, cy: float, ux: float, uy: float, half_a: float, half_b: float) -> float:
    """Highest grid value inside the rectangle centred (cx, cy) (cells), half sides ``half_a`` along the unit
    (ux, uy) and ``half_b`` across it (cells); +inf if it leaves the grid."""
    r = math.ceil(math.hypot(half_a, half_b))
    x0, x1 = math.floor(cx) - r, math.ceil(cx) + r + 1
    y0, y1 = math.floor(cy) - r, math.ceil(cy) + r + 1
    if x0 < 0 or y0 < 0 or x1 > grid.shape[1] or y1 > grid.shape[0]:
        return math.inf
    ys, xs = np.mgrid[y0:y1, x0:x1]
    dx, dy = xs + 0.5 - cx, ys + 0.5 - cy
    inside = (np.abs(dx * ux + dy * uy) <= half_a + 0.5) & (np.abs(-dx * uy + dy * ux) <= half_b + 0.5)
    if not inside.any():
        return -math.inf
    return float(grid[y0:y1, x0:x1][inside].max())


def plan_push(
    depth: np.ndarray,
    camera: Camera,
    gripper: Gripper,
    config: PushConfig | None = None,
    allowed: np.ndarray | None = None,
    target_mask: np.ndarray | None = None,
    support: SupportPlane | None = None,
    avoid: Sequence[np.ndarray] = (),
) -> Push | None:
    """The push of the object that offered no grasp (see the module docstring), or ``None``.

    Args:
        depth: ``(H, W)`` depth (m), 0 or non-finite invalid, seen from above the support.
        camera: its intrinsics.
        gripper: the fingers (closed: ``2 * finger_thickness`` along the push, ``finger_width`` across) and
            the palm (:attr:`Gripper.palm_size`, ``finger_length`` above the fingertips).
        allowed: bool ``(H, W)``: where the object to push may lie (the workspace); the hand may go anywhere
            it sees free.
        target_mask: bool ``(H, W)``: the object to push (e.g. ``Detection.surface_mask``); ``None``: the
            highest object in ``allowed``.
        support: the support plane if the caller has it; else fitted here.
        avoid: push directions (camera frame) not to try again, e.g. of pushes that moved nothing: directions
            within ``avoid_angle_deg`` of one are skipped.
    Returns:
        ``None`` when there is no support, no object, or no direction whose start and stroke are free.
    """
    cfg = config or PushConfig()
    z = np.asarray(depth, dtype=np.float32)
    if z.ndim != 2 or z.shape != (camera.height, camera.width):
        raise InputError(f"depth must be ({camera.height}, {camera.width}), got {z.shape}")
    z = np.where(np.isfinite(z) & (z > 0), z, np.float32(0.0))
    for name, m in (("allowed", allowed), ("target_mask", target_mask)):
        if m is not None and np.shape(m) != z.shape:
            raise InputError(f"{name} must have the depth's shape {z.shape}, got {np.shape(m)}")
    if support is None:
        tc = TargetConfig()
        support = fit_support_plane(z, camera, allowed, tc)
        if support is None:
            return None
        support = lowest_support(z, camera, support, tc, allowed=allowed)
    n = np.asarray(support.normal, dtype=float)
    e1, e2 = _basis(n)
    s = cfg.stride
    zs = z[::s, ::s]
    ok = zs > 0
    vs, us = np.nonzero(ok)
    pts = camera.backproject_pixels(us * s, vs * s, zs[ok])
    h = support.height(pts)
    px, py = pts @ e1, pts @ e2  # the plane's coordinates of each point's foot
    if len(h) < 10:
        return None
    # The object to push, as pixels.
    in_allowed = np.ones(len(h), bool) if allowed is None else np.asarray(allowed, bool)[::s, ::s][ok]
    if target_mask is not None:
        sel = np.asarray(target_mask, bool)[::s, ::s][ok] & (h > cfg.min_height)
    else:
        sel = in_allowed & (h > cfg.min_height)
    if not sel.any():
        return None
    top_i = int(np.argmax(np.where(sel, h, -np.inf)))
    # The grid spans what the hand can reach around the object, not a far background.
    reach = _GRID_REACH + cfg.max_travel
    near = (np.abs(px - px[top_i]) < reach) & (np.abs(py - py[top_i]) < reach)
    pts, h, px, py, us, vs = pts[near], h[near], px[near], py[near], us[near], vs[near]
    in_allowed, sel = in_allowed[near], sel[near]
    top_i = int(np.argmax(np.where(sel, h, -np.inf)))
    c = cfg.cell
    x0, y0 = px.min() - c, py.min() - c
    gx = ((px - x0) / c).astype(int)
    gy = ((py - y0) / c).astype(int)
    gw, gh = int(gx.max()) + 2, int(gy.max()) + 2
    flat = gy * gw + gx
    highest = np.full(gh * gw, -np.inf)
    np.maximum.at(highest, flat, h)
    grid = highest.reshape(gh, gw)
    seen = np.isfinite(grid)
    # Shadows beside tall objects take their neighbours' heights (a max filter); what stays unseen is unknown.
    known = seen.copy()
    filled = np.where(seen, grid, -1.0).astype(np.float32)
    for _ in range(3):
        grown = cv2.dilate(filled, np.ones((5, 5), np.uint8))
        filled = np.where(known, filled, grown)
        known |= grown > -1.0
    unknown = ~known
    H = np.where(unknown, np.inf, filled)

    if target_mask is None:  # the highest object's upper half: its connected cells above half its top
        occ = ((H > cfg.min_height) & ~unknown).astype(np.uint8)
        _, labels = cv2.connectedComponents(occ, connectivity=8)
        lab = labels[gy[top_i], gx[top_i]]
        sel &= (labels[gy, gx] == lab) & (h >= 0.5 * h[top_i])
    tcell = np.zeros((gh, gw), bool)
    tcell[gy[sel], gx[sel]] = True
    others = (H > cfg.min_height) & ~tcell
    # The workspace on the grid: a push should leave the object where it can still be grasped.
    inside_ws = np.zeros((gh, gw), bool)
    inside_ws[gy[in_allowed], gx[in_allowed]] = True
    inside_ws = cv2.morphologyEx(inside_ws.view(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)).view(bool)
    ty, tx = np.nonzero(tcell)
    tpx, tpy = tx + 0.5, ty + 0.5
    th = H[ty, tx]
    pixel = (int(us[top_i] * s), int(vs[top_i] * s))
    target_height = float(np.percentile(th, 95))
    cx, cy = float(tpx.mean()), float(tpy.mean())

    t_f = gripper.finger_thickness / c  # cells: closed fingers span +-t_f along the push
    w_f = gripper.finger_width / 2 / c
    palm_a, palm_b = gripper.palm_size[0] / 2 / c, gripper.palm_size[1] / 2 / c
    lift = gripper.finger_length
    best: tuple[tuple[float, float], Push] | None = None
    cos_avoid = math.cos(math.radians(cfg.avoid_angle_deg))
    avoid_dirs = []
    for a in avoid:
        a = np.asarray(a, dtype=float).reshape(3)
        a = a - (a @ n) * n  # its part in the support plane
        if np.linalg.norm(a) > 1e-9:
            avoid_dirs.append(a / np.linalg.norm(a))
    for k in range(cfg.directions):
        ang = 2 * math.pi * k / cfg.directions
        ux, uy = math.cos(ang), math.sin(ang)
        dir3 = ux * e1 + uy * e2
        if any(float(dir3 @ a) > cos_avoid for a in avoid_dirs):
            continue
        proj = (tpx - cx) * ux + (tpy - cy) * uy
        back, front = float(proj.min()), float(proj.max())
        edge = proj <= back + 0.015 / c
        h_edge = float(np.median(th[edge]))
        hp = max(cfg.min_push_height, h_edge - min(cfg.contact_below_top, h_edge / 2))
        start = back - cfg.clearance / c - t_f  # along the push from the centre, cells
        sx, sy = cx + start * ux, cy + start * uy
        if _rect_max(H, sx, sy, ux, uy, t_f, w_f) > hp - cfg.margin:
            continue  # the fingers cannot come down there
        palm_floor = hp + lift - cfg.margin
        if _rect_max(H, sx, sy, ux, uy, palm_a, palm_b) > palm_floor:
            continue
        # The stroke: past the edge by the object's extent and the room (at most max_travel), until the palm
        # would meet something higher than its underside.
        need = front - back + cfg.room / c
        want = min(need, cfg.max_travel / c)
        step, done = 1.0, 0.0
        while done < want:
            nxt = min(want, done + step)
            d = cfg.clearance / c + nxt
            if _rect_max(H, sx + d * ux, sy + d * uy, ux, uy, palm_a, palm_b) > palm_floor:
                break
            done = nxt
        if done * c < cfg.min_travel:
            continue
        # Where the object would land: its cells moved by the stroke past the edge.
        lx = np.round(tx + done * ux).astype(int)
        ly = np.round(ty + done * uy).astype(int)
        inside = (lx >= 0) & (ly >= 0) & (lx < gw) & (ly < gh)
        landing = np.ones(len(lx))  # off the grid: unknown
        li, lj = ly[inside], lx[inside]
        landing[inside] = np.where(
            others[li, lj] | unknown[li, lj], 1.0, np.where(inside_ws[li, lj], 0.0, cfg.outside_weight)
        )
        blocked = float(landing.mean())
        p2 = np.array([x0 + sx * c, y0 + sy * c])
        start3 = -support.offset * n + p2[0] * e1 + p2[1] * e2 + hp * n
        push = Push(
            start=start3,
            direction=dir3,
            travel=float(cfg.clearance + done * c),
            height=float(hp),
            normal=n.copy(),
            target_height=target_height,
            blocked=blocked,
            pixel=pixel,
        )
        # Fewest landing cells taken, plus the part of the stroke that would not vacate the object's
        # footprint; then the shortest push.
        key = (round(blocked + (1.0 - done / need), 3), done)
        if best is None or key < best[0]:
            best = (key, push)
    return None if best is None else best[1]


def plan_target_push(
    depth: np.ndarray,
    camera: Camera,
    gripper: Gripper,
    detection: Detection,
    *,
    roi: tuple[int, int, int, int] | None = None,
    mask: np.ndarray | None = None,
    config: PushConfig | None = None,
    avoid: Sequence[np.ndarray] = (),
) -> Push | None:
    """The push of ``detection``'s target (:func:`plan_push` with its top surface) when the detection offers no
    grasp, inside the workspace it used: its automatic one, else the ``roi`` and ``mask`` it was given.
    ``depth``: the image it ran on (an array or a ``DepthImage``). ``None`` when it offers a grasp or has no
    target."""
    if detection.grasps or detection.target is None:
        return None
    z = np.asarray(getattr(depth, "depth", depth), dtype=np.float32)
    allowed = detection.workspace_mask
    if allowed is None and (roi is not None or mask is not None):
        allowed = workspace_mask(z.shape, roi, mask)
    return plan_push(z, camera, gripper, config, allowed=allowed, target_mask=detection.surface_mask, avoid=avoid)
