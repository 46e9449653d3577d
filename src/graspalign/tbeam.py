"""Double T-beam placement along the contour edges and antipodal edge search (paper 3.1, Fig. 3, eq. 1).

The paper places a gripper-sized double T-beam at the centre ``S`` of every contour edge and accepts it
when an antipodal edge fits inside; the grasp centre ``G`` then sits midway between the two edges (eq. 1).
Its Section 4.2 names the weakness of one placement per edge: we place the beam at several fractions along
every edge and add a sweep of closing directions through the surface centroid, which also serves round
contours without straight edges. Everything here is in pixels; ``collision`` measures in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .contour import Contour

__all__ = ["BeamCandidate", "TBeamConfig", "place_tbeams", "ray_polygon_exit"]


@dataclass(frozen=True)
class TBeamConfig:
    """Where the double T-beam is placed.

    Attributes:
        fractions: positions along each edge as fractions of its length (paper: only 0.5).
        min_edge_px: edges shorter than this get only the centre placement.
        antipodal_deg: largest angle between the beam's closing line and the opposite edge's normal.
        sweep_directions: closing directions swept through the surface centroid (0 disables the sweep).
        dedupe_px, dedupe_deg: placements closer than this in position and angle are merged.
    """

    fractions: tuple[float, ...] = (0.5, 0.3, 0.7, 0.15, 0.85)
    min_edge_px: float = 6.0
    antipodal_deg: float = 20.0
    sweep_directions: int = 12
    dedupe_px: float = 2.0
    dedupe_deg: float = 6.0


@dataclass(frozen=True)
class BeamCandidate:
    """A T-beam placement that found an antipodal edge.

    Attributes:
        center: ``(u, v)`` grasp centre G in pixels (eq. 1: midway between the two edges).
        direction: unit closing direction in the image ``(du, dv)``.
        width_px: distance between the two edges along the closing line (pixels).
        antipodality: cosine of the worse of the two edge-normal angles to the closing line.
        source: ``"edge"`` (T-beam on an edge) or ``"sweep"`` (centroid sweep).
    """

    center: tuple[float, float]
    direction: tuple[float, float]
    width_px: float
    antipodality: float
    source: str


def ray_polygon_exit(origin: np.ndarray, direction: np.ndarray, contour: Contour,
                     skip: int | None = None) -> tuple[float, int] | None:
    """Distance along a ray to the farthest-first exit through the polygon boundary.

    Returns ``(t, edge_index)`` of the nearest crossing with ``t > 1e-6`` through an edge whose outward
    normal faces the ray (an exit), skipping edge ``skip``; ``None`` when the ray leaves nowhere.
    """
    v = contour.vertices
    a = v
    b = np.roll(v, -1, axis=0)
    e = b - a
    den = direction[0] * e[:, 1] - direction[1] * e[:, 0]
    w = a - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den
        s = (w[:, 0] * direction[1] - w[:, 1] * direction[0]) / den
    facing = contour.normals @ direction > 0
    ok = (np.abs(den) > 1e-12) & (t > 1e-6) & (s >= -1e-9) & (s <= 1 + 1e-9) & facing
    if skip is not None:
        ok[skip] = False
    if not ok.any():
        return None
    i = int(np.argmin(np.where(ok, t, np.inf)))
    return float(t[i]), i


def _beam_from(origin: np.ndarray, inward: np.ndarray, contour: Contour, skip: int | None,
               cos_max: float) -> BeamCandidate | None:
    hit = ray_polygon_exit(origin, inward, contour, skip)
    if hit is None:
        return None
    t, j = hit
    nj = contour.normals[j]
    cos_j = float(nj @ inward)
    if cos_j < cos_max:
        return None
    # Close along the bisector of both edges' normals: the best antipodal line for slightly tapered sides.
    if skip is not None:
        d = nj - contour.normals[skip]
        d = d / max(np.linalg.norm(d), 1e-12)
        cos_i = float(-contour.normals[skip] @ d)
        anti = min(cos_i, float(nj @ d))
    else:
        d, anti = inward, cos_j
    g = origin + 0.5 * t * inward  # eq. (1): G = S + (c / 2) (cos delta, -sin delta) in pixels
    return BeamCandidate(center=(float(g[0]), float(g[1])), direction=(float(d[0]), float(d[1])), width_px=t,
                         antipodality=anti, source="edge" if skip is not None else "sweep")


def place_tbeams(contour: Contour, config: TBeamConfig = TBeamConfig()
                 ) -> tuple[list[BeamCandidate], list[tuple[tuple[float, float], float]]]:
    """All T-beam placements with an antipodal edge, and the placements without one.

    Returns ``(candidates, no_antipodal)`` where ``no_antipodal`` lists ``((u, v), angle)`` for overlays.
    Candidates are deduplicated; the closing direction is canonicalised to ``du > 0`` (or ``dv > 0``).
    """
    cos_max = math.cos(math.radians(config.antipodal_deg))
    v = contour.vertices
    out: list[BeamCandidate] = []
    missed: list[tuple[tuple[float, float], float]] = []
    for i in range(len(v)):
        a, b = v[i], v[(i + 1) % len(v)]
        fr = config.fractions if contour.lengths[i] >= config.min_edge_px else (0.5,)
        inward = -contour.normals[i]
        for f in fr:
            s = a + f * (b - a) + 1e-3 * inward
            c = _beam_from(s, inward, contour, i, cos_max)
            if c is None:
                missed.append(((float(s[0]), float(s[1])), math.atan2(inward[1], inward[0])))
            else:
                out.append(c)
    if config.sweep_directions > 0:
        centroid = v.mean(axis=0)
        for k in range(config.sweep_directions):
            ang = math.pi * k / config.sweep_directions
            d = np.array([math.cos(ang), math.sin(ang)])
            fwd = ray_polygon_exit(centroid, d, contour)
            back = ray_polygon_exit(centroid, -d, contour)
            if fwd is None or back is None:
                continue
            t1, j1 = fwd
            t2, j2 = back
            anti = min(float(contour.normals[j1] @ d), float(-contour.normals[j2] @ d))
            if anti < cos_max:
                missed.append(((float(centroid[0]), float(centroid[1])), ang))
                continue
            g = centroid + 0.5 * (t1 - t2) * d
            out.append(BeamCandidate(center=(float(g[0]), float(g[1])), direction=(float(d[0]), float(d[1])),
                                     width_px=t1 + t2, antipodality=anti, source="sweep"))
    return _dedupe(out, config), missed


def _dedupe(cands: list[BeamCandidate], config: TBeamConfig) -> list[BeamCandidate]:
    if not cands:
        return []
    keep: list[BeamCandidate] = []
    # Prefer the most antipodal placement among near-duplicates.
    cands = sorted(cands, key=lambda c: -c.antipodality)
    cen = np.array([c.center for c in cands])
    ang = np.array([math.atan2(c.direction[1], c.direction[0]) % math.pi for c in cands])
    taken = np.zeros(len(cands), dtype=bool)
    tol = math.radians(config.dedupe_deg)
    for i, c in enumerate(cands):
        if taken[i]:
            continue
        dang = np.abs((ang - ang[i] + math.pi / 2) % math.pi - math.pi / 2)
        near = (np.linalg.norm(cen - cen[i], axis=1) < config.dedupe_px) & (dang < tol)
        taken |= near
        d = c.direction
        if d[0] < 0 or (d[0] == 0 and d[1] < 0):
            c = BeamCandidate(c.center, (-d[0], -d[1]), c.width_px, c.antipodality, c.source)
        keep.append(c)
    return keep
