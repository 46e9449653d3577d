"""The target's connected top surface around the seed (paper 3.1).

The paper clusters the points of a camera-facing surface by their depth value. We grow the surface by the
distance to a local plane fitted around the seed, which is the same depth band when the plane faces the
camera and still works when it is tilted, then keep the connected region that contains the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import _native
from ._linalg import dot3, plane_distance, plane_lsq
from .camera import Camera

__all__ = ["Surface", "SurfaceConfig", "segment_surface"]


@dataclass(frozen=True)
class SurfaceConfig:
    """Parameters of surface segmentation.

    Attributes:
        seed_radius: half size of the window around the seed for the initial plane (m).
        tolerance: base distance to the plane for surface membership (m); grows like Kinect noise with z^2.
        curvature_tolerance: extra tolerance for gently curved tops (m), e.g. a lying cylinder's crest.
        iterations: refits of the plane on the grown surface.
        edge_step: a depth step larger than this within a 3x3 neighbourhood is an edge the surface
            does not cross (m).
    """

    seed_radius: float = 0.008
    tolerance: float = 0.004
    curvature_tolerance: float = 0.002
    iterations: int = 2
    edge_step: float = 0.006


@dataclass(frozen=True)
class Surface:
    """A planar-ish top surface.

    Attributes:
        mask: bool ``(H, W)`` surface pixels (holes from dropouts filled).
        normal: unit plane normal in the camera frame, towards the camera.
        point: a point on the plane (the surface centroid, m).
        pixels: number of surface pixels.
    """

    mask: np.ndarray
    normal: np.ndarray
    point: np.ndarray
    pixels: int


def _towards_camera(n: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (-n if dot3(n, c) > 0 else n), c


def _plane_lsq(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane (normal towards the camera, centroid)."""
    return _towards_camera(*plane_lsq(p))


