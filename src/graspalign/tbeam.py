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
from typing import Any, NamedTuple

import numpy as np

from ._native import dispatch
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
    origins: np.ndarray, dirs: np.ndarray, vertices: np.ndarray, normals: np.ndarray, skip: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`ray_polygon_exit` for ``(P, 2)`` rays against the polygon ``vertices`` (edge i from
    vertex i to i + 1, outward unit ``normals``): distances ``(P,)`` (inf: none) and edges."""
    a = vertices
    e = np.concatenate([a[1:], a[:1]]) - a  # (E, 2): next vertex - vertex (np.roll without its overhead)
    den = dirs[:, 0:1] * e[None, :, 1] - dirs[:, 1:2] * e[None, :, 0]  # (P, E)
    w = a[None, :, :] - origins[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / den
        s = (w[..., 0] * dirs[:, 1:2] - w[..., 1] * dirs[:, 0:1]) / den
    # Fixed-order products instead of ``dirs @ normals.T``: BLAS may fuse them (FMA), the compiled kernel not.
    facing = dirs[:, 0:1] * normals[None, :, 0] + dirs[:, 1:2] * normals[None, :, 1] > 0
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
        contour.vertices,
        contour.normals,
        None if skip is None else np.array([skip]),
    )
    return None if not np.isfinite(t[0]) else (float(t[0]), int(j[0]))


@functools.lru_cache(maxsize=8)
def _sweep(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` sweep angles in [0, pi) (rad) and their unit directions ``(n, 2)``; read-only, cached."""
    ang = np.pi * np.arange(max(n, 0)) / max(n, 1)
    dd = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    ang.flags.writeable = dd.flags.writeable = False
    return ang, dd


# Kernel guards compare dtypes by identity (numpy's native dtypes are singletons).
_F64 = np.dtype(np.float64)

# BeamCandidate.source by the placements' source codes.
_SOURCES = ("edge", "vertex", "sweep")
_EDGE, _VERTEX, _SWEEP = range(3)


class Placements(NamedTuple):
    """The kept T-beam placements, most antipodal first, and the ones without an antipodal edge (pixels).

    Attributes:
        centres: ``(K, 2)`` grasp centres G ``(u, v)``.
        directions: ``(K, 2)`` unit closing directions, canonical (``du > 0``, or ``du == 0`` and ``dv >= 0``).
        widths: ``(K,)`` distances between the two edges.
        antipodality: ``(K,)`` as :attr:`BeamCandidate.antipodality`.
        sources: ``(K,)`` int8 index into ``("edge", "vertex", "sweep")``.
        missed_origins: ``(M, 2)`` where the placements without an antipodal edge started.
        missed_angles: ``(M,)`` their closing directions' angles (rad, ``atan2(dv, du)``).
    """

    centres: np.ndarray
    directions: np.ndarray
    widths: np.ndarray
    antipodality: np.ndarray
    sources: np.ndarray
    missed_origins: np.ndarray
    missed_angles: np.ndarray


