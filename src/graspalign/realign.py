"""End tool realignment: choose a neighbouring plane and the camera pose facing it (paper Section 3.2).

When the grasp search finds nothing, the paper turns the end tool so that its camera looks along the
negative normal of the largest plane cluster around the z_min point, so that surface is seen parallel and
the grasp search (Section 3.1, which needs a camera-facing surface) can run again.

Choice of plane. Candidates come from :func:`graspalign.planes.find_planes`, ranked by inlier count
(the paper's rule), RMS as tie-break. A plane whose normal lies within ``min_tilt_deg`` of the current
optical axis is already faced: looking along it again yields the same depth image of that surface (a
pinhole camera sees a fronto-parallel plane with constant depth wherever it is in the image), and the
grasp search already failed on that view, so such planes are never chosen. A tilted plane is kept even
if it is the surface that was just searched: seen obliquely its contour and depth band are poor, and
facing it is exactly the paper's remedy. To allow merely re-centring on a faced plane, pass
``min_tilt_deg=0``. When no plane qualifies (e.g. the flat top of a box seen from straight above with no
other face in the window) the result is ``None``.

Flat tops (beyond the paper). :func:`realign_target` realigns around a detection's target: when the seed
window sees only the faced top, the planes are searched again just inside the top's boundary, where the
neighbouring faces meet it, but only in windows that can see target pixels the seed window did not
(:func:`new_side_counts`, :func:`edge_window_counts`).

Frames: everything in the current camera's optical frame (x right, y down, z forward), metres.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any, NamedTuple

import cv2
import numpy as np

from ._linalg import dot3
from ._native import dispatch
from .camera import Camera, cached_rays
from .contour import Contour
from .errors import InputError
from .planes import PlaneConfig, PlaneSet, find_planes, kinect_sigma
from .results import Plane, Realignment

__all__ = [
    "SIDE_MIN_DEG",
    "choose_plane",
    "edge_window_counts",
    "look_along",
    "new_side_counts",
    "raised_edge",
    "realign",
    "realign_target",
    "side_plane",
    "surface_on_plane",
    "top_too_wide",
]

SIDE_MIN_DEG = 60.0  # a side face: its normal at least this far from the top's (a box's faces: 90 deg)
RAISED_EDGE_MIN_DROP = 0.02  # m: below a raised edge the scene drops at least this far (a finger and its gap)
RAISED_EDGE_MIN_LENGTH = 0.04  # m: an edge the jaw's pads fit along
RAISED_EDGE_MAX_TOP_TILT = 30.0  # deg: a top seen more obliquely is faced first (its outline and plane are poor)

# Kernel guards compare dtypes by identity (numpy's native dtypes are singletons; an unusual dtype then runs
# the reference): a third of the time of ``==`` with a type, on every kernel call.
_BOOL, _F32 = (np.dtype(t) for t in (bool, np.float32))


def _vec3(a: object, name: str) -> tuple[float, float, float]:
    v = np.asarray(a, dtype=np.float64)
    if v.shape != (3,):
        raise InputError(f"{name} must be a finite 3-vector, got {a!r}")
    x, y, z = v.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise InputError(f"{name} must be a finite 3-vector, got {a!r}")
    return x, y, z


def look_along(normal: np.ndarray, point: np.ndarray, standoff: float, up_hint: np.ndarray) -> np.ndarray:
    """Pose of a camera looking at ``point`` along ``-normal`` from ``standoff`` metres.

    Args:
        normal: ``(3,)`` plane normal pointing to the side the camera is to be on (need not be unit).
        point: ``(3,)`` the point to look at (m).
        standoff: distance from the camera centre to ``point`` along the optical axis (m), > 0.
        up_hint: ``(3,)`` direction that should point upwards in the new image (optical ``-y``); only its
            component perpendicular to the optical axis matters.

    Returns:
        ``(4, 4)`` rigid transform: rotation columns ``(x, y, z)`` with ``z = -normal / |normal|``,
        ``-y`` the unit projection of ``up_hint``, ``x = y x z`` (right-handed); translation
        ``point + standoff * normal / |normal|``. Same frame as the inputs.

    Raises:
        InputError: non-finite input, zero normal, ``standoff <= 0``, or ``up_hint`` parallel to ``normal``.
    """
    # Scalar arithmetic: a handful of 3-vectors, where numpy's per-call overhead would dominate.
    nx, ny, nz = _vec3(normal, "normal")
    px, py, pz = _vec3(point, "point")
    ux, uy, uz = _vec3(up_hint, "up_hint")
    if isinstance(standoff, bool) or not (math.isfinite(float(standoff)) and float(standoff) > 0):
        raise InputError(f"standoff must be a positive distance in metres, got {standoff!r}")
    return _look_along((nx, ny, nz), (px, py, pz), float(standoff), (ux, uy, uz))


def _look_along(
    normal: tuple[float, float, float], point: tuple[float, float, float], s: float, up: tuple[float, float, float]
) -> np.ndarray:
    """:func:`look_along` of finite Python floats and a positive ``s`` (the standoff)."""
    (nx, ny, nz), (px, py, pz), (ux, uy, uz) = normal, point, up
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not nn > 0:
        raise InputError("normal must be non-zero")
    zx, zy, zz = -nx / nn, -ny / nn, -nz / nn
    d = ux * zx + uy * zy + uz * zz
    yx, yy, yz = -(ux - d * zx), -(uy - d * zy), -(uz - d * zz)
    ly = math.sqrt(yx * yx + yy * yy + yz * yz)
    if ly <= 1e-9 * max(1.0, math.sqrt(ux * ux + uy * uy + uz * uz)):
        raise InputError("up_hint is parallel to the normal: the camera's roll is undefined")
    yx, yy, yz = yx / ly, yy / ly, yz / ly
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # x = y cross z
    return np.array(
        [
            [xx, yx, zx, px - s * zx],
            [xy, yy, zy, py - s * zy],
            [xz, yz, zz, pz - s * zz],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def realign(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),  # noqa: B008 - a frozen dataclass is immutable
    *,
    standoff: float | None = None,
    min_tilt_deg: float = 5.0,
    surface_mask: np.ndarray | None = None,
) -> Realignment | None:
    """The camera pose that faces the best plane around the z_min seed (paper 3.2), or ``None``.

    Args:
        depth: ``(H, W)`` depth (m) of the current view; 0, NaN and inf are invalid.
        camera: its intrinsics.
        seed_px: ``(u, v)`` of the z_min point ``A``; on invalid depth the nearest-to-camera valid pixel
            within ``config.recentre_px`` (else the nearest valid pixel) is used; ``None`` is returned
            when the window has no valid depth.
        config: plane detection parameters (``method="paper"`` reproduces the paper's clustering).
        standoff: distance (m) from the new camera to the plane's inlier centroid; ``None`` keeps the
            current camera's distance to that centroid.
        min_tilt_deg: planes whose view direction is within this angle (deg) of the current optical axis
            are already faced and not chosen (see the module docstring); ``0`` allows them.
        surface_mask: optional ``(H, W)`` bool of pixels allowed to support planes, e.g. the target
            object's above-support region (keeps the table and neighbouring objects out, paper Fig. 5).
            Passing only the searched top surface restricts the result to that surface.

    Returns:
        :class:`~graspalign.results.Realignment` with the chosen plane, ``camera_pose`` (4, 4) of the new
        camera in the current camera frame (optical axis ``-plane.normal``, looking at ``plane.point``
        from ``standoff``, x axis as close as possible to the current x axis: minimal roll),
        ``tilt_deg`` between the old and new optical axes, and all qualifying candidates best first;
        ``None`` when no plane qualifies.
    """
    if isinstance(min_tilt_deg, bool) or not (0.0 <= float(min_tilt_deg) < 90.0):
        raise InputError(f"min_tilt_deg must be in [0, 90) degrees, got {min_tilt_deg!r}")
    if float(min_tilt_deg) > config.max_tilt_deg:
        raise InputError(f"min_tilt_deg {min_tilt_deg} exceeds config.max_tilt_deg {config.max_tilt_deg}")
    if standoff is not None and (
        isinstance(standoff, bool) or not (math.isfinite(float(standoff)) and float(standoff) > 0)
    ):
        raise InputError(f"standoff must be a positive distance in metres or None, got {standoff!r}")
    found = find_planes(depth, camera, seed_px, config, mask=surface_mask, pixels=False)  # planes only
    return choose_plane(found, standoff=standoff, min_tilt_deg=min_tilt_deg)


def choose_plane(found: PlaneSet, *, standoff: float | None = None, min_tilt_deg: float = 5.0) -> Realignment | None:
    """:func:`realign`'s choice among the planes ``found`` around a seed (arguments as there, unchecked)."""
    # Tilt between the old optical axis (0, 0, 1) and the new one, -normal.
    cos_min = math.cos(math.radians(float(min_tilt_deg)))
    candidates = tuple(p for p in found.planes if -float(p.normal[2]) <= cos_min + 1e-12)
    if not candidates:
        return None
    best = candidates[0]
    point = best.point.tolist()
    dist = float(standoff) if standoff is not None else math.hypot(*point)
    # New optical axis z_new = -normal. Up hint whose projection makes the new x axis the projection of
    # the old x axis (minimal roll): with up = x_old x z_new = (0, -z_new_z, z_new_y), -y = up / |up|
    # and x = y x z = proj(x_old) / |proj(x_old)|.
    nx, ny, nz = best.normal.tolist()
    # A fitted plane's finite floats (a finite sum: none is inf or NaN) pass look_along's checks: skip them.
    if math.isfinite(nx + ny + nz + point[0] + point[1] + point[2] + dist) and dist > 0:
        pose = _look_along((nx, ny, nz), (point[0], point[1], point[2]), dist, (0.0, nz, -ny))
    else:  # look_along raises the error
        pose = look_along(best.normal, best.point, dist, np.array([0.0, nz, -ny]))
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -nz))))
    return Realignment(best, pose, tilt, candidates)


