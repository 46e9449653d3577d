"""Finger footprints against the depth image, grasp depth, and the metric grasp (paper 3.1, and beyond).

The paper tests four points of the double T-beam for being inside the object, and the depth direction
separately. We sweep the *whole* finger footprints (finger_thickness along the closing axis x
finger_width along the jaw axis) down their descent to the grasp depth: for every candidate we sample the
scene height relative to the target's top plane on a grid of points along the closing line (1 mm apart)
and across the pads, projected into the depth image at the top of the descent and at the fingertip. From
that profile come, per candidate grasp depth:

* the object's width at the fingertip level (contacts where the profile drops below it),
* the jaw centre midway between the contacts (eq. 1, so closing does not push the object),
* the finger footprints: collision-free when nothing in them rises above the fingertip level,
* the floor limit: fingertips never go below the support plane.

A neighbour closer than a finger blocks a deep grasp; a shallower pinch above it is tried next.
All geometry is metric in the camera optical frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera import Camera
from .gripper import Gripper
from .results import Grasp, Rejection
from .tbeam import BeamCandidate

__all__ = ["CollisionConfig", "evaluate_candidates", "score_weights"]


@dataclass(frozen=True)
class CollisionConfig:
    """Parameters of the metric grasp evaluation.

    Attributes:
        step: sample spacing along the closing line (m).
        lanes: number of sample lanes across the pad width.
        levels: grasp depths tried, deepest first, between ``gripper.finger_depth`` and ``gripper.min_depth``.
        occupancy_tol: material counts as "above the fingertip" when this much above it (m): sensor noise.
        floor_margin: fingertips stay at least this far above the support plane (m).
        min_gap: smallest free gap between pad and object per side when approaching (m).
        max_gap: widest gap per side tried first when the space beside the object is free (m).
        max_center_shift: largest shift of the jaw centre from the T-beam centre to centre it (m).
        min_width: narrower objects (m) are not grasped: a few pixels of noise, nothing to hold.
        palm_margin: the palm footprint is grown by this for the collision check (m): calibration slack.
        slope_window, slope_max_depth: a grasp no deeper than ``slope_max_depth`` is rejected as "sloped"
            when, within ``slope_window`` outside a contact, the surface is still less than ``slope_window``
            below the contact level: the contact is on a face steeper than 45 deg from vertical (a lying
            cylinder's crest), where the squeeze pushes the pads up and off (m).
        max_approach_tilt_deg: largest angle between the approach axis and the optical axis. The depth image
            shows the approach corridor only when the camera looks along it; a steeper surface is left to
            the realignment, which turns the camera to face it (paper 3.2).
    """

    step: float = 0.001
    lanes: int = 5
    levels: int = 4
    occupancy_tol: float = 0.004
    floor_margin: float = 0.003
    min_gap: float = 0.004
    max_gap: float = 0.020
    max_center_shift: float = 0.02
    max_approach_tilt_deg: float = 30.0
    palm_margin: float = 0.005
    min_width: float = 0.003
    slope_window: float = 0.004
    slope_max_depth: float = 0.020


# Documented score: weighted mean of terms in [0, 1].
score_weights: dict[str, float] = {
    "antipodality": 0.25,  # the contour edges' normals agree with the closing line
    "centring": 0.15,      # the closing line passes near the surface centroid (less torque)
    "contact": 0.20,       # fraction of the pad width touching the object on both sides
    "depth": 0.10,         # grasp depth / deepest possible depth
    "clearance": 0.10,     # free gap beyond the pads / the preferred gap
    "width_margin": 0.20,  # 1 - width / max_opening: prefers the narrow side of an object
}


def _lift(camera: Camera, px: np.ndarray, n: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """3-D points ``(..., 3)`` where the pixel rays ``(..., 2)`` meet the plane through p0 with normal n."""
    r = np.stack([(px[..., 0] - camera.cx) / camera.fx, (px[..., 1] - camera.cy) / camera.fy,
                  np.ones(px.shape[:-1])], axis=-1)
    t = (p0 @ n) / (r @ n)
    return r * t[..., None]


def _sample(depth: np.ndarray, camera: Camera, g0: np.ndarray, cl: np.ndarray, jaw: np.ndarray, a: np.ndarray,
            s: np.ndarray, lanes: np.ndarray, ks: np.ndarray, n: np.ndarray, p0: np.ndarray, seen_k0: bool = False
            ) -> tuple[np.ndarray, np.ndarray | None]:
    """Scene heights over the top plane at the sample points ``g0 + s cl + lane jaw + k a``.

    Returns ``t`` ``(C, S, J, K)``: height relative to the top plane (m) of what the camera sees at each
    sample's pixel (``-inf`` where the depth is invalid) and, with ``seen_k0``, the
    closing-axis coordinate ``(C, S, J)`` of the seen point at the top level (NaN where invalid).
    Computed per coordinate with ``t = z (n . ray) - n . p0``: no 3-vector temporaries.
    """
    f32 = np.float32
    s32, l32, k32 = s.astype(f32), lanes.astype(f32), ks.astype(f32)

    def comp(i: int) -> np.ndarray:  # float32: millimetre geometry needs no more, and halves the traffic
        g, c, j = (x[:, i, None, None, None].astype(f32) for x in (g0, cl, jaw))
        return g + s32[None, :, None, None] * c + l32[None, None, :, None] * j + k32[:, None, None, :] * f32(a[i])
    qz = comp(2)
    with np.errstate(divide="ignore", invalid="ignore"):
        ui = np.rint(comp(0) * (f32(camera.fx) / qz) + f32(camera.cx)).astype(np.intp)
        vi = np.rint(comp(1) * (f32(camera.fy) / qz) + f32(camera.cy)).astype(np.intp)
    inside = (ui >= 0) & (ui < camera.width) & (vi >= 0) & (vi < camera.height) & (qz > 0)
    np.clip(ui, 0, camera.width - 1, out=ui)
    np.clip(vi, 0, camera.height - 1, out=vi)
    z = np.where(inside, depth[vi, ui], f32(0.0))
    # n . ray per pixel from two small tables (columns and rows).
    xs, ys = camera.rays()
    nx = (n[0] * xs).astype(f32)
    ny = (n[1] * ys + n[2]).astype(f32)
    t = z * (nx[ui] + ny[vi]) - f32(n @ p0)
    t[z <= 0] = -np.inf
    seen = None
    if seen_k0:
        z0, u0, v0 = z[..., 0], ui[..., 0], vi[..., 0]
        seen = (z0 * (cl[:, 0, None, None] * xs[u0] + cl[:, 1, None, None] * ys[v0] + cl[:, 2, None, None])
                - (g0 * cl).sum(axis=1)[:, None, None])
        seen[z0 <= 0] = np.nan
    return t, seen


def _sloped(prof: np.ndarray, s: np.ndarray, sp: float, sm: float, level: float, w: float) -> bool:
    """True when the profile just outside either contact is still within ``w`` of the contact level."""
    for lo, hi in ((sp + 0.6 * w, sp + w), (sm - w, sm - 0.6 * w)):
        seg = prof[(s >= lo) & (s <= hi)]
        seg = seg[np.isfinite(seg)]
        if seg.size and float(np.median(seg)) > level - w:
            return True
    return False


def _first_free(occ: np.ndarray) -> np.ndarray:
    """Index of the first sample where ``occ`` is False for two in a row (robust to one noisy sample)."""
    free2 = ~occ & ~np.concatenate([occ[..., 1:], np.zeros((*occ.shape[:-1], 1), bool)], axis=-1)
    any_free = free2.any(axis=-1)
    first = np.argmax(free2, axis=-1)
    return np.where(any_free, first, occ.shape[-1])


def evaluate_candidates(depth: np.ndarray, camera: Camera, cands: list[BeamCandidate], top_normal: np.ndarray,
                        top_point: np.ndarray, surface_centroid_px: tuple[float, float], gripper: Gripper,
                        support_height_of: callable | None, config: CollisionConfig = CollisionConfig()
                        ) -> tuple[list[Grasp], list[Rejection]]:
    """Turn T-beam placements into metric, collision-free grasps.

    Args:
        depth: float32 ``(H, W)`` metres, 0 = invalid (treated as free space: shadows border objects).
        cands: T-beam placements in pixels.
        top_normal, top_point: the target's top plane (camera frame, normal towards the camera).
        surface_centroid_px: ``(u, v)`` of the top surface's centroid, for the centring term.
        support_height_of: maps ``(N, 3)`` points to heights above the support plane (m), or ``None``.
    Returns:
        accepted grasps (unsorted) and rejections with reasons.
    """
    if not cands:
        return [], []
    n = top_normal / np.linalg.norm(top_normal)
    a = -n  # approach: from the gripper into the scene
    if a[2] < math.cos(math.radians(config.max_approach_tilt_deg)):
        return [], [Rejection(c.center, _ang(c), "too_tilted") for c in cands]
    cen_px = np.array([c.center for c in cands], dtype=np.float64)
    dir_px = np.array([c.direction for c in cands], dtype=np.float64)
    g0 = _lift(camera, cen_px, n, top_point)  # (C, 3) on the top plane
    g1 = _lift(camera, cen_px + 5.0 * dir_px, n, top_point)
    cl = g1 - g0
    cl /= np.linalg.norm(cl, axis=1, keepdims=True)  # closing axis, in the top plane
    jaw = np.cross(a, cl)  # columns (closing, jaw, approach) right-handed: closing x jaw = approach
    palm_c, palm_j = gripper.palm_size
    half = max(gripper.max_opening / 2.0 + gripper.finger_thickness + 0.006, palm_c / 2.0 + config.palm_margin)
    s = np.arange(-half, half + 1e-9, config.step)  # (S,)
    pad_lanes = np.linspace(-gripper.finger_width / 2.0, gripper.finger_width / 2.0, config.lanes)
    # Extra lanes under the palm, which is wider than the pads along the jaw axis.
    extra = np.linspace(gripper.finger_width / 2.0, palm_j / 2.0, 3)[1:]
    if support_height_of is not None:
        h_top = support_height_of(g0)  # (C,)
    else:
        h_top = np.full(len(cands), np.inf)
    d_max = np.minimum(gripper.finger_depth, h_top - config.floor_margin)
    # Sample points (C, S, J, K): along the closing line, across the pads, at the top and at depth d_max.
    # Descent levels: the top, then every grasp depth tried (each level's fingertip projection is sampled
    # at its own depth, so space occluded only deeper down does not block a shallower pinch).
    fr = np.linspace(1.0, 0.0, config.levels)  # deepest first
    depths = gripper.min_depth + fr[None, :] * (np.maximum(d_max, gripper.min_depth) - gripper.min_depth)[:, None]
    ks = np.concatenate([np.zeros((len(cands), 1)), depths], axis=1)  # (C, 1 + L)
    t_pad, s_seen = _sample(depth, camera, g0, cl, jaw, a, s, pad_lanes, ks, n, top_point, seen_k0=True)
    t_ext, _ = _sample(depth, camera, g0, cl, jaw, a, s, np.concatenate([extra, -extra]), ks[:, :1], n,
                          top_point)
    # Width and contacts from what lies under the top-plane samples (the camera sees down the descent);
    # finger collisions from both the top and the fingertip projections (occluded space counts as full).
    prof_lane = t_pad[..., 0]  # (C, S, J)
    prof = prof_lane.max(axis=2)  # (C, S)
    t_padmax = t_pad.max(axis=2)  # (C, S, K)
    # The palm's underside sweeps the whole palm footprint at finger_length above the fingertips.
    palm_in = np.abs(s) <= palm_c / 2.0
    palm_top = np.where(palm_in[None], np.maximum(prof, t_ext[..., 0].max(axis=2)), -np.inf).max(axis=1)  # (C,)
    # ... and sampled at the palm underside itself for every depth tried: a tall wall seen obliquely shows
    # only its inner face where the top-plane projection lands, far below its rim (5 mm grid, 5 mm margin:
    # the palm meets walls and whole objects, not specks).
    sp3 = s[np.abs(s) <= palm_c / 2.0 + config.palm_margin][::5]
    rim = palm_j / 2.0 + config.palm_margin
    pl = np.linspace(-rim, rim, 5)
    t_pl, _ = _sample(depth, camera, g0, cl, jaw, a, sp3, pl, depths - gripper.finger_length, n, top_point)
    palm_lvl = t_pl.max(axis=(1, 2))  # (C, L)
    i0 = len(s) // 2
    grasps: list[Grasp] = []
    rejections: list[Rejection] = []
    dpref = gripper.clearance / 2.0
    for ci, cand in enumerate(cands):
        if not np.isfinite(d_max[ci]) or d_max[ci] < gripper.min_depth:
            rejections.append(Rejection(cand.center, _ang(cand), "too_shallow"))
            continue
        reason = "too_shallow"
        for li in range(config.levels):
            d = float(depths[ci, li])
            prof_col = np.maximum(t_padmax[ci, :, 0], t_padmax[ci, :, 1 + li])  # (S,) top and this fingertip
            level = -d + config.occupancy_tol
            palm_level = -d + gripper.finger_length - config.occupancy_tol
            if palm_top[ci] > palm_level or palm_lvl[ci, li] > palm_level:
                reason = "collision"  # the palm would hit something standing above the target
                continue
            occ = prof[ci] > level
            if not occ[i0 - 1:i0 + 2].any():
                reason = "no_antipodal"  # nothing under the beam centre at this level
                continue
            jp = i0 + _first_free(occ[i0:])
            jm = i0 - _first_free(occ[:i0 + 1][::-1])
            if jp >= len(s) or jm < 0:
                reason = "too_wide"
                continue
            sp, sm = s[jp] - config.step / 2.0, s[jm] + config.step / 2.0
            # Contacts at the outermost seen material of the occupied run (see s_seen above).
            lane_occ_ = prof_lane[ci] > level
            seen_p = np.where(lane_occ_[i0:jp], s_seen[ci, i0:jp], np.nan)
            seen_m = np.where(lane_occ_[jm + 1:i0 + 1], s_seen[ci, jm + 1:i0 + 1], np.nan)
            if np.isfinite(seen_p).any():
                sp = min(sp, float(np.nanmax(seen_p)))
            if np.isfinite(seen_m).any():
                sm = max(sm, float(np.nanmin(seen_m)))
            width = sp - sm
            if width < config.min_width:
                reason = "no_antipodal"  # a speck, not an object between the fingers
                continue
            if d <= config.slope_max_depth and _sloped(prof[ci], s, sp, sm, level, config.slope_window):
                reason = "sloped"
                continue
            if width + 2 * config.min_gap > gripper.max_opening:
                reason = "too_wide"
                continue
            mid = 0.5 * (sp + sm)
            if abs(mid) > config.max_center_shift:
                reason = "too_wide"
                continue
            # Pads: open as wide as the free space and the stroke allow (up to max_gap per side: slack for
            # calibration error, the dominant fault), then the preferred gap, then the smallest one.
            room = (gripper.max_opening - width) / 2.0
            ok_gap = None
            for gap in (min(config.max_gap, room), min(dpref, room), config.min_gap):
                lo_p, hi_p = sp + gap, sp + gap + gripper.finger_thickness
                lo_m, hi_m = sm - gap - gripper.finger_thickness, sm - gap
                in_p = (s >= lo_p) & (s <= hi_p)
                in_m = (s >= lo_m) & (s <= hi_m)
                if not (prof_col[in_p] > -d).any() and not (prof_col[in_m] > -d).any():
                    ok_gap = gap
                    break
            if ok_gap is None:
                reason = "collision"
                continue
            # Contact: lanes in which the object reaches within 2 mm of both contacts.
            near_p = (s > sp - 0.003) & (s < sp)
            near_m = (s < sm + 0.003) & (s > sm)
            lane_occ = prof_lane[ci] > level
            contact = float(np.mean(lane_occ[near_p].any(axis=0) & lane_occ[near_m].any(axis=0)))
            centre = g0[ci] + mid * cl[ci] + d * a
            opening = width + 2 * ok_gap
            rot = np.stack([cl[ci], jaw[ci], a], axis=1)
            contacts = np.stack([centre + (sm - mid) * cl[ci], centre + (sp - mid) * cl[ci]])
            cpx = camera.project(g0[ci] + mid * cl[ci])
            dc = np.asarray(surface_centroid_px) - cpx
            dpx = np.asarray(cand.direction)
            perp = abs(dc[0] * dpx[1] - dc[1] * dpx[0]) * (np.linalg.norm(centre) / camera.fx)
            terms = {
                "antipodality": float(np.clip((cand.antipodality - 0.94) / 0.06, 0.0, 1.0)),
                "centring": float(max(0.0, 1.0 - perp / max(gripper.finger_width, 1e-3))),
                "contact": contact,
                "depth": float(d / gripper.finger_depth),
                "clearance": float(min(1.0, ok_gap / max(dpref, 1e-6))),
                "width_margin": float(max(0.0, 1.0 - width / gripper.max_opening)),
            }
            score = sum(score_weights[k] * v for k, v in terms.items())
            grasps.append(Grasp(position=centre, rotation=rot, width=float(width), opening=float(opening),
                                depth=float(d), score=float(score), pixel=(float(cpx[0]), float(cpx[1])),
                                contacts=contacts))
            break
        else:
            rejections.append(Rejection(cand.center, _ang(cand), reason))
    return grasps, rejections


def _ang(c: BeamCandidate) -> float:
    return math.atan2(c.direction[1], c.direction[0])
