"""Small linear-algebra helpers for the hot paths: the same arithmetic as numpy's, less call overhead."""

from __future__ import annotations

import numpy as np

from . import _native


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


def centred(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(centroid(points), points - centroid(points))`` of ``(N >= 1, K)`` points, bit for bit (the
    centred copy in the layout of ``points``).

    The C kernel sums each column down the rows in the same order as cumsum and subtracts in one pass.
    """
    c_mod = _native.cfront
    if (c_mod is not None and points.ndim == 2 and points.dtype == np.float64 and points.flags.c_contiguous
            and points.shape[0] >= 1 and 1 <= points.shape[1] <= 16):
        c = np.empty(points.shape[1])
        d = np.empty_like(points)
        c_mod.center(points, points.shape[0], points.shape[1], d, c)
        return c, d
    c = centroid(points)
    d = np.empty_like(points)
    for k in range(points.shape[1]):  # points - c, one column at a time (long inner loops, same values)
        np.subtract(points[:, k], c[k], out=d[:, k])
    return c, d


def plane_lsq(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane of ``(N, 3)`` points: the unit normal (unoriented: callers orient it) and the
    centroid. The normal is the eigenvector of the 3x3 scatter matrix with the smallest eigenvalue (the
    SVD's answer for the centred points, far cheaper for thousands of points)."""
    c, d = centred(points)
    _, vecs = np.linalg.eigh(d.T @ d)
    return vecs[:, 0], c