def _side_mask(
    z: np.ndarray,
    cam: Camera,
    component: np.ndarray,
    found: PlaneSet,
    box: tuple[int, int, int, int],
    seen: tuple[int, int, int, int],
) -> np.ndarray:
    """Bool ``(y1 - y0, x1 - x0)``: the valid ``component`` pixels of ``box`` farther than ``found.threshold``
    from every plane found, outside the window ``seen = (u0, v0, u1, v1)``."""
    x0, y0, x1, y1 = box
    xs, ys = cached_rays(cam)
    u0, v0, u1, v1 = seen
    zb = z[y0:y1, x0:x1]
    side = (zb > 0) & component[y0:y1, x0:x1]
    # Per plane n . p - n . c with p = z (x, y, 1): one multiply-add per pixel from row/column tables.
    for n0, n1, n2, nc in _plane_rows(found).tolist():
        ray = (n0 * xs[x0:x1])[None, :] + (n1 * ys[y0:y1] + n2)[:, None]
        side &= np.abs(zb * ray - nc) >= found.threshold
    side[max(0, v0 - y0) : max(0, v1 - y0), max(0, u0 - x0) : max(0, u1 - x0)] = False
    return side


def new_side_counts(
    z: np.ndarray,
    cam: Camera,
    component: np.ndarray,
    found: PlaneSet,
    box: tuple[int, int, int, int],
    seen: tuple[int, int, int, int],
    r: int,
) -> np.ndarray:
    """Per pixel of ``box = (x0, y0, x1, y1)``, the number of the target's new "side" pixels in the
    ``(2 r + 1)^2`` window around it: valid ``component`` pixels farther than ``found.threshold`` from every
    plane found, outside the already searched window ``seen = (u0, v0, u1, v1)`` (inclusive-exclusive).
    Float32 ``(y1 - y0, x1 - x0)`` of exact integers (the component lies inside ``box``)."""
    side = _side_mask(z, cam, component, found, box, seen)
    k = 2 * r + 1  # window sums by an unnormalised box filter; outside the box there is no side pixel
    return cv2.boxFilter(side.view(np.uint8), cv2.CV_32F, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)


