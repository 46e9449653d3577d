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
    (a numpy Generator seeded by ``PlaneConfig.seed``). Hypotheses are scored on the window subsampled
    to the reference resolution; planes are extracted greedily (most inliers first, their points
    removed), each refined by SVD least squares with a metric inlier threshold of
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

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .camera import Camera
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
]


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
        refine_iterations: SVD refit / inlier re-selection rounds per plane.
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
            if (
                isinstance(val, bool)
                or not isinstance(val, (int, float))
                or not (math.isfinite(val) and val > 0)
            ):
                raise InputError(f"plane config '{name}' must be a positive number, got {val!r}")
        if self.depth_window_grid is not None and not self.depth_window_grid > 0:
            raise InputError(
                f"plane config 'depth_window_grid' must be positive or None, got {self.depth_window_grid}"
            )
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
            raise InputError(
                f"plane config 'ransac_trials' must be a non-negative integer, got {self.ransac_trials}"
            )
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
        pixels: per accepted plane, its inlier pixels ``(K, 2)`` int ``(u, v)``.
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
    return config.noise_a + config.noise_b * (np.asarray(z, dtype=np.float64) - config.noise_z0) ** 2


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares plane through ``(N >= 3, 3)`` points by SVD.

    Returns:
        ``(normal, centroid, rms)``: unit normal ``(3,)`` oriented towards the camera origin
        (``normal @ centroid < 0``), centroid ``(3,)`` and RMS point-to-plane distance, all metres.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise InputError(f"fit_plane needs (N >= 3, 3) points, got shape {p.shape}")
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[2]
    if n @ c > 0:
        n = -n
    return n, c, float(s[2] / math.sqrt(p.shape[0]))


# ------------------------------------------------------------------------------------------------ window
@dataclass(frozen=True)
class _Window:
    """The back-projected window around ``A``; grid arrays are ``(h, w)`` of the image slice."""

    grid_pts: np.ndarray  # (h, w, 3) points, NaN where the depth is invalid or masked
    usable: np.ndarray  # (h, w) bool: valid depth inside the depth window (consensus points)
    points: np.ndarray  # (N, 3) the usable points
    rows: np.ndarray  # (N,) slice rows of the usable points
    cols: np.ndarray  # (N,) slice columns
    origin: tuple[int, int]  # (u0, v0) of the slice in the image
    a_idx: tuple[int, int]  # (row, col) of A in the slice
    anchor: np.ndarray  # (3,)
    scale: float  # full-resolution pixels per reference pixel
    grid: float  # metres per grid unit at A's depth
    area: int  # nominal window pixel count (2r + 1)^2, independent of image borders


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
    if not np.issubdtype(d.dtype, np.number) or np.issubdtype(d.dtype, np.complexfloating):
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
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0)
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
    xs = (np.arange(u0, u1, dtype=np.float64) - camera.cx) / camera.fx
    ys = (np.arange(v0, v1, dtype=np.float64) - camera.cy) / camera.fy
    zn = np.where(valid, z, np.nan)
    grid_pts = np.stack([zn * xs[None, :], zn * ys[:, None], zn], axis=-1)
    za = float(z[ai, aj])
    grid = camera.pixel_size(za) * scale
    usable = valid.copy()
    if cfg.depth_window_grid is not None:
        usable &= np.abs(zn - za) < cfg.depth_window_grid * grid
    rows, cols = np.nonzero(usable)
    return _Window(
        grid_pts,
        usable,
        grid_pts[rows, cols],
        rows,
        cols,
        (u0, v0),
        (ai, aj),
        grid_pts[ai, aj].copy(),
        scale,
        grid,
        (2 * r + 1) ** 2,
    )


