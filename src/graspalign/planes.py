"""Planes around the z_min seed point: the paper's eight triangles and eq. (3) consensus, and a seeded
RANSAC with least-squares refinement beyond it (paper Section 3.2, Fig. 4-5).

Everything works in metric 3-D points of the camera optical frame (x right, y down, z forward, metres),
back-projected only inside a small window around the seed pixel ``A``.

Paper method (``PlaneConfig(method="paper")``)
    Eight triangles ``(A, B_k, C_k)`` fan around ``A``: ``B_k`` and ``C_k`` lie ``triangle_px`` pixels from
    ``A`` at the angles ``k * 45`` and ``(k + 1) * 45`` degrees, so the triangles tile an octagon around
    ``A`` and each samples one 45-degree sector of the neighbourhood. Each triangle's span vectors give a
    plane. The paper puts ``z`` into "grid units" with eq. (2), ``d_p = z tan(theta / 2) / res_x``; that
    is half a pixel's size (a factor 2 is missing) and ignores perspective, so we use the exact pinhole
    back-projection instead and express the paper's thresholds in grid units of
    ``g = z_A / f_ref`` metres, the size of one pixel of the paper's downsampled image at A's depth.
    Eq. (3) as printed is garbled (signed differences, ``A_z - n_z > 15`` can never hold for
    ``A = z_min``). We read it as a cube around ``A``: point ``n`` belongs to plane ``P_i`` when
    ``|d_i(n)| < 0.3 g`` and ``|A_u - n_u| < 15``, ``|A_v - n_v| < 15`` reference pixels and
    ``|A_z - n_z| < 15 g``. The depth term is what keeps the floor of Fig. 5 out. Clusters are ranked
    by their size; the same face seen by several triangles is reported once.

Resolution independence
    The paper worked on a downsampled Kinect image of unstated size; we assume half resolution,
    ``reference_width = 320`` (so the 15 px window is 30 px of a 640 x 480 frame, about +-3 cm at 0.6 m).
    Every pixel quantity of :class:`PlaneConfig` is in reference pixels and scales with
    ``camera.width / reference_width``; support thresholds are fractions of the window area; distances
    are metric. A 320 x 240 and a 640 x 480 image of one scene therefore give the same planes.

Beyond the paper (``method="ransac"``, the default)
    The triangle planes seed a RANSAC whose other hypotheses are random small triangles in the window
    (drawn by a numpy Generator seeded by ``PlaneConfig.seed``). Hypotheses are scored on the window
    subsampled to the reference resolution; planes are extracted greedily (most inliers first, their
    points removed), each refined by least squares (re-select the inliers, refit, until the inlier set
    no longer changes or ``refine_iterations`` are done) with a metric inlier threshold of
    ``inlier_sigmas`` standard deviations of the Kinect v1 axial noise at A's depth
    (Nguyen, Izadi and Lovell 2012: ``0.0012 + 0.0019 (z - 0.4)^2`` m). Near-duplicates are merged,
    then every point is re-assigned to its nearest plane and the planes refitted (k-planes), which
    removes the bias a greedy fit gets from the band of its neighbour along a shared edge. Then
    small planes are dropped, the rest ranked by inlier count with the planar RMS as tie-break. Planes whose
    normal faces away from the current view (``normal_z >= 0``, looking along it would turn the camera
    by 90 degrees or more) and planes tilted by more than ``max_tilt_deg`` from the optical axis
    (grazing views) are rejected.

Normals point towards the camera: ``normal @ point < 0``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np

from ._linalg import _smallest_eigvec, dot3
from ._native import dispatch
from .camera import Camera, cached_rays
from .errors import InputError
from .results import Plane

__all__ = [
    "PlaneConfig",
    "PlaneSet",
    "find_planes",
    "fit_plane",
    "kinect_sigma",
    "paper_planes",
    "ransac_planes",
    "window_points",
]

# Kernel guards compare dtypes by identity (numpy's native dtypes are singletons; an unusual dtype then runs
# the reference): a third of the time of ``==`` with a type, on every kernel call.
_BOOL, _F64, _I64 = (np.dtype(t) for t in (bool, np.float64, np.int64))


@dataclass(frozen=True)
class PlaneConfig:
    """Parameters of plane detection around the seed. Pixel values are reference pixels (see module).

    Attributes:
        method: ``"ransac"`` (default, beyond the paper) or ``"paper"`` (eq. 3 consensus only).
        window_px: paper: 15. Half size of the square window around ``A`` (reference px, strict ``<``).
        reference_width: image width the pixel values refer to (the paper's downsampled width, assumed
            320 = Kinect v1 at half resolution).
        depth_window_grid: paper: 15. Largest ``|A_z - n_z|`` in grid units (third term of eq. 3);
            ``None`` disables the depth limit.
        distance_grid: paper: 0.3. Consensus distance of eq. (3) in grid units.
        n_triangles: paper: 8. Triangles fanned around ``A``.
        triangle_px: leg length ``|AB| = |AC|`` of the triangles (reference px). 10 keeps ``B, C`` well
            inside the 15 px window while making the normal 10x less sensitive to a depth error than
            adjacent pixels would.
        recentre_px: when the seed has no valid depth, ``A`` becomes the valid pixel nearest to the camera
            within this radius (reference px), else the nearest valid window pixel.
        merge_angle_deg: planes whose normals differ by less than this are the same face (if they also
            coincide in offset).
        min_support: smallest plane support as a fraction of the window's pixel count; 0.05 drops the
            thin consensus bands of triangles that straddle an edge (about 3 % of the window).
        ransac_trials: random triangle hypotheses besides the seed triangles.
        seed: seed of the RANSAC generator; the same seed gives the same planes.
        noise_a, noise_b, noise_z0: axial depth noise std ``noise_a + noise_b (z - noise_z0)^2`` (m),
            Kinect v1 per Nguyen et al. 2012.
        inlier_sigmas: RANSAC inlier threshold in noise standard deviations at A's depth.
        min_inlier_m: floor of the inlier threshold (m), for (nearly) noise-free input.
        refine_iterations: most least-squares refit / inlier re-selection rounds per plane (and of
            the k-planes re-assignment); a round whose inlier set equals the last one's ends them.
        max_planes: most planes extracted from the window.
        max_tilt_deg: planes whose normal is tilted more than this from the optical axis are rejected.
    """

    method: Literal["ransac", "paper"] = "ransac"
    window_px: float = 15.0
    reference_width: int = 320
    depth_window_grid: float | None = 15.0
    distance_grid: float = 0.3
    n_triangles: int = 8
    triangle_px: float = 10.0
    recentre_px: float = 3.0
    merge_angle_deg: float = 5.0
    min_support: float = 0.05
    ransac_trials: int = 64
    seed: int = 0
    noise_a: float = 0.0012
    noise_b: float = 0.0019
    noise_z0: float = 0.4
    inlier_sigmas: float = 3.0
    min_inlier_m: float = 0.0005
    refine_iterations: int = 3
    max_planes: int = 4
    max_tilt_deg: float = 75.0

    def __post_init__(self) -> None:
        if self.method not in ("ransac", "paper"):
            raise InputError(f"plane method must be 'ransac' or 'paper', got {self.method!r}")
        positive = (
            "window_px",
            "distance_grid",
            "triangle_px",
            "recentre_px",
            "inlier_sigmas",
            "min_inlier_m",
        )
        for name in positive:
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not (math.isfinite(val) and val > 0):
                raise InputError(f"plane config '{name}' must be a positive number, got {val!r}")
        if self.depth_window_grid is not None and not self.depth_window_grid > 0:
            raise InputError(f"plane config 'depth_window_grid' must be positive or None, got {self.depth_window_grid}")
        for name in ("reference_width", "n_triangles", "max_planes", "refine_iterations"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
                raise InputError(f"plane config '{name}' must be a positive integer, got {val!r}")
        if self.n_triangles < 3:
            raise InputError(f"plane config 'n_triangles' must be at least 3, got {self.n_triangles}")
        if (
            isinstance(self.ransac_trials, bool)
            or not isinstance(self.ransac_trials, (int, np.integer))
            or self.ransac_trials < 0
        ):
            raise InputError(f"plane config 'ransac_trials' must be a non-negative integer, got {self.ransac_trials}")
        if not 0.0 <= self.min_support < 1.0:
            raise InputError(f"plane config 'min_support' must be in [0, 1), got {self.min_support}")
        if not 0.0 < self.merge_angle_deg < 90.0:
            raise InputError(f"plane config 'merge_angle_deg' must be in (0, 90), got {self.merge_angle_deg}")
        if not 0.0 < self.max_tilt_deg <= 90.0:
            raise InputError(f"plane config 'max_tilt_deg' must be in (0, 90], got {self.max_tilt_deg}")
        if self.noise_a < 0 or self.noise_b < 0:
            raise InputError("plane config noise coefficients must be non-negative")


@dataclass(frozen=True)
class PlaneSet:
    """Planes found around one seed pixel.

    Attributes:
        planes: accepted planes, best first (most inliers, then lowest RMS).
        pixels: per accepted plane, its inlier pixels ``(K, 2)`` int ``(u, v)``; empty when the search was
            asked for planes only (``pixels=False``).
        rejected: ``(plane, reason)`` with reason ``"faces_away"`` or ``"too_tilted"``.
        anchor_px: ``(u, v)`` of ``A``: the seed, or on invalid depth a valid pixel near it (see
            ``PlaneConfig.recentre_px``); ``None`` if the window has no valid depth.
        anchor: ``(3,)`` point ``A`` in the camera frame (m), or ``None``.
        grid: the grid unit ``g`` at A's depth (m), NaN without an anchor.
        threshold: the inlier distance used (m): ``distance_grid * g`` (paper) or the noise threshold.
    """

    planes: tuple[Plane, ...]
    pixels: tuple[np.ndarray, ...]
    rejected: tuple[tuple[Plane, str], ...]
    anchor_px: tuple[int, int] | None
    anchor: np.ndarray | None
    grid: float
    threshold: float


def kinect_sigma(z: float | np.ndarray, config: PlaneConfig = PlaneConfig()) -> float | np.ndarray:
    """Axial depth noise std (m) at depth ``z`` (m): ``noise_a + noise_b (z - noise_z0)^2``."""
    if isinstance(z, float):  # a Python or numpy float64: the same double operations without numpy's 0-d arrays
        d = float(z) - config.noise_z0
        return np.float64(config.noise_a + config.noise_b * d**2)
    return config.noise_a + config.noise_b * (np.asarray(z, dtype=np.float64) - config.noise_z0) ** 2


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares plane through ``(N >= 3, 3)`` points: the eigenvector of the smallest eigenvalue of
    their 3 x 3 scatter matrix about the centroid (the plane an SVD of the centred points gives, without
    decomposing an ``(N, 3)`` matrix).

    Returns:
        ``(normal, centroid, rms)``: unit normal ``(3,)`` oriented towards the camera origin
        (``normal @ centroid < 0``), centroid ``(3,)`` and RMS point-to-plane distance, all metres.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise InputError(f"fit_plane needs (N >= 3, 3) points, got shape {p.shape}")
    c = p.mean(axis=0)
    d = p - c  # centred first: raw second moments at z ~ 1 m would cancel most digits
    n = np.linalg.eigh(d.T @ d)[1][:, 0]
    if n @ c > 0:
        n = -n
    r = d @ n  # the residuals directly: an eigenvalue would carry a rounding error of eps |scatter|
    return n, c, math.sqrt(float(r @ r) / p.shape[0])


# ------------------------------------------------------------------------------------------------ window
# Hot-path notes. A call is a few hundred numpy operations on arrays of a few thousand elements, so it
# is bound by per-operation overhead (and, right after other work, by cache misses on the interpreter's
# and numpy's own code), not by arithmetic. The code therefore prefers C-level entry points (ufuncs with
# ``out=``, ``np.putmask``, ``ndarray.compress``/``take``) to Python-level helpers (``np.stack``,
# ``np.array_equal``, boolean-mask indexing of 2-D arrays, ``np.argmin`` along axis 0: each 5-20x
# slower here), scalar Python for 3-vectors and 3 x 3 matrices, and float32 for the one large matrix
# (glibc serves a repeated allocation above its mmap threshold, 128 kB, with fresh pages every time).


class _Window(NamedTuple):
    """The back-projected window around ``A`` (an ``(h, w)`` slice of the image).

    Points are stored relative to ``A`` and in units of ``unit``, the power of two nearest above A's
    depth: ``q = (p - A) / unit``. Relative to A they are a few cm, so moment sums lose no digits; the
    power-of-two unit makes every computation scale-free (no overflow or underflow at any depth scale)
    without changing a single rounding. They are transposed, so that every hot loop runs along contiguous
    rows: ``moments`` rows are ``qx, qy, qz, 1, qx qx, qx qy, qx qz, qy qy, qy qz, qz qz`` of the N usable
    points, ``[n, off] @ moments[:4]`` the signed distances (in units) to the plane ``n @ q + off = 0``, and
    the row sums of a subset's columns (:func:`_selected_sums`, in a fixed order) its coordinate sums, count and
    second-moment sums.
    """

    z: np.ndarray  # (h, w) float64 depth of the slice (m)
    valid: np.ndarray  # (h, w) bool: valid depth, allowed by the mask (the triangles' vertices)
    xs: np.ndarray  # (w,) x / z of the slice columns
    ys: np.ndarray  # (h,) y / z of the slice rows
    moments: np.ndarray  # (10, N), see above
    rows: np.ndarray  # (N,) slice rows of the usable points (valid, inside the depth window), row-major
    cols: np.ndarray  # (N,) slice columns
    lattice: np.ndarray  # (N,) bool: on the reference-resolution pixel lattice through A
    a_pos: int  # index of A among the N points
    origin: tuple[int, int]  # (u0, v0) of the slice in the image
    a_idx: tuple[int, int]  # (row, col) of A in the slice
    anchor: np.ndarray  # (3,) A in the camera frame (m)
    unit: float  # length unit of the stored points (m), a power of two
    scale: float  # full-resolution pixels per reference pixel
    grid: float  # metres per grid unit at A's depth
    area: int  # nominal window pixel count (2r + 1)^2, independent of image borders

    @property
    def n_points(self) -> int:
        return self.rows.shape[0]

    @property
    def points(self) -> np.ndarray:
        """``(N, 3)`` usable points in the camera frame (m)."""
        return self.moments[:3].T * self.unit + self.anchor

    def pixels(self, inlier_mask: np.ndarray) -> np.ndarray:
        """Image pixels ``(K, 2)`` int64 ``(u, v)`` of the points selected by the ``(N,)`` bool ``inlier_mask``."""
        out = np.empty((int(np.count_nonzero(inlier_mask)), 2), dtype=np.int64)
        np.add(self.cols.compress(inlier_mask), self.origin[0], out=out[:, 0])
        np.add(self.rows.compress(inlier_mask), self.origin[1], out=out[:, 1])
        return out


@functools.lru_cache(maxsize=16)
def _grid_index(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column ``(h * w,)`` int64 of every flat index of an ``(h, w)`` grid (a lookup is cheaper
    than an integer division). Read-only, cached."""
    rows, cols = np.divmod(np.arange(h * w, dtype=np.int64), w)
    rows.flags.writeable = cols.flags.writeable = False
    return rows, cols


