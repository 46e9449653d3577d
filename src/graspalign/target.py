"""Support-plane removal and robust nearest-object (z_min) selection (paper 3, Fig. 1b).

"Nearest object" means *highest above the fitted support plane* (table, bin floor), inside the workspace
ROI/mask, never the raw minimum depth: a tilted table's near edge or the robot's own arms can be closer to
the camera than any object.
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import cv2
import numpy as np

from ._linalg import cross3, dot3, plane_distance, plane_lsq
from ._native import dispatch
from ._validate import finite_real
from .camera import Camera, cached_rays
from .errors import InputError

__all__ = [
    "SupportPlane",
    "TargetConfig",
    "TargetSelection",
    "fit_support_plane",
    "height_map",
    "select_target",
    "workspace_mask",
]


@dataclass(frozen=True)
class TargetConfig:
    """Parameters of support-plane fitting and target selection.

    Attributes:
        support_threshold: RANSAC inlier distance for the support plane (m); ~3 sigma of Kinect noise at 1 m.
        support_iterations: RANSAC hypotheses for the support plane.
        support_stride: pixel subsampling stride for the support fit (speed; the plane has many points).
        min_support_fraction: smallest inlier fraction of the sampled points to accept a support plane.
        min_height: a pixel belongs to an object when it stands this far above the support (m).
        min_object_area: smallest object top area to be a target (m^2), removes speckle and edge noise.
        top_percentile: the object's height is this percentile of its pixel heights (robust z_min).
        plateau_band: pixels within this of the top height form the top plateau holding the seed (m).
        selection_stride: subsampling of the image for finding object components (speed).
        thin_walls: when the speckle opening leaves no object, the components are found again without it. A
            thin-walled object (a dish's rim, a tape roll lying flat) is narrower than the opening's reach
            (a ``selection_stride``-pixel wall vanishes under it) and would otherwise leave "no object above
            the support" while it stands there. Only the first target of a view (a heap's further objects
            leave fringes around the ones masked out that the opening must remove).
        lowest_support: with a mask or ROI, the support is the lowest large plane
            (:func:`workspace.lowest_support`): a flat object lying across most of the workspace has a
            larger top than the table visible around it, and with its top as the support nothing stands
            above it. (Without a mask or ROI, the workspace stage already takes the lowest plane.)
        seed: RNG seed of the RANSAC.
    """

    support_threshold: float = 0.006
    support_iterations: int = 128
    support_stride: int = 8
    min_support_fraction: float = 0.2
    min_height: float = 0.006
    min_object_area: float = 2.0e-4
    top_percentile: float = 95.0
    plateau_band: float = 0.005
    selection_stride: int = 2
    thin_walls: bool = True
    lowest_support: bool = True
    seed: int = 0


@dataclass(frozen=True)
class SupportPlane:
    """The support plane ``normal @ p + offset = 0`` in the camera frame, ``normal`` towards the camera.

    ``height(p) = normal @ p + offset`` is the signed height of a point above the support (m).
    """

    normal: np.ndarray
    offset: float
    inlier_fraction: float

    def height(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points) @ self.normal + self.offset


@dataclass(frozen=True)
class TargetSelection:
    """The chosen target.

    Attributes:
        seed_px: ``(u, v)`` of the seed pixel near the top of the nearest object.
        height: robust top height of the object above the support (m), or its negated depth without support.
        component: bool ``(H, W)`` mask of the object's above-support region (may include touching neighbours).
        bbox: ``(x0, y0, x1, y1)`` pixel box (inclusive-exclusive) that contains ``component``.
    """

    seed_px: tuple[int, int]
    height: float
    component: np.ndarray
    bbox: tuple[int, int, int, int] | None = None


_K3 = np.ones((3, 3), np.uint8)  # the 3x3 structuring element (read only)
_K3.flags.writeable = False


def workspace_mask(
    shape: tuple[int, int], roi: tuple[int, int, int, int] | None = None, mask: np.ndarray | None = None
) -> np.ndarray:
    """Bool ``(H, W)`` of allowed pixels from an ROI ``(x0, y0, x1, y1)`` (inclusive-exclusive) and a mask."""
    h, w = shape
    if roi is None:
        allowed = np.ones(shape, dtype=bool)
    else:
        vals = list(roi) if isinstance(roi, (tuple, list, np.ndarray)) else []
        if len(vals) != 4 or any(finite_real(r) is None or float(r) != int(float(r)) for r in vals):
            raise InputError(f"ROI must be 4 integers x0,y0,x1,y1, got {roi!r}")
        x0, y0, x1, y1 = (int(float(r)) for r in vals)
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise InputError(f"ROI {roi} is empty or outside the {w}x{h} image (x0,y0,x1,y1 with x0<x1, y0<y1)")
        allowed = np.zeros(shape, dtype=bool)
        allowed[y0:y1, x0:x1] = True
    if mask is not None:
        m = np.asarray(mask)
        if m.dtype.kind not in "biuf":
            raise InputError(f"mask must be a boolean or numeric array, got dtype {m.dtype}")
        if m.shape != shape:
            raise InputError(f"mask has shape {m.shape} but the depth image is {h}x{w} (rows x columns)")
        allowed &= m.astype(bool)
    return allowed


def _fit_plane_lsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane of ``(N, 3)`` points: unit normal towards the camera (n_z < 0) and offset."""
    n, c = plane_lsq(points)
    if n[2] > 0:
        n = -n
    return n, -dot3(n, c)