def _triangle_planes(
    grid_pts: np.ndarray,
    ci: np.ndarray,
    cj: np.ndarray,
    bi: np.ndarray,
    bj: np.ndarray,
    di: np.ndarray,
    dj: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Planes through the triangles (c, b, d) given by slice indices ``(M,)``; returns ``(normals
    (K, 3) towards the camera, offsets (K,))`` with ``normal @ p + offset = 0``, degenerate ones dropped."""
    h, w = grid_pts.shape[:2]
    inside = (bi >= 0) & (bi < h) & (bj >= 0) & (bj < w) & (di >= 0) & (di < h) & (dj >= 0) & (dj < w)
    ci, cj, bi, bj, di, dj = (x[inside] for x in (ci, cj, bi, bj, di, dj))
    a, b, c = grid_pts[ci, cj], grid_pts[bi, bj], grid_pts[di, dj]
    n = np.cross(b - a, c - a)  # the span vectors of the triangle
    norm = np.linalg.norm(n, axis=1)
    ok = np.isfinite(norm) & (norm > 1e-12 * (np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - a, axis=1)))
    n, a, norm = n[ok], a[ok], norm[ok]
    n /= norm[:, None]
    off = -np.einsum("ij,ij->i", n, a)
    flip = off < 0  # normal @ a > 0: faces away from the camera origin
    n[flip] *= -1.0
    off[flip] *= -1.0
    return n, off


def _seed_triangles(win: _Window, cfg: PlaneConfig) -> tuple[np.ndarray, np.ndarray]:
    """The paper's fan of ``n_triangles`` triangles around A (Fig. 4)."""
    ang = 2.0 * np.pi * np.arange(cfg.n_triangles + 1) / cfg.n_triangles
    rad = cfg.triangle_px * win.scale
    di = np.rint(rad * np.sin(ang)).astype(np.int64)
    dj = np.rint(rad * np.cos(ang)).astype(np.int64)
    ai, aj = win.a_idx
    full = np.full(cfg.n_triangles, ai), np.full(cfg.n_triangles, aj)
    return _triangle_planes(
        win.grid_pts, full[0], full[1], ai + di[:-1], aj + dj[:-1], ai + di[1:], aj + dj[1:]
    )


def _random_triangles(
    win: _Window, cfg: PlaneConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``ransac_trials`` random triangles: usable centre, legs 0.5-1 ``triangle_px``, 60-120 deg apart."""
    t = cfg.ransac_trials
    if t == 0 or win.points.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros(0)
    k = rng.integers(0, win.points.shape[0], size=t)
    phi = rng.uniform(0.0, 2.0 * np.pi, size=t)
    psi = phi + rng.uniform(np.pi / 3.0, 2.0 * np.pi / 3.0, size=t)
    rad = rng.uniform(0.5, 1.0, size=(2, t)) * cfg.triangle_px * win.scale
    ci, cj = win.rows[k], win.cols[k]
    bi = ci + np.rint(rad[0] * np.sin(phi)).astype(np.int64)
    bj = cj + np.rint(rad[0] * np.cos(phi)).astype(np.int64)
    di = ci + np.rint(rad[1] * np.sin(psi)).astype(np.int64)
    dj = cj + np.rint(rad[1] * np.cos(psi)).astype(np.int64)
    return _triangle_planes(win.grid_pts, ci, cj, bi, bj, di, dj)


def _angle_deg(n1: np.ndarray, n2: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(n1 @ n2)))))


def _tilt_deg(normal: np.ndarray) -> float:
    """Angle (deg) between the view along ``-normal`` and the current optical axis."""
    return math.degrees(math.acos(max(-1.0, min(1.0, -float(normal[2])))))


def _finish(
    found: list[tuple[Plane, np.ndarray]], win: _Window, cfg: PlaneConfig, threshold: float
) -> PlaneSet:
    """Reject by orientation, rank by (inliers desc, rms asc) and package with pixels."""
    accepted: list[tuple[Plane, np.ndarray]] = []
    rejected: list[tuple[Plane, str]] = []
    for plane, idx in found:
        if plane.normal[2] >= 0.0:
            rejected.append((plane, "faces_away"))
        elif _tilt_deg(plane.normal) > cfg.max_tilt_deg:
            rejected.append((plane, "too_tilted"))
        else:
            accepted.append((plane, idx))
    accepted.sort(key=lambda pi: (-pi[0].inliers, pi[0].rms))
    u0, v0 = win.origin
    pixels = tuple(
        np.stack([win.cols[idx] + u0, win.rows[idx] + v0], axis=1).astype(np.int64) for _, idx in accepted
    )
    ai, aj = win.a_idx
    return PlaneSet(
        tuple(p for p, _ in accepted),
        pixels,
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


# ------------------------------------------------------------------------------------------------ public
def paper_planes(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),
    *,
    mask: np.ndarray | None = None,
) -> PlaneSet:
    """The paper's planes: eight triangle planes around ``A`` and their eq. (3) consensus clusters.

    Args:
        depth: ``(H, W)`` depth (m) matching ``camera``; 0, NaN and inf are invalid.
        camera: the intrinsics.
        seed_px: ``(u, v)`` of ``A`` (the z_min point); on invalid depth see ``PlaneConfig.recentre_px``.
        config: parameters; ``distance_grid``, ``window_px``, ``depth_window_grid`` as in eq. (3).
        mask: optional ``(H, W)`` bool, pixels allowed to support planes.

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
    normals, offsets = _seed_triangles(win, config)
    if normals.shape[0] == 0 or win.points.shape[0] == 0:
        return _finish([], win, config, thr)
    dist = np.abs(win.points @ normals.T + offsets)  # (N, M)
    member = dist < thr
    counts = member.sum(axis=0)
    min_count = _min_count(win, config)
    found: list[tuple[Plane, np.ndarray]] = []
    for k in np.argsort(-counts, kind="stable"):
        if counts[k] < min_count:
            break
        if any(_angle_deg(normals[k], p.normal) < config.merge_angle_deg for p, _ in found):
            continue
        idx = np.flatnonzero(member[:, k])
        rms = float(np.sqrt(np.mean(dist[idx, k] ** 2)))
        found.append((Plane(normals[k].copy(), win.points[idx].mean(axis=0), int(idx.size), rms), idx))
    return _finish(found, win, config, thr)


def ransac_planes(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),
    *,
    mask: np.ndarray | None = None,
) -> PlaneSet:
    """Planes around ``A`` by RANSAC seeded with the paper's triangles, refined by SVD least squares.

    Args:
        depth: ``(H, W)`` depth (m) matching ``camera``; 0, NaN and inf are invalid.
        camera: the intrinsics.
        seed_px: ``(u, v)`` of ``A``; on invalid depth see ``PlaneConfig.recentre_px``.
        config: parameters (see :class:`PlaneConfig`); ``config.seed`` fixes the random hypotheses.
        mask: optional ``(H, W)`` bool, pixels allowed to support planes (e.g. the target object's
            above-support region, which keeps the floor and neighbours out, paper Fig. 5).

    Returns:
        A :class:`PlaneSet` of at most ``max_planes`` planes with disjoint inlier sets: normal towards
        the camera, inlier centroid, inlier count and RMS distance (m), best first.
    """
    d, u, v, m = _check_inputs(depth, camera, seed_px, mask)
    win = _window(d, camera, u, v, config, m)
    if win is None:
        return _empty()
    thr = max(config.inlier_sigmas * float(kinect_sigma(win.anchor[2], config)), config.min_inlier_m)
    pts = win.points
    n_pts = pts.shape[0]
    min_count = _min_count(win, config)
    if n_pts < min_count:
        return _finish([], win, config, thr)
    rng = np.random.default_rng(config.seed)
    sn, so = _seed_triangles(win, config)
    rn, ro = _random_triangles(win, config, rng)
    normals, offsets = np.vstack([sn, rn]), np.concatenate([so, ro])
    if normals.shape[0] == 0:
        return _finish([], win, config, thr)

    # Score every hypothesis once on the window subsampled to the reference resolution.
    step = max(1, round(win.scale))
    ai, aj = win.a_idx
    sub = np.flatnonzero(((win.rows - ai) % step == 0) & ((win.cols - aj) % step == 0))
    hits = np.abs(pts[sub] @ normals.T + offsets) < thr  # (S, M)
    sub_min = max(3, math.ceil(min_count * sub.size / n_pts))
    free = np.ones(n_pts, dtype=bool)
    planes: list[tuple[np.ndarray, np.ndarray]] = []  # (normal, inlier indices)
    for _ in range(2 * config.max_planes):  # bounded: hypotheses that fail to refine are dropped
        if len(planes) >= config.max_planes:
            break
        counts = hits[free[sub]].sum(axis=0)
        k = int(np.argmax(counts))
        if counts[k] < sub_min:
            break
        n, off = normals[k], offsets[k]
        idx = np.zeros(0, dtype=np.int64)
        for _ in range(config.refine_iterations):
            sel = np.flatnonzero(free & (np.abs(pts @ n + off) < thr))
            if sel.size < 3:
                break
            idx = sel
            n, c, _ = fit_plane(pts[idx])
            off = -float(n @ c)
        idx = np.flatnonzero(free & (np.abs(pts @ n + off) < thr))
        if idx.size < min_count:
            hits[:, k] = False
            continue
        # The same face split by a poor first fit: merge with the earlier plane and refit.
        for j, (nj, ij) in enumerate(planes):
            cj = pts[ij].mean(axis=0)
            if _angle_deg(n, nj) < config.merge_angle_deg and abs(float(cj @ n) + off) < thr:
                idx = np.union1d(ij, idx)
                n, c, _ = fit_plane(pts[idx])
                planes[j] = (n, idx)
                break
        else:
            planes.append((n, idx))
        free[idx] = False

    # Greedy extraction gives the first plane every point within the threshold, including a band of
    # its neighbour along their common edge, which biases its fit (~2 deg at a ridge). Re-assign each
    # point to its nearest plane and refit, k-planes style, until the assignment is stable.
    for _ in range(config.refine_iterations):
        if len(planes) < 2:
            break
        nrm = np.array([n for n, _ in planes])
        offs = np.array([-float(n @ pts[idx].mean(axis=0)) for n, idx in planes])
        dist = np.abs(pts @ nrm.T + offs)  # (N, K)
        near = np.argmin(dist, axis=1)
        ok = dist[np.arange(n_pts), near] < thr
        new = [np.flatnonzero(ok & (near == j)) for j in range(len(planes))]
        if all(np.array_equal(a, b) for a, b in zip(new, (i for _, i in planes), strict=True)):
            break
        planes = [(fit_plane(pts[idx])[0], idx) for idx in new if idx.size >= min_count]

    found: list[tuple[Plane, np.ndarray]] = []
    for _, idx in planes:
        n, c, rms = fit_plane(pts[idx])
        found.append((Plane(n, c, int(idx.size), rms), idx))
    return _finish(found, win, config, thr)


def find_planes(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),
    *,
    mask: np.ndarray | None = None,
) -> PlaneSet:
    """Planes around ``seed_px`` by ``config.method``: :func:`ransac_planes` or :func:`paper_planes`."""
    if config.method == "paper":
        return paper_planes(depth, camera, seed_px, config, mask=mask)
    return ransac_planes(depth, camera, seed_px, config, mask=mask)