def _check_inputs(
    depth: np.ndarray, camera: Camera, seed_px: tuple[int, int], mask: np.ndarray | None
) -> tuple[np.ndarray, int, int, np.ndarray | None]:
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a Camera, got {type(camera).__name__}")
    d = np.asarray(depth)
    if d.ndim != 2 or d.shape != (camera.height, camera.width):
        raise InputError(
            f"depth must be a ({camera.height}, {camera.width}) array for this camera, got shape {d.shape}"
        )
    if d.dtype.kind not in "iuf":  # real numbers: not bool, complex, object, ...
        raise InputError(f"depth must be a real numeric array, got dtype {d.dtype}")
    try:
        u, v = (int(x) for x in seed_px)
    except (TypeError, ValueError):
        raise InputError(f"seed_px must be a (u, v) pair of integers, got {seed_px!r}") from None
    if not (0 <= u < camera.width and 0 <= v < camera.height):
        raise InputError(f"seed pixel (u={u}, v={v}) lies outside the {camera.width}x{camera.height} image")
    m = None
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != d.shape:
            raise InputError(f"mask must have the depth image's shape {d.shape}, got {m.shape}")
        m = m.astype(bool, copy=False)
    return d, u, v, m


class _WindowPoints(NamedTuple):
    """The usable points of a plane window: their moments ``(10, N)`` (see ``_Window.moments``), rows and
    columns ``(N,)`` in the window, whether each is on the reference-resolution lattice, and A's index."""

    moments: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    lattice: np.ndarray
    a_pos: int


