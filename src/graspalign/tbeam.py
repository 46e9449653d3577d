"""Double T-beam placement along the contour edges and antipodal edge search (paper 3.1, Fig. 3, eq. 1).

The paper places a gripper-sized double T-beam at the centre ``S`` of every contour edge and accepts it
when an antipodal edge fits inside; the grasp centre ``G`` then sits midway between the two edges (eq. 1).
Its Section 4.2 names the weakness of one placement per edge: we place the beam at several fractions along
every edge and add a sweep of closing directions through the surface centroid, which also serves round
contours without straight edges. :func:`order_candidates` ranks the placements for evaluation and
:func:`split_too_wide` applies the paper's test that the opened gripper must span them. Everything here is in
pixels (the width test converts with the caller's metres per pixel); ``collision`` measures in metres.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass

import numpy as np

from .contour import Contour

__all__ = ["BeamCandidate", "TBeamConfig", "order_candidates", "place_tbeams", "ray_polygon_exit", "split_too_wide"]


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
        centre: ``(u, v)`` grasp centre G in pixels (eq. 1: midway between the two edges).
        direction: unit closing direction in the image ``(du, dv)``.
        width_px: distance between the two edges along the closing line (pixels).
        antipodality: cosine of the worse of the two edge-normal angles to the closing line.
        source: ``"edge"`` (T-beam on an edge), ``"vertex"`` (an edge against the opposite corner) or
            ``"sweep"`` (centroid sweep).
    """

    centre: tuple[float, float]
    direction: tuple[float, float]
    width_px: float
    antipodality: float
    source: str

    @property
    def center(self) -> tuple[float, float]:
        """Deprecated spelling of :attr:`centre`."""
        warnings.warn("BeamCandidate.center is deprecated: use .centre", DeprecationWarning, stacklevel=2)
        return self.centre


