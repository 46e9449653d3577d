"""Rotation-robust contour of a surface mask as a polygon of straight edges (paper 3.1, Fig. 2).

The paper connects edge points with a rule set to avoid jagged edges on rotated objects. We take OpenCV's
boundary (``findContours``), find the corners with Douglas-Peucker (``approxPolyDP``), then refit every
edge by total least squares to all boundary points between its corners and intersect neighbouring lines.
A box rotated by 0, 20 or 45 degrees gets the same straight edges and lengths within a pixel: the line fit
averages the staircase of a rotated raster edge instead of following it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import cv2
import numpy as np

from ._linalg import centred, scatter_sums
from ._native import dispatch

__all__ = ["Contour", "ContourConfig", "extract_contour"]

# Kernel guards compare dtypes by identity (numpy's native dtypes are singletons; an unusual dtype then runs
# the reference): a third of the time of ``==`` with a type, on every kernel call.
_F64, _I32, _I64 = (np.dtype(t) for t in (np.float64, np.int32, np.int64))


@dataclass(frozen=True)
class ContourConfig:
    """Parameters of the polygon extraction.

    Attributes:
        epsilon_px: Douglas-Peucker tolerance for corner finding (pixels).
        epsilon_rel: the tolerance at least this fraction of the perimeter (keeps big noisy shapes simple).
        smooth_px: radius of the morphological open/close smoothing the mask before tracing (pixels).
    """

    epsilon_px: float = 1.5
    epsilon_rel: float = 0.02
    smooth_px: int = 1


@dataclass(frozen=True)
class Contour:
    """A closed polygon in pixel coordinates with positive shoelace area in ``(u, v)``.

    Attributes:
        vertices: ``(N, 2)`` float ``(u, v)`` corners; edge i runs from vertex i to vertex i+1.
        boundary: ``(M, 2)`` int traced boundary pixels.
        normals: ``(N, 2)`` unit outward normals of the edges.
        lengths: ``(N,)`` edge lengths in pixels.
    """

    vertices: np.ndarray
    boundary: np.ndarray
    normals: np.ndarray
    lengths: np.ndarray

    @property
    def midpoints(self) -> np.ndarray:
        return 0.5 * (self.vertices + _next(self.vertices))

    @property
    def directions(self) -> np.ndarray:
        d = np.roll(self.vertices, -1, axis=0) - self.vertices
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def _next(a: np.ndarray) -> np.ndarray:
    """``np.roll(a, -1, axis=0)`` (each row's successor, cyclic) without np.roll's overhead."""
    return np.concatenate([a[1:], a[:1]])


class Line(NamedTuple):
    """A 2-D line through ``point`` along the unit ``direction`` (pixels)."""

    point: np.ndarray
    direction: np.ndarray


def _fit_line_numpy(*, points: np.ndarray) -> Line:
    c, d = centred(points)  # d == points - c
    if len(points) < 2:
        return Line(c, np.array([1.0, 0.0]))
    sxx, sxy, syy = scatter_sums(d)
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    return Line(c, np.array([math.cos(theta), math.sin(theta)]))


def _fit_line_c(ext: Any, *, points: np.ndarray) -> Line | None:
    """contour.c ``lsq_line``."""
    if not (
        points.ndim == 2
        and points.shape[1] == 2
        and len(points) >= 2
        and points.dtype is _F64
        and points.flags.c_contiguous
    ):
        return None
    cx, cy, dx, dy = ext.lsq_line(points, len(points))
    return Line(np.array([cx, cy]), np.array([dx, dy]))


_fit_line_dispatch = dispatch("contour.fit_line", _fit_line_numpy, _fit_line_c)


def _fit_line(pts: np.ndarray) -> Line:
    """Total least-squares line through ``(K, 2)`` points: centroid and unit direction.

    The direction is the scatter matrix's major axis, at ``atan2(2 sxy, sxx - syy) / 2`` with the sums run
    over the points in order (a fixed order, and ~20x cheaper than an SVD of the points; the C kernel
    computes the same doubles).
    """
    return _fit_line_dispatch(points=pts)


def _edge_normals(v: np.ndarray) -> np.ndarray:
    """Unit outward normals ``(N, 2)`` of a polygon with positive shoelace area in (u, v)."""
    d = _next(v) - v
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return np.stack([d[:, 1], -d[:, 0]], axis=1)


def _intersect(c1: np.ndarray, d1: np.ndarray, c2: np.ndarray, d2: np.ndarray) -> np.ndarray | None:
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 0.17:  # nearly parallel lines (< ~10 deg): no stable corner
        return None
    t = ((c2[0] - c1[0]) * d2[1] - (c2[1] - c1[1]) * d2[0]) / den
    return c1 + t * d1


def _first_indices_numpy(*, boundary: np.ndarray, approx: np.ndarray) -> np.ndarray:
    b = boundary.astype(np.int64)
    a = approx.astype(np.int64)
    lo = min(int(b.min()), int(a.min()))
    span = max(int(b.max()), int(a.max())) - lo + 1
    codes = (b[:, 0] - lo) * span + (b[:, 1] - lo)
    uniq, first = np.unique(codes, return_index=True)  # first occurrences (a stable sort)
    want = (a[:, 0] - lo) * span + (a[:, 1] - lo)
    pos = np.minimum(np.searchsorted(uniq, want), len(uniq) - 1)
    if np.array_equal(uniq[pos], want):
        return first[pos]
    return np.argmin(np.abs(boundary[None, :, :] - approx[:, None, :]).sum(axis=2), axis=1)


def _first_indices_c(ext: Any, *, boundary: np.ndarray, approx: np.ndarray) -> np.ndarray | None:
    """contour.c ``first_matches``: a scan for the first exact match (None: some point has none)."""
    if not (
        boundary.dtype is _I32
        and approx.dtype is _I32
        and boundary.flags.c_contiguous
        and approx.flags.c_contiguous
        and boundary.ndim == approx.ndim == 2
        and boundary.shape[1] == approx.shape[1] == 2
    ):
        return None
    out = np.empty(len(approx), np.int64)
    return out if ext.first_matches(boundary, len(boundary), approx, len(approx), out) else None


_first_indices_dispatch = dispatch("contour.first_indices", _first_indices_numpy, _first_indices_c)


def _first_indices(boundary: np.ndarray, approx: np.ndarray) -> np.ndarray:
    """Per ``approx`` point, the first index of its L1-nearest ``boundary`` point (``(M, 2)``, ``(K, 2)`` int).

    Douglas-Peucker keeps a subset of the boundary points, whose nearest point is then the first exact
    match (distance 0): found through the first occurrences of the sorted point codes instead of the
    (K, M) distance table, which remains the fallback.
    """
    return _first_indices_dispatch(boundary=boundary, approx=approx)


class Polygon(NamedTuple):
    """The straight-edged polygon of a contour: vertices ``(N, 2)``, outward unit normals ``(N, 2)`` of the
    edges (vertex i to i + 1) and their lengths ``(N,)``, pixels."""

    vertices: np.ndarray
    normals: np.ndarray
    lengths: np.ndarray


def _polygon_numpy(*, bpts: np.ndarray, order: np.ndarray, eps: float) -> Polygon:
    n = len(order)
    idx = order.tolist()
    lines = []
    for i in range(n):
        a, b = idx[i], idx[(i + 1) % n]
        seg = bpts[a : b + 1] if b > a else np.vstack([bpts[a:], bpts[: b + 1]])
        # Drop the corner neighbourhoods: rounded raster corners bias the line fit.
        k = len(seg)
        trim = min(k // 5, 3)
        core = seg[trim : k - trim] if k - 2 * trim >= 2 else seg
        lines.append(_fit_line(core))
    verts = []
    for i in range(n):
        c1, d1 = lines[i - 1]
        c2, d2 = lines[i]
        p = _intersect(c1, d1, c2, d2)
        b = bpts[idx[i]]
        far = p is not None and math.sqrt((p[0] - b[0]) * (p[0] - b[0]) + (p[1] - b[1]) * (p[1] - b[1])) > 3 * eps + 2
        verts.append(b if p is None or far else p)
    v = np.asarray(verts, dtype=np.float64)
    # Orientation: positive shoelace area in (u, v); the outward normal of edge direction (du, dv) is then
    # (dv, -du).
    area = 0.5 * np.sum(v[:, 0] * _next(v[:, 1]) - _next(v[:, 0]) * v[:, 1])
    if area < 0:
        v = v[::-1]
    normals = _edge_normals(v)
    # Move every edge half a pixel outwards: the traced boundary runs through the outermost pixel centres,
    # the object's edge lies half a pixel further out. Each vertex moves along the bisector of its edges.
    s = np.concatenate([normals[-1:], normals[:-1]]) + normals  # previous edge's normal + this one's
    cos_half = np.maximum(np.linalg.norm(s, axis=1) / 2.0, 0.3)
    v = v + 0.5 * s / np.maximum(np.linalg.norm(s, axis=1, keepdims=True), 1e-12) / cos_half[:, None]
    lengths = np.linalg.norm(_next(v) - v, axis=1)
    return Polygon(v, normals, lengths)


def _polygon_c(ext: Any, *, bpts: np.ndarray, order: np.ndarray, eps: float) -> Polygon | None:
    """contour.c ``polygon``: the same float64 operations in the same order, in one pass."""
    n = len(order)
    if not (
        n >= 3
        and order.dtype is _I64
        and order.flags.c_contiguous
        and bpts.dtype is _F64
        and bpts.flags.c_contiguous
        and bpts.ndim == 2
        and bpts.shape[1] == 2
    ):
        return None
    v, normals, lengths = np.empty((n, 2)), np.empty((n, 2)), np.empty(n)
    ext.polygon(bpts, len(bpts), order, n, float(eps), v, normals, lengths)
    return Polygon(v, normals, lengths)


# The polygon of the boundary points bpts (M, 2) float64 through the sorted corner indices order (N >= 3):
# a line fitted to each run between corners, corners at their intersections (unless far from the boundary).
_polygon = dispatch("contour.polygon", _polygon_numpy, _polygon_c)


def extract_contour(
    mask: np.ndarray,
    config: ContourConfig = ContourConfig(),
    *,
    bbox: tuple[int, int, int, int] | None = None,
    hole_min_px: float = 0.0,
) -> Contour | None:
    """The outer polygon of the largest blob in a bool ``(H, W)`` mask, or ``None`` if it is too small.

    Vertices lie on the boundary between surface and background pixels (half a pixel outside the outermost
    surface pixel centres), so edge-to-edge distances equal the object's extent in pixels. ``bbox =
    (x0, y0, x1, y1)`` (pixels, inclusive-exclusive), when given, must contain every nonzero pixel: the
    mask's bounding box is then searched there only (same result). With ``hole_min_px`` > 0, every hole of
    at least that many pixels (after the smoothing) is joined to the outside by a one-pixel cut straight up
    from its top, so that the polygon runs around the hole too: T-beams on the hole's edges then cross the
    wall to the outer edge (a tape roll lying flat, a ring: a pinch of the wall with one finger in the
    hole), where the outer polygon alone only offers closing lines across the whole ring with the hole at
    their centre.
    """
    m: np.ndarray = mask.view(np.uint8) if mask.dtype == bool else mask.astype(np.uint8)
    # Smooth and trace only the mask's bounding box plus a margin: the opening and closing reach 2 r pixels
    # and findContours needs a zero frame, so the margin keeps every result (and the contour's absolute
    # coordinates, via the offset) identical to working on the whole image, at a fraction of the cost.
    if bbox is not None:
        bx0, by0 = max(0, int(bbox[0])), max(0, int(bbox[1]))
        x, y, w, h = cv2.boundingRect(
            np.ascontiguousarray(m[by0 : max(by0, int(bbox[3])), bx0 : max(bx0, int(bbox[2]))])
        )
        x, y = x + bx0, y + by0
    else:
        x, y, w, h = cv2.boundingRect(np.ascontiguousarray(m))
    if w == 0 or h == 0:
        return None
    r = max(0, config.smooth_px)
    pad = 2 * r + 2
    x0, y0 = max(0, x - pad), max(0, y - pad)
    m = m[y0 : min(m.shape[0], y + h + pad), x0 : min(m.shape[1], x + w + pad)]
    m = np.ascontiguousarray(m) if r == 0 else m
    if r > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)
        m = cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k)
    if hole_min_px > 0:
        m = _cut_holes(m, hole_min_px)
    cnts, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(x0, y0))
    if not cnts:
        return None
    cnt = max(cnts, key=cv2.contourArea)
    if len(cnt) < 8 or cv2.contourArea(cnt) < 16:
        return None
    boundary = cnt[:, 0, :].astype(np.int32)
    perim = cv2.arcLength(cnt, True)
    eps = max(config.epsilon_px, config.epsilon_rel * perim)
    approx = cv2.approxPolyDP(cnt, eps, True)[:, 0, :]
    # Indices of the corners along the boundary (the first L1-nearest boundary point), in order.
    order = np.sort(_first_indices(boundary, approx))
    bpts = boundary.astype(np.float64)
    n = len(order)
    if n < 3:
        return None
    v, normals, lengths = _polygon(bpts=bpts, order=order, eps=eps)
    return Contour(vertices=v, boundary=boundary, normals=normals, lengths=lengths)


def _cut_holes(m: np.ndarray, min_area_px: float) -> np.ndarray:
    """The uint8 mask ``m`` with every hole of at least ``min_area_px`` pixels joined to the outside by a
    one-pixel cut straight up from the hole's top (``m`` itself when there is none)."""
    cnts, hier = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hier is None:
        return m
    holes = [c for c, h in zip(cnts, hier[0], strict=True) if h[3] >= 0 and cv2.contourArea(c) >= min_area_px]
    if not holes:
        return m
    out = m.copy()
    for c in holes:
        pts = c[:, 0, :]
        u, v = (int(t) for t in pts[np.argmin(pts[:, 1])])  # the hole's topmost boundary pixel (in the mask)
        free = np.nonzero(m[: v + 1, u] == 0)[0]
        top = int(free[-1]) + 1 if free.size else 0  # the run of mask pixels above the hole starts here
        out[top : v + 1, u] = 0
    return out