def _plane_rows(found: PlaneSet) -> np.ndarray:
    """``(k, 4)`` float64 rows ``(n0, n1, n2, n . c)`` of the planes found."""
    return np.array([[*p.normal.tolist(), dot3(p.normal, p.point)] for p in found.planes]).reshape(-1, 4)


class SideWindows(NamedTuple):
    """Whether some edge window can qualify, and the int32 ``(bh + 1, bw + 1)`` summed-area table of the new
    side pixels of the box (``sat[i, j]``: those in box rows < i and columns < j)."""

    qualifies: bool
    sat: np.ndarray


def _window_sums(sat: np.ndarray, r: int) -> np.ndarray:
    """Every box pixel's ``(2 r + 1)^2`` window sum (clipped to the box) of a summed-area table."""
    bh, bw = sat.shape[0] - 1, sat.shape[1] - 1
    i, j = np.arange(bh), np.arange(bw)
    ia, ib = np.maximum(0, i - r), np.minimum(bh, i + r + 1)
    ja, jb = np.maximum(0, j - r), np.minimum(bw, j + r + 1)
    return sat[np.ix_(ib, jb)] - sat[np.ix_(ia, jb)] - sat[np.ix_(ib, ja)] + sat[np.ix_(ia, ja)]


def _side_windows_numpy(
    *,
    z: np.ndarray,
    camera: Camera,
    component: np.ndarray,
    found: PlaneSet,
    box: tuple[int, int, int, int],
    anchor: tuple[int, int],
    r: int,
    near: float,
    need: int,
) -> SideWindows:
    x0, y0, x1, y1 = box
    au, av = anchor
    side = _side_mask(z, camera, component, found, box, (au - r, av - r, au + r + 1, av + r + 1))
    sat = cv2.integral(side.view(np.uint8), sdepth=cv2.CV_32S)
    # The most any edge window could see: around a target pixel not too close to the seed.
    far = (np.abs(np.arange(x0, x1) - au) >= near)[None, :] | (np.abs(np.arange(y0, y1) - av) >= near)[:, None]
    far &= component[y0:y1, x0:x1]
    return SideWindows(bool(far.any() and _window_sums(sat, r)[far].max() >= need), sat)


