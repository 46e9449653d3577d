"""``household``: parametric everyday shapes of the classes where clutter grasping fails, sizes drawn per trial.

Built like the objects a-l (unions of convex parts, every part both collides and renders) but with size
and mass ranges drawn per instance from the scene's generator, so no download is needed to run the
clutter-removal protocol on shapes nobody tuned the detector for:

========= ================================================ ============= ==================================
kind      shape (mm, ranges drawn uniformly)               mass (g)      why
========= ================================================ ============= ==================================
can       cylinder d 60-75 x 110-250                       200-450       tall: pushed or toppled on approach
bottle    body d 60-80 x 140-200, shoulder, neck d 25-32   400-1000      heavy, narrow neck far above the COM
sphere    d 55-100                                          50-400        round top, rolls in a heap
tool      handle d 22-30 x 120-200, head 70-100 x 25-35     300-700       heavy head far from the handle
mug       d 75-90 x 80-100, 5 mm wall, C handle             250-400       rim and handle: narrow parts, hollow
flat box  160-250 x 120-180 x 30-60                         200-600       wider than the gripper every way lying
========= ================================================ ============= ==================================

Body frames: origin on the axis / centre of the bounding box, the canonical ("upright") pose stands on
body -z (cans, bottles, mugs standing, the tool and the box lying flat).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..errors import InputError
from .mesh_objects import MeshObject, mass_properties_of_parts

__all__ = ["HOUSEHOLD_KINDS", "make_household"]

_N = 32  # polygon sides of turned parts: within 0.3 mm of the circle at r = 40 mm


def _ring(r: float, z: float, n: int = _N, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    a = np.arange(n) * 2 * np.pi / n
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a), np.full(n, z)])


def _turned(rings: list[tuple[float, float]]) -> np.ndarray:
    return np.concatenate([_ring(r, z) for r, z in rings], axis=0)


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _sphere(r: float) -> np.ndarray:
    import trimesh

    return np.asarray(trimesh.creation.icosphere(subdivisions=2, radius=r).vertices, dtype=float)


def _can(rng: np.random.Generator) -> tuple[tuple[np.ndarray, ...], float, tuple[float, ...] | None, bool]:
    r, h = rng.uniform(0.030, 0.0375), rng.uniform(0.110, 0.250)
    rim = 0.003
    body = _turned([(r - rim, -h / 2), (r, -h / 2 + rim), (r, h / 2 - rim), (r - rim, h / 2)])
    return (body,), rng.uniform(0.20, 0.45), None, True


def _bottle(rng: np.random.Generator) -> tuple[tuple[np.ndarray, ...], float, tuple[float, ...] | None, bool]:
    r, hb = rng.uniform(0.030, 0.040), rng.uniform(0.140, 0.200)
    rn, hn, hs = rng.uniform(0.0125, 0.016), rng.uniform(0.040, 0.060), rng.uniform(0.025, 0.040)
    z0 = -(hb + hs + hn) / 2
    body = _turned([(r, z0), (r, z0 + hb)])
    shoulder = _turned([(r, z0 + hb), (rn, z0 + hb + hs)])
    neck = _turned(
        [
            (rn, z0 + hb + hs),
            (rn, z0 + hb + hs + hn - 0.012),
            (rn + 0.002, z0 + hb + hs + hn - 0.012),
            (rn + 0.002, z0 + hb + hs + hn),
        ]
    )
    # Full bottle: the liquid (body) is dense, the neck mostly air.
    return (body, shoulder, neck), rng.uniform(0.40, 1.00), (1.0, 0.6, 0.3), True


def _ball(rng: np.random.Generator) -> tuple[tuple[np.ndarray, ...], float, tuple[float, ...] | None, bool]:
    return (_sphere(rng.uniform(0.0275, 0.050)),), rng.uniform(0.05, 0.40), None, True


def _tool(rng: np.random.Generator) -> tuple[tuple[np.ndarray, ...], float, tuple[float, ...] | None, bool]:
    length, d = rng.uniform(0.120, 0.200), rng.uniform(0.022, 0.030)
    hl, hw, hh = rng.uniform(0.070, 0.100), rng.uniform(0.025, 0.035), rng.uniform(0.025, 0.035)
    # Handle along x lying on the table, head across it at +x; both rest on the table (z = -hh/2).
    zb = -hh / 2
    handle = _box((-length / 2, -d / 2, zb), (length / 2 - hw, d / 2, zb + d))
    head = _box((length / 2 - hw, -hl / 2, zb), (length / 2, hl / 2, zb + hh))
    # Steel head, wooden handle: the COM sits near the head.
    return (handle, head), rng.uniform(0.30, 0.70), (700.0, 7850.0), False


def _mug(rng: np.random.Generator) -> tuple[tuple[np.ndarray, ...], float, tuple[float, ...] | None, bool]:
    r, h, wall, floor = rng.uniform(0.0375, 0.045), rng.uniform(0.080, 0.100), 0.005, 0.008
    parts = [_turned([(r, -h / 2), (r, -h / 2 + floor)])]
    n = 12
    for k in range(n):  # the wall as 12 convex segments (a ring is not convex)
        a0, a1 = 2 * np.pi * k / n, 2 * np.pi * (k + 1) / n
        pts = []
        for a in (a0, a1):
            for rr in (r - wall, r):
                for z in (-h / 2 + floor, h / 2):
                    pts.append((rr * math.cos(a) / math.cos(np.pi / n), rr * math.sin(a) / math.cos(np.pi / n), z))
        parts.append(np.array(pts))
    t, reach, hz = 0.008, rng.uniform(0.022, 0.030), 0.6 * h / 2
    parts.append(_box((r - 0.002, -t / 2, hz - t), (r + reach, t / 2, hz)))  # upper arm of the C
    parts.append(_box((r - 0.002, -t / 2, -hz), (r + reach, t / 2, -hz + t)))  # lower arm
    parts.append(_box((r + reach - t, -t / 2, -hz), (r + reach, t / 2, hz)))  # grip
    return tuple(parts), rng.uniform(0.25, 0.40), None, False


def _flat_box(rng: np.random.Generator) -> tuple[tuple[np.ndarray, ...], float, tuple[float, ...] | None, bool]:
    lx, ly, lz = rng.uniform(0.160, 0.250), rng.uniform(0.120, 0.180), rng.uniform(0.030, 0.060)
    return (_box((-lx / 2, -ly / 2, -lz / 2), (lx / 2, ly / 2, lz / 2)),), rng.uniform(0.20, 0.60), None, False


_Builder = Callable[[np.random.Generator], tuple[tuple[np.ndarray, ...], float, tuple[float, ...] | None, bool]]
_KINDS: dict[str, tuple[_Builder, tuple[float, float, float, float]]] = {
    "can": (_can, (0.75, 0.2, 0.2, 1.0)),
    "bottle": (_bottle, (0.2, 0.6, 0.35, 1.0)),
    "sphere": (_ball, (0.95, 0.55, 0.1, 1.0)),
    "tool": (_tool, (0.45, 0.45, 0.5, 1.0)),
    "mug": (_mug, (0.9, 0.9, 0.85, 1.0)),
    "flat_box": (_flat_box, (0.3, 0.45, 0.8, 1.0)),
}
HOUSEHOLD_KINDS: tuple[str, ...] = tuple(_KINDS)


def make_household(kind: str, rng: np.random.Generator) -> MeshObject:
    """One household object of ``kind`` (see :data:`HOUSEHOLD_KINDS`) with sizes and mass drawn from ``rng``."""
    if kind not in _KINDS:
        raise InputError(f"unknown household kind {kind!r}; kinds are {', '.join(HOUSEHOLD_KINDS)}")
    build, rgba = _KINDS[kind]
    parts, mass, weights, rolls = build(rng)
    com, inertia = mass_properties_of_parts(parts, mass, weights)
    return MeshObject(
        kind, tuple(np.ascontiguousarray(p) for p in parts), float(mass), com, inertia, rolls=rolls, rgba=rgba
    )