def _median(x: np.ndarray) -> float:
    """``np.median`` of a NaN-free 1-D array without its overhead: the same partition and middle values.

    The order statistics do not depend on how they are found, so the C kernels (``valid_median``,
    ``strided_median``) that select them from a strided view, without numpy's gather, give the same value.
    """
    h = x.size // 2
    if x.size % 2:
        return float(np.partition(x, h)[h])
    p = np.partition(x, (h - 1, h))
    return float((p[h - 1] + p[h]) / 2)


def _percentile(x: np.ndarray, q: float) -> float:
    """``np.percentile(x, q)`` (default "linear" method) of a finite float32 1-D array, bit for bit.

    numpy's own routine costs ~0.1 ms in Python overhead per call; this repeats its arithmetic: the
    virtual index ``(n - 1) * q / 100``, the two neighbouring order statistics (one partition) and its
    float32 lerp, which takes the form ``b - (b - a) (1 - t)`` for ``t >= 0.5``.
    """
    n = x.size
    if type(q) not in (int, float) or x.dtype != np.float32:  # other promotions: let numpy decide
        return float(np.percentile(x, q))
    virtual = (n - 1) * (q / 100)
    if virtual >= n - 1:
        return float(x.max())
    lo = math.floor(virtual)
    t = virtual - lo
    p = np.partition(x, (lo, lo + 1))
    a, b = p[lo], p[lo + 1]
    d = b - a
    return float(b - d * (1 - t) if t >= 0.5 else a + d * t)


_RNG = threading.local()  # per thread: a Generator whose state is reset on every use


@functools.lru_cache(maxsize=16)
def _pristine_state(seed: int) -> Mapping[str, Any]:
    """The bit-generator state of ``np.random.default_rng(seed)`` (do not mutate)."""
    return np.random.default_rng(seed).bit_generator.state


def _seeded_rng(seed: object) -> np.random.Generator:
    """A Generator that draws exactly like ``np.random.default_rng(seed)``.

    For integer seeds, a saved pristine state is restored into a per-thread Generator: hashing the seed
    (SeedSequence) costs ~0.1 ms per call, restoring a state ~1 us.
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
        return np.random.default_rng(seed)  # type: ignore[arg-type]
    state = _pristine_state(int(seed))
    gen = getattr(_RNG, "gen", None)
    if gen is None:
        gen = _RNG.gen = np.random.Generator(np.random.PCG64(0))
    gen.bit_generator.state = state
    return gen


# The guards compare dtypes by identity (numpy's native dtypes are singletons; an unusual dtype then runs the
# reference): a third of the time of ``==`` with a type, on every kernel call.
_BOOL, _F32, _F64, _I32, _I64 = (np.dtype(t) for t in (bool, np.float32, np.float64, np.int32, np.int64))


def _is_mask_of(allowed: np.ndarray | None, depth: np.ndarray) -> bool:
    """Whether the kernels can read ``allowed`` as a C-ordered bool mask of ``depth``'s shape (or ``None``)."""
    return allowed is None or (allowed.dtype is _BOOL and allowed.shape == depth.shape and allowed.flags.c_contiguous)


def _is_z32(depth: np.ndarray) -> bool:
    return depth.dtype is _F32 and depth.ndim == 2 and depth.flags.c_contiguous