def _side_windows_c(
    ext: Any,
    *,
    z: np.ndarray,
    camera: Camera,
    component: np.ndarray,
    found: PlaneSet,
    box: tuple[int, int, int, int],
    anchor: tuple[int, int],
    r: int,
    near: float,
    need: int,
) -> SideWindows | None:
    """realign.c ``side_windows``: the summed-area table and the decision in one pass, no count image."""
    x0, y0, x1, y1 = box
    au, av = anchor
    if not (
        z.dtype is _F32
        and z.ndim == 2
        and z.flags.c_contiguous
        and component.dtype is _BOOL
        and component.shape == z.shape
        and component.flags.c_contiguous
        and 0 <= x0 < x1 <= z.shape[1]
        and 0 <= y0 < y1 <= z.shape[0]
        and type(need) is int
        and r >= 0
    ):
        return None
    xs, ys = cached_rays(camera)
    pl = _plane_rows(found)
    bw, bh = x1 - x0, y1 - y0
    sat = np.empty((bh + 1, bw + 1), np.int32)
    qualifies = ext.side_windows(
        z,
        component,
        z.shape[1],
        x0,
        y0,
        bw,
        bh,
        np.ascontiguousarray(xs[x0:x1]),
        np.ascontiguousarray(ys[y0:y1]),
        pl,
        len(pl),
        float(found.threshold),
        au - r,
        av - r,
        au + r + 1,
        av + r + 1,
        r,
        au,
        av,
        float(near),
        need,
        sat,
    )
    return SideWindows(bool(qualifies), sat)


# The new side pixels of box (new_side_counts, the seed window around anchor seen) as a summed-area table, and
# whether some component pixel at least near from anchor along a row or a column has need of them in its
# (2 r + 1)^2 window.
_side_windows = dispatch("realign.side_windows", _side_windows_numpy, _side_windows_c)