def _place_numpy(
    *,
    vertices: np.ndarray,
    normals: np.ndarray,
    lengths: np.ndarray,
    fractions: np.ndarray,
    min_edge_px: float,
    cos_max: float,
    sweep_angles: np.ndarray,
    sweep_directions: np.ndarray,
    dedupe_px: float,
    dedupe_tol: float,
    vertex_antipodality: float,
) -> Placements:
    v = vertices
    nrm = normals
    n_e = len(v)
    long_edge = lengths >= min_edge_px
    # Placements: every fraction on long edges, the centre on short ones.
    ei = np.concatenate([np.repeat(np.nonzero(long_edge)[0], len(fractions)), np.nonzero(~long_edge)[0]])
    fi = np.concatenate([np.tile(fractions, int(long_edge.sum())), np.full(int((~long_edge).sum()), 0.5)])
    b = np.concatenate([v[1:], v[:1]])  # next vertices (np.roll without its overhead)
    inward = -nrm[ei]
    origins = v[ei] + fi[:, None] * (b[ei] - v[ei]) + 1e-3 * inward
    t, j = _exits(origins, inward, v, nrm, ei)
    hit = np.isfinite(t)
    cos_j = np.where(hit, np.einsum("ij,ij->i", nrm[j], inward), -1.0)
    good = hit & (cos_j >= cos_max)
    # Close along the bisector of both edges' normals: the best antipodal line for slightly tapered sides.
    d = nrm[j] - nrm[ei]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    anti = np.minimum(np.einsum("ij,ij->i", -nrm[ei], d), np.einsum("ij,ij->i", nrm[j], d))
    # eq. (1): G = S + (c / 2) (cos delta, -sin delta), in pixels
    g = origins + 0.5 * np.where(hit, t, 0.0)[:, None] * inward
    # Candidates are gathered as arrays (centres, directions, widths, antipodality, sources) and deduplicated.
    cen_parts, dir_parts, wid_parts, anti_parts = [g[good]], [d[good]], [t[good]], [anti[good]]
    src_parts = [np.full(int(good.sum()), _EDGE, np.int8)]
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
        anti_parts.append(np.full(len(tv), vertex_antipodality))
        src_parts.append(np.full(len(tv), _VERTEX, np.int8))
    miss = ~good & ~vtx_ok
    miss_org = [origins[miss]]
    miss_ang = [np.array(list(map(math.atan2, inward[miss, 1].tolist(), inward[miss, 0].tolist())), np.float64)]
    if len(sweep_directions) and n_e >= 3:
        centroid = v.mean(axis=0)
        dd = sweep_directions
        org = np.repeat(centroid[None], len(dd), axis=0)
        t1, j1 = _exits(org, dd, v, nrm)
        t2, j2 = _exits(org, -dd, v, nrm)
        ok = np.isfinite(t1) & np.isfinite(t2)
        a2 = np.minimum(np.einsum("ij,ij->i", nrm[j1], dd), np.einsum("ij,ij->i", -nrm[j2], dd))
        sw_miss = ok & (a2 < cos_max)
        miss_org.append(org[sw_miss])
        miss_ang.append(sweep_angles[sw_miss])
        sw = ok & (a2 >= cos_max)
        cen_parts.append(centroid + (0.5 * (t1[sw] - t2[sw]))[:, None] * dd[sw])
        dir_parts.append(dd[sw])
        wid_parts.append(t1[sw] + t2[sw])
        anti_parts.append(a2[sw])
        src_parts.append(np.full(int(sw.sum()), _SWEEP, np.int8))
    cen, dirs, wid = np.concatenate(cen_parts), np.concatenate(dir_parts), np.concatenate(wid_parts)
    anti_all, src = np.concatenate(anti_parts), np.concatenate(src_parts)
    keep = np.array(_dedupe(cen, dirs, anti_all.tolist(), dedupe_px, dedupe_tol), np.intp)
    # The closing direction canonical: du > 0, or du == 0 and dv >= 0.
    kd = dirs[keep]
    flip = (kd[:, 0] < 0) | ((kd[:, 0] == 0) & (kd[:, 1] < 0))
    kd[flip] = -kd[flip]
    return Placements(
        cen[keep], kd, wid[keep], anti_all[keep], src[keep], np.concatenate(miss_org), np.concatenate(miss_ang)
    )


def _place_c(
    ext: Any,
    *,
    vertices: np.ndarray,
    normals: np.ndarray,
    lengths: np.ndarray,
    fractions: np.ndarray,
    min_edge_px: float,
    cos_max: float,
    sweep_angles: np.ndarray,
    sweep_directions: np.ndarray,
    dedupe_px: float,
    dedupe_tol: float,
    vertex_antipodality: float,
) -> Placements | None:
    """tbeam.c ``tbeam_place``: the same float64 operations in the same order, in one pass (None: an input is
    not finite, or not C-ordered float64 of the shapes the reference takes)."""
    n = len(vertices)
    ns = len(sweep_directions)
    if not (
        n >= 3
        and vertices.dtype is _F64
        and normals.dtype is _F64
        and lengths.dtype is _F64
        and fractions.dtype is _F64
        and sweep_directions.dtype is _F64
        and sweep_angles.dtype is _F64
        and vertices.shape == normals.shape == (n, 2)
        and lengths.shape == (n,)
        and fractions.ndim == 1
        and sweep_directions.shape == (ns, 2)
        and sweep_angles.shape == (ns,)
        and vertices.flags.c_contiguous
        and normals.flags.c_contiguous
        and lengths.flags.c_contiguous
        and fractions.flags.c_contiguous
        and sweep_directions.flags.c_contiguous
        and sweep_angles.flags.c_contiguous
    ):
        return None
    nf = len(fractions)
    cap = max(nf, 1) * n + ns  # placements plus sweep directions: at most this many kept or missed
    cen, dirs, miss = np.empty((cap, 2)), np.empty((cap, 2)), np.empty((cap, 2))
    wid, anti, ang = np.empty(cap), np.empty(cap), np.empty(cap)
    src = np.empty(cap, np.int8)
    got = ext.tbeam_place(
        vertices,
        normals,
        lengths,
        n,
        fractions,
        nf,
        float(min_edge_px),
        float(cos_max),
        sweep_angles,
        sweep_directions,
        ns,
        float(dedupe_px),
        float(dedupe_tol),
        float(vertex_antipodality),
        cen,
        dirs,
        wid,
        anti,
        src,
        miss,
        ang,
        cap,
    )
    if got is None:
        return None
    k, m = got
    return Placements(cen[:k], dirs[:k], wid[:k], anti[:k], src[:k], miss[:m], ang[:m])


