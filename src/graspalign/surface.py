"""The target's connected top surface around the seed (paper 3.1).

The paper clusters the points of a camera-facing surface by their depth value. We grow the surface by the
distance to a local plane fitted around the seed, which is the same depth band when the plane faces the
camera and still works when it is tilted, then keep the connected region that contains the seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import cv2
import numpy as np

from ._linalg import Plane, dot3, plane_distance, plane_lsq
from ._native import dispatch
from .camera import Camera, cached_rays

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


class Band(NamedTuple):
    """A plane's distance ``n . (p - c)`` over a box as ``(ax[j] + ay[i]) z - nc`` with ``p = z (gx, gy, 1)``,
    in float32: ``ax = n0 gx``, ``ay = n1 gy + n2``, ``nc = n . c``."""

    ax: np.ndarray
    ay: np.ndarray
    nc: np.float32


def _band(plane: Plane, gx: np.ndarray, gy: np.ndarray) -> Band:
    n, c = plane
    return Band((n[0] * gx).astype(np.float32), (n[1] * gy + n[2]).astype(np.float32), np.float32(dot3(n, c)))


def _towards_camera(plane: Plane) -> Plane:
    n, c = plane
    return Plane(-n if dot3(n, c) > 0 else n, c)


def _points(z: np.ndarray, mask: np.ndarray, gx: np.ndarray, gy: np.ndarray, r0: int = 0, c0: int = 0) -> np.ndarray:
    """``(K, 3)`` camera-frame points ``(z gx, z gy, z)`` (float64) of the pixels of ``mask``, in raster order;
    ``mask`` may be the sub-box of rows ``r0..`` and columns ``c0..``."""
    rr, cc = np.nonzero(mask)
    rr += r0
    cc += c0
    zz = z[rr, cc].astype(np.float64)
    return np.stack([zz * gx[cc], zz * gy[rr], zz], axis=1)


# The guards compare dtypes by identity (numpy's native dtypes are singletons; a byte-swapped or otherwise
# unusual dtype then runs the reference): a third of the time of ``==`` with a type, on every kernel call.
_BOOL = np.dtype(bool)
_F32 = np.dtype(np.float32)


def _is_mask(m: np.ndarray, shape: tuple[int, ...]) -> bool:
    """A C-ordered bool array of ``shape``: the kernels read it as bytes (0/1) without a uint8 view."""
    return m.dtype is _BOOL and m.shape == shape and m.flags.c_contiguous


def _is_z32(z: np.ndarray) -> bool:
    return z.dtype is _F32 and z.ndim == 2 and z.flags.c_contiguous


def _is_float32_threshold(x: object) -> bool:
    """A Python number, compared in float32 by numpy (NEP 50) and passed to C as the same float32."""
    return type(x) in (int, float) and abs(x) < 3e38  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------- the band test
def _below_numpy(*, z: np.ndarray, allowed: np.ndarray, band: Band, tol: np.float32) -> np.ndarray:
    a = band.ax[None, :] + band.ay[:, None]
    a *= z
    a -= band.nc
    return allowed & (np.abs(a, out=a) < tol)  # float32 comparison (NEP 50), as the kernel's


def _below_c(ext: Any, *, z: np.ndarray, allowed: np.ndarray, band: Band, tol: np.float32) -> np.ndarray | None:
    """surface.c ``surface_below``."""
    h, w = z.shape
    if not (_is_z32(z) and _is_mask(allowed, z.shape) and band.ax.shape == (w,) and band.ay.shape == (h,)):
        return None
    out = np.empty((h, w), bool)
    ext.surface_below(z, allowed, h, w, band.ax, band.ay, float(band.nc), float(tol), out)
    return out


# allowed & (|n . (p - c)| < tol) per box pixel: one float32 multiply-add per pixel from the band's tables.
_below = dispatch("surface.below", _below_numpy, _below_c)


# ---------------------------------------------------------------------------------- the depth-edge cut
_K3 = np.ones((3, 3), np.uint8)


def _step_cut_numpy(*, z: np.ndarray, valid: np.ndarray, edge: float) -> np.ndarray:
    zf = np.where(valid, z, np.float32(0.0))
    step = cv2.dilate(zf, _K3) - cv2.erode(np.where(valid, zf, np.float32(10.0)), _K3)
    return valid & (step < edge)  # float32 comparison (NEP 50)


def _step_cut_c(ext: Any, *, z: np.ndarray, valid: np.ndarray, edge: float) -> np.ndarray | None:
    """surface.c ``step_free``."""
    if not (_is_z32(z) and _is_mask(valid, z.shape) and _is_float32_threshold(edge)):
        return None
    out = np.empty(z.shape, bool)
    ext.step_free(z, valid, z.shape[0], z.shape[1], float(np.float32(edge)), out)
    return out


# valid & (3x3 max - min of the depth < edge), max over valid pixels (else 0), min over them (else 10): depth
# edges separate touching objects of similar height, where the plane distance alone would leak through the
# shallow groove between them.
_step_cut = dispatch("surface.step_cut", _step_cut_numpy, _step_cut_c)


# ---------------------------------------------------------------------------------- the plane fits
def _fit_pixels_numpy(
    *, z: np.ndarray, mask: np.ndarray, gx: np.ndarray, gy: np.ndarray, rows: tuple[int, int], cols: tuple[int, int]
) -> Plane:
    (i0, i1), (j0, j1) = rows, cols
    return _towards_camera(plane_lsq(_points(z, mask[i0:i1, j0:j1], gx, gy, i0, j0)))


def _fit_pixels_c(
    ext: Any,
    *,
    z: np.ndarray,
    mask: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    rows: tuple[int, int],
    cols: tuple[int, int],
) -> Plane | None:
    """surface.c ``grid_plane`` (None: no pixel, or the eigenvector needs LAPACK)."""
    h, w = z.shape
    if not (_is_z32(z) and _is_mask(mask, z.shape) and gx.shape == (w,) and gy.shape == (h,)):
        return None
    r = ext.grid_plane(z, mask, h, w, gx, gy, *rows, *cols)
    return None if r is None else _towards_camera(Plane(np.array(r[:3]), np.array(r[3:])))


# The least-squares plane (normal towards the camera, centroid) of the points of the mask's pixels, which lie
# in rows[0]..rows[1] and cols[0]..cols[1] (inclusive-exclusive).
_fit_pixels = dispatch("surface.fit_pixels", _fit_pixels_numpy, _fit_pixels_c)


def _seed_plane_numpy(
    *,
    z: np.ndarray,
    mask: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    rows: tuple[int, int],
    cols: tuple[int, int],
    tol: float,
) -> Plane:
    (i0, i1), (j0, j1) = rows, cols
    wp = _points(z, mask[i0:i1, j0:j1], gx, gy, i0, j0)  # the window's points only
    plane = _towards_camera(plane_lsq(wp))
    fitted = None  # the window pixels of the last fit (None: all of them)
    for _ in range(2):  # trimmed refit: window pixels over an edge must not tilt the seed plane
        keep = plane_distance(wp - plane.point, plane.normal, 0.0) < tol  # |n . (p - c)|
        if np.count_nonzero(keep) < 6:
            break
        if keep.all() if fitted is None else np.array_equal(keep, fitted):
            break  # a fixed point: the refit would reproduce the current plane exactly
        plane = _towards_camera(plane_lsq(wp.compress(keep, axis=0)))
        fitted = keep
    return plane


def _seed_plane_c(
    ext: Any,
    *,
    z: np.ndarray,
    mask: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    rows: tuple[int, int],
    cols: tuple[int, int],
    tol: float,
) -> Plane | None:
    """surface.c ``window_plane`` (None: a fit needs LAPACK, or fewer than 6 pixels)."""
    h, w = z.shape
    if not (_is_z32(z) and _is_mask(mask, z.shape) and gx.shape == (w,) and gy.shape == (h,)):
        return None
    r = ext.window_plane(z, mask, h, w, gx, gy, *rows, *cols, float(tol))
    return None if r is None else Plane(np.array(r[:3]), np.array(r[3:]))


# The seed window's plane: the fit of the mask's pixels in rows x cols, refitted at most twice to the points
# within tol of it while they are at least 6 and change.
_seed_plane = dispatch("surface.seed_plane", _seed_plane_numpy, _seed_plane_c)


# ---------------------------------------------------------------------------------- one growth step
class Growth(NamedTuple):
    """One growth step of the surface in its box.

    Attributes:
        surface: bool ``(h, w)``, the 4-connected component through the seed of the closed band pixels.
        stepped: bool ``(h, w)``, ``surface`` after the edge cut (the pixels the plane is fitted to).
        pixels: the pixels of ``surface``.
        stepped_pixels: the pixels of ``stepped``.
        rows, cols: the rows and columns (inclusive-exclusive) holding ``surface``.
        same: whether ``stepped`` equals the previous step's.
        plane: the fit of ``stepped`` (:func:`_fit_pixels`); ``None`` when it has fewer than 6 pixels or is the
            same as before (the growth stops then).
    """

    surface: np.ndarray
    stepped: np.ndarray
    pixels: int
    stepped_pixels: int
    rows: tuple[int, int]
    cols: tuple[int, int]
    same: bool
    plane: Plane | None


def _bounds(m: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]]:
    """The rows and columns (inclusive-exclusive) holding the pixels of the non-empty bool ``m``."""
    rr = np.flatnonzero(m.any(axis=1))
    cc = np.flatnonzero(m.any(axis=0))
    return (int(rr[0]), int(rr[-1]) + 1), (int(cc[0]), int(cc[-1]) + 1)


def _growth(
    surf: np.ndarray,
    sp: np.ndarray,
    pixels: int,
    n_sp: int,
    rows: tuple[int, int],
    cols: tuple[int, int],
    same: bool,
    z_fit: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
) -> Growth:
    plane = None if n_sp < 6 or same else _fit_pixels(z=z_fit, mask=sp, gx=gx, gy=gy, rows=rows, cols=cols)
    return Growth(surf, sp, pixels, n_sp, rows, cols, same, plane)


def _grow_numpy(
    *,
    z: np.ndarray,
    z_fit: np.ndarray,
    valid: np.ndarray,
    region: np.ndarray,
    band: Band,
    tol: np.float32,
    edge: float,
    seed: tuple[int, int],
    window: tuple[int, int, int, int],
    previous: np.ndarray | None,
    gx: np.ndarray,
    gy: np.ndarray,
    budget: int,
) -> Growth | None:
    del budget  # the compiled kernel's strategy only
    stepped = _step_cut(z=z, valid=valid, edge=edge)
    cand = _below(z=z, allowed=stepped, band=band, tol=tol)
    # Close one-pixel gaps (dropouts, quantisation steps) before connectivity.
    cand8: np.ndarray = cv2.morphologyEx(cand.view(np.uint8), cv2.MORPH_CLOSE, _K3)
    cand8 &= region.view(np.uint8)
    _, lab = cv2.connectedComponents(cand8, connectivity=4)
    label = lab[seed]
    if label == 0:  # seed fell off (noise): take the component under the seed window with most pixels
        r0, r1, c0, c1 = window
        under = lab[r0:r1, c0:c1]
        under = under[under > 0]
        if under.size == 0:
            return None
        label = int(np.bincount(under).argmax())
    surf = lab == label
    sp = surf & stepped
    rows, cols = _bounds(surf)
    same = previous is not None and np.array_equal(sp, previous)
    return _growth(surf, sp, int(np.count_nonzero(surf)), int(np.count_nonzero(sp)), rows, cols, same, z_fit, gx, gy)


def _grow_c(
    ext: Any,
    *,
    z: np.ndarray,
    z_fit: np.ndarray,
    valid: np.ndarray,
    region: np.ndarray,
    band: Band,
    tol: np.float32,
    edge: float,
    seed: tuple[int, int],
    window: tuple[int, int, int, int],
    previous: np.ndarray | None,
    gx: np.ndarray,
    gy: np.ndarray,
    budget: int,
) -> Growth | None:
    """surface.c ``grow_surface``: evaluated only where the fill from the seed reaches (lazily, or by whole-box
    passes once the surface turns out large: ``budget`` 0 at once, -1 the kernel's default; the same result
    either way). None when the seed is off the closed band pixels: the reference then picks the component."""
    del window
    h, w = z.shape
    if not (
        _is_z32(z)
        and _is_mask(valid, z.shape)
        and _is_mask(region, z.shape)
        and _is_float32_threshold(edge)
        and band.ax.shape == (w,)
        and band.ay.shape == (h,)
        and gx.shape == (w,)
        and gy.shape == (h,)
        and (previous is None or _is_mask(previous, z.shape))
    ):
        return None
    surf, sp = np.empty((h, w), bool), np.empty((h, w), bool)
    prev = b"" if previous is None else previous
    r = ext.grow_surface(
        z,
        valid,
        region,
        h,
        w,
        band.ax,
        band.ay,
        float(band.nc),
        float(tol),
        float(np.float32(edge)),
        seed[0],
        seed[1],
        surf,
        sp,
        prev,
        gx,
        gy,
        budget,
    )
    if r is None:
        return None
    pixels, n_sp, i0, i1, j0, j1, same, ok, fit = r
    same = bool(same)
    if ok and z_fit.dtype is _F32 and n_sp >= 6 and not same:  # the kernel's fit read the same depth
        return Growth(
            surf,
            sp,
            pixels,
            n_sp,
            (i0, i1),
            (j0, j1),
            same,
            _towards_camera(Plane(np.array(fit[:3]), np.array(fit[3:]))),
        )
    return _growth(surf, sp, pixels, n_sp, (i0, i1), (j0, j1), same, z_fit, gx, gy)


# One growth step: the band pixels of the plane after the edge cut, closed (3x3), in the region, their
# 4-connected component through the seed (row, column) or, when the seed fell off, the largest one under the
# seed window (rows r0..r1, columns c0..c1); None when there is none. z is the float32 depth of the box,
# z_fit the depth the fits read (z itself, or its float64 original).
_grow = dispatch("surface.grow", _grow_numpy, _grow_c)


# ---------------------------------------------------------------------------------- the rim step
def _rim_numpy(
    *,
    z: np.ndarray,
    valid: np.ndarray,
    surface: np.ndarray,
    band: Band,
    tol: np.float32,
    rows: tuple[int, int],
    cols: tuple[int, int],
) -> np.ndarray:
    (b0, b1), (a0, a1) = rows, cols
    sub = np.ascontiguousarray(surface[b0:b1, a0:a1])
    near = cv2.dilate(sub.view(np.uint8), _K3).view(bool)
    sub_band = Band(band.ax[a0:a1], band.ay[b0:b1], band.nc)
    return near & _below(z=z[b0:b1, a0:a1], allowed=valid[b0:b1, a0:a1], band=sub_band, tol=tol) | sub


def _rim_c(
    ext: Any,
    *,
    z: np.ndarray,
    valid: np.ndarray,
    surface: np.ndarray,
    band: Band,
    tol: np.float32,
    rows: tuple[int, int],
    cols: tuple[int, int],
) -> np.ndarray | None:
    """surface.c ``surface_rim``."""
    h, w = z.shape
    (b0, b1), (a0, a1) = rows, cols
    if not (
        _is_z32(z)
        and _is_mask(valid, z.shape)
        and _is_mask(surface, z.shape)
        and band.ax.shape == (w,)
        and band.ay.shape == (h,)
        and 0 <= b0 < b1 <= h
        and 0 <= a0 < a1 <= w
    ):
        return None
    out = np.empty((b1 - b0, a1 - a0), bool)
    ext.surface_rim(
        z,
        valid,
        h,
        w,
        band.ax,
        band.ay,
        float(band.nc),
        float(tol),
        surface,
        b0,
        b1,
        a0,
        a1,
        out,
    )
    return out


# The surface with its rim given back, in rows x cols of the box: the edge cut also removed the surface's own
# rim pixels (they neighbour the drop), so the valid band pixels next to the surface join it.
_rim = dispatch("surface.rim", _rim_numpy, _rim_c)


# ---------------------------------------------------------------------------------- the algorithm
class _Box(NamedTuple):
    """The region's bounding box ``(x0, y0)``-based: float32 depth, the depth the fits read, valid pixels,
    the region, and the normalised ray coordinates ``gx = (u - cx) / fx``, ``gy = (v - cy) / fy``."""

    x0: int
    y0: int
    z: np.ndarray
    z_fit: np.ndarray
    valid: np.ndarray
    region: np.ndarray
    gx: np.ndarray
    gy: np.ndarray


def _box(depth: np.ndarray, camera: Camera, region: np.ndarray, bbox: tuple[int, int, int, int]) -> _Box:
    x0, y0, x1, y1 = bbox
    reg = np.ascontiguousarray(region[y0:y1, x0:x1])
    # The membership tests run in float32, the fits in float64 on the depth as given: for float32 depth (as
    # prepare_depth gives it) that is the float32 value widened, so no float64 copy is needed.
    z32 = np.ascontiguousarray(depth[y0:y1, x0:x1], dtype=np.float32)
    z_fit = z32 if depth.dtype == np.float32 else depth[y0:y1, x0:x1].astype(np.float64)
    valid = (z_fit > 0) & reg
    if depth.shape == (camera.height, camera.width):  # the camera's ray tables: the same (u - cx) / fx values
        xs, ys = cached_rays(camera)
        gx, gy = xs[x0:x1], ys[y0:y1]
    else:
        gx = (np.arange(x0, x1) - camera.cx) / camera.fx
        gy = (np.arange(y0, y1) - camera.cy) / camera.fy
    return _Box(x0, y0, z32, z_fit, valid, reg, gx, gy)


def _grow_surface(
    box: _Box,
    plane: Plane,
    tol: np.float32,
    config: SurfaceConfig,
    seed: tuple[int, int],
    window: tuple[int, int, int, int],
) -> tuple[Growth, Plane] | None:
    """Grow and refit up to ``config.iterations`` times: the last growth and its plane (None: the seed has no
    surface)."""
    hb, wb = box.z.shape
    last: Growth | None = None
    for _ in range(config.iterations + 1):
        # A surface that was large in the last iteration is grown by whole-box passes at once (budget 0),
        # else lazily until it turns out large (the kernel's default budget); the same result either way.
        budget = 0 if last is not None and last.pixels * 16 > hb * wb else -1
        g = _grow(
            z=box.z,
            z_fit=box.z_fit,
            valid=box.valid,
            region=box.region,
            band=_band(plane, box.gx, box.gy),
            tol=tol,
            edge=config.edge_step,
            seed=seed,
            window=window,
            previous=None if last is None else last.stepped,
            gx=box.gx,
            gy=box.gy,
            budget=budget,
        )
        if g is None or g.stepped_pixels < 6:
            return None
        last = g
        if g.same:
            # A fixed point: refitting the same pixels gives the same plane, so every further iteration
            # would repeat this one exactly.
            break
        assert g.plane is not None
        plane = g.plane
    assert last is not None
    return last, plane


def segment_surface(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    region: np.ndarray,
    config: SurfaceConfig = SurfaceConfig(),
    bbox: tuple[int, int, int, int] | None = None,
) -> Surface | None:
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
    box = _box(depth, camera, region, bbox)
    hb, wb = box.z.shape
    u0, v0 = seed_px
    zs = float(depth[v0, u0]) if depth[v0, u0] > 0 else float(np.median(box.z_fit[box.valid].astype(np.float64)))
    r = max(2, round(config.seed_radius * camera.fx / zs))
    seed = (v0 - y0, u0 - x0)  # the seed's row and column in the box
    # The seed window: rows wr0..wr1 and columns wc0..wc1 (inclusive-exclusive) of the box.
    window = (max(0, seed[0] - r), min(hb, seed[0] + r + 1), max(0, seed[1] - r), min(wb, seed[1] + r + 1))
    wr0, wr1, wc0, wc1 = window
    if cv2.countNonZero(box.valid[wr0:wr1, wc0:wc1].view(np.uint8)) < 6:  # cv2's count: one C call
        return None
    tol = config.tolerance * max(1.0, zs) ** 2 + config.curvature_tolerance
    tol32 = np.float32(tol)
    plane = _seed_plane(z=box.z_fit, mask=box.valid, gx=box.gx, gy=box.gy, rows=(wr0, wr1), cols=(wc0, wc1), tol=tol)
    grown = _grow_surface(box, plane, tol32, config, seed, window)
    if grown is None:
        return None
    last, plane = grown
    # Rim and hole filling change nothing two pixels beyond the surface's rows and columns, so they work there.
    b0, b1 = max(0, last.rows[0] - 2), min(hb, last.rows[1] + 2)
    a0, a1 = max(0, last.cols[0] - 2), min(wb, last.cols[1] + 2)
    sub = _rim(
        z=box.z,
        valid=box.valid,
        surface=last.surface,
        band=_band(plane, box.gx, box.gy),
        tol=tol32,
        rows=(b0, b1),
        cols=(a0, a1),
    )
    # Fill interior holes (dropouts) so the contour is the outer boundary.
    filled = sub.view(np.uint8)  # a fresh array: drawing into it in place is fine
    cnts, _ = cv2.findContours(filled, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(filled, cnts, -1, 1, thickness=cv2.FILLED)
    mask = np.zeros(depth.shape, dtype=bool)
    mask[y0 + b0 : y0 + b1, x0 + a0 : x0 + a1] = filled.view(bool)
    return Surface(mask=mask, normal=plane.normal, point=plane.point, pixels=cv2.countNonZero(filled))