def segment_surface(depth: np.ndarray, camera: Camera, seed_px: tuple[int, int], region: np.ndarray,
                    config: SurfaceConfig = SurfaceConfig(),
                    bbox: tuple[int, int, int, int] | None = None) -> Surface | None:
    """Grow the surface through the seed inside ``region`` (bool ``(H, W)``, e.g. the object's component).

    Works on the bounding box of ``region`` only (``bbox = (x0, y0, x1, y1)`` when known), so the cost
    scales with the object, not the image.
    Returns ``None`` when the seed has too few valid neighbours to fit a plane.
    """
    if bbox is None:
        x, y, w, h = cv2.boundingRect(region.view(np.uint8))
        bbox = (x, y, x + w, y + h)
    x0, y0, x1, y1 = bbox
    if x1 <= x0 or y1 <= y0 or not region[y0:y1, x0:x1].any():
        return None
    reg = region[y0:y1, x0:x1]
    # The membership tests run in float32, the fits in float64 on the depth as given: for float32 depth (as
    # prepare_depth gives it) that is the float32 value widened, so no float64 copy is needed.
    z32 = np.ascontiguousarray(depth[y0:y1, x0:x1], dtype=np.float32)
    z64 = None if depth.dtype == np.float32 else depth[y0:y1, x0:x1].astype(np.float64)
    valid = ((z32 if z64 is None else z64) > 0) & reg
    u0, v0 = seed_px
    zs = float(depth[v0, u0]) if depth[v0, u0] > 0 else float(np.median(
        z32[valid].astype(np.float64) if z64 is None else z64[valid]))
    r = max(2, round(config.seed_radius * camera.fx / zs))
    win = np.zeros_like(valid)
    wr0, wc0 = max(0, v0 - y0 - r), max(0, u0 - x0 - r)  # the seed window, rows wr0.. and columns wc0..
    win[wr0:v0 - y0 + r + 1, wc0:u0 - x0 + r + 1] = True
    wv = win & valid
    if np.count_nonzero(wv) < 6:
        return None
    gx = (np.arange(x0, x1) - camera.cx) / camera.fx
    gy = (np.arange(y0, y1) - camera.cy) / camera.fy
    hb, wb = z32.shape
    c_mod = _native.cfront

    def points(m: np.ndarray, r0: int = 0, c0: int = 0) -> np.ndarray:
        """``(K, 3)`` camera-frame points ``(z gx, z gy, z)`` of the pixels of ``m``, in raster order; ``m``
        may be the sub-box of rows ``r0..`` and columns ``c0..``."""
        rr, cc = np.nonzero(m)
        rr += r0
        cc += c0
        zz = z32[rr, cc].astype(np.float64) if z64 is None else z64[rr, cc]
        return np.stack([zz * gx[cc], zz * gy[rr], zz], axis=1)

    def fit(m: np.ndarray, i0: int, i1: int, j0: int, j1: int) -> tuple[np.ndarray, np.ndarray]:
        """:func:`_plane_lsq` of ``points(m)``, whose pixels lie in rows i0..i1 and columns j0..j1 (inclusive-
        exclusive); the C kernel reads them straight from the depth there."""
        if c_mod is not None and z64 is None:
            r = c_mod.grid_plane(z32, m.view(np.uint8), hb, wb, gx, gy, i0, i1, j0, j1)
            if r is not None:  # else no pixel or LAPACK: the Python code
                return _towards_camera(np.array(r[:3]), np.array(r[3:]))
        return _plane_lsq(points(m))

    def tables(n: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.float32]:
        """The plane distance n . (p - c) as (ax[j] + ay[i]) z - nc, with p = z (gx, gy, 1), in float32."""
        return (n[0] * gx).astype(np.float32), (n[1] * gy + n[2]).astype(np.float32), np.float32(dot3(n, c))

    def below(n: np.ndarray, c: np.ndarray, allowed: np.ndarray) -> np.ndarray:
        """``allowed & (|n . (p - c)| < tol)`` per box pixel: one float32 multiply-add per pixel from row/column
        tables."""
        ax, ay, nc = tables(n, c)
        if c_mod is not None:
            out = np.empty((hb, wb), np.uint8)
            c_mod.surface_below(z32, allowed.view(np.uint8), hb, wb, ax, ay, float(nc), float(tol32), out)
            return out.view(bool)
        a = ax[None, :] + ay[:, None]
        a *= z32
        a -= nc
        return allowed & (np.abs(a, out=a) < tol)  # float32 comparison (NEP 50), as the kernel's

    tol = config.tolerance * max(1.0, zs) ** 2 + config.curvature_tolerance
    tol32 = np.float32(tol)
    # Depth edges (a 3x3 max-min step above edge_step) separate touching objects of similar height,
    # where the plane distance alone would leak through the shallow groove between them.
    k3 = np.ones((3, 3), np.uint8)
    valid_all = valid
    edge = config.edge_step
    fast = c_mod is not None and type(edge) in (int, float) and abs(edge) < 3e38
    stepped: np.ndarray | None = None  # valid after the edge cut (the C growth computes it only where it looks)

    def step_cut() -> np.ndarray:
        if fast:
            out = np.empty((hb, wb), bool)
            c_mod.step_free(z32, valid_all.view(np.uint8), hb, wb, float(np.float32(edge)), out.view(np.uint8))
            return out
        zf = np.where(valid_all, z32, np.float32(0.0))
        step = cv2.dilate(zf, k3) - cv2.erode(np.where(valid_all, zf, np.float32(10.0)), k3)
        return valid_all & (step < edge)  # float32 comparison (NEP 50)

    wr1, wc1 = min(hb, v0 - y0 + r + 1), min(wb, u0 - x0 + r + 1)
    seed_plane = None
    if c_mod is not None and z64 is None:  # the code below in one pass (None: a fit needs LAPACK)
        seed_plane = c_mod.window_plane(z32, wv.view(np.uint8), hb, wb, gx, gy, wr0, wr1, wc0, wc1, float(tol))
    if seed_plane is not None:
        n, c = np.array(seed_plane[:3]), np.array(seed_plane[3:])
    else:
        wp = points(wv[wr0:wr1, wc0:wc1], wr0, wc0)  # the window's points only
        n, c = _plane_lsq(wp)
        fitted = None  # the window pixels of the last fit (None: all of them)
        for _ in range(2):  # trimmed refit: window pixels over an edge must not tilt the seed plane
            keep = plane_distance(wp - c, n, 0.0) < tol  # |n . (p - c)|
            if np.count_nonzero(keep) < 6:
                break
            if keep.all() if fitted is None else np.array_equal(keep, fitted):
                break  # a fixed point: the refit would reproduce the current plane exactly
            n, c = _plane_lsq(wp.compress(keep, axis=0))
            fitted = keep
    fitted = None  # the surface pixels of the last fit
    rows, cols = (0, hb), (0, wb)  # rows and columns (inclusive-exclusive) holding the surface
    reg8 = np.ascontiguousarray(reg).view(np.uint8)
    grown_px = 0  # the pixels of the last iteration's surface
    for _ in range(config.iterations + 1):
        grown = None
        if fast:
            # The numpy code below, evaluated only where the fill from the seed reaches (None: the seed is
            # off the closed candidates, and the numpy code picks the component). It also compares them with
            # the last fit's pixels and fits them (as fit() does for float32 depth).
            ax, ay, nc = tables(n, c)
            surf, sp = np.empty((hb, wb), bool), np.empty((hb, wb), bool)
            # A surface that was large in the last iteration is grown by whole-box passes at once (budget 0),
            # else lazily until it turns out large (the kernel's default budget); the same result either way.
            budget = 0 if grown_px * 16 > hb * wb else -1
            prev = b"" if fitted is None else fitted.view(np.uint8)
            grown = c_mod.grow_surface(z32, valid_all.view(np.uint8), reg8, hb, wb, ax, ay, float(nc),
                                       float(tol32), float(np.float32(edge)), v0 - y0, u0 - x0,
                                       surf.view(np.uint8), sp.view(np.uint8), prev, gx, gy, budget)
        same = plane = None  # the kernel's answers, when it gave them
        if grown is not None:
            grown_px, n_sp = grown[0], grown[1]
            rows, cols = grown[2:4], grown[4:6]
            # The kernel's fit uses the float32 depth: the float64 one (z64) is fitted below instead.
            same, plane = bool(grown[6]), (grown[8] if grown[7] and z64 is None else None)
        else:
            stepped = step_cut() if stepped is None else stepped
            cand = below(n, c, stepped)
            # Close one-pixel gaps (dropouts, quantisation steps) before connectivity.
            cand8 = cv2.morphologyEx(cand.view(np.uint8), cv2.MORPH_CLOSE, k3)
            cand8 &= reg8
            _, lab = cv2.connectedComponents(cand8, connectivity=4)
            sl = lab[v0 - y0, u0 - x0]
            if sl == 0:  # seed fell off (noise): take the component under the seed window with most pixels
                under = lab[win]
                under = under[under > 0]
                if under.size == 0:
                    return None
                sl = int(np.bincount(under).argmax())
            surf = lab == sl
            sp = surf & stepped
            n_sp = int(np.count_nonzero(sp))
            rows, cols = (0, hb), (0, wb)
        if n_sp < 6:
            return None
        if fitted is not None and (np.array_equal(sp, fitted) if same is None else same):
            # A fixed point: refitting the same pixels gives the same plane, so every further iteration
            # would repeat this one exactly.
            break
        n, c = fit(sp, *rows, *cols) if plane is None else _towards_camera(np.array(plane[:3]), np.array(plane[3:]))
        fitted = sp
    # The edge cut also removed the surface's own rim pixels (they neighbour the drop): give them back.
    # Rim and hole filling change nothing two pixels beyond the surface's rows and columns, so they work there.
    b0, b1 = max(0, rows[0] - 2), min(hb, rows[1] + 2)
    a0, a1 = max(0, cols[0] - 2), min(wb, cols[1] + 2)
    if c_mod is not None:  # the code below in one pass
        ax, ay, nc = tables(n, c)
        sub = np.empty((b1 - b0, a1 - a0), bool)
        c_mod.surface_rim(z32, valid_all.view(np.uint8), hb, wb, ax, ay, float(nc), float(tol32), surf.view(np.uint8),
                          b0, b1, a0, a1, sub.view(np.uint8))
    else:
        sub = np.ascontiguousarray(surf[b0:b1, a0:a1])
        sub = cv2.dilate(sub.view(np.uint8), k3).view(bool) & below(n, c, valid_all)[b0:b1, a0:a1] | sub
    # Fill interior holes (dropouts) so the contour is the outer boundary.
    filled = sub.view(np.uint8)  # a fresh array: drawing into it in place is fine
    cnts, _ = cv2.findContours(filled, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(filled, cnts, -1, 1, thickness=cv2.FILLED)
    mask = np.zeros(depth.shape, dtype=bool)
    mask[y0 + b0:y0 + b1, x0 + a0:x0 + a1] = filled.view(bool)
    return Surface(mask=mask, normal=n, point=c, pixels=int(np.count_nonzero(filled)))  # mask is 0 elsewhere
