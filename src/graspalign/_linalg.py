"""Small linear-algebra helpers for the hot paths.

``cross3``, ``centroid`` and ``centred`` repeat numpy's arithmetic with less call overhead. The least-squares
plane sums its scatter matrix in a fixed order and solves it in closed form, so its bits do not depend on the
CPU's BLAS/LAPACK kernels; the compiled kernels (src/graspalign/_c/linalg.c) compute the same doubles.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from ._native import dispatch


def cross3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``np.cross(u, v)`` for 3-vectors along the last axis (broadcasting), bit for bit.

    numpy computes each component as two products and one subtraction (``u1 v2 - u2 v1``, ...), exactly as
    here; its axis handling costs ~10x more than the arithmetic for the (N, 3) arrays of a detection.
    """
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0], axis=-1)


def centroid(points: np.ndarray) -> np.ndarray:
    """``points.mean(axis=0)`` of a C-ordered ``(N, K)`` array, bit for bit, at ~60 % of its cost.

    numpy sums axis 0 of a C-ordered array row after row, which is exactly the running sum of cumsum;
    mean pays for its 3-element inner loops and wrapper.
    """
    return np.cumsum(points, axis=0)[-1] / len(points)


def _centred_numpy(*, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = centroid(points)
    d = np.empty_like(points)
    for k in range(points.shape[1]):  # points - c, one column at a time (long inner loops, same values)
        np.subtract(points[:, k], c[k], out=d[:, k])
    return c, d


def _centred_c(ext: Any, *, points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """linalg.c ``center``: each column summed down the rows in cumsum's order, subtracted in one pass."""
    if not (
        points.ndim == 2
        and points.dtype == np.float64
        and points.flags.c_contiguous
        and points.shape[0] >= 1
        and 1 <= points.shape[1] <= 16
    ):
        return None
    c = np.empty(points.shape[1])
    d = np.empty_like(points)
    ext.center(points, points.shape[0], points.shape[1], d, c)
    return c, d


_centred = dispatch("_linalg.centred", _centred_numpy, _centred_c)


def centred(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(centroid(points), points - centroid(points))`` of ``(N >= 1, K)`` points, bit for bit (the
    centred copy in the layout of ``points``)."""
    return _centred(points=points)


def dot3(a: np.ndarray, b: np.ndarray) -> float:
    """``a @ b`` of 3-vectors summed in a fixed order (numpy's dot is the BLAS kernel's)."""
    return float(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


def plane_distance(pts: np.ndarray, n: np.ndarray, off: float) -> np.ndarray:
    """``|pts @ n + off|`` of ``(N, 3)`` points, summed in a fixed order (BLAS's depends on the CPU)."""
    return np.abs(pts[:, 0] * n[0] + pts[:, 1] * n[1] + pts[:, 2] * n[2] + off)


def scatter_sums(d: np.ndarray) -> list[float]:
    """The scatter sums ``d[:, i] @ d[:, j]`` (i <= j, row-major: xx, xy, ..., yy, ...) of centred ``(N, K)``
    points, each in index order from its first term (``np.cumsum``): a fixed order, unlike ``x.sum()``
    (pairwise) or BLAS (blocked by the CPU's kernel)."""
    k = d.shape[1]
    return [float(np.cumsum(d[:, i] * d[:, j])[-1]) for i in range(k) for j in range(i, k)]


def _rows_null_vector(
    c00: float, a01: float, a02: float, c11: float, a12: float, c22: float
) -> tuple[float, float, float] | None:
    """Unit vector orthogonal to the rows of the symmetric ``[[c00, a01, a02], [a01, c11, a12], [a02, a12,
    c22]]`` (rank 2): their longest cross product; ``None`` if all vanish (rank < 2)."""
    best = (0.0, 0.0, 0.0, 0.0)
    for x, y, z in (
        (a01 * a12 - a02 * c11, a02 * a01 - c00 * a12, c00 * c11 - a01 * a01),
        (a01 * c22 - a02 * a12, a02 * a02 - c00 * c22, c00 * a12 - a01 * a02),
        (c11 * c22 - a12 * a12, a12 * a02 - a01 * c22, a01 * a12 - c11 * a02),
    ):
        nn = x * x + y * y + z * z
        if nn > best[3]:
            best = (x, y, z, nn)
    x, y, z, nn = best
    if not (nn > 0.0 and math.isfinite(nn)):
        return None
    norm = math.sqrt(nn)
    return x / norm, y / norm, z / norm


def _smallest_eigvec(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float
) -> tuple[float, float, float]:
    """Unit eigenvector of the smallest eigenvalue of the symmetric 3 x 3 matrix ``[[a00, a01, a02],
    [a01, a11, a12], [a02, a12, a22]]``, in closed form (Python floats: ~5x faster than
    ``np.linalg.eigh`` on one 3 x 3 matrix, and the refinement fits again and again).

    The eigenvalues come from Smith's trigonometric formula (Comm. ACM 4(4), 1961). The eigenvector of
    the better separated end of the spectrum is the longest cross product of two rows of ``A - lambda I``
    (they span the plane orthogonal to it): the smallest one's directly (a planar patch: noise^2 far
    below both in-plane spreads), else the largest one's first and then the smaller of the 2 x 2
    problem orthogonal to it by a Jacobi rotation (an elongated patch, where the two small eigenvalues
    are close compared with the large one and the formula's smallest eigenvalue is only accurate to
    ~1e-8 of the largest), as in Eberly's robust 3 x 3 eigensolver. The error is then ~1e-16
    ``|A| / (lambda_1 - lambda_0)`` rad. LAPACK is the fallback when ``A`` is a multiple of the identity
    or of rank one (every direction in the smallest eigenspace is an answer).
    """
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
    if p2 > 0.0 and math.isfinite(p2):
        pp = math.sqrt(p2)
        det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
        phi = math.acos(max(-1.0, min(1.0, det / (2.0 * p2 * pp)))) / 3.0
        hi = q + 2.0 * pp * math.cos(phi)  # largest
        lo = q + 2.0 * pp * math.cos(phi + 2.0 * math.pi / 3.0)  # smallest
        mid = 3.0 * q - hi - lo
        if mid - lo >= hi - mid:
            v = _rows_null_vector(a00 - lo, a01, a02, a11 - lo, a12, a22 - lo)
            if v is not None:
                return v
        else:
            w = _rows_null_vector(a00 - hi, a01, a02, a11 - hi, a12, a22 - hi)
            if w is not None:
                wx, wy, wz = w
                # An orthonormal basis (u, t) of the plane orthogonal to w.
                if abs(wx) > abs(wy):
                    inv = 1.0 / math.sqrt(wx * wx + wz * wz)
                    ux, uy, uz = -wz * inv, 0.0, wx * inv
                else:
                    inv = 1.0 / math.sqrt(wy * wy + wz * wz)
                    ux, uy, uz = 0.0, wz * inv, -wy * inv
                tx, ty, tz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
                aux = a00 * ux + a01 * uy + a02 * uz
                auy = a01 * ux + a11 * uy + a12 * uz
                auz = a02 * ux + a12 * uy + a22 * uz
                atx = a00 * tx + a01 * ty + a02 * tz
                aty = a01 * tx + a11 * ty + a12 * tz
                atz = a02 * tx + a12 * ty + a22 * tz
                buu = ux * aux + uy * auy + uz * auz
                but = tx * aux + ty * auy + tz * auz
                btt = tx * atx + ty * aty + tz * atz
                # The smaller eigenvector of [[buu, but], [but, btt]] is at angle theta + 90 deg.
                theta = 0.5 * math.atan2(2.0 * but, buu - btt)
                c, s = -math.sin(theta), math.cos(theta)
                return c * ux + s * tx, c * uy + s * ty, c * uz + s * tz
    m = np.array([[a00, a01, a02], [a01, a11, a12], [a02, a12, a22]])
    nx, ny, nz = np.linalg.eigh(m)[1][:, 0].tolist()
    return nx, ny, nz


class Plane(NamedTuple):
    """A plane through ``point`` with unit ``normal`` (camera frame, m)."""

    normal: np.ndarray
    point: np.ndarray


def _plane_lsq_numpy(*, points: np.ndarray) -> Plane:
    c, d = centred(points)
    return Plane(np.array(_smallest_eigvec(*scatter_sums(d))), c)


def _plane_lsq_c(ext: Any, *, points: np.ndarray) -> Plane | None:
    """linalg.c ``lsq_plane`` (None: the eigenvector needs LAPACK, the reference's fallback)."""
    if not (
        points.ndim == 2
        and points.shape[1] == 3
        and points.shape[0] >= 1
        and points.dtype == np.float64
        and points.flags.c_contiguous
    ):
        return None
    r = ext.lsq_plane(points, points.shape[0])
    return None if r is None else Plane(np.array(r[:3]), np.array(r[3:]))


_plane_lsq = dispatch("_linalg.plane_lsq", _plane_lsq_numpy, _plane_lsq_c)


def plane_lsq(points: np.ndarray) -> Plane:
    """Least-squares plane of ``(N >= 1, 3)`` points: the unit normal (unoriented: callers orient it) and the
    centroid.

    The normal is the smallest eigenvector of the centred scatter matrix, whose six sums run over the points
    in order, in :func:`_smallest_eigvec`'s closed form (LAPACK only for a multiple of the identity or of
    rank one). Fixed-order sums make the plane independent of the BLAS kernel that ``d.T @ d`` would pick
    for the CPU, and the C kernel computes the same doubles in one pass.
    """
    return _plane_lsq(points=points)