def _support_points_numpy(
    *, depth: np.ndarray, allowed: np.ndarray | None, stride: int, gx: np.ndarray, gy: np.ndarray
) -> np.ndarray:
    s = stride
    sub = np.ascontiguousarray(depth[::s, ::s])
    ok = sub > 0
    if allowed is not None:
        ok &= allowed[::s, ::s]
    flat = np.flatnonzero(ok)
    vs, us = np.divmod(flat, ok.shape[1])
    zz = sub.ravel()[flat].astype(np.float64)
    pts = np.empty((len(flat), 3))
    np.multiply(gx[us], zz, out=pts[:, 0])
    np.multiply(gy[vs], zz, out=pts[:, 1])
    pts[:, 2] = zz
    return pts


def _support_points_c(
    ext: Any, *, depth: np.ndarray, allowed: np.ndarray | None, stride: int, gx: np.ndarray, gy: np.ndarray
) -> np.ndarray | None:
    """target.c ``support_points``: one pass, no index arrays."""
    h, w = depth.shape
    hs, ws = -(-h // stride), -(-w // stride)
    if not (
        _is_z32(depth)
        and _is_mask_of(allowed, depth)
        and stride >= 1
        and gx.shape == (ws,)
        and gy.shape == (hs,)
        and gx.dtype is _F64
        and gy.dtype is _F64
    ):
        return None
    buf = np.empty((hs * ws, 3))
    al = b"" if allowed is None else allowed  # empty: every pixel allowed
    return buf[: ext.support_points(depth, al, h, w, stride, gx, gy, buf)]


# (N, 3) points (gx[j] z, gy[i] z, z) of the valid, allowed (None: every) pixels of depth[::stride, ::stride],
# raster order.
_support_points_dispatch = dispatch("target.support_points", _support_points_numpy, _support_points_c)


@functools.lru_cache(maxsize=16)
def _strided_rays(camera: Camera, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Every ``s``-th column's and row's ray slope, ``(u - cx) / fx`` and ``(v - cy) / fy`` (the same float64
    operations as :func:`camera.cached_rays`, whose every ``s``-th element they are): compact read-only
    copies, computed once per camera and stride."""
    xs, ys = cached_rays(camera)
    gx, gy = xs[::s].copy(), ys[::s].copy()
    gx.flags.writeable = gy.flags.writeable = False
    return gx, gy


def _support_points(depth: np.ndarray, camera: Camera, allowed: np.ndarray | None, s: int) -> np.ndarray:
    """``(N, 3)`` camera-frame points (m) of the valid, allowed pixels of ``depth[::s, ::s]``, raster order
    (``allowed`` ``None``: every pixel)."""
    # camera.backproject_pixels(us * s, vs * s, z) with its per-pixel ray slopes taken from row/column tables
    # (the same float64 operations, (u - cx) / fx * z), written straight into the (N, 3) array.
    if depth.shape == (camera.height, camera.width):
        gx, gy = _strided_rays(camera, s)
    else:  # a depth image of another size than the camera's (the tables' length follows the image)
        h, w = depth.shape
        gx = (np.arange(-(-w // s)) * s - camera.cx) / camera.fx
        gy = (np.arange(-(-h // s)) * s - camera.cy) / camera.fy
    return _support_points_dispatch(depth=depth, allowed=allowed, stride=s, gx=gx, gy=gy)


def _points_median_z_numpy(*, points: np.ndarray) -> float:
    return _median(points[::16, 2])


def _points_median_z_c(ext: Any, *, points: np.ndarray) -> float | None:
    """target.c ``strided_median``: the order statistics of the strided view, without numpy's gather."""
    if not (
        points.ndim == 2
        and points.shape[1] == 3
        and len(points) >= 1
        and points.dtype is _F64
        and points.flags.c_contiguous
    ):
        return None
    return ext.strided_median(points, -(-len(points) // 16), 2, 48)


# The median depth of every 16th of the (N >= 1, 3) points: the support plane's typical distance.
_points_median_z = dispatch("target.points_median_z", _points_median_z_numpy, _points_median_z_c)


class SupportFit(NamedTuple):
    """The support RANSAC's refined plane ``normal @ p + offset = 0`` (normal towards the camera) and how many
    of the points are its inliers."""

    normal: np.ndarray
    offset: float
    inliers: int


def _support_fit_numpy(*, points: np.ndarray, draws: np.ndarray, probe: np.ndarray, thr: float) -> SupportFit | None:
    pts, idx = points, draws
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    normals = cross3(b - a, c - a)
    nx, ny, nz = normals[:, 0], normals[:, 1], normals[:, 2]
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    good = norm > 1e-9
    if not good.any():
        return None
    normals = normals[good] / norm[good, None]
    a = a[good]
    offsets = -(normals[:, 0] * a[:, 0] + normals[:, 1] * a[:, 1] + normals[:, 2] * a[:, 2])
    q = pts[probe]
    dist = q[:, 0:1] * normals[:, 0] + q[:, 1:2] * normals[:, 1] + q[:, 2:3] * normals[:, 2] + offsets
    counts = np.count_nonzero(np.abs(dist) < thr, axis=0)  # (hypotheses,)
    best = int(np.argmax(counts))
    inl = plane_distance(pts, normals[best], float(offsets[best])) < thr
    for _ in range(2):  # refine: LSQ on inliers, then re-select inliers
        n, off = _fit_plane_lsq(pts.compress(inl, axis=0))  # compress: pts[inl] without fancy indexing
        new = plane_distance(pts, n, off) < thr
        if np.array_equal(new, inl):
            break  # a fixed point: refitting the same inliers would reproduce this plane exactly
        inl = new
    return SupportFit(n, off, int(np.count_nonzero(inl)))


def _support_fit_c(
    ext: Any, *, points: np.ndarray, draws: np.ndarray, probe: np.ndarray, thr: float
) -> SupportFit | None:
    """target.c ``support_fit``: the same doubles (None: a fit needs LAPACK, or no hypothesis is a plane, where
    the reference gives the same answer)."""
    if not (
        points.ndim == 2
        and points.shape[1] == 3
        and points.dtype is _F64
        and points.flags.c_contiguous
        and type(thr) is float
        and draws.dtype is _I64
        and probe.dtype is _I64
        and draws.ndim == 2
        and draws.shape[1] == 3
        and draws.flags.c_contiguous
        and probe.flags.c_contiguous
        and len(probe) >= 1
    ):
        return None
    r = ext.support_fit(points, len(points), draws, len(draws), probe, len(probe), thr)
    if r is None or not r[0]:
        return None
    _, nx, ny, nz, off, count = r
    return SupportFit(np.array([nx, ny, nz]), off, count)


# The support RANSAC after its random draws: the hypotheses through the points of each row of draws (K, 3),
# scored by their inliers (distance < thr) among the probe points, the best refined twice by least squares on
# all its inliers; None when every hypothesis is degenerate.
_support_fit = dispatch("target.support_fit", _support_fit_numpy, _support_fit_c)


def fit_support_plane(
    depth: np.ndarray, camera: Camera, allowed: np.ndarray | None, config: TargetConfig = TargetConfig()
) -> SupportPlane | None:
    """RANSAC plane with the most inliers among subsampled allowed pixels (bool ``(H, W)``; ``None``: every
    pixel), refined by least squares.

    Returns ``None`` when no plane holds ``min_support_fraction`` of the points (e.g. a close-up view that
    sees only an object). Deterministic for a given ``config.seed``.
    """
    s = max(1, config.support_stride)
    pts = _support_points(depth, camera, allowed, s)
    if len(pts) < 30:
        return None
    rng = _seeded_rng(config.seed)
    draws = rng.integers(0, len(pts), size=(config.support_iterations, 3))
    # Distance threshold grows with depth like the sensor noise (quadratic in z for structured light).
    thr = config.support_threshold * max(1.0, _points_median_z(points=pts)) ** 2
    # Score the hypotheses on a random subset (preemptive RANSAC), refine on all points.
    probe = rng.choice(len(pts), size=min(len(pts), 768), replace=False)
    fit = _support_fit(points=pts, draws=draws, probe=probe, thr=thr)
    if fit is None:
        return None
    frac = fit.inliers / len(pts)  # == inl.mean(): an exact count over the same divisor
    if frac < config.min_support_fraction:
        return None
    return SupportPlane(normal=fit.normal, offset=fit.offset, inlier_fraction=frac)


def height_map(
    depth: np.ndarray,
    camera: Camera,
    plane: SupportPlane | None,
    stride: int = 1,
    box: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """Float32 height above the support (m), NaN where depth is invalid.

    Computed on ``depth[y0:y1:stride, x0:x1:stride]`` for ``box = (x0, y0, x1, y1)`` (default: the image).
    Without a support plane, heights are ``max valid depth - depth`` (the farthest surface as reference).
    """
    x0, y0, x1, y1 = box if box is not None else (0, 0, depth.shape[1], depth.shape[0])
    z = depth[y0:y1:stride, x0:x1:stride]
    # A subsampled view touches every cache line of the full image in each pass: compact it once.
    z = np.ascontiguousarray(z, dtype=np.float32) if stride > 1 else z.astype(np.float32, copy=False)
    valid = z > 0
    if plane is None:
        pos = depth[depth > 0]
        zmax = float(pos.max()) if pos.size else 0.0
        return np.where(valid, np.float32(zmax) - z, np.float32(np.nan))
    xs, ys = cached_rays(camera)
    n = plane.normal
    # p = z * (xs, ys, 1), so height = z * (n . ray) + offset: one multiply-add per pixel, in place.
    ax = (n[0] * xs[x0:x1:stride]).astype(np.float32)
    ay = (n[1] * ys[y0:y1:stride] + n[2]).astype(np.float32)
    h = np.add(ax[None, :], ay[:, None])
    h *= z
    h += np.float32(plane.offset)
    h[~valid] = np.nan
    return h


class HeightsAbove(NamedTuple):
    """Float32 heights above the support (m, NaN where invalid) and the uint8 0/1 mask of the allowed pixels
    higher than the minimum height, on a strided box of the image."""

    heights: np.ndarray
    above: np.ndarray


def _height_above_numpy(
    *,
    depth: np.ndarray,
    camera: Camera,
    plane: SupportPlane | None,
    allowed: np.ndarray | None,
    min_height: float,
    stride: int,
    box: tuple[int, int, int, int],
) -> HeightsAbove:
    x0, y0, x1, y1 = box
    h = height_map(depth, camera, plane, stride=stride, box=box)
    with np.errstate(invalid="ignore"):
        above = h > min_height
    if allowed is not None:
        above &= allowed[y0:y1:stride, x0:x1:stride]
    return HeightsAbove(h, above.view(np.uint8))


def _height_above_c(
    ext: Any,
    *,
    depth: np.ndarray,
    camera: Camera,
    plane: SupportPlane | None,
    allowed: np.ndarray | None,
    min_height: float,
    stride: int,
    box: tuple[int, int, int, int],
) -> HeightsAbove | None:
    """target.c ``height_above``: height_map's multiply-adds (the same float32 operations) and the comparison
    in one pass."""
    x0, y0, x1, y1 = box
    # numpy compares float32 heights with a Python number in float32 (NEP 50): the kernel does the same.
    if not (
        plane is not None
        and type(min_height) in (int, float)
        and abs(min_height) < 3e38
        and _is_z32(depth)
        and _is_mask_of(allowed, depth)
        and 0 <= x0 < x1 <= depth.shape[1]
        and 0 <= y0 < y1 <= depth.shape[0]
        and stride >= 1
    ):
        return None
    xs, ys = cached_rays(camera)
    n = plane.normal
    ax = (n[0] * xs[x0:x1:stride]).astype(np.float32)
    ay = (n[1] * ys[y0:y1:stride] + n[2]).astype(np.float32)
    h = np.empty((len(ay), len(ax)), np.float32)
    above = np.empty(h.shape, np.uint8)
    al = b"" if allowed is None else allowed  # empty: every pixel allowed
    ext.height_above(
        depth,
        al,
        depth.shape[1],
        x0,
        y0,
        h.shape[0],
        h.shape[1],
        stride,
        ax,
        ay,
        float(np.float32(plane.offset)),
        float(np.float32(min_height)),
        h,
        above,
    )
    return HeightsAbove(h, above)


# height_map on depth[y0:y1:stride, x0:x1:stride] of box = (x0, y0, x1, y1) and which allowed (None: all)
# pixels of it stand higher than min_height (m).
_height_above_dispatch = dispatch("target.height_above", _height_above_numpy, _height_above_c)


def _height_above(
    depth: np.ndarray,
    camera: Camera,
    plane: SupportPlane | None,
    allowed: np.ndarray | None,
    min_height: float,
    stride: int = 1,
    box: tuple[int, int, int, int] | None = None,
) -> HeightsAbove:
    """``(heights, above)`` on ``[y0:y1:stride, x0:x1:stride]`` of ``box`` (default: the image): the float32
    :func:`height_map` (m) and the uint8 0/1 mask of allowed (``None``: all) pixels higher than ``min_height`` (m)."""
    box = box if box is not None else (0, 0, depth.shape[1], depth.shape[0])
    return _height_above_dispatch(
        depth=depth, camera=camera, plane=plane, allowed=allowed, min_height=min_height, stride=stride, box=box
    )


class LabelTop(NamedTuple):
    """How many finite heights a component has and their top percentile (NaN when none)."""

    count: int  # type: ignore[assignment]  # a field named like tuple.count shadows that method on purpose
    top: float


def _label_top_numpy(
    *,
    heights: np.ndarray,
    labels: np.ndarray,
    box: tuple[int, int, int, int],
    label: int,
    q: float,
    origin: tuple[int, int],
) -> LabelTop:
    x, y, w, h = box
    ox, oy = origin
    hv = heights[y : y + h, x : x + w][labels[y - oy : y - oy + h, x - ox : x - ox + w] == label]
    hv = hv[np.isfinite(hv)]
    return LabelTop(hv.size, (_percentile(hv, q) if hv.size else math.nan))


def _label_top_c(
    ext: Any,
    *,
    heights: np.ndarray,
    labels: np.ndarray,
    box: tuple[int, int, int, int],
    label: int,
    q: float,
    origin: tuple[int, int],
) -> LabelTop | None:
    """target.c ``label_percentile``: without the gathers."""
    if not (
        heights.dtype is _F32
        and heights.ndim == 2
        and heights.flags.c_contiguous
        and labels.dtype is _I32
        and labels.ndim == 2
        and labels.flags.c_contiguous
        and type(q) in (int, float)
    ):
        return None
    x, y, w, h = box
    count, top = ext.label_percentile(
        heights, labels, heights.shape[1], x, y, w, h, label, float(q), labels.shape[1], *origin
    )
    return LabelTop(count, top)


# The finite heights of the component label inside its box (x, y, w, h) of heights, and their _percentile q;
# labels covers heights from column, row origin on (and the box).
_label_top_dispatch = dispatch("target.label_top", _label_top_numpy, _label_top_c)


def _typical_depth_numpy(*, depth: np.ndarray) -> float:
    sub = depth[::8, ::8]
    valid_z = sub[sub > 0]
    return _median(valid_z) if valid_z.size else 1.0


def _typical_depth_c(ext: Any, *, depth: np.ndarray) -> float | None:
    """target.c ``valid_median``: the same order statistics."""
    if not _is_z32(depth):
        return None
    zref = ext.valid_median(depth, depth.shape[0], depth.shape[1], 8)
    return 1.0 if zref is None else zref


# The median of the valid depths of depth[::8, ::8] (m; 1 when there is none): the scale of pixel areas.
_typical_depth = dispatch("target.typical_depth", _typical_depth_numpy, _typical_depth_c)


class _Components(NamedTuple):
    """The 8-connected components of the opened above-support mask of the subsampled image, labelled in a box
    from ``origin`` (column, row) on; ``stats`` (cv2's x, y, w, h, area rows) in the subsampled image's
    coordinates."""

    labels: np.ndarray
    stats: np.ndarray
    origin: tuple[int, int]


def _components(above: np.ndarray, opened: bool = True) -> _Components | None:
    # Open and label only the box around the pixels above the support, from an even origin and with a 2-pixel
    # margin: the opening reaches one pixel and BBDT labels 2x2 blocks, so the components, their labels
    # and stats (offset by the origin) are those of the whole image (tests/test_target.py checks it).
    # ``opened=False`` labels the pixels as they are (thin walls; see TargetConfig.thin_walls).
    bx, by, bw, bh = cv2.boundingRect(above)
    if bw == 0:
        return None
    ox, oy = max(0, bx - 2) & ~1, max(0, by - 2) & ~1
    box = above[oy : by + bh + 2, ox : bx + bw + 2]
    above = cv2.morphologyEx(box, cv2.MORPH_OPEN, _K3) if opened else np.ascontiguousarray(box)
    # BBDT gives the same labels and stats as the default (Spaghetti) algorithm, ~3x faster with stats.
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(above, 8, cv2.CV_32S, cv2.CCL_BBDT)
    if n_lab <= 1:
        return None
    stats[:, cv2.CC_STAT_LEFT] += ox  # the box's stats in the subsampled image's coordinates
    stats[:, cv2.CC_STAT_TOP] += oy
    return _Components(labels, stats, (ox, oy))


def _highest_label(comps: _Components, hs: np.ndarray, min_px: int, q: float) -> tuple[int, float]:
    """The label (-1: none) of the component of at least ``min_px`` pixels and finite heights whose
    percentile ``q`` of the heights ``hs`` is highest, and that height."""
    best_label, best_h = -1, -np.inf
    for lab in (comps.stats[:, cv2.CC_STAT_AREA] >= min_px).nonzero()[0]:  # methods: no fromnumeric frames
        if lab == 0:
            continue
        x, y, w, h = comps.stats[lab, :4].tolist()  # Python ints
        count, top = _label_top_dispatch(
            heights=hs, labels=comps.labels, box=(x, y, w, h), label=int(lab), q=q, origin=comps.origin
        )
        if count < min_px:
            continue
        if top > best_h:
            best_label, best_h = int(lab), top
    return best_label, best_h


def _preferred_label(
    comps: _Components,
    hs: np.ndarray,
    min_px: int,
    q: float,
    prefer_px: tuple[int, int],
    shape: tuple[int, int],
    s: int,
) -> tuple[int, float] | None:
    """The label and top height of the component under the full-resolution pixel ``prefer_px`` (u, v) of an
    image of ``shape``, subsampled by ``s``; None when no large enough component with finite heights is there."""
    pu, pv = int(prefer_px[0]), int(prefer_px[1])
    if not (0 <= pv < shape[0] and 0 <= pu < shape[1]):
        return None
    ox, oy = comps.origin
    li, lj = min(pv // s, hs.shape[0] - 1) - oy, min(pu // s, hs.shape[1] - 1) - ox
    labels = comps.labels
    lab = int(labels[li, lj]) if 0 <= li < labels.shape[0] and 0 <= lj < labels.shape[1] else 0
    if lab > 0 and comps.stats[lab, cv2.CC_STAT_AREA] >= min_px:
        x, y, w, h = comps.stats[lab, :4].tolist()  # Python ints
        count, top = _label_top_dispatch(
            heights=hs, labels=labels, box=(x, y, w, h), label=lab, q=q, origin=comps.origin
        )
        if count:
            return lab, top
    return None


@functools.lru_cache(maxsize=8)
def _ones(k: int) -> np.ndarray:
    """The ``k x k`` uint8 structuring element of ones (read-only, made once per size)."""
    out = np.ones((k, k), np.uint8)
    out.flags.writeable = False
    return out


def _plateau_seed(
    depth: np.ndarray, cc: np.ndarray, hs_box: np.ndarray, top: float, band: float, s: int, corner: tuple[int, int]
) -> tuple[int, int]:
    """The full-resolution pixel (u, v) at the innermost point of the top plateau (heights ``hs_box`` within
    ``band`` of ``top``) of the component ``cc`` (bool, its box of the subsampled image from ``corner`` (x, y)
    on)."""
    cc8: np.ndarray = cc.view(np.uint8)
    with np.errstate(invalid="ignore"):  # NaN (invalid) is below any band, like the -inf it used to become
        plateau = (cc & (hs_box >= top - band)).view(np.uint8)
    k = max(3, 5 // s * 2 - 1)
    plateau = cv2.morphologyEx(plateau, cv2.MORPH_CLOSE, _ones(k)) & cc8
    padded = cv2.copyMakeBorder(plateau, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, 3)[1:-1, 1:-1]
    vy, ux = np.unravel_index(int(dist.argmax()), dist.shape)
    x, y = corner
    return int((x + ux) * s), int((y + vy) * s)


def _valid_nearby(depth: np.ndarray, u: int, v: int) -> tuple[int, int]:
    """``(u, v)``, or the first valid pixel of its 5x5 window when it is a dropout (and there is one)."""
    if depth[v, u] <= 0:  # the subsampled seed may land on a full-resolution dropout
        win = depth[max(0, v - 2) : v + 3, max(0, u - 2) : u + 3]
        if (win > 0).any():
            dv, du = np.unravel_index(int(np.argmax(win > 0)), win.shape)
            u, v = max(0, u - 2) + int(du), max(0, v - 2) + int(dv)
    return u, v


def _full_resolution_component(
    depth: np.ndarray,
    camera: Camera,
    plane: SupportPlane | None,
    allowed: np.ndarray | None,
    min_height: float,
    cc: np.ndarray,
    box: tuple[int, int, int, int],
    s: int,
) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The component ``cc`` (bool, its box ``(x, y, w, h)`` of the image subsampled by ``s``) at full
    resolution: the upsampled label grown by a pixel, cut by the full-resolution heights; the bool ``(H, W)``
    mask and its box ``(x0, y0, x1, y1)``."""
    x, y, w, h = box
    H, W = depth.shape
    x0, y0 = max(0, x * s - s), max(0, y * s - s)
    x1, y1 = min(W, (x + w) * s + s), min(H, (y + h) * s + s)
    up = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cu = cc.view(np.uint8).repeat(s, axis=1).repeat(s, axis=0)  # each pixel -> s x s (columns first: cheaper)
    oy, ox = y * s - y0, x * s - x0
    hh, ww = min(cu.shape[0], up.shape[0] - oy), min(cu.shape[1], up.shape[1] - ox)
    up[oy : oy + hh, ox : ox + ww] = cu[:hh, :ww]
    up = cv2.dilate(up, _ones(2 * s + 1)).view(bool)
    up &= _height_above_dispatch(
        depth=depth, camera=camera, plane=plane, allowed=allowed, min_height=min_height, stride=1, box=(x0, y0, x1, y1)
    ).above.view(bool)
    comp = np.zeros((H, W), dtype=bool)
    comp[y0:y1, x0:x1] = up
    return comp, (x0, y0, x1, y1)


def select_target(
    depth: np.ndarray,
    camera: Camera,
    plane: SupportPlane | None,
    allowed: np.ndarray | None,
    config: TargetConfig = TargetConfig(),
    prefer_px: tuple[int, int] | None = None,
    thin_walls: bool = False,
) -> TargetSelection | None:
    """The object standing highest above the support inside ``allowed`` (bool ``(H, W)``; ``None``: the whole
    image), or ``None`` when there is none.

    Objects are connected components of pixels higher than ``min_height``; speckle is removed by a
    morphological opening and by ``min_object_area``. The component's height is a high percentile of its
    heights, so single noisy pixels cannot win; the seed is the innermost pixel of its top plateau.
    Components are found on an image subsampled by ``selection_stride`` (speed), then the chosen one is
    traced at full resolution inside its bounding box. With ``prefer_px`` (e.g. the point a realigned
    camera was aimed at), the object under that pixel is chosen and the pixel itself is the seed. With
    ``thin_walls`` (the first target of a view, when ``config.thin_walls``), the components are found again
    without the opening when it leaves none that qualifies.
    """
    s = max(1, int(config.selection_stride))
    full = (0, 0, depth.shape[1], depth.shape[0])
    hs, above = _height_above_dispatch(
        depth=depth, camera=camera, plane=plane, allowed=allowed, min_height=config.min_height, stride=s, box=full
    )
    zref = _typical_depth(depth=depth)
    px_area = (zref * s / camera.fx) * (zref * s / camera.fy)
    min_px = max(4, int(config.min_object_area / px_area))
    # Fewer pixels above the support than one object needs (a heap's objects all tried): no component can
    # be large enough, so the labelling is skipped.
    if cv2.countNonZero(above) < min_px:  # above: uint8 0/1 (cv2's count is ~2x cheaper than numpy's here)
        return None
    label, top, preferred = -1, -np.inf, None
    for opened in (True, False) if thin_walls else (True,):
        comps = _components(above, opened)
        if comps is None:
            continue
        label, top = _highest_label(comps, hs, min_px, config.top_percentile)
        if prefer_px is not None:
            preferred = _preferred_label(comps, hs, min_px, config.top_percentile, prefer_px, depth.shape, s)
            if preferred is not None:
                label, top = preferred
        if label >= 0:
            break
    if label < 0 or comps is None:
        return None
    x, y, w, h = comps.stats[label, :4]
    ox, oy = comps.origin
    cc = comps.labels[y - oy : y - oy + h, x - ox : x - ox + w] == label
    if preferred is not None:
        u, v = int(prefer_px[0]), int(prefer_px[1])  # type: ignore[index]
    else:
        # The seed is the innermost pixel of the top plateau (heights within a noise band of the top): a
        # single highest pixel would often sit on a noisy edge, where no plane fits.
        band = max(config.plateau_band, 3.0 * 0.0019 * zref**2)
        u, v = _plateau_seed(depth, cc, hs[y : y + h, x : x + w], top, band, s, (x, y))
    u, v = _valid_nearby(depth, u, v)
    comp, bbox = _full_resolution_component(depth, camera, plane, allowed, config.min_height, cc, (x, y, w, h), s)
    return TargetSelection(seed_px=(u, v), height=top, component=comp, bbox=bbox)