# The kept T-beam placements of a polygon (vertices, outward normals, edge lengths; pixels) and the missed ones.
_place = dispatch("tbeam.place", _place_numpy, _place_c)


def place_tbeams(
    contour: Contour, config: TBeamConfig = TBeamConfig()
) -> tuple[list[BeamCandidate], list[tuple[tuple[float, float], float]]]:
    """All T-beam placements with an antipodal edge, and the placements without one.

    Returns ``(candidates, no_antipodal)`` where ``no_antipodal`` lists ``((u, v), angle)`` for overlays.
    Candidates are deduplicated; the closing direction is canonicalised to ``du > 0`` (or ``dv > 0``).
    """
    ang, dd = _sweep(config.sweep_directions)
    p = _place(
        vertices=contour.vertices,
        normals=contour.normals,
        lengths=contour.lengths,
        fractions=np.asarray(config.fractions, dtype=np.float64),
        min_edge_px=float(config.min_edge_px),
        cos_max=math.cos(math.radians(config.antipodal_deg)),
        sweep_angles=ang,
        sweep_directions=dd,
        dedupe_px=float(config.dedupe_px),
        dedupe_tol=math.radians(config.dedupe_deg),
        vertex_antipodality=float(config.vertex_antipodality),
    )
    missed = list(zip(map(tuple, p.missed_origins.tolist()), p.missed_angles.tolist(), strict=True))
    return _candidates(p), missed


def _candidates(p: Placements) -> list[BeamCandidate]:
    """The placements as BeamCandidate objects (Python floats, fields as the dataclass's __init__ sets them).

    Each instance gets its attribute dict at once, as unpickling does, instead of through the frozen
    dataclass's __init__ (one ``object.__setattr__`` call per field): 0.8 instead of 1.2 us a candidate
    (timeit, 42 candidates), where the compiled kernel takes about 0.3 us a candidate. BeamCandidate has no
    ``__post_init__`` that this skips (tests/test_ctbeam.py checks that the objects equal constructed ones).
    """
    new, set_dict, cls, names = object.__new__, object.__setattr__, BeamCandidate, _SOURCES
    out = []
    for (cx, cy), (dx, dy), w, a, k in zip(
        p.centres.tolist(),
        p.directions.tolist(),
        p.widths.tolist(),
        p.antipodality.tolist(),
        p.sources.tolist(),
        strict=True,
    ):
        c = new(cls)
        set_dict(
            c,
            "__dict__",
            {"centre": (cx, cy), "direction": (dx, dy), "width_px": w, "antipodality": a, "source": names[k]},
        )
        out.append(c)
    return out


def _dedupe(cen: np.ndarray, dirs: np.ndarray, anti: list[float], dedupe_px: float, tol: float) -> list[int]:
    """Indices of the placements kept, most antipodal first: each one drops the later ones closer than
    ``dedupe_px`` (centre) and ``tol`` (closing line, radians, modulo pi)."""
    if not anti:
        return []
    # Prefer the most antipodal placement among near-duplicates (a stable sort: ties keep their order).
    order = sorted(range(len(anti)), key=lambda i: -anti[i])
    cen = cen[order]
    ang = np.array([math.atan2(dy, dx) % math.pi for dx, dy in dirs[order].tolist()])
    # All pairs at once (row i: the placements near placement i), the same arithmetic as one row at a time.
    dang = np.abs((ang[None, :] - ang[:, None] + math.pi / 2) % math.pi - math.pi / 2)
    dx, dy = cen[None, :, 0] - cen[:, None, 0], cen[None, :, 1] - cen[:, None, 1]
    near = (np.sqrt(dx * dx + dy * dy) < dedupe_px) & (dang < tol)  # == norm(cen - cen[i], axis=1) < px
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
