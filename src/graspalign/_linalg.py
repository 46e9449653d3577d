"""Small linear-algebra helpers for the hot paths: the same arithmetic as numpy's, less call overhead."""

from __future__ import annotations

import numpy as np


def cross3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``np.cross(u, v)`` for 3-vectors along the last axis (broadcasting), bit for bit.

    numpy computes each component as two products and one subtraction (``u1 v2 - u2 v1``, ...), exactly as
    here; its axis handling costs ~10x more than the arithmetic for the (N, 3) arrays of a detection.
    """
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0], axis=-1)
