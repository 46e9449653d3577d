"""Every compiled kernel gives its numpy reference's bits: one generic test over ``_native.REGISTRY``.

Each registered step (``_native.dispatch``) is run on seeded random inputs twice, as its numpy reference (with
every dispatcher switched to numpy, so nested steps run their references too) and as its compiled wrapper,
and the results are compared bit for bit (arrays by dtype, shape and bytes; floats by their bits). The inputs
come from one generator per kernel below; a kernel registered without a generator fails the test, so a new
kernel cannot go unchecked. The compiled wrapper must accept (not fall back on) most of its inputs, so the
comparison cannot pass by running the reference twice.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import struct
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import pytest

from graspalign import _native, collision, contour, planes
from graspalign.camera import Camera
from graspalign.collision import CollisionConfig
from graspalign.gripper import Gripper
from graspalign.planes import PlaneSet
from graspalign.results import Plane as ResultPlane
from graspalign.surface import Band
from graspalign.target import SupportPlane

CASES = 24  # random inputs per kernel

Gen = Callable[[np.random.Generator], dict[str, Any]]


def _same(a: Any, b: Any, path: str = "result") -> None:
    """Assert ``a`` and ``b`` are the same bits (recursively through tuples and named tuples)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), path
        assert (a.dtype, a.shape) == (b.dtype, b.shape), f"{path}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes(), f"{path}: values differ"
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{path}: {len(a)} != {len(b) if isinstance(b, list) else b}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and type(a) is type(b) and len(a) == len(b), f"{path}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{getattr(a, '_fields', range(len(a)))[i]}]")
    elif dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, float) or isinstance(b, float):
        assert struct.pack("<d", float(a)) == struct.pack("<d", float(b)), f"{path}: {a!r} != {b!r}"
    else:
        assert a == b and type(a) is type(b), f"{path}: {a!r} ({type(a)}) != {b!r} ({type(b)})"


def _copy(kw: dict[str, Any]) -> dict[str, Any]:
    return {k: v.copy(order="K") if isinstance(v, np.ndarray) else v for k, v in kw.items()}  # (dataclasses: frozen)