def _window_points_numpy(
    *,
    z: np.ndarray,
    valid: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    anchor: tuple[float, float, float],
    inv: float,
    a_idx: tuple[int, int],
    step: int,
    lim: float | None,
) -> _WindowPoints:
    ax, ay, za = anchor
    ai, aj = a_idx
    h, w = z.shape
    if lim is not None:
        usable = np.abs(z - za) < lim
        usable &= valid
    else:
        usable = valid
    flat = usable.ravel().nonzero()[0]  # row-major
    row_of, col_of = _grid_index(h, w)
    rows, cols = row_of.take(flat), col_of.take(flat)
    mom = np.empty((10, flat.shape[0]))
    zu = z.take(flat)
    np.multiply(zu, xs.take(cols), out=mom[0])
    mom[0] -= ax
    np.multiply(zu, ys.take(rows), out=mom[1])
    mom[1] -= ay
    np.subtract(zu, za, out=mom[2])
    mom[:3] *= inv
    mom[3] = 1.0
    np.multiply(mom[0], mom[0:3], out=mom[4:7])  # broadcast row products: no (6, N) temporaries
    np.multiply(mom[1], mom[1:3], out=mom[7:9])
    np.multiply(mom[2], mom[2], out=mom[9])
    on_lattice = np.zeros(h * w, dtype=bool)
    on_lattice.reshape(h, w)[ai % step :: step, aj % step :: step] = True
    lattice = on_lattice.take(flat)
    a_pos = int(np.count_nonzero(usable.ravel()[: ai * w + aj]))
    return _WindowPoints(mom, rows, cols, lattice, a_pos)


def _window_points_c(
    ext: Any,
    *,
    z: np.ndarray,
    valid: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    anchor: tuple[float, float, float],
    inv: float,
    a_idx: tuple[int, int],
    step: int,
    lim: float | None,
) -> _WindowPoints | None:
    """planes.c ``window_usable`` and ``window_moments``: the same float64 operations per usable pixel in one
    pass (two calls: count, then fill)."""
    h, w = z.shape
    if not (
        (lim is None or type(lim) is float)
        and z.dtype is _F64
        and z.flags.c_contiguous
        and valid.dtype is _BOOL
        and valid.shape == z.shape
        and valid.flags.c_contiguous
        and xs.shape == (w,)
        and ys.shape == (h,)
        and step >= 1
    ):
        return None
    ax, ay, za = anchor
    ai, aj = a_idx
    usable = np.empty((h, w), np.uint8)
    n = ext.window_usable(z, valid, h, w, za, math.inf if lim is None else lim, usable)
    rows, cols = np.empty(n, np.int64), np.empty(n, np.int64)
    mom = np.empty((10, n))
    lattice = np.empty(n, bool)
    a_pos = ext.window_moments(z, usable, h, w, xs, ys, ax, ay, za, inv, ai, aj, step, rows, cols, mom, lattice)
    return _WindowPoints(mom, rows, cols, lattice, a_pos)


# The usable pixels of a window (valid, and within lim of A's depth za unless lim is None) as moments relative
# to A = anchor (ax, ay, za) in units of 1 / inv, row-major.
_window_points = dispatch("planes.window_points", _window_points_numpy, _window_points_c)