def edge_window_counts(
    z: np.ndarray,
    cam: Camera,
    component: np.ndarray,
    found: PlaneSet,
    box: tuple[int, int, int, int],
    anchor: tuple[int, int],
    r: int,
    near: float,
    need: int,
) -> Callable[[int, int], float] | None:
    """The new side pixels (:func:`new_side_counts`, the seed window around ``anchor`` seen) in the window of
    a pixel ``(u, v)`` of ``box``, as a function; ``None`` when no ``component`` pixel at least ``near`` from
    ``anchor`` along a row or a column has ``need`` of them, so that no edge window can qualify. Decided from a
    summed-area table of the side pixels without forming the count image."""
    x0, y0, x1, y1 = box
    if x1 <= x0 or y1 <= y0:
        return None
    found_windows = _side_windows(
        z=z, camera=cam, component=component, found=found, box=box, anchor=anchor, r=r, near=near, need=need
    )
    if not found_windows.qualifies:
        return None
    sat = found_windows.sat
    bw, bh = x1 - x0, y1 - y0

    def window_sum(u: int, v: int) -> float:
        i, j = v - y0, u - x0
        ia, ib, ja, jb = max(0, i - r), min(bh, i + r + 1), max(0, j - r), min(bw, j + r + 1)
        return float(sat[ib, jb] - sat[ia, jb] - sat[ib, ja] + sat[ia, ja])

    return window_sum


def realign_target(
    z: np.ndarray,
    cam: Camera,
    seed: tuple[int, int],
    component: np.ndarray,
    contour_of: Callable[[], Contour | None],
    planes: PlaneConfig,
    bbox: tuple[int, int, int, int] | None = None,
    *,
    max_opening: float | None = None,
    sides_only: bool = False,
    top_fits: Callable[[Plane], bool] | None = None,
    edge_top: Callable[[Plane], bool] | None = None,
) -> Realignment | None:
    """Realignment around the z_min seed, restricted to the target's pixels (paper Fig. 5: no floor points).

    Slabs (beyond the paper, when ``max_opening`` (m) is given): when the largest plane around the seed is a top
    wider than ``max_opening`` every way (:func:`top_too_wide`), facing it again cannot offer a grasp; a
    qualifying plane at least 60 deg from it (a side face: a tilted box's raised edge) is faced instead, so that
    the grasp search runs across the slab's thickness (:func:`side_plane`, with ``top_fits``). With ``sides_only``
    that side face's realignment or ``None``: no other plane is faced. When no side face is in view and
    ``edge_top(top)`` holds (the largest plane is the traced top's own: e.g. :func:`surface_on_plane`), the top's
    most raised edge is looked at from the side (:func:`raised_edge`) instead of facing the top again (or
    nothing), when the top is seen within :data:`RAISED_EDGE_MAX_TOP_TILT` of square-on (a top seen more obliquely
    is faced first, as the paper does); a fitted plane other than the top stays the choice.

    Beyond the paper: when the seed lies inside a flat top whose window sees no neighbouring face, the planes
    are searched again around points just inside the top's boundary (the middles of its longest edges, moved
    inwards by half the window's half-width), where the neighbouring faces meet it; the realignment with most
    inliers wins. An edge window is searched only where it can see something the seed window did not: its centre
    at least a quarter of the window's half-width from the seed's (7.5 px at 640x480; a smaller shift re-draws
    the seed window's RANSAC on nearly the same pixels, which in the evaluation only found planes bridging a
    gear's hub and body), and a plane's minimum support of new "side" pixels in it: target pixels off every
    plane the seed window found, outside the seed window. When no target pixel meets both, the top's contour is
    not traced at all. (A seed window without any plane leaves every edge window to be searched.)
    ``z``: a :func:`~graspalign.depthprep.prepare_depth` image; ``contour_of()`` gives the top surface's contour
    (default :class:`~graspalign.contour.ContourConfig`) or ``None``; ``bbox`` (x0, y0, x1, y1) contains
    ``component`` (default: the image).
    """
    if sides_only and max_opening is None:
        raise ValueError("realign_target: sides_only needs max_opening")
    found = find_planes(z, cam, seed, planes, mask=component, pixels=False)
    best = choose_plane(found)
    if best is not None and max_opening is not None:
        side = side_plane(found, cam, contour_of, max_opening, top_fits)
        if side is not None or sides_only:
            return side
    if sides_only:
        return None
    top = found.planes[0] if found.planes else None

    def edge_view() -> Realignment | None:
        # A slab too wide every way whose side faces are out of sight: its raised edge, seen from the side.
        if max_opening is None or edge_top is None or top is None:
            return None
        if -float(top.normal[2]) < math.cos(math.radians(RAISED_EDGE_MAX_TOP_TILT)):
            return None
        return raised_edge(top, contour_of(), z, cam, max_opening, planes, top_fits=edge_top)

    if best is not None:
        # The top faced again offers nothing when it is too wide: its raised edge first. Another face stays chosen.
        edge = edge_view() if best.plane is top else None
        return edge if edge is not None else best
    got = _edge_windows(z, cam, seed, component, contour_of, planes, bbox, found)
    return got if got is not None else edge_view()


