"""Finger footprints against the depth image, grasp depth, and the metric grasp (paper 3.1, and beyond).

The paper tests four points of the double T-beam for being inside the object, and the depth direction
separately. We sweep the *whole* finger footprints (finger_thickness along the closing axis x
finger_width along the jaw axis) down their descent to the grasp depth: for every candidate we sample the
scene height relative to the target's top plane on a grid of points along the closing line (1 mm apart)
and across the pads, projected into the depth image at the top of the descent and at the fingertip. From
that profile come, per candidate grasp depth:

* the object's width at the fingertip level (contacts where the profile drops below it),
* the jaw centre midway between the contacts (eq. 1, so closing does not push the object),
* the finger footprints: collision-free when nothing in them, grown by ``pad_margin``, rises above the
  fingertip level,
* the floor limit: fingertips never go below the support plane.

A neighbour closer than a finger blocks a deep grasp; a shallower pinch above it is tried next.
Invalid depth is free space (the projector shadows border every object), except inside the top surface's
convex hull, where :func:`unknown_as_top` puts the top's plane (lost depth biting into an object).
All geometry is metric in the camera optical frame.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import cast

import cv2
import numpy as np

from ._linalg import cross3
from ._native import dispatch
from .camera import Camera, cached_rays
from .depthprep import MAX_DEPTH
from .gripper import Gripper
from .results import Grasp, Rejection
from .surface import Surface
from .tbeam import BeamCandidate

__all__ = ["CollisionConfig", "evaluate_candidates", "score_weights", "support_as_plane", "unknown_as_top"]


@dataclass(frozen=True)
class CollisionConfig:
    """Parameters of the metric grasp evaluation.

    Attributes:
        step: sample spacing along the closing line (m).
        lanes: number of sample lanes across the pad width.
        levels: grasp depths tried, deepest first, between ``gripper.finger_depth`` and ``gripper.min_depth``.
        occupancy_tol: material counts as "above the fingertip" when this much above it (m): sensor noise.
        floor_margin: fingertips stay at least this far above the support plane (m): thin parts lying flat
            (8-9 mm) are held below their widest line only this near the support (the support plane is fit
            to thousands of points, far more accurately than one pixel's noise).
        support_noise: depth readings less than this above the support plane are the support itself (sensor
            noise: 3.5 sigma of the Kinect model at 0.7 m; below the target's ``min_height``), read as lying
            on its plane, so that noise does not block fingertips placed ``floor_margin`` above it (m); 0
            disables.
        min_gap: smallest free gap between pad and object per side when approaching (m).
        max_gap: widest gap per side tried first when the space beside the object is free (m).
        max_centre_shift: largest shift of the jaw centre from the T-beam centre to centre it (m).
        min_width: narrower objects (m) are not grasped: a few pixels of noise, nothing to hold.
        palm_margin: the palm footprint is grown by this for the collision check (m): calibration slack.
        pad_margin: the pad footprints are grown by this on every side for the free-space check (m): about
            a pixel at the 0.5 m view (0.85 mm). Each sample reads its nearest pixel, so without it a
            neighbour's edge less than a pixel beyond a pad's corner can go unseen, and the pad clips it on the
            way down. 0 checks the bare footprint.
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
    floor_margin: float = 0.0015
    support_noise: float = 0.005
    min_gap: float = 0.004
    max_gap: float = 0.020
    max_centre_shift: float = 0.02
    max_approach_tilt_deg: float = 30.0
    palm_margin: float = 0.005
    pad_margin: float = 0.001
    min_width: float = 0.003
    slope_window: float = 0.004
    slope_max_depth: float = 0.020

    @property
    def max_center_shift(self) -> float:
        """Deprecated spelling of :attr:`max_centre_shift`."""
        warnings.warn(
            "CollisionConfig.max_center_shift is deprecated: use max_centre_shift", DeprecationWarning, stacklevel=2
        )
        return self.max_centre_shift


# Documented score: weighted mean of terms in [0, 1].
score_weights: dict[str, float] = {
    "antipodality": 0.25,  # the contour edges' normals agree with the closing line
    "centring": 0.15,  # the closing line passes near the surface centroid (less torque)
    "contact": 0.20,  # fraction of the pad width touching the object on both sides
    "depth": 0.10,  # grasp depth / deepest possible depth
    "clearance": 0.10,  # free gap beyond the pads / the preferred gap
    "width_margin": 0.20,  # 1 - width / max_opening: prefers the narrow side of an object
}


def _sample(
    depth: np.ndarray,
    camera: Camera,
    g0: np.ndarray,
    cl: np.ndarray,
    jaw: np.ndarray,
    a: np.ndarray,
    s: np.ndarray,
    lanes: np.ndarray,
    ks: np.ndarray,
    n: np.ndarray,
    p0: np.ndarray,
    seen_k0: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Scene heights over the top plane at the sample points ``g0 + s cl + lane jaw + k a``.

    Returns ``t`` ``(C, K, J, S)``: height relative to the top plane (m) of what the camera sees at each
    sample's pixel (``-inf`` where the depth is invalid) and, with ``seen_k0``, the
    closing-axis coordinate ``(C, J, S)`` of the seen point at the first level (NaN where invalid).
    Computed per coordinate with ``t = z (n . ray) - n . p0``: no 3-vector temporaries. The long closing
    axis is the last (contiguous) one, so every numpy loop runs over S samples, not over 1-5 levels.
    """
    f32 = np.float32
    s32, l32, k32 = s.astype(f32), lanes.astype(f32), ks.astype(f32)

    def comp(i: int) -> np.ndarray:  # float32: millimetre geometry needs no more, and halves the traffic
        g, c, j = (x[:, i, None, None, None].astype(f32) for x in (g0, cl, jaw))
        return g + s32[None, None, None, :] * c + l32[None, None, :, None] * j + k32[:, :, None, None] * f32(a[i])

    qz = comp(2)
    h, w = depth.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        r = f32(camera.fx) / qz
        x = comp(0)
        x *= r
        x += f32(camera.cx)
        np.rint(x, out=x)
        if camera.fy != camera.fx:
            r = f32(camera.fy) / qz
        y = comp(1)
        y *= r
        y += f32(camera.cy)
        np.rint(y, out=y)
    outside = ~((x >= 0) & (x < w) & (y >= 0) & (y < h) & (qz > 0))
    ui, vi = x.astype(np.intp), y.astype(np.intp)
    ui[outside] = 0
    vi[outside] = 0
    flat = vi * w
    flat += ui
    z = depth.ravel().take(flat)
    z[outside] = 0.0
    # n . ray per pixel from two small tables (columns and rows).
    xs, ys = cached_rays(camera)
    t = (n[0] * xs).astype(f32).take(ui)
    t += (n[1] * ys + n[2]).astype(f32).take(vi)
    t *= z
    t -= f32(n @ p0)
    t[z <= 0] = -np.inf
    seen = None
    if seen_k0:
        z0, u0, v0 = z[:, 0], ui[:, 0], vi[:, 0]
        seen = (
            z0 * (cl[:, 0, None, None] * xs[u0] + cl[:, 1, None, None] * ys[v0] + cl[:, 2, None, None])
            - (g0 * cl).sum(axis=1)[:, None, None]
        )
        seen[z0 <= 0] = np.nan
    return t, seen


def _first_free(occ: np.ndarray) -> np.ndarray:
    """Index of the first sample where ``occ`` is False for two in a row (robust to one noisy sample)."""
    free2 = ~occ & ~np.concatenate([occ[..., 1:], np.zeros((*occ.shape[:-1], 1), bool)], axis=-1)
    any_free = free2.any(axis=-1)
    first = np.argmax(free2, axis=-1)
    return np.where(any_free, first, occ.shape[-1])


# Failure reasons of one grasp depth, in the order the checks run (code 0 = accepted).
_REASONS = ("ok", "collision", "no_antipodal", "too_wide", "sloped")
_OK, _COLLISION, _NO_ANTIPODAL, _TOO_WIDE, _SLOPED = range(5)


@dataclass(frozen=True)
class _Levels:
    """Every candidate at every grasp depth, ``(C, L)``: failure code, contacts and jaw placement.

    ``first[c]`` is the deepest accepted depth index (-1: none); ``contact[c]`` the pad contact fraction
    there. ``sp``/``sm`` are the contacts on the closing axis (m from the beam centre), ``gap`` the pad gap.
    ``code`` is final up to ``first[c]`` (deeper depths are not tried once one is accepted) and at every
    depth of a candidate without any accepted one.
    """

    code: np.ndarray
    first: np.ndarray
    sp: np.ndarray
    sm: np.ndarray
    width: np.ndarray
    mid: np.ndarray
    gap: np.ndarray
    contact: np.ndarray


def _window_median(prof: np.ndarray, s: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.median`` of the finite ``prof[c, lo <= s <= hi]`` for every ``(c, l)`` window, and where defined.

    ``prof (C, S)`` over the sorted samples ``s (S,)``; ``lo, hi (C, L)``. The windows are short runs of
    samples: gather each run, then take its median with the same float32 arithmetic as ``np.median``.
    """
    i_lo = np.searchsorted(s, lo, "left")
    i_hi = np.searchsorted(s, hi, "right")  # window = samples [i_lo, i_hi)
    m = max(1, int((i_hi - i_lo).max(initial=0)))
    idx = i_lo[..., None] + np.arange(m)
    vals = prof[np.arange(len(prof))[:, None, None], np.minimum(idx, len(s) - 1)]  # (C, L, m)
    use = (idx < i_hi[..., None]) & np.isfinite(vals)
    k = use.sum(axis=-1)
    srt = np.sort(np.where(use, vals, np.inf), axis=-1)
    hi_v = np.take_along_axis(srt, np.minimum(k // 2, m - 1)[..., None], axis=-1)[..., 0]
    lo_v = np.take_along_axis(srt, np.maximum(k // 2 - 1, 0)[..., None], axis=-1)[..., 0]
    with np.errstate(invalid="ignore", over="ignore"):
        med = np.where(k % 2 == 1, hi_v, (lo_v + hi_v) / prof.dtype.type(2))
    return med, k > 0


def _levels(
    s: np.ndarray,
    prof: np.ndarray,
    prof_lane: np.ndarray,
    s_seen: np.ndarray,
    fingertip: Callable[[np.ndarray, int], np.ndarray],
    palm_top: np.ndarray,
    palm_lvl: np.ndarray,
    depths: np.ndarray,
    live: np.ndarray,
    gripper: Gripper,
    config: CollisionConfig,
) -> _Levels:
    """The grasp-depth checks for all candidates and depths at once (vectorised over ``(C, L)``).

    Arrays: ``s (S,)`` closing-axis samples (m); ``prof (C, S)`` and ``prof_lane (C, J, S)`` heights over
    the top plane under the top-level samples; ``s_seen (C, J, S)`` closing coordinate of the seen point;
    ``palm_top (C,)`` and ``palm_lvl (C, L)`` highest material under the palm; ``depths (C, L)`` grasp
    depths (m); ``live (C,)`` the candidates to decide. ``fingertip(idx, l)`` gives ``(len(idx), S)``, the
    highest pad sample at depth ``l`` of candidates ``idx``: the pad footprints are sampled only for the
    depths that pass every other check, deepest first, until one is accepted (the sampling is per
    candidate, so this is the same result as sampling everything, for a fraction of the cost).
    The checks, in order: palm collision, material under the beam centre, an edge on both sides
    (:func:`_contacts`), a non-speck width, no sloped contact on a shallow pinch, the stroke and centre shift
    (:func:`_fit_checks`), a free pad footprint at the widest gap that fits (:func:`_pad_gaps`). Comparisons
    against heights use the heights' dtype, exactly like a scalar comparison would.
    """
    code = np.full(depths.shape, _OK, np.int8)
    sp, sm, lane_occ = _contacts(code, s, prof, prof_lane, s_seen, palm_top, palm_lvl, depths, gripper, config)
    width, mid = _fit_checks(code, s, prof, sp, sm, depths, gripper, config)
    gap, first = _pad_gaps(code, s, prof, fingertip, sp, sm, width, depths, live, gripper, config)
    return _Levels(code, first, sp, sm, width, mid, gap, _pad_contact(lane_occ, s, sp, sm, first))


def _mark(code: np.ndarray, cond: np.ndarray, c: int) -> None:
    """Record failure ``c`` where ``cond`` holds and no earlier check failed (in place)."""
    code[(code == _OK) & cond] = c


def _contacts(
    code: np.ndarray,
    s: np.ndarray,
    prof: np.ndarray,
    prof_lane: np.ndarray,
    s_seen: np.ndarray,
    palm_top: np.ndarray,
    palm_lvl: np.ndarray,
    d: np.ndarray,
    gripper: Gripper,
    config: CollisionConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The palm, beam-centre and edge checks (failures marked in ``code (C, L)``) and the contacts: ``sp, sm
    (C, L)`` on the closing axis (m) and the occupied lanes ``(C, L, J, S)`` at each fingertip level (arrays
    as in :func:`_levels`)."""
    S = len(s)
    i0 = S // 2
    level = -d + config.occupancy_tol  # (C, L) fingertip level over the top plane
    lv_h = level.astype(prof.dtype)[..., None]
    palm_level = -d + gripper.finger_length - config.occupancy_tol
    fail = (palm_top[:, None] > palm_level.astype(palm_top.dtype)) | (palm_lvl > palm_level.astype(palm_lvl.dtype))
    code[fail] = _COLLISION
    occ = prof[:, None, :] > lv_h  # (C, L, S)
    _mark(code, ~occ[..., i0 - 1 : i0 + 2].any(axis=-1), _NO_ANTIPODAL)
    jp = i0 + _first_free(occ[..., i0:])
    jm = i0 - _first_free(occ[..., : i0 + 1][..., ::-1])
    _mark(code, (jp >= S) | (jm < 0), _TOO_WIDE)
    jp_c, jm_c = np.minimum(jp, S - 1), np.maximum(jm, 0)
    sp = s[jp_c] - config.step / 2.0
    sm = s[jm_c] + config.step / 2.0
    # Contacts at the outermost seen material of the occupied run.
    lane_occ = prof_lane[:, None] > lv_h[..., None]  # (C, L, J, S)
    r = np.arange(S)
    seen = lane_occ & np.isfinite(s_seen)[:, None]
    s_seen_b = s_seen[:, None]
    # Selected values are finite, so "any selected" is "max > -inf" (and "min < inf").
    far_p = np.where(seen & ((r >= i0) & (r < jp[..., None]))[:, :, None], s_seen_b, -np.inf).max(axis=(-2, -1))
    far_m = np.where(seen & ((r > jm[..., None]) & (r <= i0))[:, :, None], s_seen_b, np.inf).min(axis=(-2, -1))
    sp = np.where(far_p > -np.inf, np.minimum(sp, far_p), sp)
    sm = np.where(far_m < np.inf, np.maximum(sm, far_m), sm)
    return sp, sm, lane_occ


def _fit_checks(
    code: np.ndarray,
    s: np.ndarray,
    prof: np.ndarray,
    sp: np.ndarray,
    sm: np.ndarray,
    d: np.ndarray,
    gripper: Gripper,
    config: CollisionConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """The width, slope, stroke and centre-shift checks between the contacts ``sp, sm (C, L)`` (failures
    marked in ``code``); returns the width and the jaw centre on the closing axis ``(C, L)`` (m)."""
    level = -d + config.occupancy_tol
    width = sp - sm
    _mark(code, width < config.min_width, _NO_ANTIPODAL)
    # Sloped: just outside either contact the surface is still within slope_window of the contact level.
    w = config.slope_window
    sloped = np.zeros(d.shape, bool)
    for lo, hi in ((sp + 0.6 * w, sp + w), (sm - w, sm - 0.6 * w)):
        med, has = _window_median(prof, s, lo, hi)
        sloped |= has & (med.astype(np.float64) > level - w)
    _mark(code, (d <= config.slope_max_depth) & sloped, _SLOPED)
    mid = 0.5 * (sp + sm)
    _mark(code, (width + 2 * config.min_gap > gripper.max_opening) | (np.abs(mid) > config.max_centre_shift), _TOO_WIDE)
    return width, mid


def _pad_gaps(
    code: np.ndarray,
    s: np.ndarray,
    prof: np.ndarray,
    fingertip: Callable[[np.ndarray, int], np.ndarray],
    sp: np.ndarray,
    sm: np.ndarray,
    width: np.ndarray,
    d: np.ndarray,
    live: np.ndarray,
    gripper: Gripper,
    config: CollisionConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """The pad footprints, deepest depth first per candidate: the gap per side ``(C, L)`` (m, NaN where not
    tried or blocked) and the deepest accepted depth index ``(C,)`` (-1: none); blocked pads are marked in
    ``code``. The pads open as wide as the free space and the stroke allow (up to ``max_gap`` per side: slack
    for calibration error, the dominant fault), else the preferred gap, else the smallest one. Each footprint
    is grown by ``pad_margin`` on every side (``fingertip`` also samples the lanes beyond the side edges)."""
    room = (gripper.max_opening - width) / 2.0
    dpref = gripper.clearance / 2.0
    ft = gripper.finger_thickness
    pm = config.pad_margin
    gap = np.full(d.shape, np.nan)
    first = np.full(len(d), -1)
    todo = live.copy()
    for li in range(d.shape[1]):
        idx = np.nonzero(todo & (code[:, li] == _OK))[0]
        if not idx.size:
            continue
        col = np.maximum(prof[idx], fingertip(idx, li))  # (n, S): top and this fingertip
        blocked = col > (-d[idx, li]).astype(col.dtype)[:, None]
        sp_i, sm_i, room_i = sp[idx, li], sm[idx, li], room[idx, li]
        g_i = np.full(idx.size, np.nan)
        for g in (np.minimum(config.max_gap, room_i), np.minimum(dpref, room_i), np.full(idx.size, config.min_gap)):
            lo_p, lo_m = sp_i + g, sm_i - g
            # Each pad's closing-axis extent, grown by the margin on both faces.
            in_p = (s >= (lo_p - pm)[:, None]) & (s <= (lo_p + ft + pm)[:, None])
            in_m = (s >= (lo_m - ft - pm)[:, None]) & (s <= (lo_m + pm)[:, None])
            free = ~(blocked & in_p).any(axis=-1) & ~(blocked & in_m).any(axis=-1)
            g_i = np.where(np.isnan(g_i) & free, g, g_i)
        found = ~np.isnan(g_i)
        gap[idx, li] = g_i
        code[idx[~found], li] = _COLLISION
        first[idx[found]] = li
        todo[idx[found]] = False
    return gap, first


def _pad_contact(lane_occ: np.ndarray, s: np.ndarray, sp: np.ndarray, sm: np.ndarray, first: np.ndarray) -> np.ndarray:
    """The pad contact fraction ``(C,)`` at the accepted depth (0 without one): the share of lanes in which
    the object reaches within 3 mm of both contacts."""
    ci = np.nonzero(first >= 0)[0]
    contact = np.zeros(len(first))
    if ci.size:
        li = first[ci]
        lo_c = lane_occ[ci, li]  # (A, J, S)
        sp_a, sm_a = sp[ci, li][:, None], sm[ci, li][:, None]
        near_p = (s > sp_a - 0.003) & (s < sp_a)
        near_m = (s < sm_a + 0.003) & (s > sm_a)
        both = (lo_c & near_p[:, None]).any(axis=2) & (lo_c & near_m[:, None]).any(axis=2)
        contact[ci] = both.mean(axis=1)
    return contact


@dataclass(frozen=True)
class _Geometry:
    """The sampling frame of one batch of C candidates (camera optical frame, metres).

    ``g0, cl, jaw (C, 3)``: beam centres on the top plane, closing and jaw axes; ``a (3,)``: approach;
    ``n, p0``: the top plane; ``lay``: the sample layout; ``depths (C, L)`` grasp depths tried, deepest
    first; ``live (C,)`` the candidates with room for a grasp.
    """

    depth: np.ndarray
    camera: Camera
    g0: np.ndarray
    cl: np.ndarray
    jaw: np.ndarray
    a: np.ndarray
    n: np.ndarray
    p0: np.ndarray
    lay: _Layout
    depths: np.ndarray
    live: np.ndarray


@dataclass(frozen=True)
class _Layout:
    """Where the footprints are sampled, in the gripper frame (m): the same for every batch of a gripper.

    ``s (S,)`` along the closing axis (1 ``step`` apart, beyond the opened pads and the palm); ``pad (J,)``
    lanes across the pads and ``ext (E,)`` the palm's extra lanes (it is wider than the pads); ``palm_in
    (S,)`` the samples under the palm; ``sp3 (S3,)``, ``pl (P,)``: the palm underside's 5 mm grid with a
    5 mm margin (the palm meets walls and whole objects, not specks); ``depth_fractions (L,)`` the grasp depths as
    fractions of the deepest, deepest first; ``rim (R,)`` the lanes ``pad_margin`` beyond the pads' side
    edges (empty without a margin). Read-only: cached per gripper and configuration.
    """

    s: np.ndarray
    pad: np.ndarray
    ext: np.ndarray
    palm_in: np.ndarray
    sp3: np.ndarray
    pl: np.ndarray
    depth_fractions: np.ndarray
    rim: np.ndarray


@functools.lru_cache(maxsize=32)
def _layout(gripper: Gripper, config: CollisionConfig) -> _Layout:
    """The :class:`_Layout` of a gripper and configuration (both frozen, so the cache key is their values)."""
    palm_c, palm_j = gripper.palm_size
    half = max(gripper.max_opening / 2.0 + gripper.finger_thickness + 0.006, palm_c / 2.0 + config.palm_margin)
    s = np.arange(-half, half + 1e-9, config.step)
    pad = np.linspace(-gripper.finger_width / 2.0, gripper.finger_width / 2.0, config.lanes)
    extra = np.linspace(gripper.finger_width / 2.0, palm_j / 2.0, 3)[1:]
    rim = palm_j / 2.0 + config.palm_margin
    pad_rim = gripper.finger_width / 2.0 + config.pad_margin
    lay = _Layout(
        s,
        pad,
        np.concatenate([extra, -extra]),
        np.abs(s) <= palm_c / 2.0,
        np.ascontiguousarray(s[np.abs(s) <= palm_c / 2.0 + config.palm_margin][::5]),
        np.linspace(-rim, rim, 5),
        np.linspace(1.0, 0.0, config.levels),
        np.array([-pad_rim, pad_rim]) if config.pad_margin > 0 else np.zeros(0),
    )
    for a in vars(lay).values():
        a.flags.writeable = False
    return lay


def _frame(
    camera: Camera, cen_px: np.ndarray, dir_px: np.ndarray, n: np.ndarray, p0: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Beam centres ``g0``, closing axes ``cl`` and jaw axes ``(C, 3)`` of T-beam placements at pixels
    ``cen_px (C, 2)`` closing along ``dir_px (C, 2)``, on the top plane through ``p0`` with unit normal ``n``
    (towards the camera). The columns (closing, jaw, approach = -n) are right-handed."""
    g0 = camera.pixels_on_plane(cen_px, n, p0)  # (C, 3) on the top plane
    cl = camera.pixels_on_plane(cen_px + 5.0 * dir_px, n, p0) - g0
    cl /= np.linalg.norm(cl, axis=1, keepdims=True)  # closing axis, in the top plane
    return g0, cl, cross3(-n, cl)  # closing x jaw = approach


def _depths(d_max: np.ndarray, gripper: Gripper, lay: _Layout) -> tuple[np.ndarray, np.ndarray]:
    """Grasp depths ``(C, L)`` tried (m, deepest first, down to ``d_max (C,)``) and whether a candidate has
    room for a grasp at all (``d_max >= gripper.min_depth``)."""
    depths = (
        gripper.min_depth
        + lay.depth_fractions[None, :] * (np.maximum(d_max, gripper.min_depth) - gripper.min_depth)[:, None]
    )
    return depths, np.isfinite(d_max) & (d_max >= gripper.min_depth)


def _levels_numpy(geo: _Geometry, gripper: Gripper, config: CollisionConfig) -> _Levels:
    """Sample the footprints and run the grasp-depth checks with numpy: the reference path."""
    depth, camera, g0, cl, jaw, a, n, top_point, s = (
        geo.depth,
        geo.camera,
        geo.g0,
        geo.cl,
        geo.jaw,
        geo.a,
        geo.n,
        geo.p0,
        geo.lay.s,
    )
    pad_lanes, depths = geo.lay.pad, geo.depths
    at_top = np.zeros((len(g0), 1))  # the top level, k = 0
    t_pad, s_seen = _sample(depth, camera, g0, cl, jaw, a, s, pad_lanes, at_top, n, top_point, seen_k0=True)
    t_ext, _ = _sample(depth, camera, g0, cl, jaw, a, s, geo.lay.ext, at_top, n, top_point)

    def fingertip(idx: np.ndarray, li: int) -> np.ndarray:
        t, _ = _sample(
            depth, camera, g0[idx], cl[idx], jaw[idx], a, s, pad_lanes, depths[idx, li : li + 1], n, top_point
        )
        tip = t[:, 0].max(axis=1)  # (n, S): the highest of the pad lanes
        if geo.lay.rim.size:  # the lanes beyond the pads' side edges, at the top and at the fingertip
            k = np.concatenate([np.zeros((idx.size, 1)), depths[idx, li : li + 1]], axis=1)
            t, _ = _sample(depth, camera, g0[idx], cl[idx], jaw[idx], a, s, geo.lay.rim, k, n, top_point)
            tip = np.maximum(tip, t.max(axis=(1, 2)))
        return tip

    # Width and contacts from what lies under the top-plane samples (the camera sees down the descent);
    # finger collisions from both the top and the fingertip projections (occluded space counts as full).
    prof_lane = t_pad[:, 0]  # (C, J, S)
    prof = prof_lane.max(axis=1)  # (C, S)
    # The palm's underside sweeps the whole palm footprint at finger_length above the fingertips.
    palm_top = np.where(geo.lay.palm_in[None], np.maximum(prof, t_ext[:, 0].max(axis=1)), -np.inf).max(axis=1)  # (C,)
    # ... and sampled at the palm underside itself for every depth tried: a tall wall seen obliquely shows
    # only its inner face where the top-plane projection lands, far below its rim.
    sp3, pl = geo.lay.sp3, geo.lay.pl
    t_pl, _ = _sample(depth, camera, g0, cl, jaw, a, sp3, pl, depths - gripper.finger_length, n, top_point)
    palm_lvl = t_pl.max(axis=(2, 3))  # (C, L)
    assert s_seen is not None  # sampled with seen_k0
    return _levels(s, prof, prof_lane, s_seen, fingertip, palm_top, palm_lvl, depths, geo.live, gripper, config)


def _levels_c(geo: _Geometry, gripper: Gripper, config: CollisionConfig, kernel: ModuleType) -> _Levels:
    """:func:`_levels_numpy` in the compiled kernel: the same operations in the same order, bit-identical
    (tests/test_ccollision.py), per candidate, sampling only what the checks read."""
    f32, f64 = np.float32, np.float64
    cam, n = geo.camera, geo.n
    z = np.ascontiguousarray(geo.depth)  # float32 (the caller's check)
    xs, ys = cached_rays(cam)
    tx = (n[0] * xs).astype(f32)
    ty = (n[1] * ys + n[2]).astype(f32)
    camv = np.array([cam.fx, cam.fy, cam.cx, cam.cy, f32(n @ geo.p0)], f32)
    g0, cl, jaw = (np.ascontiguousarray(x, f64) for x in (geo.g0, geo.cl, geo.jaw))
    gcl = (g0 * cl).sum(axis=1)
    lay = geo.lay
    depths = np.ascontiguousarray(geo.depths, f64)
    w = config.slope_window
    par = np.array(
        [
            config.occupancy_tol,
            gripper.finger_length,
            config.step / 2.0,
            config.min_width,
            w,
            0.6 * w,
            config.slope_max_depth,
            2 * config.min_gap,
            gripper.max_opening,
            config.max_centre_shift,
            config.max_gap,
            gripper.clearance / 2.0,
            gripper.finger_thickness,
            config.min_gap,
            config.pad_margin,
        ],
        f64,
    )
    shape = depths.shape
    code = np.empty(shape, np.int8)
    first = np.empty(len(g0), np.int64)
    sp, sm, width, mid, gap = (np.empty(shape) for _ in range(5))
    contact = np.empty(len(g0))
    kernel.levels(
        z,
        tx,
        ty,
        np.ascontiguousarray(xs, f64),
        np.ascontiguousarray(ys, f64),
        camv,
        g0,
        cl,
        jaw,
        gcl,
        np.ascontiguousarray(geo.a, f64),
        lay.s,
        lay.pad,
        lay.ext,
        lay.palm_in.view(np.uint8),
        lay.sp3,
        lay.pl,
        depths,
        depths - gripper.finger_length,
        geo.live.astype(np.uint8),
        par,
        code,
        first,
        sp,
        sm,
        width,
        mid,
        gap,
        contact,
        lay.rim,
    )
    return _Levels(code, first, sp, sm, width, mid, gap, contact)


def _levels_reference(*, geo: _Geometry, gripper: Gripper, config: CollisionConfig) -> _Levels:
    return _levels_numpy(geo, gripper, config)


def _levels_compiled(ext: ModuleType, *, geo: _Geometry, gripper: Gripper, config: CollisionConfig) -> _Levels | None:
    """collision.c ``levels`` (same bits: it works on float32 depth)."""
    return _levels_c(geo, gripper, config, ext) if geo.depth.dtype == np.float32 else None


_levels_dispatch = dispatch("collision.levels", _levels_reference, _levels_compiled)


def unknown_as_top(z: np.ndarray, cam: Camera, surf: Surface, box: tuple[int, int, int, int]) -> np.ndarray:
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


def _support_as_plane_numpy(
    *, z: np.ndarray, cam: Camera, normal: np.ndarray, offset: float, box: tuple[int, int, int, int], tol: float
) -> np.ndarray:
    x0, y0, x1, y1 = box
    rx, ry = cached_rays(cam)
    nr = normal[0] * rx[None, x0:x1] + normal[1] * ry[y0:y1, None] + normal[2]  # n @ (x/z, y/z, 1)
    zb = z[y0:y1, x0:x1]
    h = zb * nr  # float64: the float32 depths widen exactly
    h += offset  # height above the support (m)
    sel = (zb > 0) & (h > 0) & (h < tol) & (nr < 0)
    if not sel.any():
        return z
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-offset / nr).astype(z.dtype)  # the ray p = t (x, y, 1) meets the plane
    out = z.copy()
    out[y0:y1, x0:x1] = np.where(sel, t, zb)
    return out


def _support_as_plane_c(
    ext: ModuleType,
    *,
    z: np.ndarray,
    cam: Camera,
    normal: np.ndarray,
    offset: float,
    box: tuple[int, int, int, int],
    tol: float,
) -> np.ndarray | None:
    """collision.c ``support_as_plane`` (float32 C-contiguous depth of the camera's size)."""
    if z.dtype != np.float32 or not z.flags.c_contiguous or z.shape != (cam.height, cam.width):
        return None
    rx, ry = cached_rays(cam)
    x0, y0, x1, y1 = box
    out = z.copy()
    n = [float(c) for c in normal]
    changed = ext.support_as_plane(
        z, rx, ry, n[0], n[1], n[2], float(offset), x0, y0, x1, y1, float(tol), out, cam.height, cam.width
    )
    return out if changed else z


_support_as_plane = dispatch("collision.support_as_plane", _support_as_plane_numpy, _support_as_plane_c)


def support_as_plane(
    z: np.ndarray, cam: Camera, normal: np.ndarray, offset: float, box: tuple[int, int, int, int], tol: float
) -> np.ndarray:
    """``z`` with every valid pixel of ``box = (x0, y0, x1, y1)`` that lies less than ``tol`` (m) above the
    support plane ``normal @ p + offset = 0`` (camera frame, normal towards the camera) set to the plane's
    depth along its ray (m): the support's sensor noise removed for the collision check. Returns ``z`` itself
    when no pixel changes; ``tol <= 0`` disables."""
    x0, y0, x1, y1 = box
    if tol <= 0 or x1 <= x0 or y1 <= y0:
        return z
    return _support_as_plane(z=z, cam=cam, normal=normal, offset=offset, box=box, tol=tol)


def evaluate_candidates(
    depth: np.ndarray,
    camera: Camera,
    cands: list[BeamCandidate],
    top_normal: np.ndarray,
    top_point: np.ndarray,
    surface_centroid_px: tuple[float, float],
    gripper: Gripper,
    support_height_of: Callable[[np.ndarray], np.ndarray] | None,
    config: CollisionConfig = CollisionConfig(),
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
        return [], [Rejection(c.centre, _ang(c), "too_tilted") for c in cands]
    cen_px = np.array([c.centre for c in cands], dtype=np.float64)
    dir_px = np.array([c.direction for c in cands], dtype=np.float64)
    g0, cl, jaw = _frame(camera, cen_px, dir_px, n, top_point)
    lay = _layout(gripper, config)
    if support_height_of is not None:
        h_top = support_height_of(g0)  # (C,)
    else:
        h_top = np.full(len(cands), np.inf)
    d_max = np.minimum(gripper.finger_depth, h_top - config.floor_margin)
    # Sample points (C, K, J, S): along the closing line, across the pads, at the top and at the grasp
    # depths. Descent levels: the top, then every grasp depth tried (each level's fingertip projection is
    # sampled at its own depth, so space occluded only deeper down does not block a shallower pinch); the
    # fingertip levels are sampled on demand (``fingertip``), only where every other check passed.
    depths, ok_d = _depths(d_max, gripper, lay)
    geo = _Geometry(depth, camera, g0, cl, jaw, a, n, top_point, lay, depths, ok_d)
    levels = _levels_dispatch(geo=geo, gripper=gripper, config=config)
    rejections: list[Rejection] = []
    for ci, cand in enumerate(cands):
        if not ok_d[ci]:
            rejections.append(Rejection(cand.centre, _ang(cand), "too_shallow"))
        elif levels.first[ci] < 0:
            rejections.append(Rejection(cand.centre, _ang(cand), _REASONS[levels.code[ci, -1]]))
    acc = np.nonzero(ok_d & (levels.first >= 0))[0]
    if not acc.size:
        return [], rejections
    li = levels.first[acc]
    d, width, mid, gap = depths[acc, li], levels.width[acc, li], levels.mid[acc, li], levels.gap[acc, li]
    sp, sm = levels.sp[acc, li], levels.sm[acc, li]
    cl_a, on_top = cl[acc], g0[acc] + mid[:, None] * cl[acc]
    centre = on_top + d[:, None] * a
    contacts = np.stack([centre + (sm - mid)[:, None] * cl_a, centre + (sp - mid)[:, None] * cl_a], axis=1)
    rot = np.stack([cl_a, jaw[acc], np.broadcast_to(a, cl_a.shape)], axis=2)
    cpx = camera.project(on_top)
    dc = np.asarray(surface_centroid_px) - cpx
    dpx = dir_px[acc]
    dist = np.array([np.linalg.norm(c) for c in centre])  # per row, exactly as a single vector's norm
    perp = np.abs(dc[:, 0] * dpx[:, 1] - dc[:, 1] * dpx[:, 0]) * (dist / camera.fx)
    dpref = gripper.clearance / 2.0
    terms = {
        "antipodality": np.clip((np.array([cands[i].antipodality for i in acc]) - 0.94) / 0.06, 0.0, 1.0),
        "centring": np.maximum(0.0, 1.0 - perp / max(gripper.finger_width, 1e-3)),
        "contact": levels.contact[acc],
        "depth": d / gripper.finger_depth,
        "clearance": np.minimum(1.0, gap / max(dpref, 1e-6)),
        "width_margin": np.maximum(0.0, 1.0 - width / gripper.max_opening),
    }
    score = cast(np.ndarray, sum(score_weights[k] * v for k, v in terms.items()))
    grasps = [
        Grasp(
            position=centre[i],
            rotation=rot[i],
            width=float(width[i]),
            opening=float(width[i] + 2 * gap[i]),
            depth=float(d[i]),
            score=float(score[i]),
            pixel=(float(cpx[i, 0]), float(cpx[i, 1])),
            contacts=contacts[i],
        )
        for i in range(len(acc))
    ]
    return grasps, rejections


def _ang(c: BeamCandidate) -> float:
    return math.atan2(c.direction[1], c.direction[0])
