"""The workspace found from the image: where targets may lie when no ROI and no mask is given.

An eye-in-hand camera sees more than the objects on the support: its own fingers and arm, cables, a bin's
walls and rim. Those stand above the support plane, and the highest of them would win the z_min selection.
:func:`find_workspace` keeps the pixels that can hold an object resting on the support:

1. the support plane (table or bin floor) fitted on the whole image (:func:`target.fit_support_plane`);
2. containers: along each image side, a RANSAC plane among the pixels standing above the support, accepted
   as a *wall* when it is steep to the support, spans at least half of that side, reaches down to the
   support (a floating robot part does not) and rises from it as a container's rim does. Everything on a
   wall or beyond it (rim, outside) is excluded, so the bin floor is the support and its walls bound the
   workspace;
3. every region above the support that touches the image border is excluded: the robot, its fingers and
   cables enter the view from outside, and an object cut by the frame cannot be measured across anyway.

The result is an allowed-pixel mask for :func:`pipeline.detect`'s ``mask`` argument, plus what was found
(walls, excluded regions) for the result JSON and the overlay. Camera optical frame, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from ._linalg import cross3, plane_lsq
from .camera import Camera, cached_rays
from .target import _K3, SupportPlane, TargetConfig, _median, _seeded_rng, fit_support_plane, height_map

__all__ = ["Container", "Wall", "Workspace", "WorkspaceConfig", "find_container", "find_walls", "find_workspace"]

SIDES = ("top", "bottom", "left", "right")


@dataclass(frozen=True)
class WorkspaceConfig:
    """Parameters of the automatic workspace.

    Attributes:
        stride: pixel subsampling of the height map the regions are found on (speed).
        border_px: a region closer than this to the image border (pixels) touches it.
        exclude_margin_px: excluded regions are grown by this many pixels (their edges and shadows).
        wall_strip: depth of the band along each image side searched for a wall, as a fraction of the
            image's width (left/right) or height (top/bottom).
        wall_probe: hypotheses are scored on at most this many of a side's points (preemptive RANSAC).
        wall_iterations: RANSAC hypotheses per side.
        wall_threshold: inlier distance of a wall plane (m).
        wall_min_tilt_deg: a wall is at least this steep to the support (deg).
        wall_min_span: its inliers span at least this fraction of the side's length.
        wall_max_foot: its lowest inliers (5th percentile) stand at most this high above the support (m).
        wall_min_rise: its highest inliers (95th percentile) stand at least this high above the support (m),
            as a container's rim does (``container_min_rim``): a strip of the support read a few mm too high
            at the image's edge (lens distortion, a slightly curved table) is no wall.
        wall_min_points: smallest number of inliers of a wall.
        wall_candidates: the best this many hypotheses of a side are tested in turn.
        wall_min_view_deg: the camera's lines of sight meet a wall at least this steeply (deg).
        wall_margin: pixels closer than this to a wall's plane (m), or beyond it, are outside.
        wall_band, wall_region_fraction: a region with this fraction of its pixels closer than ``wall_band`` (m)
            to a wall is taken as part of the wall (curved walls, corners) and excluded.
        container_min_area: a container standing inside the view covers at least this fraction of the valid
            (subsampled) pixels.
        container_max_tilt_deg: its floor is at most this far from parallel to the surrounding support (deg).
        container_min_rim: the outline of its region (its rim) stands at least this high above its floor (m),
        container_rim_spread, container_rim_fraction: at one height: at least this fraction of the outline
            lies within this distance (m) of the outline's median height.
        container_margin_px: the floor's outline is shrunk by this many pixels (the walls' foot).
        container_min_outline: at least this fraction of the region's outline lies off the image border.
        seed: RNG seed of the wall RANSAC.
    """

    stride: int = 4
    border_px: int = 3
    exclude_margin_px: int = 4
    wall_strip: float = 0.2
    wall_probe: int = 384
    wall_iterations: int = 96
    wall_threshold: float = 0.006
    wall_min_tilt_deg: float = 50.0
    wall_min_span: float = 0.5
    wall_max_foot: float = 0.025
    wall_min_rise: float = 0.02
    wall_min_points: int = 40
    wall_candidates: int = 4
    wall_min_view_deg: float = 10.0
    wall_margin: float = 0.03
    wall_band: float = 0.05
    wall_region_fraction: float = 0.6
    container_min_area: float = 0.05
    container_max_tilt_deg: float = 10.0
    container_min_rim: float = 0.02
    container_rim_fraction: float = 0.8
    container_margin_px: int = 8
    container_min_outline: float = 0.5
    container_rim_spread: float = 0.012
    seed: int = 0


@dataclass(frozen=True)
class Wall:
    """A container wall ``normal @ p + offset = 0`` (camera frame, m), ``normal`` pointing into the container.

    Attributes:
        side: the image side it was found along ("top", "bottom", "left", "right").
        tilt_deg: its angle to the support plane (deg).
        inliers: number of subsampled pixels on it.
    """

    side: str
    normal: np.ndarray
    offset: float
    tilt_deg: float
    inliers: int

    def to_json(self) -> dict[str, Any]:
        return {
            "side": self.side,
            "normal": np.round(self.normal, 6).tolist(),
            "offset": round(float(self.offset), 6),
            "tilt_deg": round(float(self.tilt_deg), 2),
            "inliers": int(self.inliers),
        }


@dataclass(frozen=True)
class Workspace:
    """Where targets may lie.

    Attributes:
        source: "auto" (found by :func:`find_workspace`), "roi" or "mask" (given by the caller).
        mask: bool ``(H, W)`` allowed pixels, or ``None`` for every pixel.
        support: the support plane it was found with (auto only).
        walls: container walls found (auto only).
        excluded_regions: regions above the support touching the image border that were excluded (auto only).
        roi: the ROI ``(x0, y0, x1, y1)`` when given.
        border_regions_kept: every region above the support touched the border, so none was excluded.
        container: a container standing wholly inside the view (:func:`find_container`): its floor is the
            ``support`` and the allowed pixels are its floor's outline; ``None`` when none was found.
    """

    source: str
    mask: np.ndarray | None = field(default=None, repr=False)
    support: SupportPlane | None = None
    walls: tuple[Wall, ...] = ()
    excluded_regions: int = 0
    roi: tuple[int, int, int, int] | None = None
    border_regions_kept: bool = False
    container: Container | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"source": self.source}
        if self.roi is not None:
            out["roi"] = [int(r) for r in self.roi]
        if self.mask is not None:
            out["allowed_pixels"] = int(np.count_nonzero(self.mask))
        if self.source == "auto":
            out["walls"] = [w.to_json() for w in self.walls]
            out["excluded_regions"] = int(self.excluded_regions)
            if self.border_regions_kept:
                out["border_regions_kept"] = True
            if self.container is not None:
                out["container"] = self.container.to_json()
        return out


@dataclass(frozen=True)
class Container:
    """A container standing wholly inside the view (a bin on a table).

    Attributes:
        floor_height: its floor's height above the surrounding support at the floor's centroid (m).
        rim_fraction: the fraction of its region's outline standing ``container_min_rim`` above the floor.
        floor_px: full-resolution pixels inside its floor's (shrunk) outline.
    """

    floor_height: float
    rim_fraction: float
    floor_px: int

    def to_json(self) -> dict[str, Any]:
        return {
            "floor_height": round(float(self.floor_height), 4),
            "rim_fraction": round(float(self.rim_fraction), 3),
            "floor_px": int(self.floor_px),
        }


def _points(z: np.ndarray, cam: Camera, vs: np.ndarray, us: np.ndarray) -> np.ndarray:
    """``(N, 3)`` camera-frame points (m) of pixels ``(us, vs)`` with valid depth ``z[vs, us]``."""
    xs, ys = cached_rays(cam)
    zz = z[vs, us].astype(np.float64)
    return np.stack([xs[us] * zz, ys[vs] * zz, zz], axis=1)


def _bins(along: np.ndarray, length: int) -> int:
    """How many of 16 equal bins of ``[0, length)`` hold a coordinate of ``along``."""
    return int(np.count_nonzero(np.bincount(along * 16 // length, minlength=16)))


def _side_band(side: str, h: int, w: int, frac: float) -> tuple[slice, slice]:
    if side in ("top", "bottom"):
        bh = max(2, round(frac * h))
        return (slice(0, bh) if side == "top" else slice(h - bh, h)), slice(0, w)
    bw = max(2, round(frac * w))
    return slice(0, h), (slice(0, bw) if side == "left" else slice(w - bw, w))


def find_walls(
    z: np.ndarray,
    cam: Camera,
    support: SupportPlane,
    heights: np.ndarray,
    above: np.ndarray,
    stride: int,
    config: WorkspaceConfig | None = None,
) -> tuple[Wall, ...]:
    """Container walls along the image sides (see the module docstring).

    Args:
        z: float32 ``(H, W)`` depth (m), 0 invalid.
        cam: its camera.
        support: the support plane (the container's floor).
        heights: float ``z[::stride, ::stride]``-shaped heights above the support (m), NaN invalid.
        above: bool, the same shape: pixels standing above the support.
        stride: the subsampling of ``above``.
        config: the wall parameters.
    Returns:
        At most one wall per side, each oriented so that the support point on the optical axis (or, when the
        axis misses the support, the support point nearest to the camera) lies on its positive side.
    """
    config = config or WorkspaceConfig()
    s = stride
    hs, ws = above.shape
    rng = None  # created at the first side that passes the cheap tests (the same draws, in the same order)
    ns = support.normal
    max_dot = math.cos(math.radians(config.wall_min_tilt_deg))
    # The container's inside: the support point on the optical axis.
    t = -support.offset / ns[2] if abs(ns[2]) > 1e-9 else float("nan")
    inside_pt = np.array([0.0, 0.0, t]) if t > 0 else -support.offset * ns
    walls = []
    for side in SIDES:
        rows, cols = _side_band(side, hs, ws, config.wall_strip)
        band = above[rows, cols]
        if np.count_nonzero(band) < config.wall_min_points:  # most sides: counting is cheaper than indexing
            continue
        vv, uu = np.nonzero(band)
        vv = vv + rows.start
        uu = uu + cols.start
        # Cheap necessary conditions first: a band along the side that reaches down to the support.
        along = uu if side in ("top", "bottom") else vv
        if _bins(along, ws if side in ("top", "bottom") else hs) < config.wall_min_span * 16:
            continue
        hb = heights[vv, uu]
        if float(hb.min()) > config.wall_max_foot or float(hb.max()) < config.wall_min_rise:
            continue  # nothing near the support, or nothing as high as a rim: no inlier set can pass
        vv, uu = vv * s, uu * s
        pts = _points(z, cam, vv, uu)
        # Per point, what the tests of a hypothesis count among its inliers: the bin along the side, and
        # whether it stands low enough for a wall's foot and high enough for its rim.
        long_side = side in ("top", "bottom")
        bins = (uu if long_side else vv) * 16 // z.shape[1 if long_side else 0]
        hp = support.height(pts)
        low, high = hp <= config.wall_max_foot, hp >= config.wall_min_rise
        rng = rng or _seeded_rng(config.seed)
        idx = rng.integers(0, len(pts), size=(config.wall_iterations, 3))
        a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
        nrm = cross3(b - a, c - a)
        ln = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
        ok = ln > 1e-12
        nrm = nrm[ok] / ln[ok, None]
        a = a[ok]
        steep = np.abs(nrm @ ns) <= max_dot
        if not steep.any():
            continue
        nrm, a = nrm[steep], a[steep]
        off = -np.einsum("ij,ij->i", nrm, a)
        probe = pts[rng.integers(0, len(pts), size=config.wall_probe)] if len(pts) > config.wall_probe else pts
        counts = (np.abs(probe @ nrm.T + off) < config.wall_threshold).sum(axis=0)
        # The best hypotheses in turn (a curved wall or a pile beside it can win the count with a plane
        # that fails the tests below): the first that passes is the wall.
        for k in np.argsort(-counts, kind="stable")[: config.wall_candidates]:
            wall = _check_wall(pts, bins, low, high, side, support, nrm[k], float(off[k]), inside_pt, config)
            if wall is not None:
                walls.append(wall)
                break
    return tuple(walls)


def _check_wall(
    pts: np.ndarray,
    bins: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    side: str,
    support: SupportPlane,
    n: np.ndarray,
    d: float,
    inside_pt: np.ndarray,
    config: WorkspaceConfig,
) -> Wall | None:
    """The wall of a plane hypothesis ``n @ p + d = 0`` among a side's points ``pts``, refined by least
    squares, or ``None`` when it fails a wall's tests (module docstring). Per point: ``bins`` its bin of 16
    along the side, ``low``/``high`` whether it stands within ``wall_max_foot`` of the support / at least
    ``wall_min_rise`` above it."""
    ns = support.normal
    max_dot = math.cos(math.radians(config.wall_min_tilt_deg))
    # The cheap tests first (a side's hypotheses mostly fail them), the least-squares refinement last.
    inl = np.abs(pts @ n + d) < config.wall_threshold
    count = int(np.count_nonzero(inl))
    if count < config.wall_min_points:
        return None
    # A wall is a band along the side: its inliers fill at least wall_min_span of 16 bins along it.
    if np.count_nonzero(np.bincount(bins[inl], minlength=16)) < config.wall_min_span * 16:
        return None
    # The 5th percentile of the inliers' heights is at most wall_max_foot when at least count // 20 + 1 of
    # them are (the same for the 95th percentile and wall_min_rise): counted, not sorted.
    need = count // 20 + 1
    if np.count_nonzero(low & inl) < need:
        return None  # floating above the support: a robot part, not a container's wall
    if np.count_nonzero(high & inl) < need:
        return None  # level with the support: a strip of it read too high, not a wall
    q = pts[inl]
    n2, c2 = plane_lsq(np.ascontiguousarray(q))  # one least-squares refinement
    if abs(float(n2 @ ns)) <= max_dot:
        n, d = n2, -float(n2 @ c2)
    # The camera looks into the container: its centre lies on the wall's inner side, clearly off the plane
    # (points of a few image rows or columns lie near a plane through the camera centre).
    if abs(d) < math.sin(math.radians(config.wall_min_view_deg)) * float(np.linalg.norm(c2)):
        return None
    if float(n @ inside_pt) + d < 0:
        n, d = -n, -d
    if d <= 0:
        return None  # the camera is outside it: not a container the camera looks into
    tilt = math.degrees(math.acos(min(1.0, abs(float(n @ ns)))))
    return Wall(side, n, d, tilt, count)


def _wall_distance(
    z: np.ndarray, cam: Camera, support: SupportPlane, walls: tuple[Wall, ...], stride: int
) -> np.ndarray:
    """Float ``z[::stride, ::stride]``-shaped: the signed distance (m) of each pixel's point to the nearest
    wall, positive inside the container. A pixel without valid depth is judged by the point where its ray
    meets the support."""
    xs, ys = cached_rays(cam)
    xs, ys = xs[::stride], ys[::stride]
    zs = z[::stride, ::stride]
    ns = support.normal
    ray_s = (ns[0] * xs)[None, :] + (ns[1] * ys + ns[2])[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        z_floor = np.where(np.abs(ray_s) > 1e-9, -support.offset / ray_s, 0.0)
    zz = np.where(zs > 0, zs, z_floor)
    dist = np.full(zs.shape, np.inf)
    for wl in walls:
        n = wl.normal
        ray = (n[0] * xs)[None, :] + (n[1] * ys + n[2])[:, None]
        np.minimum(dist, zz * ray + wl.offset, out=dist)
    return dist


def lowest_support(
    z: np.ndarray,
    cam: Camera,
    plane: SupportPlane,
    target: TargetConfig,
    min_below: float = 0.15,
    heights: np.ndarray | None = None,
    allowed: np.ndarray | None = None,
) -> SupportPlane:
    """The support beneath ``plane``: while at least ``min_below`` of the valid (subsampled) pixels lie
    farther than 3 RANSAC thresholds below it, the plane fitted among those pixels (at most twice). In a
    full bin, or under a large flat object lying across the workspace, the largest plane can be an object's
    top; the floor is the lowest large plane.
    ``heights``: ``height_map(z, cam, plane, stride=target.support_stride)`` when the caller has it;
    ``allowed``: bool ``(H, W)``, the pixels that count (``None``: every pixel)."""
    s = max(1, target.support_stride)
    inside = allowed[::s, ::s] if allowed is not None else None
    for i in range(2):
        h = heights if i == 0 and heights is not None else height_map(z, cam, plane, stride=s)
        valid = np.isfinite(h)
        with np.errstate(invalid="ignore"):
            below_s = h < -3.0 * target.support_threshold
        if inside is not None:
            valid &= inside
            below_s &= inside
        n_valid = int(np.count_nonzero(valid))
        if n_valid == 0 or np.count_nonzero(below_s) < min_below * n_valid:
            break
        below = np.zeros(z.shape, bool)
        below[::s, ::s] = below_s
        lower = fit_support_plane(z, cam, below, target)
        if lower is None:
            break
        plane = lower
    return plane


def find_container(
    z: np.ndarray,
    cam: Camera,
    support: SupportPlane,
    labels: np.ndarray,
    stats: np.ndarray,
    candidates: np.ndarray,
    stride: int,
    target: TargetConfig,
    config: WorkspaceConfig,
    heights: np.ndarray | None = None,
) -> tuple[SupportPlane, np.ndarray, Container] | None:
    """A container standing wholly inside the view: a large region above ``support`` (the table) that holds
    a floor parallel to the support whose outline is a rim standing above that floor.

    Args:
        z: float32 ``(H, W)`` depth (m), 0 invalid.
        cam: its camera.
        support: the surrounding support plane (the table).
        labels, stats: ``cv2.connectedComponentsWithStats`` of the above-support pixels on the subsampled grid.
        candidates: bool per label: regions that may be a container (not touching the image border).
        stride: the subsampling of ``labels``.
        target: the support fit's parameters (used for the floor).
        config: the container parameters.
        heights: the heights (m) above ``support`` on the ``labels`` grid (NaN invalid), when known: a region
            whose inside does not lie below its outline is then passed over before its floor is fitted.
    Returns:
        ``(floor, allowed, container)``: the floor plane, the bool ``labels``-shaped allowed pixels (the
        floor's convex outline shrunk by ``container_margin_px``), what was found; ``None`` when no region
        passes the tests. The largest region is tried first.
    """
    s = stride
    area = stats[:, cv2.CC_STAT_AREA]
    ok = candidates.copy()
    ok[0] = False
    n_valid = int(np.count_nonzero(z[::s, ::s] > 0))
    # The regions of at least container_min_area of the valid pixels, largest first.
    order = np.argsort(-area, kind="stable")
    order = order[ok[order] & (area[order] >= config.container_min_area * max(n_valid, 1))]
    if not order.size:
        return None
    max_dot = math.cos(math.radians(config.container_max_tilt_deg))
    h, w = z.shape
    ss = max(1, target.support_stride)
    # The floor fit reads its allowed mask on the support fit's grid only (every ss-th pixel):
    # the hull's full-resolution mask is filled there, where nearest upsampling by s would put it.
    rows, cols = np.arange(0, h, ss) // s, np.arange(0, w, ss) // s
    hs_h, hs_w = labels.shape
    for k in (int(k) for k in order):
        # Everything below reads the region's box grown by 2 px (the erosions reach 1 px, the rim's dilation
        # 2 px; the hull lies in the box), which ends where the grid does: the same values as on the grid.
        bx, by, bw, bh = (int(v) for v in stats[k, :4])
        gx0, gy0 = max(0, bx - 2), max(0, by - 2)
        gx1, gy1 = min(hs_w, bx + bw + 2), min(hs_h, by + bh + 2)
        region = (labels[gy0:gy1, gx0:gx1] == k).view(np.uint8)
        # The region's convex outline filled: a floor lower than the table's min_height leaves a hole in it,
        # and a container running out of the view is closed by the image border. The hull of its outer
        # boundary pixels (every pixel on the hull is one) is the hull of all its pixels.
        boundary, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = np.zeros_like(region)
        cv2.fillConvexPoly(filled, cv2.convexHull(np.concatenate(boundary)), 1)
        # The outline is a rim: within 2 px inward, something stands container_min_rim above the floor.
        # The image border is no part of the outline: a container may run out of the view on some sides.
        # (Tested first: it needs no floor.)
        outline = (filled > 0) & (cv2.erode(filled, _K3, borderValue=1) == 0)
        # The whole outline, along the image border too (a border of 0s erodes the pixels next to it).
        n_all = int(np.count_nonzero((filled > 0) & (cv2.erode(filled, _K3, borderValue=0) == 0)))
        n_out = int(np.count_nonzero(outline))
        if n_out < config.container_min_outline * max(n_all, 1):
            continue  # mostly the image border: walls along the border are find_walls' case
        if heights is not None and not _hollow(heights[gy0:gy1, gx0:gx1], filled, outline, config.container_min_rim):
            continue  # a large flat top (a lying box) is no container: no floor fit for it
        full = np.zeros(labels.shape, np.uint8)
        full[gy0:gy1, gx0:gx1] = filled
        big = np.zeros((h, w), bool)
        big[::ss, ::ss] = full.view(bool)[np.ix_(rows, cols)]
        floor = fit_support_plane(z, cam, big, target)
        if floor is None or abs(float(floor.normal @ support.normal)) < max_dot:
            continue
        # The floor's heights in the region's box grown by the rim test's 2 px reach (the hull lies in the box;
        # outside the grid, the dilation sees nothing either way): the same values as on the whole grid.
        hf = height_map(z, cam, floor, stride=s, box=(gx0 * s, gy0 * s, gx1 * s, gy1 * s))
        h_max = cv2.dilate(np.nan_to_num(hf, nan=-1.0).astype(np.float32), np.ones((5, 5), np.uint8))
        # A rim stands at one height above its floor (a pile's outline does not).
        h_out = h_max[outline]
        rim_h = _median(h_out)  # np.median's value, without its first call's import of numpy.ma (~20 ms)
        rim = float(np.count_nonzero(np.abs(h_out - rim_h) < config.container_rim_spread)) / max(n_out, 1)
        if rim_h < config.container_min_rim or rim < config.container_rim_fraction:
            continue
        # The floor: its inliers inside the outline, the largest connected part, its convex hull shrunk.
        thr = target.support_threshold
        with np.errstate(invalid="ignore"):
            on_floor = ((np.abs(hf) < thr) & (filled > 0)).view(np.uint8)
        nf, flab, fstats, _ = cv2.connectedComponentsWithStats(on_floor, connectivity=8, ltype=cv2.CV_32S)
        if nf < 2:
            continue
        kf = 1 + int(np.argmax(fstats[1:, cv2.CC_STAT_AREA]))
        fv, fu = np.nonzero(flab == kf)
        fv, fu = fv + gy0, fu + gx0
        hull = cv2.convexHull(np.stack([fu, fv], axis=1).astype(np.int32))
        allowed: np.ndarray = np.zeros(labels.shape, np.uint8)
        cv2.fillConvexPoly(allowed, hull, 1)
        r = -(-config.container_margin_px // s)
        if r:
            allowed = cv2.erode(allowed, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        if not allowed.any():
            continue
        pts_c = _points(z, cam, fv * s, fu * s).mean(axis=0)
        floor_height = float(support.height(pts_c[None])[0])
        container = Container(floor_height, rim, int(np.count_nonzero(allowed)) * s * s)
        return floor, allowed.view(bool), container
    return None


def _hollow(heights: np.ndarray, filled: np.ndarray, outline: np.ndarray, min_rim: float) -> bool:
    """Whether a region's inside lies below its outline, measured on the table's ``heights`` (m, NaN
    invalid): at least a fifth of the valid inside pixels of its filled convex outline stand more than
    ``min_rim / 2`` below the median height of its valid outline pixels.

    A necessary condition of :func:`find_container`'s rim test with a margin: the floor is parallel to the
    table within the tilt the floor test allows and the rim stands ``min_rim`` above it, while a flat top
    (the usual large region above a table: a lying box) is level with its own outline."""
    valid = np.isfinite(heights)
    rim = heights[outline & valid]
    inside = (filled > 0) & ~outline & valid
    n_in = int(np.count_nonzero(inside))
    if n_in == 0 or rim.size == 0:
        return True  # nothing seen: left to the floor fit and the rim test
    rim_t = _median(rim)
    with np.errstate(invalid="ignore"):
        low = int(np.count_nonzero(inside & (heights < rim_t - 0.5 * min_rim)))
    return low >= 0.2 * n_in


def _regions(above_s: np.ndarray, border: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The regions above the support on the subsampled grid: ``(labels, stats, touches)``, 8-connected after a
    3x3 closing (the fragments of a robot part split by lost depth or thin links belong together), and per
    label whether its box comes closer than ``border`` pixels to the grid's border (label 0 never)."""
    lab_img = cv2.morphologyEx(above_s.view(np.uint8), cv2.MORPH_CLOSE, _K3)
    # BBDT gives the same labels and stats as the default algorithm, faster (as in target._components).
    _, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(lab_img, 8, cv2.CV_32S, cv2.CCL_BBDT)
    hs_h, hs_w = labels.shape
    x, y, bw, bh = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3]
    touches = (x < border) | (y < border) | (x + bw > hs_w - border) | (y + bh > hs_h - border)
    touches[0] = False
    return labels, stats, touches


def _container_workspace(
    z: np.ndarray,
    cam: Camera,
    plane: SupportPlane,
    regions: tuple[np.ndarray, np.ndarray, np.ndarray],
    s: int,
    target: TargetConfig,
    config: WorkspaceConfig,
    heights: np.ndarray | None = None,
) -> Workspace | None:
    """The workspace of a container standing wholly inside the view (:func:`find_container`) among the
    :func:`_regions` above the support, or ``None``."""
    labels, stats, touches = regions
    hs_h, hs_w = labels.shape
    cand = np.ones(len(stats), bool)
    cand[0] = False
    found = find_container(z, cam, plane, labels, stats, cand, s, target, config, heights)
    if found is None:
        return None
    floor, allowed_s, container = found
    # Its walls, fitted as along the image sides, with the floor as the support; pixels near them are out.
    hf = height_map(z, cam, floor, stride=s)
    with np.errstate(invalid="ignore"):
        above_f = hf > target.min_height
    walls = find_walls(z, cam, floor, hf, above_f, s, config)
    if walls:
        allowed_s = allowed_s & (_wall_distance(z, cam, floor, walls, s) > config.wall_margin)
    h, w = z.shape
    big = cv2.resize(allowed_s.view(np.uint8), (hs_w * s, hs_h * s), interpolation=cv2.INTER_NEAREST)
    allowed = np.ascontiguousarray(big[:h, :w]).view(bool)
    n_excl = int(np.count_nonzero(touches[1:]))
    return Workspace("auto", allowed, floor, walls, n_excl, container=container)


def find_workspace(
    z: np.ndarray,
    cam: Camera,
    target: TargetConfig | None = None,
    config: WorkspaceConfig | None = None,
    keep_px: tuple[int, int] | None = None,
) -> Workspace:
    """The automatic workspace of a prepared depth image (see the module docstring).

    Args:
        z: float32 ``(H, W)`` depth (m), 0 invalid (as :func:`pipeline.prepare_depth` returns it).
        cam: its camera.
        target: the support fit's and target selection's parameters (``min_height``, the RANSAC).
        config: the workspace parameters.
        keep_px: ``(u, v)``: the region under this pixel is kept even if it touches the border (a realigned
            view aimed at its target).
    Returns:
        A :class:`Workspace` with ``source="auto"``; its ``mask`` is ``None`` (every pixel) when no support
        plane is found or nothing is to be excluded.
    """
    target = target or TargetConfig()
    config = config or WorkspaceConfig()
    plane = fit_support_plane(z, cam, None, target)
    if plane is None:
        return Workspace("auto")
    h, w = z.shape
    s = max(1, config.stride)
    ss = max(1, target.support_stride)
    hs = height_map(z, cam, plane, stride=s)
    # The support fit's grid is every (ss/s)-th pixel of this one: the same heights, bit for bit.
    lower = lowest_support(z, cam, plane, target, heights=hs[:: ss // s, :: ss // s] if ss % s == 0 else None)
    if lower is not plane:
        plane = lower
        hs = height_map(z, cam, plane, stride=s)
    with np.errstate(invalid="ignore"):
        above_s = hs > target.min_height
    b = max(1, -(-config.border_px // s))
    regions = _regions(above_s, b)
    container = _container_workspace(z, cam, plane, regions, s, target, config, hs)
    if container is not None:
        return container
    walls = find_walls(z, cam, plane, hs, above_s, s, config)
    inside = None
    if walls:
        wall_dist = _wall_distance(z, cam, plane, walls, s)
        inside = wall_dist > config.wall_margin
        above_s &= inside
        regions = _regions(above_s, b)  # a closing, not an opening: see _regions
    labels, stats, touches = regions
    touches = touches.copy()
    hs_h, hs_w = labels.shape
    kept = False
    if walls:
        # A region lying mostly close to a wall is part of it (a curved wall's foot, a corner, the rim).
        near = (wall_dist < config.wall_band).ravel()
        lab = labels.ravel()
        n_near = np.bincount(lab, weights=near, minlength=len(stats))
        touches |= n_near >= config.wall_region_fraction * np.maximum(stats[:, cv2.CC_STAT_AREA], 1)
        touches[0] = False
    if keep_px is not None:
        ku, kv = keep_px
        if 0 <= kv < h and 0 <= ku < w:
            touches[labels[min(kv // s, hs_h - 1), min(ku // s, hs_w - 1)]] = False
    if touches.any() and not (~touches[1:]).any():
        # Every region above the support enters from the border (a close-up view, a tiny image): nothing
        # else could be a target, so they are kept rather than leave no target at all.
        touches[:] = False
        kept = True
    n_excl = int(np.count_nonzero(touches))
    if n_excl == 0 and inside is None:
        return Workspace("auto", None, plane, walls, 0, border_regions_kept=kept)
    allowed_s = np.ones(labels.shape, np.uint8) if inside is None else inside.view(np.uint8)
    if n_excl:
        # Excluded regions grown by the margin (their edges and shadows), on the subsampled grid.
        r = -(-config.exclude_margin_px // s)
        excl = cv2.dilate(touches[labels].view(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        allowed_s = allowed_s & (excl == 0)
    # Each subsampled pixel stands for its s x s block.
    hs_, ws_ = allowed_s.shape  # an integer factor: nearest resizing copies each pixel into its s x s block
    big = cv2.resize(allowed_s.view(np.uint8), (ws_ * s, hs_ * s), interpolation=cv2.INTER_NEAREST)
    allowed = np.ascontiguousarray(big[:h, :w]).view(bool)
    return Workspace("auto", allowed, plane, walls, n_excl, border_regions_kept=kept)