def _edge_windows(
    z: np.ndarray,
    cam: Camera,
    seed: tuple[int, int],
    component: np.ndarray,
    contour_of: Callable[[], Contour | None],
    planes: PlaneConfig,
    bbox: tuple[int, int, int, int] | None,
    found: PlaneSet,
) -> Realignment | None:
    """:func:`realign_target`'s search just inside the top's boundary (arguments as there; ``found``: the
    planes of the seed's window), or ``None``."""
    h, w = z.shape
    box = bbox if bbox is not None else (0, 0, w, h)
    r = max(1, math.ceil(planes.window_px * cam.width / planes.reference_width) - 1)  # planes' window
    need = max(3, math.ceil(planes.min_support * (2 * r + 1) ** 2))  # a plane's minimum support
    inset = 0.5 * planes.window_px * cam.width / planes.reference_width
    near = 0.5 * inset  # an edge window this close to the seed's shares >= 87 % of its rows and columns
    au, av = found.anchor_px if found.anchor_px is not None else seed
    counts = None
    if found.planes:
        counts = edge_window_counts(z, cam, component, found, box, (au, av), r, near, need)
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
        got = realign(z, cam, (pu, pv), planes, surface_mask=component)
        if got is not None:
            found_r.append(got)
    return max(found_r, key=lambda q: q.plane.inliers) if found_r else None


def top_too_wide(
    contour: Contour | None, cam: Camera, normal: np.ndarray, point: np.ndarray, max_opening: float
) -> bool:
    """Whether the top outlined by ``contour`` (px) on the plane ``(normal, point)`` (camera frame, m) is wider
    than ``max_opening`` (m) in every direction within its plane: the narrower side of its minimum-area
    rectangle, measured on the plane (the pixel rays met with it)."""
    if contour is None or len(contour.vertices) < 3:
        return False
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    pts = cam.pixels_on_plane(np.asarray(contour.vertices, dtype=np.float64), n, point)
    if not np.isfinite(pts).all():
        return False
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    flat = np.column_stack([pts @ e1, pts @ e2]).astype(np.float32)
    (_, _), (w, h), _ = cv2.minAreaRect(flat)
    return bool(min(w, h) > max_opening)