def _window(
    depth: np.ndarray,
    camera: Camera,
    u: int,
    v: int,
    cfg: PlaneConfig,
    mask: np.ndarray | None,
    recentre: bool = True,
) -> _Window | None:
    scale = camera.width / cfg.reference_width
    r = max(1, math.ceil(cfg.window_px * scale) - 1)  # integer offsets with |du| < window_px * scale
    u0, u1 = max(0, u - r), min(camera.width, u + r + 1)
    v0, v1 = max(0, v - r), min(camera.height, v + r + 1)
    z = depth[v0:v1, u0:u1].astype(np.float64)
    valid = z > 0
    valid &= z < np.inf  # both comparisons are False for NaN
    if mask is not None:
        valid &= mask[v0:v1, u0:u1]
    ai, aj = v - v0, u - u0
    if not valid[ai, aj]:
        if not recentre or not valid.any():
            return None
        # A stands for the z_min point: take the nearest-to-camera valid pixel close to the seed, else
        # the nearest valid pixel (the closest one may lie on a deeper surface across an edge).
        rr, cc = np.nonzero(valid)  # row-major order: ties go to the upper-left, deterministically
        d2 = (rr - ai) ** 2 + (cc - aj) ** 2
        close = d2 <= (cfg.recentre_px * scale) ** 2
        if close.any():
            zc = np.where(close, z[rr, cc], np.inf)
            k = int(np.argmin(zc))
        else:
            k = int(np.argmin(d2))
        return _window(depth, camera, int(cc[k] + u0), int(rr[k] + v0), cfg, mask, recentre=False)
    xs_all, ys_all = cached_rays(camera)
    xs, ys = xs_all[u0:u1], ys_all[v0:v1]
    za = float(z[ai, aj])
    ax, ay = za * float(xs[aj]), za * float(ys[ai])
    unit = math.ldexp(1.0, max(-1000, min(1000, math.frexp(za)[1])))  # za / unit in [0.5, 1): exact
    inv = 1.0 / unit
    grid = camera.pixel_size(za) * scale
    step = max(1, round(scale))
    lim = cfg.depth_window_grid * grid if cfg.depth_window_grid is not None else None
    pts = _window_points(
        z=z, valid=valid, xs=xs, ys=ys, anchor=(ax, ay, za), inv=inv, a_idx=(ai, aj), step=step, lim=lim
    )
    mom, rows, cols, lattice, a_pos = pts
    return _Window(
        z,
        valid,
        xs,
        ys,
        mom,
        rows,
        cols,
        lattice,
        a_pos,
        (u0, v0),
        (ai, aj),
        np.array([ax, ay, za]),
        unit,
        scale,
        grid,
        (2 * r + 1) ** 2,
    )


