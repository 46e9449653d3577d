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
        vertex_antipodality: the antipodality credited to a face-vertex placement (a flat face pinched
            against an opposite corner, whose contact normal is undefined).
    """

    fractions: tuple[float, ...] = (0.5, 0.3, 0.7, 0.15, 0.85)
    min_edge_px: float = 6.0
    antipodal_deg: float = 20.0
    sweep_directions: int = 12
    dedupe_px: float = 2.0
    dedupe_deg: float = 6.0
    vertex_antipodality: float = 0.95


@dataclass(frozen=True)
class BeamCandidate:
    """A T-beam placement that found an antipodal edge.

    Attributes:
        center: ``(u, v)`` grasp centre G in pixels (eq. 1: midway between the two edges).
        direction: unit closing direction in the image ``(du, dv)``.
        width_px: distance between the two edges along the closing line (pixels).
        antipodality: cosine of the worse of the two edge-normal angles to the closing line.
        source: ``"edge"`` (T-beam on an edge), ``"vertex"`` (an edge against the opposite corner) or
            ``"sweep"`` (centroid sweep).
    """

    center: tuple[float, float]
    direction: tuple[float, float]
    width_px: float
    antipodality: float
    source: str


def _exits(origins: np.ndarray, dirs: np.ndarray, contour: Contour, skip: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`ray_polygon_exit` for ``(P, 2)`` rays: distances ``(P,)`` (inf: none) and edges."""
    a = contour.vertices
    e = np.roll(a, -1, axis=0) - a  # (E, 2)
    den = dirs[:, 0:1] * e[None, :, 1] - dirs[:, 1:2] * e[None, :, 0]  # (P, E)
    w = a[None, :, :] - origins[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        s = (w[..., 0] * dirs[:, 1:2] - w[..., 1] * dirs[:, 0:1]) / den
    facing = dirs @ contour.normals.T > 0
    ok = (np.abs(den) > 1e-12) & (t > 1e-6) & (s >= -1e-9) & (s <= 1 + 1e-9) & facing
    if skip is not None:
        ok[np.arange(len(skip)), skip] = False
    t = np.where(ok, t, np.inf)
    j = np.argmin(t, axis=1)
    return t[np.arange(len(j)), j], j


def ray_polygon_exit(origin: np.ndarray, direction: np.ndarray, contour: Contour,
                     skip: int | None = None) -> tuple[float, int] | None:
    """Distance along a ray to its first exit through the polygon boundary.

    Returns ``(t, edge_index)`` of the nearest crossing with ``t > 1e-6`` through an edge whose outward
    normal faces the ray (an exit), skipping edge ``skip``; ``None`` when the ray leaves nowhere.
    """
    t, j = _exits(np.asarray(origin, float)[None], np.asarray(direction, float)[None], contour,
                  None if skip is None else np.array([skip]))
    return None if not np.isfinite(t[0]) else (float(t[0]), int(j[0]))


def place_tbeams(contour: Contour, config: TBeamConfig = TBeamConfig()
                 ) -> tuple[list[BeamCandidate], list[tuple[tuple[float, float], float]]]:
    """All T-beam placements with an antipodal edge, and the placements without one.

    Returns ``(candidates, no_antipodal)`` where ``no_antipodal`` lists ``((u, v), angle)`` for overlays.
    Candidates are deduplicated; the closing direction is canonicalised to ``du > 0`` (or ``dv > 0``).
    """
    cos_max = math.cos(math.radians(config.antipodal_deg))
    v = contour.vertices
    nrm = contour.normals
    n_e = len(v)
    fr = np.asarray(config.fractions, dtype=np.float64)
    long_edge = contour.lengths >= config.min_edge_px
    # Placements: every fraction on long edges, the centre on short ones.
    ei = np.concatenate([np.repeat(np.nonzero(long_edge)[0], len(fr)), np.nonzero(~long_edge)[0]])
    fi = np.concatenate([np.tile(fr, int(long_edge.sum())), np.full(int((~long_edge).sum()), 0.5)])
    b = np.roll(v, -1, axis=0)
    inward = -nrm[ei]
    origins = v[ei] + fi[:, None] * (b[ei] - v[ei]) + 1e-3 * inward
    t, j = _exits(origins, inward, contour, ei)
    out: list[BeamCandidate] = []
    missed: list[tuple[tuple[float, float], float]] = []
    hit = np.isfinite(t)
    cos_j = np.where(hit, np.einsum("ij,ij->i", nrm[j], inward), -1.0)
    good = hit & (cos_j >= cos_max)
    # Close along the bisector of both edges' normals: the best antipodal line for slightly tapered sides.
    d = nrm[j] - nrm[ei]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    anti = np.minimum(np.einsum("ij,ij->i", -nrm[ei], d), np.einsum("ij,ij->i", nrm[j], d))
    # eq. (1): G = S + (c / 2) (cos delta, -sin delta), in pixels
    g = origins + 0.5 * np.where(hit, t, 0.0)[:, None] * inward
    for k in np.nonzero(good)[0]:
        out.append(BeamCandidate(center=(float(g[k, 0]), float(g[k, 1])), direction=(float(d[k, 0]), float(d[k, 1])),
                                 width_px=float(t[k]), antipodality=float(anti[k]), source="edge"))
    # Face-vertex placements: a ray from an edge that leaves through (or next to) a convex vertex whose two
    # edges both face it pinches that vertex against the flat face, e.g. a prism standing on its triangle.
    vtx_ok = np.zeros(len(good), bool)
    if hit.any():
        tt = np.where(hit, t, 0.0)
        exitp = origins + tt[:, None] * inward
        dv = np.linalg.norm(exitp[:, None, :] - v[None, :, :], axis=2)  # (P, E) distances to the vertices
        kv = np.argmin(dv, axis=1)
        near = dv[np.arange(len(kv)), kv] <= np.maximum(3.0, 0.08 * tt)
        cone = ((np.einsum("ij,ij->i", nrm[(kv - 1) % n_e], inward) > 0.2)
                & (np.einsum("ij,ij->i", nrm[kv], inward) > 0.2))
        vtx_ok = hit & ~good & near & cone
        for k in np.nonzero(vtx_ok)[0]:
            gk = origins[k] + 0.5 * t[k] * inward[k]
            out.append(BeamCandidate(center=(float(gk[0]), float(gk[1])),
                                     direction=(float(inward[k, 0]), float(inward[k, 1])), width_px=float(t[k]),
                                     antipodality=config.vertex_antipodality, source="vertex"))
    for k in np.nonzero(~good & ~vtx_ok)[0]:
        missed.append(((float(origins[k, 0]), float(origins[k, 1])), math.atan2(inward[k, 1], inward[k, 0])))
    if config.sweep_directions > 0 and n_e >= 3:
        centroid = v.mean(axis=0)
        ang = np.pi * np.arange(config.sweep_directions) / config.sweep_directions
        dd = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        org = np.repeat(centroid[None], len(dd), axis=0)
        t1, j1 = _exits(org, dd, contour)
        t2, j2 = _exits(org, -dd, contour)
        ok = np.isfinite(t1) & np.isfinite(t2)
        a2 = np.minimum(np.einsum("ij,ij->i", nrm[j1], dd), np.einsum("ij,ij->i", -nrm[j2], dd))
        for k in range(len(dd)):
            if not ok[k]:
                continue
            if a2[k] < cos_max:
                missed.append(((float(centroid[0]), float(centroid[1])), float(ang[k])))
                continue
            gk = centroid + 0.5 * (t1[k] - t2[k]) * dd[k]
            out.append(BeamCandidate(center=(float(gk[0]), float(gk[1])), direction=(float(dd[k, 0]), float(dd[k, 1])),
                                     width_px=float(t1[k] + t2[k]), antipodality=float(a2[k]), source="sweep"))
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