def raised_edge(
    top: Plane,
    contour: Contour | None,
    z: np.ndarray,
    cam: Camera,
    max_opening: float,
    planes: PlaneConfig,
    *,
    aim_below: float = 0.012,
    top_fits: Callable[[Plane], bool] | None = None,
) -> Realignment | None:
    """The view of a slab's raised edge from the side, for a top wider than ``max_opening`` (m) every way
    (:func:`top_too_wide`) whose side faces are not in view (a slab lying flat, seen from above, shows them
    edge-on: RANSAC finds no side plane to face), or ``None``.

    Along every edge of the top's ``contour`` (px) at least :data:`RAISED_EDGE_MIN_LENGTH` long, the scene just
    outside (6, 10 and 14 px beyond it at five places along it; at least half of them valid in ``z``, the depth
    in m) is measured below the ``top`` plane; the edge with the largest median drop, at least
    :data:`RAISED_EDGE_MIN_DROP`, is the most raised: a slab lying on other objects (a box on mugs, on a tool, on
    another box) has air under it there, into which the lower finger can reach. The camera is turned to look at
    that edge's side face from outside and from just above it: along the edge's outward direction in the top's
    plane tilted towards the top's normal by the least elevation (15 deg or more, in 5 deg steps up to 45) that
    keeps the view within ``planes.max_tilt_deg`` of the current optical axis, aimed at the edge's middle
    ``min(aim_below, drop / 2)`` below the top, from the current distance. From there the grasp search runs on
    the side face, across the slab's thickness, and its collision checks see whether the lower finger has room
    (a slab lying on the table leaves none: no grasp is offered there). The returned plane is that face's
    assumed plane (``inliers = 0``: constructed, not fitted); ``Realignment.raised_edge`` is set.
    ``top_fits(top)``, when given, must also hold (checked once the top is known to be too wide).
    Frames: the current camera's, metres.
    """
    if contour is None or len(contour.vertices) < 3:
        return None
    n = np.asarray(top.normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if not top_too_wide(contour, cam, n, top.point, max_opening) or (top_fits is not None and not top_fits(top)):
        return None
    h, w = z.shape
    p0 = np.asarray(top.point, dtype=np.float64)
    # Every edge at once: its length on the top's plane, and the drop below the top just outside it.
    verts = np.asarray(contour.vertices, dtype=np.float64)
    nxt = np.roll(verts, -1, axis=0)
    out = np.asarray(contour.normals, dtype=np.float64)
    ends = cam.pixels_on_plane(verts, n, p0)
    length = np.linalg.norm(np.roll(ends, -1, axis=0) - ends, axis=1)  # NaN for a degenerate end
    along = verts[:, None, :] + np.asarray((0.1, 0.3, 0.5, 0.7, 0.9))[None, :, None] * (nxt - verts)[:, None, :]
    px = along[:, :, None, :] + np.asarray((6.0, 10.0, 14.0))[None, None, :, None] * out[:, None, None, :]
    px = px.reshape(len(verts), -1, 2)
    ui, vi = np.round(px[..., 0]).astype(int), np.round(px[..., 1]).astype(int)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    d = np.zeros(ui.shape)
    d[inside] = z[vi[inside], ui[inside]]
    ok = np.isfinite(d) & (d > 0)
    drops = np.full(ui.shape, np.nan)
    drops[ok] = -top.distance(cam.backproject_pixels(px[ok][:, 0], px[ok][:, 1], d[ok]))
    usable = (length >= RAISED_EDGE_MIN_LENGTH) & (ok.sum(axis=1) * 2 >= ui.shape[1])
    if not usable.any():
        return None
    drop = np.full(len(verts), -np.inf)
    drop[usable] = np.nanmedian(drops[usable], axis=1)
    best: tuple[float, np.ndarray, np.ndarray, float] | None = None  # drop, face normal, aim point, tilt
    for i in np.argsort(-drop, kind="stable"):  # the most raised first; among equals the first edge
        if not drop[i] >= RAISED_EDGE_MIN_DROP:
            break
        mid = (verts[i] + nxt[i]) / 2
        view = _edge_view(cam, mid, out[i], n, p0, float(drop[i]), aim_below, planes.max_tilt_deg)
        if view is not None:
            best = (float(drop[i]), *view)
            break
    if best is None:
        return None
    _, f, aim, tilt = best
    # The up hint of choose_plane: the new x axis the projection of the old one (minimal roll).
    pose = look_along(f, aim, float(np.linalg.norm(aim)), np.array([0.0, f[2], -f[1]]))
    face = Plane(f, aim, 0, 0.0)
    return Realignment(face, pose, tilt, (face,), raised_edge=True)


def _edge_view(
    cam: Camera,
    mid_uv: np.ndarray,
    out_uv: np.ndarray,
    n: np.ndarray,
    p0: np.ndarray,
    drop: float,
    aim_below: float,
    max_tilt_deg: float,
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """:func:`raised_edge`'s view of one edge (the middle ``mid_uv`` and outward normal ``out_uv`` in pixels, on
    the top's plane ``(n, p0)``): the face normal to look along, the point to aim at and the view's
    tilt from the current optical axis, or ``None`` when no elevation up to 45 deg keeps the view within
    ``max_tilt_deg`` or the face would not face the current camera (planes facing away are never chosen)."""
    pts = cam.pixels_on_plane(np.array([mid_uv, mid_uv + 10.0 * out_uv]), n, p0)
    if not np.isfinite(pts).all():
        return None
    o = pts[1] - pts[0]
    o -= (o @ n) * n
    if not np.linalg.norm(o) > 0:
        return None
    o /= np.linalg.norm(o)
    aim = pts[0] - min(aim_below, drop / 2) * n
    for elevation in (15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0):
        e = math.radians(elevation)
        f = math.cos(e) * o + math.sin(e) * n
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, -float(f[2])))))
        if tilt <= max_tilt_deg and float(f @ aim) < 0:
            return f, aim, tilt
    return None