# -------------------------------------------------------------------------------------------- hypotheses
@functools.lru_cache(maxsize=32)
def _fan(n_triangles: int, radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Row and column offsets ``(3, n_triangles)`` (vertex ``A, B_k, C_k``) of the paper's fan of
    triangles around A (Fig. 4): ``B_k, C_k`` at ``radius_px`` and angles ``k`` and ``k + 1`` times
    ``360 / n_triangles`` degrees. Cached: read-only arrays shared between calls."""
    ang = 2.0 * np.pi * np.arange(n_triangles + 1) / n_triangles
    di = np.rint(radius_px * np.sin(ang)).astype(np.int64)
    dj = np.rint(radius_px * np.cos(ang)).astype(np.int64)
    zero = np.zeros(n_triangles, dtype=np.int64)
    off_i, off_j = np.stack([zero, di[:-1], di[1:]]), np.stack([zero, dj[:-1], dj[1:]])
    off_i.flags.writeable = off_j.flags.writeable = False
    return off_i, off_j


def _triangle_planes(win: _Window, ti: np.ndarray, tj: np.ndarray) -> np.ndarray:
    """Planes through triangles given by the slice indices ``(3, M)`` of their vertices, one triangle
    per column.

    Returns:
        ``(4, M)``: columns ``[unit normal, offset]`` with ``normal @ q + offset = 0`` for window points
        ``q`` (see :class:`_Window`), the normal along the span vectors' cross product (not oriented);
        all NaN for a degenerate triangle (a vertex outside the slice or without depth, or collinear
        vertices), so that it has no inliers.
    """
    h, w = win.z.shape
    m = ti.shape[1]
    inside = ti.view(np.uint64) < h  # negative indices wrap to huge values
    inside &= tj.view(np.uint64) < w
    flat = ti * w
    flat += tj
    np.putmask(flat, ~inside, 0)  # any pixel: its value is discarded
    zt = win.z.take(flat).ravel()  # (3M,) vertex depths
    inside &= win.valid.take(flat)
    np.putmask(zt, ~inside.ravel(), np.nan)
    v = np.empty((3, 3 * m))  # the vertices as window points
    np.multiply(zt, win.xs.take(tj.ravel(), mode="clip"), out=v[0])
    v[0] -= win.anchor[0]
    np.multiply(zt, win.ys.take(ti.ravel(), mode="clip"), out=v[1])
    v[1] -= win.anchor[1]
    np.subtract(zt, win.anchor[2], out=v[2])
    v *= 1.0 / win.unit
    a = v[:, :m]
    e1, e2 = v[:, m : 2 * m] - a, v[:, 2 * m :] - a  # the span vectors
    hyp = np.empty((4, m))
    n = hyp[:3]
    for r, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):  # n = e1 x e2 (row views: no gathers)
        np.multiply(e1[i], e2[j], out=n[r])
        n[r] -= e1[j] * e2[i]
    nn = np.add.reduce(n * n, axis=0)
    # |n| <= 1e-12 |e1| |e2|: collinear up to rounding; NaN compares False (a missing vertex).
    ok = nn > 1e-24 * np.add.reduce(e1 * e1, axis=0) * np.add.reduce(e2 * e2, axis=0)
    n /= np.sqrt(np.where(ok, nn, np.nan))
    np.add.reduce(n * a, axis=0, out=hyp[3])
    np.negative(hyp[3], out=hyp[3])
    return hyp


def _seed_planes(win: _Window, cfg: PlaneConfig) -> np.ndarray:
    """The paper's fan of ``n_triangles`` triangle planes around A (Fig. 4): ``(4, K)`` columns
    ``[unit normal towards the camera, offset]`` (see :func:`_triangle_planes`), degenerate ones dropped."""
    off_i, off_j = _fan(cfg.n_triangles, cfg.triangle_px * win.scale)
    hyp = _centred_triangle_planes(win, off_i, off_j, _NO_DRAWS)
    hyp = hyp[:, ~np.isnan(hyp[3])]
    # Orient towards the camera centre: flip where normal @ A > 0 (the triangles' centre vertex is A).
    hyp[:, hyp[:3].T @ win.anchor > 0] *= -1.0
    return hyp


# The random triangles are those of ``rng = numpy.random.default_rng(cfg.seed)``: ``rng.integers(0, N, t)``
# centres, then ``uniform`` angles and leg lengths. Seeding a Generator and drawing costs more than the
# rest of the hypothesis generation together in a cold call, so the draws are computed from the cached
# raw bit stream by numpy's own algorithms (checked against the Generator in the tests), and everything
# that does not depend on N, the vertex offsets, is cached.
@functools.lru_cache(maxsize=32)
def _raw_words(seed: int, count: int) -> np.ndarray:
    """The first ``count`` 64-bit outputs of ``PCG64(seed)``: the bit stream under
    ``numpy.random.default_rng(seed)`` (stable across numpy versions, NEP 19). Read-only, cached."""
    words = np.random.PCG64(seed).random_raw(count)
    words.flags.writeable = False
    return words


@functools.lru_cache(maxsize=32)
def _halves(seed: int, t: int) -> np.ndarray:
    """The first ``t`` 32-bit draws of the stream (each word's low half, then its high half), as
    uint64. Read-only, cached."""
    words = _raw_words(seed, (t + 1) // 2)
    out = np.empty(2 * words.shape[0], dtype=np.uint64)
    np.bitwise_and(words, 0xFFFFFFFF, out=out[0::2])
    np.right_shift(words, 32, out=out[1::2])
    out = out[:t]
    out.flags.writeable = False
    return out


def _bounded(seed: int, n: int, t: int) -> tuple[np.ndarray, int]:
    """``rng.integers(0, n, t)`` of ``rng = default_rng(seed)`` for ``1 <= n <= 2^32``: Lemire's nearly
    divisionless method on the 32-bit draws, numpy's algorithm.

    Returns:
        ``(k (t,) int64 in [0, n), words)``: the draws and how many 64-bit words they consumed (the
        doubles drawn next start there; a spare high half stays buffered for 32-bit draws).
    """
    if n == 1:  # a one-value range draws nothing
        return np.zeros(t, dtype=np.int64), 0
    m = _halves(seed, t) * np.uint64(n)
    if not np.count_nonzero((m & 0xFFFFFFFF) < n):  # no draw can have been rejected (p < n / 2^32)
        return (m >> 32).astype(np.int64), (t + 1) // 2
    threshold, used, count = (2**32 - n) % n, 0, t + 16
    out: list[int] = []
    words = _raw_words(seed, count)
    while len(out) < t:  # replay exactly, with the rejections
        if used // 2 >= count:
            count *= 2
            words = _raw_words(seed, count)
        w = int(words[used // 2])
        mm = ((w >> 32) if used % 2 else (w & 0xFFFFFFFF)) * n
        used += 1
        if (mm & 0xFFFFFFFF) >= threshold:
            out.append(mm >> 32)
    return np.array(out, dtype=np.int64), (used + 1) // 2


def _doubles(seed: int, start: int, count: int) -> np.ndarray:
    """``count`` doubles in [0, 1) (``rng.random``: the top 53 bits) from word ``start`` of the stream."""
    return (_raw_words(seed, start + count)[start:] >> 11) * 2.0**-53


def _draws(seed: int, n: int, t: int, n_doubles: int) -> tuple[np.ndarray, np.ndarray]:
    """``rng.integers(0, n, t)`` then ``rng.random(n_doubles)`` of ``rng = default_rng(seed)``.

    Returns:
        ``(k (t,) int64 in [0, n), u (n_doubles,) float64 in [0, 1))``.
    """
    if not 1 <= n <= 2**32:  # numpy switches to 64-bit draws: not needed for a window's points
        rng = np.random.default_rng(seed)
        return rng.integers(0, n, size=t), rng.random(n_doubles)
    k, start = _bounded(seed, n, t)
    return k, _doubles(seed, start, n_doubles)


def _offsets_from(u: np.ndarray, n_fan: int, triangle_px: float, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex row and column offsets ``(3, n_fan + t)`` from each triangle's centre: the paper's fan
    (:func:`_fan`), then ``t`` random triangles from the ``4 t`` doubles ``u``: the centre, and two legs
    of ``uniform(0.5, 1)`` ``triangle_px`` at ``phi = uniform(0, 2 pi)`` and
    ``phi + uniform(pi / 3, 2 pi / 3)``."""
    t = u.shape[0] // 4
    fan_i, fan_j = _fan(n_fan, triangle_px * scale)
    # uniform(low, high) is low + (high - low) * u, elementwise in this order.
    ang = np.empty((2, t))
    np.multiply(u[:t], 2.0 * np.pi, out=ang[0])
    np.multiply(u[t : 2 * t], 2.0 * np.pi / 3.0 - np.pi / 3.0, out=ang[1])
    ang[1] += np.pi / 3.0
    ang[1] += ang[0]
    rad = (0.5 + 0.5 * u[2 * t :].reshape(2, t)) * triangle_px * scale
    zero = np.zeros((1, t), dtype=np.int64)
    off_i = np.hstack([fan_i, np.vstack([zero, np.rint(rad * np.sin(ang)).astype(np.int64)])])
    off_j = np.hstack([fan_j, np.vstack([zero, np.rint(rad * np.cos(ang)).astype(np.int64)])])
    return off_i, off_j


@functools.lru_cache(maxsize=64)
def _offsets(
    n_fan: int, seed: int, t: int, triangle_px: float, scale: float, start: int
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_offsets_from` the doubles at word ``start`` of ``default_rng(seed)``'s stream. Read-only
    arrays, cached."""
    off_i, off_j = _offsets_from(_doubles(seed, start, 4 * t), n_fan, triangle_px, scale)
    off_i.flags.writeable = off_j.flags.writeable = False
    return off_i, off_j


def _hypotheses(win: _Window, cfg: PlaneConfig) -> np.ndarray:
    """All RANSAC hypotheses ``(4, M)`` (see :func:`_triangle_planes`): the paper's fan around A, then
    ``ransac_trials`` random triangles centred on usable points, drawn as by
    ``numpy.random.default_rng(cfg.seed)`` (see :func:`_offsets`)."""
    n_fan, t, n = cfg.n_triangles, cfg.ransac_trials, win.n_points
    if n <= 2**32:
        k, start = _bounded(cfg.seed, n, t)
        off_i, off_j = _offsets(n_fan, cfg.seed, t, cfg.triangle_px, win.scale, start)
    else:  # numpy draws 64-bit integers: not for a window of a few thousand points
        k, u = _draws(cfg.seed, n, t, 4 * t)
        off_i, off_j = _offsets_from(u, n_fan, cfg.triangle_px, win.scale)
    return _centred_triangle_planes_dispatch(win=win, off_i=off_i, off_j=off_j, draws=k)


_NO_DRAWS = np.empty(0, dtype=np.int64)
_NO_DRAWS.flags.writeable = False


def _centred_triangle_planes_numpy(
    *, win: _Window, off_i: np.ndarray, off_j: np.ndarray, draws: np.ndarray
) -> np.ndarray:
    m, n_fan = off_i.shape[1], off_i.shape[1] - draws.shape[0]
    centre = np.empty(m, dtype=np.int64)
    centre[:n_fan] = win.a_pos
    centre[n_fan:] = draws
    return _triangle_planes(win, off_i + win.rows.take(centre), off_j + win.cols.take(centre))


def _centred_triangle_planes_c(
    ext: Any, *, win: _Window, off_i: np.ndarray, off_j: np.ndarray, draws: np.ndarray
) -> np.ndarray | None:
    """planes.c ``triangle_planes``: the same float64 operations per triangle, without ~40 small numpy calls."""
    m = off_i.shape[1]
    if not (
        off_i.dtype is _I64
        and off_j.dtype is _I64
        and draws.dtype is _I64
        and off_i.shape == off_j.shape == (3, m)
        and off_i.flags.c_contiguous
        and off_j.flags.c_contiguous
        and draws.flags.c_contiguous
        and draws.ndim == 1
        and draws.shape[0] <= m
    ):
        return None
    hyp = np.empty((4, m))
    ax, ay, az = win.anchor.tolist()
    h, w = win.z.shape
    ext.triangle_planes(
        win.z,
        win.valid,
        h,
        w,
        win.xs,
        win.ys,
        ax,
        ay,
        az,
        1.0 / win.unit,
        off_i,
        off_j,
        m,
        m - draws.shape[0],
        win.a_pos,
        draws,
        win.rows,
        win.cols,
        hyp,
    )
    return hyp


_centred_triangle_planes_dispatch = dispatch(
    "planes.centred_triangle_planes", _centred_triangle_planes_numpy, _centred_triangle_planes_c
)


def _centred_triangle_planes(win: _Window, off_i: np.ndarray, off_j: np.ndarray, k: np.ndarray) -> np.ndarray:
    """:func:`_triangle_planes` of the triangles with vertex offsets ``(3, M)`` from their centres: window
    point ``a_pos`` (A) for the first ``M - len(k)``, then the window points ``k`` (int64)."""
    return _centred_triangle_planes_dispatch(win=win, off_i=off_i, off_j=off_j, draws=k)


# ---------------------------------------------------------------------------------------------- fitting
class _Fit(NamedTuple):
    """A least-squares plane of a subset of the window points."""

    h: np.ndarray  # (4,) [unit normal towards the camera, offset]: normal @ q + offset = 0 (window units)
    centroid: np.ndarray  # (3,) in the camera frame (m)
    rms: float  # RMS point-to-plane distance (m)
    inliers: int  # number of points


def _fit_of(f: tuple[float, ...]) -> _Fit:
    """The :class:`_Fit` of a C kernel's 9 values ``(nx, ny, nz, offset, px, py, pz, rms, count)``."""
    return _Fit(np.array(f[:4]), np.array(f[4:7]), f[7], round(f[8]))


def _fit_numpy(*, sums: np.ndarray, win: _Window) -> _Fit:
    x, y, z, k, xx, xy, xz, yy, yz, zz = sums.tolist()
    cx, cy, cz = x / k, y / k, z / k
    a00, a01, a02 = xx / k - cx * cx, xy / k - cx * cy, xz / k - cx * cz
    a11, a12, a22 = yy / k - cy * cy, yz / k - cy * cz, zz / k - cz * cz
    nx, ny, nz = _smallest_eigvec(a00, a01, a02, a11, a12, a22)
    ax, ay, az = win.anchor.tolist()
    unit = win.unit
    px, py, pz = cx * unit + ax, cy * unit + ay, cz * unit + az
    if nx * px + ny * py + nz * pz > 0:  # face the camera centre
        nx, ny, nz = -nx, -ny, -nz
    var = (
        nx * (a00 * nx + a01 * ny + a02 * nz)
        + ny * (a01 * nx + a11 * ny + a12 * nz)
        + nz * (a02 * nx + a12 * ny + a22 * nz)
    )
    return _Fit(
        np.array([nx, ny, nz, -(nx * cx + ny * cy + nz * cz)]),
        np.array([px, py, pz]),
        math.sqrt(max(var, 0.0)) * unit,
        round(k),
    )


def _fit_c(ext: Any, *, sums: np.ndarray, win: _Window) -> _Fit | None:
    """planes.c ``fit``: the same double operations, ~3x faster than Python floats (None: the eigenvector
    needs LAPACK)."""
    if not (sums.dtype is _F64 and sums.shape == (10,) and sums.flags.c_contiguous):
        return None
    r = ext.fit(sums, *win.anchor.tolist(), win.unit)
    return None if r is None else _fit_of(r)


_fit_dispatch = dispatch("planes.fit", _fit_numpy, _fit_c)


def _fit(s: np.ndarray, win: _Window) -> _Fit:
    """Least-squares plane of a subset of the window points from its moments ``s`` (10,) (a sum of
    ``win.moments`` columns, count >= 3).

    The scatter about the centroid is ``E[q q^T] - c c^T``; with ``q`` relative to A (a few cm) that
    cancels ~3 of 16 digits, far below the depth noise. The RMS is the Rayleigh quotient of the normal.
    """
    return _fit_dispatch(sums=s, win=win)


def _angle_deg(n1: np.ndarray, n2: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(dot3(n1, n2)))))


def _selected_sums_numpy(*, moments: np.ndarray, selected: np.ndarray) -> np.ndarray:
    return np.cumsum(moments.compress(selected, axis=1), axis=1)[:, -1]


def _selected_sums_c(ext: Any, *, moments: np.ndarray, selected: np.ndarray) -> np.ndarray | None:
    """planes.c ``column_sums``: the same sums, without the copy."""
    if not (
        moments.dtype is _F64
        and moments.ndim == 2
        and moments.flags.c_contiguous
        and selected.dtype is _BOOL
        and selected.flags.c_contiguous
        and 1 <= moments.shape[0] <= 16
        and selected.shape == (moments.shape[1],)
    ):
        return None
    out = np.empty(moments.shape[0])
    ext.column_sums(moments, moments.shape[0], moments.shape[1], selected, out)
    return out


_selected_sums_dispatch = dispatch("planes.selected_sums", _selected_sums_numpy, _selected_sums_c)


def _selected_sums(mom: np.ndarray, selected: np.ndarray) -> np.ndarray:
    """Row sums ``mom @ selected`` of the selected columns of ``mom`` (K, N), each in column order from the first
    selected (a fixed order; BLAS's depends on the CPU). ``selected`` selects at least one column."""
    return _selected_sums_dispatch(moments=mom, selected=selected)


def _tilt_deg(normal: np.ndarray) -> float:
    """Angle (deg) between the view along ``-normal`` and the current optical axis."""
    return math.degrees(math.acos(max(-1.0, min(1.0, -float(normal[2])))))


def _finish(
    found: list[tuple[Plane, np.ndarray]], win: _Window, cfg: PlaneConfig, threshold: float, pixels: bool = True
) -> PlaneSet:
    """Reject by orientation, rank by (inliers desc, rms asc) and package with pixels (unless ``pixels`` is
    off: none); each plane comes with its ``(N,)`` bool inlier mask over the window points."""
    accepted: list[tuple[Plane, np.ndarray]] = []
    rejected: list[tuple[Plane, str]] = []
    for plane, inlier_mask in found:
        if plane.normal[2] >= 0.0:
            rejected.append((plane, "faces_away"))
        elif _tilt_deg(plane.normal) > cfg.max_tilt_deg:
            rejected.append((plane, "too_tilted"))
        else:
            accepted.append((plane, inlier_mask))
    accepted.sort(key=lambda ps: (-ps[0].inliers, ps[0].rms))
    ai, aj = win.a_idx
    u0, v0 = win.origin
    return PlaneSet(
        tuple(p for p, _ in accepted),
        tuple(win.pixels(inlier_mask) for _, inlier_mask in accepted) if pixels else (),
        tuple(rejected),
        (aj + u0, ai + v0),
        win.anchor,
        win.grid,
        threshold,
    )


def _empty(threshold: float = float("nan")) -> PlaneSet:
    return PlaneSet((), (), (), None, None, float("nan"), threshold)


def _min_count(win: _Window, cfg: PlaneConfig) -> int:
    return max(3, math.ceil(cfg.min_support * win.area))


# ------------------------------------------------------------------------------------------------ ransac
class _Extracted(NamedTuple):
    """A plane of the greedy extraction: its inlier mask ``(N,)`` bool, its last least-squares fit, and whether
    that fit is of exactly ``mask`` (else of the previous selection)."""

    mask: np.ndarray
    fit: _Fit
    exact: bool


def _extract_c(ext: Any, *, win: _Window, cfg: PlaneConfig, thr: float, min_count: int) -> list[_Extracted] | None:
    """planes.c ``extract``: the same float32 scores and float64 refinement in one call (None: a fit needs
    LAPACK)."""
    mom = win.moments
    hyp = _hypotheses(win, cfg)  # (4, M)
    if not (mom.flags.c_contiguous and hyp.flags.c_contiguous and type(thr) is float):
        return None
    lattice = win.lattice
    sub_min = max(3, math.ceil(min_count * int(np.count_nonzero(lattice)) / win.n_points))
    thr32 = np.float32(min(thr, 1e30))  # the threshold of the float32 scores (clamped to float32)
    ax, ay, az = win.anchor.tolist()
    r = ext.extract(
        mom,
        win.n_points,
        lattice,
        hyp,
        hyp.shape[1],
        thr,
        float(thr32),
        sub_min,
        min_count,
        cfg.max_planes,
        cfg.refine_iterations,
        float(cfg.merge_angle_deg),
        ax,
        ay,
        az,
        win.unit,
    )
    if r is None:
        return None
    return [_Extracted(np.frombuffer(m, dtype=bool).copy(), _fit_of(f), bool(e)) for m, f, e in r]


def _extract_numpy(*, win: _Window, cfg: PlaneConfig, thr: float, min_count: int) -> list[_Extracted]:
    mom = win.moments
    hyp = _hypotheses(win, cfg)  # (4, M)
    lattice = win.lattice
    n_sub = int(np.count_nonzero(lattice))
    sub_min = max(3, math.ceil(min_count * n_sub / win.n_points))
    thr32 = np.float32(min(thr, 1e30))  # the threshold of the float32 scores (clamped to float32)
    # Score every hypothesis once on the window subsampled to the reference resolution. float32: the
    # (M, S) matrix is half the size, and its relative rounding (6e-8 of distances of at most a few
    # units) cannot matter against the threshold. Degenerate (NaN) hypotheses have no inliers.
    h32 = hyp.astype(np.float32)
    q32 = mom[:4].compress(lattice, axis=1).astype(np.float32)
    score = h32[0][:, None] * q32[0] + h32[1][:, None] * q32[1]  # (M, S), summed in a fixed order
    score += h32[2][:, None] * q32[2]
    score += h32[3][:, None] * q32[3]
    hits = np.abs(score, out=score) < thr32
    free_sub = np.ones(n_sub, dtype=bool)  # while a lattice point is not taken
    q_free = mom[:4].copy()  # homogeneous points; w = NaN once taken by a plane: no distance < thr
    planes: list[_Extracted] = []

    def dist(h: np.ndarray) -> np.ndarray:
        return np.abs(h[0] * q_free[0] + h[1] * q_free[1] + h[2] * q_free[2] + h[3] * q_free[3])

    for _ in range(2 * cfg.max_planes):  # bounded: hypotheses that fail to refine are dropped
        if len(planes) >= cfg.max_planes:
            break
        counts = np.count_nonzero(hits & free_sub, axis=1)
        k = int(np.argmax(counts))
        if counts[k] < sub_min:
            break
        # Refine: select the inliers, refit, repeat. A selection equal to the previous one refits to the
        # same plane (a fixed point), so stopping there gives what further rounds would.
        h = hyp[:, k]
        fit = prev = None
        exact = False  # whether `fit` is of exactly `inlier_mask`
        for _ in range(cfg.refine_iterations):
            inlier_mask = dist(h) < thr
            if prev is not None and np.array_equal(inlier_mask, prev):
                exact = True
                break
            if np.count_nonzero(inlier_mask) < 3:
                break
            prev = inlier_mask
            fit = _fit(_selected_sums(mom, inlier_mask), win)
            h = fit.h
        else:
            inlier_mask = dist(h) < thr  # what the last fit selects
        if fit is None or np.count_nonzero(inlier_mask) < min_count:
            hits[k] = False
            continue
        n, off = h[:3], float(h[3])
        # The same face split by a poor first fit: merge with the earlier plane and refit.
        for j, (mj, fj, _) in enumerate(planes):
            if _angle_deg(n, fj.h[:3]) < cfg.merge_angle_deg:
                sj = _selected_sums(mom[:4], mj)  # the earlier plane's centroid must lie on this one
                if abs(dot3(sj, n) / float(sj[3]) + off) < thr:
                    inlier_mask = inlier_mask | mj
                    planes[j] = _Extracted(inlier_mask, _fit(_selected_sums(mom, inlier_mask), win), True)
                    break
        else:
            planes.append(_Extracted(inlier_mask, fit, exact))
        np.putmask(q_free[3], inlier_mask, np.nan)  # (boolean-mask assignment is ~10x slower)
        free_sub &= ~inlier_mask.compress(lattice)
    return planes


# Greedy RANSAC extraction of at most max_planes planes with disjoint inliers within thr (window units) of
# their plane: per plane in extraction order, its inlier mask, last fit and whether that fit is of exactly the
# mask.
_extract = dispatch("planes.extract", _extract_numpy, _extract_c)


class _Reassigned(NamedTuple):
    """A plane of the k-planes polish: its inlier mask ``(N,)`` bool and the fit of exactly that mask."""

    mask: np.ndarray
    fit: _Fit


def _reassign_c(
    ext: Any, *, win: _Window, cfg: PlaneConfig, thr: float, min_count: int, planes: list[_Extracted]
) -> list[_Reassigned] | None:
    """planes.c ``reassign``: the same float64 operations in one call (None: a fit needs LAPACK)."""
    mom = win.moments
    if not (len(planes) >= 2 and mom.flags.c_contiguous and type(thr) is float):
        return None
    fin = np.array([[*f.h.tolist(), *f.centroid.tolist(), f.rms, f.inliers] for _, f, _ in planes])
    ax, ay, az = win.anchor.tolist()
    r = ext.reassign(
        mom,
        win.n_points,
        np.array([s for s, _, _ in planes]),
        len(planes),
        fin,
        np.array([e for _, _, e in planes], np.int32),
        thr,
        min_count,
        cfg.refine_iterations,
        ax,
        ay,
        az,
        win.unit,
    )
    return None if r is None else [_Reassigned(np.frombuffer(m, dtype=bool).copy(), _fit_of(f)) for m, f in r]


def _reassign_numpy(
    *, win: _Window, cfg: PlaneConfig, thr: float, min_count: int, planes: list[_Extracted]
) -> list[_Reassigned]:
    mom = win.moments
    if len(planes) == 1:
        inlier_mask, fit, exact = planes[0]
        return [_Reassigned(inlier_mask, fit if exact else _fit(_selected_sums(mom, inlier_mask), win))]
    sets = np.array([inlier_mask for inlier_mask, _, _ in planes])  # (K, N)
    sums = np.array([_selected_sums(mom, s) for s in sets])  # (K, 10) moments of each set
    fits: list[_Fit | None] = [f if exact else None for _, f, exact in planes]
    # Each plane with its last normal, through its set's centroid (a fit's own offset when exact).
    ph = np.array([f.h for _, f, _ in planes])
    for i, (_, _, exact) in enumerate(planes):
        if not exact:
            ph[i, 3] = -dot3(ph[i, :3], sums[i, :3] / sums[i, 3])
    for _ in range(cfg.refine_iterations):
        k = sets.shape[0]
        if k < 2:
            break
        dist = ph[:, 0:1] * mom[0] + ph[:, 1:2] * mom[1]  # (K, N), summed in a fixed order
        dist += ph[:, 2:3] * mom[2]
        dist += ph[:, 3:4] * mom[3]
        np.abs(dist, out=dist)
        # argmin over the K rows (np.argmin along axis 0 is ~20x slower); ties go to the first plane.
        near = np.zeros(dist.shape[1], dtype=np.int64)
        best = dist[0].copy()
        for j in range(1, k):
            np.putmask(near, dist[j] < best, j)
            np.minimum(best, dist[j], out=best)
        new = near == np.arange(k)[:, None]
        new &= best < thr
        if not np.count_nonzero(new != sets):
            break
        counts = np.add.reduce(new, axis=1)
        sets = new if counts.min() >= min_count else new.compress(counts >= min_count, axis=0)
        sums = np.array([_selected_sums(mom, s) for s in sets])
        refit = [_fit(s, win) for s in sums]
        fits = list(refit)
        if refit:
            ph = np.array([f.h for f in refit])
    return [_Reassigned(sets[i], f if f is not None else _fit(sums[i], win)) for i, f in enumerate(fits)]


# The k-planes polish of the greedy planes: every point within thr (window units) assigned to its nearest
# plane and the planes refitted until the assignment is stable (at most refine_iterations rounds); sets that
# shrink below min_count are dropped. Greedy extraction gives the first plane every point within the
# threshold, including a band of its neighbour along their common edge, which biases its fit (~2 deg at a
# ridge); this removes that bias.
# k-planes polish of the greedy planes: per plane, its mask and the fit of exactly that mask.
_reassign = dispatch("planes.reassign", _reassign_numpy, _reassign_c)


# ------------------------------------------------------------------------------------------------ public
def window_points(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),
    *,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The local point set that :func:`find_planes` fits around ``seed_px`` (e.g. to run another plane
    estimator on exactly the same points).

    Args:
        depth, camera, seed_px, config, mask: as for :func:`find_planes`.

    Returns:
        ``(points, pixels)``: the usable window points ``(N, 3)`` in the camera frame (m; valid depth,
        allowed by ``mask``, inside the depth window around ``A``), row-major, and their pixels ``(N, 2)``
        int ``(u, v)``; ``None`` when the window has no valid depth.
    """
    d, u, v, m = _check_inputs(depth, camera, seed_px, mask)
    win = _window(d, camera, u, v, config, m)
    if win is None:
        return None
    return win.points, win.pixels(np.ones(win.n_points, dtype=bool))


def paper_planes(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),
    *,
    mask: np.ndarray | None = None,
    pixels: bool = True,
) -> PlaneSet:
    """The paper's planes: eight triangle planes around ``A`` and their eq. (3) consensus clusters.

    Args:
        depth: ``(H, W)`` depth (m) matching ``camera``; 0, NaN and inf are invalid.
        camera: the intrinsics.
        seed_px: ``(u, v)`` of ``A`` (the z_min point); on invalid depth see ``PlaneConfig.recentre_px``.
        config: parameters; ``distance_grid``, ``window_px``, ``depth_window_grid`` as in eq. (3).
        mask: optional ``(H, W)`` bool, pixels allowed to support planes.
        pixels: also gather each plane's inlier pixels (``PlaneSet.pixels``); off leaves them empty.

    Returns:
        A :class:`PlaneSet`. Each plane has the triangle's normal (towards the camera), its cluster's
        centroid, size and RMS distance; triangles within ``merge_angle_deg`` of a larger cluster's plane
        are the same face (all triangle planes pass through ``A``). Clusters below ``min_support`` and
        rejected orientations are left out.
    """
    d, u, v, m = _check_inputs(depth, camera, seed_px, mask)
    win = _window(d, camera, u, v, config, m)
    if win is None:
        return _empty()
    thr = config.distance_grid * win.grid
    hyp = _seed_planes(win, config)
    if hyp.shape[1] == 0 or win.n_points == 0:
        return _finish([], win, config, thr, pixels)
    q = win.moments[:4]
    dist = np.abs(hyp.T @ q)  # (M, N), window units
    member = dist < thr / win.unit
    counts = member.sum(axis=1)
    min_count = _min_count(win, config)
    found: list[tuple[Plane, np.ndarray]] = []
    for k in np.argsort(-counts, kind="stable"):
        if counts[k] < min_count:
            break
        normal = hyp[:3, k].copy()
        if any(_angle_deg(normal, p.normal) < config.merge_angle_deg for p, _ in found):
            continue
        idx = np.flatnonzero(member[k])
        rms = float(np.sqrt(np.mean(dist[k, idx] ** 2))) * win.unit
        centroid = q[:3, idx].mean(axis=1) * win.unit + win.anchor
        found.append((Plane(normal, centroid, int(idx.size), rms), member[k]))
    return _finish(found, win, config, thr, pixels)


def ransac_planes(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),
    *,
    mask: np.ndarray | None = None,
    pixels: bool = True,
) -> PlaneSet:
    """Planes around ``A`` by RANSAC seeded with the paper's triangles, refined by least squares.

    Args:
        depth: ``(H, W)`` depth (m) matching ``camera``; 0, NaN and inf are invalid.
        camera: the intrinsics.
        seed_px: ``(u, v)`` of ``A``; on invalid depth see ``PlaneConfig.recentre_px``.
        config: parameters (see :class:`PlaneConfig`); ``config.seed`` fixes the random hypotheses.
        mask: optional ``(H, W)`` bool, pixels allowed to support planes (e.g. the target object's
            above-support region, which keeps the floor and neighbours out, paper Fig. 5).
        pixels: also gather each plane's inlier pixels (``PlaneSet.pixels``); off leaves them empty.

    Returns:
        A :class:`PlaneSet` of at most ``max_planes`` planes with disjoint inlier sets: normal towards
        the camera, inlier centroid, inlier count and RMS distance (m), best first.
    """
    d, u, v, m = _check_inputs(depth, camera, seed_px, mask)
    win = _window(d, camera, u, v, config, m)
    if win is None:
        return _empty()
    thr = max(config.inlier_sigmas * float(kinect_sigma(win.anchor[2], config)), config.min_inlier_m)
    n_pts = win.n_points
    min_count = _min_count(win, config)
    if n_pts < min_count:
        return _finish([], win, config, thr, pixels)
    thr_u = thr / win.unit
    greedy = _extract(win=win, cfg=config, thr=thr_u, min_count=min_count)
    found = [
        (Plane(f.h[:3].copy(), f.centroid, f.inliers, f.rms), inlier_mask)
        for inlier_mask, f in (
            _reassign(win=win, cfg=config, thr=thr_u, min_count=min_count, planes=greedy) if greedy else ()
        )
    ]
    return _finish(found, win, config, thr, pixels)


def find_planes(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),
    *,
    mask: np.ndarray | None = None,
    pixels: bool = True,
) -> PlaneSet:
    """Planes around ``seed_px`` by ``config.method``: :func:`ransac_planes` or :func:`paper_planes`."""
    if config.method == "paper":
        return paper_planes(depth, camera, seed_px, config, mask=mask, pixels=pixels)
    return ransac_planes(depth, camera, seed_px, config, mask=mask, pixels=pixels)
