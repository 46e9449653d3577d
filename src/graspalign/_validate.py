"""Small input validators shared by the public constructors (no numpy-heavy logic here)."""

from __future__ import annotations

import math

import numpy as np


def finite_real(x: object) -> float | None:
    """``float(x)`` when ``x`` is a finite real number (Python or numpy, not bool/str/complex), else None."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        return None
    try:
        f = float(x)
    except (OverflowError, ValueError):
        return None
    return f if math.isfinite(f) else None