def side_plane(
    found: PlaneSet,
    cam: Camera,
    contour_of: Callable[[], Contour | None],
    max_opening: float,
    top_fits: Callable[[Plane], bool] | None = None,
) -> Realignment | None:
    """The realignment facing a side face of a slab whose top is too wide for the jaw, or ``None``.

    The top is the plane with most inliers among ``found`` (the paper's choice); when it is wider than
    ``max_opening`` (m) every way, the qualifying planes at least :data:`SIDE_MIN_DEG` from it are the slab's side
    faces, and the one with most inliers is faced: seen square on, its width is the slab's thickness, and the
    grasp search places the fingers on the top and bottom faces (the bottom finger reaches under a raised edge).
    ``top_fits(top)``, when given, must also hold (e.g. :func:`surface_on_plane`: a "top" whose outline merges
    several objects' surfaces is not one slab's).
    """
    if len(found.planes) < 2:
        return None
    top = found.planes[0]
    cos_side = math.cos(math.radians(SIDE_MIN_DEG))
    sides = [p for p in found.planes[1:] if abs(float(p.normal @ top.normal)) <= cos_side]
    if not sides:
        return None
    if not top_too_wide(contour_of(), cam, top.normal, top.point, max_opening):
        return None
    if top_fits is not None and not top_fits(top):
        return None
    return choose_plane(replace(found, planes=tuple(sides), pixels=()))


def surface_on_plane(
    plane: Plane,
    z: np.ndarray,
    cam: Camera,
    mask: np.ndarray,
    planes: PlaneConfig,
    min_fraction: float = 0.8,
    max_points: int | None = None,
) -> bool:
    """Whether at least ``min_fraction`` of the surface ``mask`` (bool ``(H, W)``) lies on ``plane`` (camera
    frame): within ``planes.inlier_sigmas`` sensor noise standard deviations at each pixel's depth (at least
    ``planes.min_inlier_m``), as the plane's RANSAC inliers are. ``z``: depth (m), 0 invalid. A slab's top
    passes (97-100 % of its pixels in the simulated Kinect frames); an outline that merged a sloped face with
    a neighbour's top does not (15-46 %). ``max_points``: a larger surface is judged on every k-th of its pixels
    (row-major), at most that many."""
    x, y, bw, bh = cv2.boundingRect(np.asarray(mask, dtype=np.uint8))  # the mask's box: the same pixels, in order
    vs, us = np.nonzero(mask[y : y + bh, x : x + bw] & (z[y : y + bh, x : x + bw] > 0))
    if not len(vs):
        return False
    if max_points is not None and len(vs) > max_points:
        k = -(-len(vs) // max_points)
        vs, us = vs[::k], us[::k]
    vs, us = vs + y, us + x
    d = z[vs, us].astype(np.float64)
    pts = cam.backproject_pixels(us, vs, d)
    tol = np.maximum(planes.inlier_sigmas * kinect_sigma(d, planes), planes.min_inlier_m)
    return bool(np.mean(np.abs(plane.distance(pts)) <= tol) >= min_fraction)