def _exits(
    origins: np.ndarray, dirs: np.ndarray, contour: Contour, skip: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`ray_polygon_exit` for ``(P, 2)`` rays: distances ``(P,)`` (inf: none) and edges."""
    a = contour.vertices
    e = np.concatenate([a[1:], a[:1]]) - a  # (E, 2): next vertex - vertex (np.roll without its overhead)
    den = dirs[:, 0:1] * e[None, :, 1] - dirs[:, 1:2] * e[None, :, 0]  # (P, E)
    w = a[None, :, :] - origins[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        s = (w[..., 0] * dirs[:, 1:2] - w[..., 1] * dirs[:, 0:1]) / den
    # Fixed-order products instead of ``dirs @ normals.T``: BLAS may fuse them (FMA), the compiled kernel not.
    nrm = contour.normals
    facing = dirs[:, 0:1] * nrm[None, :, 0] + dirs[:, 1:2] * nrm[None, :, 1] > 0
    ok = (np.abs(den) > 1e-12) & (t > 1e-6) & (s >= -1e-9) & (s <= 1 + 1e-9) & facing
    if skip is not None:
        ok[np.arange(len(skip)), skip] = False
    t = np.where(ok, t, np.inf)
    j = np.argmin(t, axis=1)
    return t[np.arange(len(j)), j], j


def ray_polygon_exit(
    origin: np.ndarray, direction: np.ndarray, contour: Contour, skip: int | None = None
) -> tuple[float, int] | None:
    """Distance along a ray to its first exit through the polygon boundary.

    Returns ``(t, edge_index)`` of the nearest crossing with ``t > 1e-6`` through an edge whose outward
    normal faces the ray (an exit), skipping edge ``skip``; ``None`` when the ray leaves nowhere.
    """
    t, j = _exits(
        np.asarray(origin, float)[None],
        np.asarray(direction, float)[None],
        contour,
        None if skip is None else np.array([skip]),
    )
    return None if not np.isfinite(t[0]) else (float(t[0]), int(j[0]))


@functools.lru_cache(maxsize=8)
def _sweep(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` sweep angles in [0, pi) (rad) and their unit directions ``(n, 2)``; read-only, cached."""
    ang = np.pi * np.arange(n) / n
    dd = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    ang.flags.writeable = dd.flags.writeable = False
    return ang, dd


def place_tbeams(
    contour: Contour, config: TBeamConfig = TBeamConfig()
) -> tuple[list[BeamCandidate], list[tuple[tuple[float, float], float]]]:
    """All T-beam placements with an antipodal edge, and the placements without one.

    Returns ``(candidates, no_antipodal)`` where ``no_antipodal`` lists ``((u, v), angle)`` for overlays.
    Candidates are deduplicated; the closing direction is canonicalised to ``du > 0`` (or ``dv > 0``).
    """
    cos_max = math.cos(math.radians(config.antipodal_deg))
    v = contour.vertices
    nrm = contour.normals
    n_e = len(v)
    fractions = np.asarray(config.fractions, dtype=np.float64)
    long_edge = contour.lengths >= config.min_edge_px
    # Placements: every fraction on long edges, the centre on short ones.
    ei = np.concatenate([np.repeat(np.nonzero(long_edge)[0], len(fractions)), np.nonzero(~long_edge)[0]])
    fi = np.concatenate([np.tile(fractions, int(long_edge.sum())), np.full(int((~long_edge).sum()), 0.5)])
    b = np.concatenate([v[1:], v[:1]])  # next vertices (np.roll without its overhead)
    inward = -nrm[ei]
    origins = v[ei] + fi[:, None] * (b[ei] - v[ei]) + 1e-3 * inward
    t, j = _exits(origins, inward, contour, ei)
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
    # Candidates are gathered as arrays (centres, directions, widths) and lists (antipodality, source), and
    # become BeamCandidate objects only after deduplication.
    cen_parts, dir_parts, wid_parts = [g[good]], [d[good]], [t[good]]
    anti_l: list[float] = anti[good].tolist()
    src_l = ["edge"] * len(anti_l)
    # Face-vertex placements: a ray from an edge that leaves through (or next to) a convex vertex whose two
    # edges both face it pinches that vertex against the flat face, e.g. a prism standing on its triangle.
    vtx_ok = np.zeros(len(good), bool)
    if hit.any():
        tt = np.where(hit, t, 0.0)
        exitp = origins + tt[:, None] * inward
        dv = np.linalg.norm(exitp[:, None, :] - v[None, :, :], axis=2)  # (P, E) distances to the vertices
        kv = np.argmin(dv, axis=1)
        near = dv[np.arange(len(kv)), kv] <= np.maximum(3.0, 0.08 * tt)
        cone = (np.einsum("ij,ij->i", nrm[(kv - 1) % n_e], inward) > 0.2) & (
            np.einsum("ij,ij->i", nrm[kv], inward) > 0.2
        )
        vtx_ok = hit & ~good & near & cone
        tv = t[vtx_ok]
        cen_parts.append(origins[vtx_ok] + (0.5 * tv)[:, None] * inward[vtx_ok])
        dir_parts.append(inward[vtx_ok])
        wid_parts.append(tv)
        anti_l += [config.vertex_antipodality] * len(tv)
        src_l += ["vertex"] * len(tv)
    miss = ~good & ~vtx_ok
    missed += zip(
        map(tuple, origins[miss].tolist()),
        map(math.atan2, inward[miss, 1].tolist(), inward[miss, 0].tolist()),
        strict=True,
    )
    if config.sweep_directions > 0 and n_e >= 3:
        centroid = v.mean(axis=0)
        ang, dd = _sweep(config.sweep_directions)
        org = np.repeat(centroid[None], len(dd), axis=0)
        t1, j1 = _exits(org, dd, contour)
        t2, j2 = _exits(org, -dd, contour)
        ok = np.isfinite(t1) & np.isfinite(t2)
        a2 = np.minimum(np.einsum("ij,ij->i", nrm[j1], dd), np.einsum("ij,ij->i", -nrm[j2], dd))
        c0, c1 = float(centroid[0]), float(centroid[1])
        missed += [((c0, c1), a) for a in ang[ok & (a2 < cos_max)].tolist()]
        sw = ok & (a2 >= cos_max)
        cen_parts.append(centroid + (0.5 * (t1[sw] - t2[sw]))[:, None] * dd[sw])
        dir_parts.append(dd[sw])
        wid_parts.append(t1[sw] + t2[sw])
        anti_l += a2[sw].tolist()
        src_l += ["sweep"] * int(sw.sum())
    cen, dirs, wid = np.concatenate(cen_parts), np.concatenate(dir_parts), np.concatenate(wid_parts)
    keep = _dedupe(cen, dirs, anti_l, config)
    cen_l, dir_l, wid_l = cen.tolist(), dirs.tolist(), wid.tolist()
    out: list[BeamCandidate] = []
    for i in keep:
        dx, dy = dir_l[i]
        if dx < 0 or (dx == 0 and dy < 0):
            dx, dy = -dx, -dy
        out.append(BeamCandidate((cen_l[i][0], cen_l[i][1]), (dx, dy), wid_l[i], anti_l[i], src_l[i]))
    return out, missed


def _dedupe(cen: np.ndarray, dirs: np.ndarray, anti: list[float], config: TBeamConfig) -> list[int]:
    """Indices of the placements kept, most antipodal first: each one drops the later ones closer than
    ``dedupe_px`` (centre) and ``dedupe_deg`` (closing line, modulo 180 degrees)."""
    if not anti:
        return []
    # Prefer the most antipodal placement among near-duplicates (a stable sort: ties keep their order).
    order = sorted(range(len(anti)), key=lambda i: -anti[i])
    cen = cen[order]
    ang = np.array([math.atan2(dy, dx) % math.pi for dx, dy in dirs[order].tolist()])
    tol = math.radians(config.dedupe_deg)
    # All pairs at once (row i: the placements near placement i), the same arithmetic as one row at a time.
    dang = np.abs((ang[None, :] - ang[:, None] + math.pi / 2) % math.pi - math.pi / 2)
    dx, dy = cen[None, :, 0] - cen[:, None, 0], cen[None, :, 1] - cen[:, None, 1]
    near = (np.sqrt(dx * dx + dy * dy) < config.dedupe_px) & (dang < tol)  # == norm(cen - cen[i], axis=1) < px
    taken = np.zeros(len(order), dtype=bool)
    keep: list[int] = []
    for i, k in enumerate(order):
        if not taken[i]:
            taken |= near[i]
            keep.append(k)
    return keep


def order_candidates(cands: list[BeamCandidate], centroid: tuple[float, float], area: float) -> list[BeamCandidate]:
    """The placements most promising first: by antipodality minus half their centre's distance from the
    surface ``centroid`` ``(u, v)`` in units of ``sqrt(area)`` (pixels, area in pixels; a stable sort)."""
    if not cands:
        return cands
    cen = np.array([c.centre for c in cands])
    off = np.linalg.norm(cen - np.array(centroid), axis=1) / max(1.0, float(np.sqrt(area)))
    order = np.argsort(-(np.array([c.antipodality for c in cands]) - 0.5 * off), kind="stable")
    return [cands[i] for i in order]


def split_too_wide(
    cands: list[BeamCandidate], metres_per_px: float, max_width: float
) -> tuple[list[BeamCandidate], list[BeamCandidate]]:
    """The paper's T-beam test: ``(fitting, too_wide)`` placements, too wide when the antipodal edges lie
    farther apart than ``max_width`` metres at ``metres_per_px`` (the opened gripper does not span them);
    order kept in both."""
    wide = [c for c in cands if c.width_px * metres_per_px > max_width]
    return [c for c in cands if c.width_px * metres_per_px <= max_width], wide