# ------------------------------------------------------------------------------ scene pieces
def _rays(rng: np.random.Generator, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    f = float(rng.uniform(300, 700))
    x0, y0 = int(rng.integers(0, 600)), int(rng.integers(0, 440))
    return (np.arange(x0, x0 + w) - 320.0) / f, (np.arange(y0, y0 + h) - 240.0) / f


def _depth_box(
    rng: np.random.Generator, h: int | None = None, w: int | None = None, holes: float | None = None
) -> np.ndarray:
    """A float32 (h, w) depth box: a tilted plane at 0.4-1.5 m with a raised block, noise and dropouts."""
    h = int(rng.integers(3, 70)) if h is None else h
    w = int(rng.integers(3, 70)) if w is None else w
    yy, xx = np.mgrid[0:h, 0:w]
    z = rng.uniform(0.4, 1.5) + rng.uniform(-3e-3, 3e-3) * xx + rng.uniform(-3e-3, 3e-3) * yy
    r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
    block = (yy >= r0) & (yy < r0 + int(rng.integers(1, h + 1))) & (xx >= c0) & (xx < c0 + int(rng.integers(1, w + 1)))
    z = z - block * rng.choice([0.0, 0.004, 0.02, 0.06])
    z = z + rng.normal(0, rng.choice([0.0, 5e-4, 2e-3]), z.shape)
    z[rng.random(z.shape) < (rng.choice([0.0, 0.02, 0.2]) if holes is None else holes)] = 0.0
    return z.astype(np.float32)


def _plane_of(rng: np.random.Generator, z: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A plane (unit normal, point) near the box's depth: the first quarter's pixels, tilted a little."""
    n = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), -1.0])
    n /= np.linalg.norm(n)
    i, j = int(rng.integers(0, z.shape[0])), int(rng.integers(0, z.shape[1]))
    zz = float(z[i, j]) if z[i, j] > 0 else 0.8
    return n, np.array([zz * gx[j], zz * gy[i], zz])


def _band(rng: np.random.Generator, z: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> Band:
    n, c = _plane_of(rng, z, gx, gy)
    return Band(
        (n[0] * gx).astype(np.float32),
        (n[1] * gy + n[2]).astype(np.float32),
        np.float32(n[0] * c[0] + n[1] * c[1] + n[2] * c[2]),
    )


def _tol(rng: np.random.Generator) -> np.float32:
    return np.float32(rng.choice([0.002, 0.006, 0.02]))


def _blob(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    for _ in range(int(rng.integers(1, 4))):
        c = (int(rng.integers(0, shape[1])), int(rng.integers(0, shape[0])))
        ax = (int(rng.integers(1, max(2, shape[1] // 2))), int(rng.integers(1, max(2, shape[0] // 2))))
        cv2.ellipse(m, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return m.view(bool)


def _bounds(m: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]]:
    rr, cc = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    return (int(rr[0]), int(rr[-1]) + 1), (int(cc[0]), int(cc[-1]) + 1)


def _plane_points(rng: np.random.Generator, n: int) -> np.ndarray:
    uv = rng.uniform(-0.2, 0.2, (n, 2))
    z = 0.8 + uv @ rng.normal(0, 0.3, 2) + rng.normal(0, rng.choice([1e-4, 2e-3]), n)
    p = np.column_stack([uv, z])
    out = rng.random(n) < 0.2
    p[out, 2] -= rng.uniform(0.01, 0.2, int(out.sum()))
    return p


# ------------------------------------------------------------------------------ one generator per kernel
def _centred(rng: np.random.Generator) -> dict[str, Any]:
    return {
        "points": rng.normal(
            rng.uniform(-5, 5), rng.uniform(0.01, 3), (int(rng.integers(1, 300)), int(rng.integers(1, 17)))
        )
    }


def _plane_lsq(rng: np.random.Generator) -> dict[str, Any]:
    return {"points": _plane_points(rng, int(rng.integers(3, 400)))}


def _fit_line(rng: np.random.Generator) -> dict[str, Any]:
    n = int(rng.integers(2, 200))
    t = rng.uniform(-50, 50, n)
    a = rng.uniform(0, np.pi)
    return {"points": np.column_stack([t * np.cos(a), t * np.sin(a)]) + rng.normal(0, 0.7, (n, 2)) + 100.0}


def _contour_of(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    m = np.zeros((120, 160), np.uint8)
    box = cv2.boxPoints(
        ((80.0, 60.0), (float(rng.uniform(15, 90)), float(rng.uniform(15, 70))), float(rng.uniform(0, 180)))
    )
    cv2.fillPoly(m, [np.round(box).astype(np.int32)], 1)
    cnt = max(cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0], key=cv2.contourArea)
    eps = float(rng.uniform(1.5, 4.0))
    return cnt[:, 0, :].astype(np.int32), cv2.approxPolyDP(cnt, eps, True)[:, 0, :], eps


def _first_indices(rng: np.random.Generator) -> dict[str, Any]:
    boundary, approx, _ = _contour_of(rng)
    return {"boundary": boundary, "approx": np.ascontiguousarray(approx, dtype=np.int32)}


def _polygon(rng: np.random.Generator) -> dict[str, Any]:
    boundary, approx, eps = _contour_of(rng)
    order = np.sort([int(np.flatnonzero((boundary == p).all(axis=1))[0]) for p in approx]).astype(np.int64)
    return {"bpts": boundary.astype(np.float64), "order": order, "eps": eps}


def _tbeam_vertices(rng: np.random.Generator) -> np.ndarray:
    """(N >= 3, 2) polygon vertices (pixels): traced contours of boxes, ellipses and polygons with notches
    (convex and concave, as extract_contour gives them), regular polygons, stars, random star-shaped
    polygons, triangles (some with two vertices equal or all three on a line) and a few clockwise ones."""
    kind = int(rng.integers(0, 6))
    if kind == 0:
        m = np.zeros((120, 160), np.uint8)
        c = (float(rng.uniform(60, 100)), float(rng.uniform(45, 75)))
        size = (float(rng.uniform(3, 90)), float(rng.uniform(3, 70)))
        if rng.random() < 0.5:
            cv2.fillPoly(m, [np.round(cv2.boxPoints((c, size, float(rng.uniform(0, 180))))).astype(np.int32)], 1)
        else:
            axes = (int(size[0] / 2) + 1, int(size[1] / 2) + 1)
            cv2.ellipse(m, (int(c[0]), int(c[1])), axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        if rng.random() < 0.5:  # a notch: concave
            x, y = int(rng.integers(40, 120)), int(rng.integers(30, 90))
            cv2.rectangle(m, (x, y), (x + int(rng.integers(2, 40)), y + int(rng.integers(2, 40))), 0, -1)
        found = contour.extract_contour(m.view(bool))
        if found is not None:
            return found.vertices
        kind = 1
    if kind in (1, 2, 3):
        k = int(rng.integers(3, 9)) if kind == 1 else int(rng.integers(3, 9)) * (2 if kind == 2 else 1)
        ang = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(k) / k
        if kind == 3:  # star-shaped with random angles and radii
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        r = float(rng.uniform(2, 60)) * (rng.uniform(0.2, 1.0, k) if kind == 3 else np.ones(k))
        if kind == 2:  # a star: alternate radii
            r[1::2] *= rng.uniform(0.2, 0.7)
        v = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
        v += rng.normal(0, float(rng.choice([0.0, 0.3])), v.shape)
    else:
        v = rng.uniform(-40, 40, (3, 2))
        if kind == 5 and rng.random() < 0.5:
            v[2] = v[1]  # a zero-length edge
        elif kind == 5:
            v[2] = v[0] + rng.uniform(-2, 2) * (v[1] - v[0])  # on one line
    return v[::-1].copy() if rng.random() < 0.05 else v


def _tbeam_place(rng: np.random.Generator) -> dict[str, Any]:
    """The arguments of tbeam._place: a polygon at a random place and scale (pixels, or 0.01, 1e-150, 1e6 or
    1e150 of them) with its outward normals and edge lengths, and a T-beam configuration (fractions, sweep,
    dedupe radii that merge many placements or none)."""
    from graspalign import tbeam

    scale = float(rng.choice([1.0] * 6 + [0.01, 1e-150, 1e6, 1e150]))
    v = _tbeam_vertices(rng) * scale + rng.uniform(-200, 200, 2) * scale
    v = np.ascontiguousarray(v)
    normals = contour._edge_normals(v)
    lengths = np.linalg.norm(np.concatenate([v[1:], v[:1]]) - v, axis=1)
    fractions = [(0.5,), (0.5, 0.3, 0.7, 0.15, 0.85), (0.5, 0.25, 0.75), (), (0.0, 1.0, 0.5)]
    ang, dd = tbeam._sweep(int(rng.choice([0, 4, 6, 7, 12, 36])))
    return {
        "vertices": v,
        "normals": normals,
        "lengths": lengths,
        "fractions": np.array(fractions[int(rng.integers(0, len(fractions)))], np.float64),
        "min_edge_px": float(rng.choice([0.0, 6.0, 20.0, np.inf])) * scale,
        "cos_max": math.cos(math.radians(float(rng.choice([5.0, 20.0, 20.0, 45.0, 89.0])))),
        "sweep_angles": ang,
        "sweep_directions": dd,
        "dedupe_px": float(rng.choice([0.0, 2.0, 2.0, 15.0, 1e9])) * scale,
        "dedupe_tol": math.radians(float(rng.choice([0.0, 6.0, 6.0, 30.0, 90.0]))),
        "vertex_antipodality": float(rng.choice([0.95, 0.3, 1.0])),
    }


def _below(rng: np.random.Generator) -> dict[str, Any]:
    z = _depth_box(rng)
    gx, gy = _rays(rng, *z.shape)
    return {"z": z, "allowed": rng.random(z.shape) < 0.8, "band": _band(rng, z, gx, gy), "tol": _tol(rng)}


def _step_cut(rng: np.random.Generator) -> dict[str, Any]:
    z = _depth_box(rng)
    return {"z": z, "valid": (z > 0) & (rng.random(z.shape) < 0.95), "edge": float(rng.choice([0.003, 0.006, 0.05]))}


def _fit_pixels(rng: np.random.Generator) -> dict[str, Any]:
    z = _depth_box(rng, holes=0.0)
    gx, gy = _rays(rng, *z.shape)
    mask = _blob(rng, z.shape) | (rng.random(z.shape) < 0.01)
    mask.flat[int(rng.integers(0, mask.size))] = True
    rows, cols = _bounds(mask) if rng.random() < 0.5 else ((0, z.shape[0]), (0, z.shape[1]))
    return {"z": z, "mask": mask, "gx": gx, "gy": gy, "rows": rows, "cols": cols}


def _seed_plane(rng: np.random.Generator) -> dict[str, Any]:
    z = _depth_box(rng, h=int(rng.integers(8, 60)), w=int(rng.integers(8, 60)))
    gx, gy = _rays(rng, *z.shape)
    valid = z > 0
    r0, c0 = int(rng.integers(0, z.shape[0] - 5)), int(rng.integers(0, z.shape[1] - 5))
    rows = (r0, min(z.shape[0], r0 + int(rng.integers(5, 15))))
    cols = (c0, min(z.shape[1], c0 + int(rng.integers(5, 15))))
    valid[rows[0] : rows[0] + 3, cols[0] : cols[0] + 3] = True  # at least 9 pixels in the window
    z[valid & (z <= 0)] = 0.9
    tol = float(rng.choice([0.003, 0.01]))
    return {"z": z, "mask": valid, "gx": gx, "gy": gy, "rows": rows, "cols": cols, "tol": tol}


def _grow(rng: np.random.Generator) -> dict[str, Any]:
    z = _depth_box(rng, h=int(rng.integers(6, 70)), w=int(rng.integers(6, 70)))
    gx, gy = _rays(rng, *z.shape)
    seed = (int(rng.integers(0, z.shape[0])), int(rng.integers(0, z.shape[1])))
    z[seed] = z[seed] if z[seed] > 0 else np.float32(0.9)
    n = np.array([0.0, 0.0, -1.0])
    zz = float(z[seed])
    band = Band((n[0] * gx).astype(np.float32), (n[1] * gy + n[2]).astype(np.float32), np.float32(-zz))
    region = _blob(rng, z.shape) | (rng.random() < 0.5)
    region[seed] = True
    valid = (z > 0) & region
    window = (max(0, seed[0] - 3), min(z.shape[0], seed[0] + 4), max(0, seed[1] - 3), min(z.shape[1], seed[1] + 4))
    previous = None if rng.random() < 0.5 else rng.random(z.shape) < 0.5
    return {
        "z": z,
        "z_fit": z,
        "valid": valid,
        "region": region,
        "band": band,
        "tol": np.float32(0.01),
        "edge": float(rng.choice([0.006, 0.05])),
        "seed": seed,
        "window": window,
        "previous": previous,
        "gx": gx,
        "gy": gy,
        "budget": int(rng.choice([-1, 0, 8])),
    }


def _rim(rng: np.random.Generator) -> dict[str, Any]:
    z = _depth_box(rng)
    gx, gy = _rays(rng, *z.shape)
    h, w = z.shape
    b0, a0 = int(rng.integers(0, h)), int(rng.integers(0, w))
    rows, cols = (b0, int(rng.integers(b0 + 1, h + 1))), (a0, int(rng.integers(a0 + 1, w + 1)))
    return {
        "z": z,
        "valid": z > 0,
        "surface": _blob(rng, z.shape),
        "band": _band(rng, z, gx, gy),
        "tol": _tol(rng),
        "rows": rows,
        "cols": cols,
    }


def _support_points(rng: np.random.Generator) -> dict[str, Any]:
    depth = _depth_box(rng, h=int(rng.integers(1, 90)), w=int(rng.integers(1, 90)))
    s = int(rng.integers(1, 9))
    hs, ws = -(-depth.shape[0] // s), -(-depth.shape[1] // s)
    allowed = None if rng.random() < 0.3 else rng.random(depth.shape) < 0.7
    return {"depth": depth, "allowed": allowed, "stride": s, "gx": rng.normal(0, 0.5, ws), "gy": rng.normal(0, 0.5, hs)}


def _points_median_z(rng: np.random.Generator) -> dict[str, Any]:
    p = _plane_points(rng, int(rng.integers(1, 500)))
    p[rng.random(len(p)) < 0.1, 2] = rng.choice([0.8, 0.9])  # ties
    return {"points": p}


def _support_fit(rng: np.random.Generator) -> dict[str, Any]:
    pts = _plane_points(rng, int(rng.integers(30, 800)))
    draws = rng.integers(0, len(pts), size=(int(rng.integers(1, 130)), 3))
    probe = rng.choice(len(pts), size=min(len(pts), 768), replace=False)
    return {"points": pts, "draws": draws, "probe": probe, "thr": float(rng.choice([0.002, 0.006, 0.02]))}


def _height_above(rng: np.random.Generator) -> dict[str, Any]:
    cam = Camera.from_fov(int(rng.integers(20, 120)), int(rng.integers(20, 100)), 57.0)
    depth = _depth_box(rng, h=cam.height, w=cam.width)
    n = np.array([rng.normal(0, 0.1), rng.normal(0, 0.1), -1.0])
    n /= np.linalg.norm(n)
    plane = SupportPlane(normal=n, offset=float(rng.uniform(0.5, 1.5)), inlier_fraction=0.5)
    x0, y0 = int(rng.integers(0, cam.width)), int(rng.integers(0, cam.height))
    box = (x0, y0, int(rng.integers(x0 + 1, cam.width + 1)), int(rng.integers(y0 + 1, cam.height + 1)))
    allowed = None if rng.random() < 0.3 else rng.random(depth.shape) < 0.8
    return {
        "depth": depth,
        "camera": cam,
        "plane": plane,
        "allowed": allowed,
        "min_height": float(rng.choice([0.0, 0.006, 0.03])),
        "stride": int(rng.integers(1, 4)),
        "box": box,
    }


def _label_top(rng: np.random.Generator) -> dict[str, Any]:
    h, w = int(rng.integers(4, 60)), int(rng.integers(4, 60))
    heights = rng.uniform(-0.01, 0.1, (h, w)).astype(np.float32)
    heights[rng.random((h, w)) < 0.1] = np.nan
    heights[rng.random((h, w)) < 0.05] = np.float32(0.05)  # ties
    oy, ox = int(rng.integers(0, h - 2)), int(rng.integers(0, w - 2))
    labels = rng.integers(0, 3, (h - oy, w - ox)).astype(np.int32)
    y, x = int(rng.integers(oy, h)), int(rng.integers(ox, w))
    box = (x, y, int(rng.integers(1, w - x + 1)), int(rng.integers(1, h - y + 1)))
    return {
        "heights": heights,
        "labels": labels,
        "box": box,
        "label": int(rng.integers(1, 3)),
        "q": float(rng.choice([50.0, 95.0, 100.0, 37.5])),
        "origin": (ox, oy),
    }


def _typical_depth(rng: np.random.Generator) -> dict[str, Any]:
    return {
        "depth": _depth_box(
            rng, h=int(rng.integers(1, 120)), w=int(rng.integers(1, 120)), holes=float(rng.choice([0.0, 0.3, 1.0]))
        )
    }


def _clean(rng: np.random.Generator) -> dict[str, Any]:
    shape = (int(rng.integers(2, 70)), int(rng.integers(2, 70)))
    d = rng.uniform(0.2, 3.0, shape)
    specials = np.array([0.0, -0.0, -1.0, np.nan, np.inf, -np.inf, 100.0, np.nextafter(100.0, 0.0), 1e-30, 1e30])
    pick = rng.random(shape) < float(rng.choice([0.0, 0.01, 0.2, 0.6, 0.97]))
    d[pick] = rng.choice(specials, size=int(pick.sum()))
    d.flat[int(rng.integers(0, d.size))] = 1.0  # at least one valid pixel
    kind = str(rng.choice(["f4", "f8", "f4-fortran", "u2"]))
    if kind == "u2":
        d = np.nan_to_num(d * 1000, nan=0, posinf=0, neginf=0).clip(0, 60000).astype(np.uint16)
    else:
        with np.errstate(over="ignore"):
            d = d.astype(kind[:2])
        d = np.asfortranarray(d) if kind.endswith("fortran") else d
    return {"depth": d, "fill_radius": int(rng.integers(0, 4))}


def _side_windows(rng: np.random.Generator) -> dict[str, Any]:
    cam = Camera.from_fov(int(rng.integers(30, 120)), int(rng.integers(30, 100)), 57.0)
    z = _depth_box(rng, h=cam.height, w=cam.width)
    planes = []
    for _ in range(int(rng.integers(0, 3))):
        n = np.array([rng.normal(0, 0.2), rng.normal(0, 0.2), -1.0])
        n /= np.linalg.norm(n)
        planes.append(ResultPlane(n, np.array([0.0, 0.0, float(np.median(z[z > 0])) if (z > 0).any() else 0.9]), 10))
    found = PlaneSet(tuple(planes), (), (), None, None, math.nan, float(rng.choice([0.002, 0.005, 0.02])))
    x0, y0 = int(rng.integers(0, cam.width - 1)), int(rng.integers(0, cam.height - 1))
    box = (x0, y0, int(rng.integers(x0 + 1, cam.width + 1)), int(rng.integers(y0 + 1, cam.height + 1)))
    component = np.zeros(z.shape, bool)
    component[box[1] : box[3], box[0] : box[2]] = _blob(rng, (box[3] - box[1], box[2] - box[0])) | (rng.random() < 0.3)
    anchor = (int(rng.integers(box[0], box[2])), int(rng.integers(box[1], box[3])))
    r = int(rng.integers(0, 12))
    return {
        "z": z,
        "camera": cam,
        "component": component,
        "found": found,
        "box": box,
        "anchor": anchor,
        "r": r,
        "near": float(rng.choice([0.0, 2.5, 7.5])),
        "need": int(rng.integers(1, (2 * r + 1) ** 2 + 2)),
    }


def _levels(rng: np.random.Generator) -> dict[str, Any]:
    cam = Camera(160, 120, 150.0, float(rng.choice([150.0, 155.0])), 80.0 + float(rng.uniform(-5, 5)), 60.0)
    z = _depth_box(rng, h=cam.height, w=cam.width)
    gripper = Gripper()
    config = (
        CollisionConfig()
        if rng.random() < 0.5
        else CollisionConfig(lanes=int(rng.integers(1, 6)), levels=int(rng.integers(1, 6)))
    )
    c = int(rng.integers(1, 20))
    tilt, az = np.radians(rng.uniform(0.0, 30.0)), rng.uniform(0, 2 * np.pi)
    n = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    zc = float(np.median(z[z > 0])) if (z > 0).any() else 0.7
    p0 = np.array([0.0, 0.0, zc - rng.uniform(0.0, 0.06)])
    cen = np.stack([rng.uniform(-20, cam.width + 20, c), rng.uniform(-20, cam.height + 20, c)], axis=1)
    ang = rng.uniform(0, np.pi, c)
    g0, cl, jaw = collision._frame(cam, cen, np.stack([np.cos(ang), np.sin(ang)], axis=1), n, p0)
    lay = collision._layout(gripper, config)
    depths, live = collision._depths(np.minimum(gripper.finger_depth, rng.uniform(-0.01, 0.08, c)), gripper, lay)
    live |= rng.random(c) < 0.3
    geo = collision._Geometry(z, cam, g0, cl, jaw, -n, n, p0, lay, depths, live)
    return {"geo": geo, "gripper": gripper, "config": config}


def _plane_window(rng: np.random.Generator) -> tuple[Any, Any]:
    """A plane window (planes._window) around a pixel of a random box scene, and its config."""
    while True:
        cam = Camera.from_fov(int(rng.integers(60, 200)), int(rng.integers(50, 150)), 57.0)
        depth = _depth_box(rng, h=cam.height, w=cam.width).astype(rng.choice([np.float32, np.float64]))
        cfg = planes.PlaneConfig(depth_window_grid=rng.choice([None, 40.0]), seed=int(rng.integers(0, 1000)))
        mask = None if rng.random() < 0.5 else rng.random(depth.shape) < 0.9
        win = planes._window(depth, cam, int(rng.integers(0, cam.width)), int(rng.integers(0, cam.height)), cfg, mask)
        if win is not None and win.n_points >= 12:
            return win, cfg


def _window_points(rng: np.random.Generator) -> dict[str, Any]:
    h, w = int(rng.integers(1, 40)), int(rng.integers(1, 40))
    z = _depth_box(rng, h=h, w=w).astype(np.float64)
    valid = z > 0
    ai, aj = int(rng.integers(0, h)), int(rng.integers(0, w))
    za = float(z[ai, aj]) if valid[ai, aj] else 0.9
    xs, ys = _rays(rng, h, w)
    unit = float(2.0 ** np.frexp(za)[1])
    return {
        "z": z,
        "valid": valid,
        "xs": xs,
        "ys": ys,
        "anchor": (za * float(xs[aj]), za * float(ys[ai]), za),
        "inv": 1.0 / unit,
        "a_idx": (ai, aj),
        "step": int(rng.integers(1, 4)),
        "lim": None if rng.random() < 0.4 else float(rng.choice([0.005, 0.02, 0.3])),
    }


def _triangle_planes(rng: np.random.Generator) -> dict[str, Any]:
    win, _ = _plane_window(rng)
    k = rng.integers(0, win.n_points, int(rng.integers(0, 40)))
    m = int(rng.integers(0, 9)) + len(k)
    off = rng.integers(-6, 7, (2, 3, m))
    return {"win": win, "off_i": np.ascontiguousarray(off[0]), "off_j": np.ascontiguousarray(off[1]), "draws": k}


def _selection(rng: np.random.Generator, n: int) -> np.ndarray:
    sel = rng.random(n) < float(rng.uniform(0.05, 1.0))
    sel[rng.integers(0, n, 3)] = True
    return sel


def _planes_fit(rng: np.random.Generator) -> dict[str, Any]:
    win, _ = _plane_window(rng)
    return {
        "sums": np.cumsum(win.moments.compress(_selection(rng, win.n_points), axis=1), axis=1)[:, -1].copy(),
        "win": win,
    }


def _selected_sums(rng: np.random.Generator) -> dict[str, Any]:
    win, _ = _plane_window(rng)
    rows = int(rng.choice([4, 10]))
    return {"moments": np.ascontiguousarray(win.moments[:rows]), "selected": _selection(rng, win.n_points)}


def _ransac_inputs(rng: np.random.Generator) -> dict[str, Any]:
    win, cfg = _plane_window(rng)
    thr = max(cfg.inlier_sigmas * float(planes.kinect_sigma(win.anchor[2], cfg)), cfg.min_inlier_m) / win.unit
    return {
        "win": win,
        "cfg": cfg,
        "thr": float(thr * rng.choice([0.5, 1.0, 3.0])),
        "min_count": int(rng.integers(3, max(4, win.n_points // 4))),
    }


def _reassign(rng: np.random.Generator) -> dict[str, Any]:
    """Greedy planes to polish: two or more (what the kernel takes) but for one input in ten."""
    single = rng.random() < 0.1
    for _ in range(200):
        kw = _ransac_inputs(rng)
        greedy = planes._extract_numpy(**kw)
        if len(greedy) >= 2 or (single and greedy):
            return {**kw, "planes": greedy}
    raise AssertionError("no window with two planes in 200 draws")


def _support_as_plane(rng: np.random.Generator) -> dict[str, Any]:
    """A box scene, a plane near its table (tilted a little, offset by up to +-8 mm) and a random box."""
    cam = Camera(160, 120, 150.0, 150.0, 80.0 + float(rng.uniform(-5, 5)), 60.0)
    z = _depth_box(rng, h=cam.height, w=cam.width)
    tilt, az = np.radians(rng.uniform(0.0, 20.0)), rng.uniform(0, 2 * np.pi)
    n = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    zc = float(np.median(z[z > 0])) if (z > 0).any() else 0.7
    x0, x1 = sorted(int(v) for v in rng.integers(0, cam.width + 1, 2))
    y0, y1 = sorted(int(v) for v in rng.integers(0, cam.height + 1, 2))
    return {
        "z": z,
        "cam": cam,
        "normal": n,
        "offset": float(zc + rng.uniform(-0.008, 0.008)),
        "box": (x0, y0, x1 + 1 if x1 < cam.width else x1, y1 + 1 if y1 < cam.height else y1),
        "tol": float(rng.choice([0.003, 0.005, 0.02])),
    }


# ------------------------------------------------------------------------------ robot
def _arm_poses(rng: np.random.Generator, tol: float, dh: tuple[tuple[float, float, float], ...]) -> np.ndarray:
    """(n, 4, 4) flange poses of the arm with the DH table ``dh``: its own (with singular wrists and a stretched
    elbow among them), poses scaled beyond the reach, on the base axis, with a random rotation, moved by about
    ``tol`` (where the verification's decision is close), and with a scaled rotation part."""
    from graspalign.robot import UR5e

    n = int(rng.integers(1, 400))
    q = rng.uniform(-math.pi, math.pi, (n, 6))
    kind = rng.integers(0, 8, n)
    q[kind == 1, 4] = rng.choice([0.0, math.pi, -math.pi], int((kind == 1).sum()))
    q[kind == 2, 2] = 0.0
    T = UR5e(dh=dh).fk(q)
    T[kind == 3, :3, 3] *= rng.uniform(0.3, 2.5, (int((kind == 3).sum()), 1))
    T[kind == 4, :2, 3] = rng.uniform(-0.05, 0.05, (int((kind == 4).sum()), 2))
    T[kind == 5, :3, :3] = np.linalg.qr(rng.normal(size=(int((kind == 5).sum()), 3, 3)))[0]
    m = int((kind == 6).sum())
    T[kind == 6, rng.integers(0, 3, m), rng.integers(0, 4, m)] += (
        tol * rng.choice([-1, 1], m) * rng.uniform(0.999, 1.001, m)
    )
    T[kind == 7, :3, :3] *= 10.0 ** rng.uniform(-3, 3, (int((kind == 7).sum()), 1, 1))  # not a rotation
    return T


def _ik_branches(rng: np.random.Generator) -> dict[str, Any]:
    from graspalign.robot import UR5E_DH

    tol = float(rng.choice([1e-9, 1e-12, 1e-6]))
    scale = 1.0 if rng.random() < 0.5 else float(rng.uniform(0.5, 2.0))  # a smaller or larger UR
    dh = tuple((d * scale, a * scale, alpha) for d, a, alpha in UR5E_DH)
    return {"T": _arm_poses(rng, tol, dh), "dh": dh, "tol": tol}


def _ik(rng: np.random.Generator) -> dict[str, Any]:
    from graspalign.robot import UR5E_LIMITS

    kw = _ik_branches(rng)
    if rng.random() < 0.5:
        kw["limits"] = tuple((-float(rng.uniform(0.5, 7)), float(rng.uniform(0.5, 7))) for _ in range(6))
    else:
        kw["limits"] = UR5E_LIMITS
    return kw


INPUTS: dict[str, Gen] = {
    "_linalg.centred": _centred,
    "collision.levels": _levels,
    "collision.support_as_plane": _support_as_plane,
    "depthprep.clean": _clean,
    "realign.side_windows": _side_windows,
    "robot.ik_branches": _ik_branches,
    "robot.ik": _ik,
    "_linalg.plane_lsq": _plane_lsq,
    "contour.fit_line": _fit_line,
    "contour.first_indices": _first_indices,
    "contour.polygon": _polygon,
    "planes.centred_triangle_planes": _triangle_planes,
    "planes.extract": _ransac_inputs,
    "planes.fit": _planes_fit,
    "planes.reassign": _reassign,
    "planes.selected_sums": _selected_sums,
    "planes.window_points": _window_points,
    "surface.below": _below,
    "surface.step_cut": _step_cut,
    "surface.fit_pixels": _fit_pixels,
    "surface.seed_plane": _seed_plane,
    "surface.grow": _grow,
    "surface.rim": _rim,
    "target.support_points": _support_points,
    "target.points_median_z": _points_median_z,
    "target.support_fit": _support_fit,
    "target.height_above": _height_above,
    "target.label_top": _label_top,
    "target.typical_depth": _typical_depth,
    "tbeam.place": _tbeam_place,
}


# The IK kernels call the C library's trig functions where numpy calls its own; on CPUs where numpy's SIMD
# versions differ in the last bit (AVX-512, numpy#23523) only the values can agree, not the bits.
LIBM_TRIG = {"robot.ik_branches", "robot.ik"}


@functools.cache
def _numpy_trig_is_libm(ext: Any) -> bool:
    """Whether numpy's float64 sin, cos, arccos, arctan2 and hypot give the C library's bits (robot.c
    ``trig_probe``) on a fixed probe set: the compiled IK repeats numpy's operations with the C library's
    functions, so it is bit-identical to the numpy reference only then (numpy's own SIMD versions, e.g. on
    AVX-512 CPUs, differ in the last bit, numpy#23523)."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-10.0, 10.0, 2048), rng.uniform(-1e-3, 1e-3, 64)])
    y = np.concatenate([rng.uniform(-1.0, 1.0, 2048), rng.uniform(-1e-3, 1e-3, 64)])
    out = np.empty((5, len(x)))
    ext.trig_probe(x, y, len(x), out)
    want = np.stack([np.sin(x), np.cos(x), np.arccos(y), np.arctan2(y, x), np.hypot(x, y)])
    return out.tobytes() == want.tobytes()


def _near_ik(got: Any, want: Any, path: str) -> None:
    """IK results that agree to 1e-9 rad, where the last-bit differences of sin/cos/atan2 may flip a branch's
    verification or a duplicate test only for poses within ~1e-15 of their tolerance (at most 2 % of them)."""
    if hasattr(got, "ok"):  # ik_branches: (n, 8, 6) angles and (n, 8) verified flags
        same = got.ok == want.ok
        assert same.mean() >= 0.98, f"{path}: {np.count_nonzero(~same)} branches verified differently"
        both = got.ok & want.ok
        np.testing.assert_allclose(got.q[both], want.q[both], rtol=0, atol=1e-9, err_msg=path)
        return
    same = got.counts == want.counts  # ik: solutions pose by pose and their counts
    assert same.mean() >= 0.98, f"{path}: {np.count_nonzero(~same)} poses with another number of solutions"
    ends_g, ends_w = np.cumsum(got.counts), np.cumsum(want.counts)
    for i in np.flatnonzero(same):
        a = got.q[ends_g[i] - got.counts[i] : ends_g[i]]
        b = want.q[ends_w[i] - want.counts[i] : ends_w[i]]
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=f"{path} pose {i}")


def test_every_registered_kernel_has_an_input_generator() -> None:
    registered = set(_native.registry())
    assert registered == set(INPUTS), (
        f"without a generator: {sorted(registered - set(INPUTS))}; not registered: {sorted(set(INPUTS) - registered)}"
    )


@pytest.mark.skipif(_native.kernels is None, reason="graspalign._ckernels is not built (or GRASPALIGN_NO_C is set)")
@pytest.mark.parametrize("name", sorted(INPUTS))
def test_kernel_gives_its_references_bits(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    kernel = _native.registry()[name]
    ext = _native.kernels
    rng = np.random.default_rng(sum(map(ord, name)))  # a fixed seed per kernel
    ran = 0
    for case in range(CASES):
        kw = INPUTS[name](rng)
        monkeypatch.setattr(_native, "kernels", None)
        want = kernel.reference(**_copy(kw))
        monkeypatch.setattr(_native, "kernels", ext)
        got = kernel.compiled(ext, **_copy(kw))
        if got is None:  # the kernel declined (e.g. the seed off the surface): the reference would run
            continue
        ran += 1
        if name in LIBM_TRIG and not _numpy_trig_is_libm(ext):
            _near_ik(got, want, f"{name} case {case}")
        else:
            _same(got, want, f"{name} case {case}")
    assert ran >= CASES // 2, f"{name}: the compiled wrapper ran on only {ran} of {CASES} inputs"


def test_dispatch_falls_back_to_the_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the extension, or where a wrapper declines, the dispatcher returns the reference's result."""
    calls: list[str] = []
    ref = lambda *, x: calls.append("ref") or x + 1  # noqa: E731
    comp = lambda ext, *, x: calls.append("c") or (None if x < 0 else x + 1)  # noqa: E731
    f = _native.dispatch("test.fallback", ref, comp)
    try:
        monkeypatch.setattr(_native, "kernels", object())
        assert f(x=1) == 2 and calls == ["c"]
        assert f(x=-1) == 0 and calls == ["c", "c", "ref"]
        monkeypatch.setattr(_native, "kernels", None)
        assert f(x=5) == 6 and calls[-1] == "ref"
    finally:
        del _native.REGISTRY["test.fallback"]


def test_dispatch_has_the_reference_signature(monkeypatch: pytest.MonkeyPatch) -> None:
    """The dispatcher takes the reference's keyword-only arguments (defaults included) by name, passes them on
    unchanged to the wrapper and the reference, and refuses a reference it could not pass them to."""
    import inspect

    seen: list[tuple[str, int, int]] = []

    def ref(*, x: int, y: int = 3) -> int:
        seen.append(("ref", x, y))
        return x * y

    def comp(ext: object, *, x: int, y: int = 3) -> int | None:
        seen.append(("c", x, y))
        return None if x < 0 else x * y + 1

    f = _native.dispatch("test.signature", ref, comp)
    try:
        assert list(inspect.signature(f).parameters) == ["x", "y"]
        monkeypatch.setattr(_native, "kernels", object())
        assert f(x=2) == 7 and seen[-1] == ("c", 2, 3)
        assert f(x=-2, y=5) == -10 and seen[-2:] == [("c", -2, 5), ("ref", -2, 5)]
        with pytest.raises(TypeError):
            f(2)  # keyword-only, as the reference
    finally:
        del _native.REGISTRY["test.signature"]
    with pytest.raises(TypeError):
        _native.dispatch("test.positional", lambda x: x, lambda ext, x: x)
    assert "test.positional" not in _native.REGISTRY
