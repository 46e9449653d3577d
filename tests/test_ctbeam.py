"""T-beam placement (tbeam.place_tbeams) against the geometry of polygons the tests build, with the compiled
kernel and with the numpy reference; and the kernel against the reference on many more random polygons than
the registry test draws, with a check that those reach every branch."""

from __future__ import annotations

import math
import pickle
from collections import Counter

import numpy as np
import pytest
from test_kernel_registry import INPUTS, _copy, _same  # the registry's generator and bit comparison

from graspalign import _native, tbeam
from graspalign.contour import Contour, _edge_normals
from graspalign.tbeam import BeamCandidate, TBeamConfig, place_tbeams

LEGS = ["compiled", "numpy"]


@pytest.fixture(params=LEGS)
def leg(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run the test with the compiled kernels and with the numpy references."""
    if request.param == "compiled" and _native.kernels is None:
        pytest.skip("graspalign._ckernels is not built (or GRASPALIGN_NO_C is set)")
    if request.param == "numpy":
        monkeypatch.setattr(_native, "kernels", None)
    return str(request.param)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def _shoelace(a: np.ndarray) -> float:
    return 0.5 * float(np.sum(_cross(a, np.roll(a, -1, axis=0))))


def _polygon(v: list[tuple[float, float]]) -> Contour:
    """A Contour of the polygon ``v`` turned to positive shoelace area in (u, v): its outward normals and
    edge lengths."""
    a = np.array(v, np.float64)
    a = a if _shoelace(a) > 0 else np.ascontiguousarray(a[::-1])
    lengths = np.linalg.norm(np.roll(a, -1, axis=0) - a, axis=1)
    return Contour(vertices=a, boundary=np.zeros((0, 2), np.int32), normals=_edge_normals(a), lengths=lengths)


def test_rectangle_gives_its_width_and_height_on_its_mid_lines(leg: str) -> None:
    w, h = 60.0, 30.0
    u0, v0 = 100.0, 50.0
    cands, missed = place_tbeams(_polygon([(u0, v0), (u0 + w, v0), (u0 + w, v0 + h), (u0, v0 + h)]))
    edge = [c for c in cands if c.source == "edge"]
    across_u = sorted(c.centre[1] for c in edge if c.direction == (1.0, 0.0))
    across_v = sorted(c.centre[0] for c in edge if c.direction == (0.0, 1.0))
    assert len(across_u) + len(across_v) == len(edge)  # every edge placement closes along an axis
    # Five fractions per edge; opposite edges give the same five placements, merged to one each.
    np.testing.assert_allclose(across_u, v0 + h * np.array([0.15, 0.3, 0.5, 0.7, 0.85]), atol=1e-9)
    np.testing.assert_allclose(across_v, u0 + w * np.array([0.15, 0.3, 0.5, 0.7, 0.85]), atol=1e-9)
    for c in edge:
        closes_u = c.direction == (1.0, 0.0)
        # The beam starts 1e-3 px inside its edge: it spans the rectangle less that offset, half of it off centre.
        assert c.width_px == pytest.approx((w if closes_u else h) - 1e-3, abs=1e-9)
        assert c.centre[0 if closes_u else 1] == pytest.approx(u0 + w / 2 if closes_u else v0 + h / 2, abs=6e-4)
        assert c.antipodality == 1.0
    # The sweep through the centre: each direction within 20 deg of an edge normal it leaves through is a
    # placement (centred: the rectangle is symmetric), the others are listed as missed, from the centre.
    sweep = [c for c in cands if c.source == "sweep"]
    assert sweep
    for c in sweep:
        dx, dy = c.direction
        assert dx >= 0 and math.hypot(dx, dy) == pytest.approx(1.0)
        chord = min(w / abs(dx) if dx else math.inf, h / abs(dy) if dy else math.inf)
        assert c.width_px == pytest.approx(chord, rel=1e-12)
        assert c.antipodality == pytest.approx(max(abs(dx), abs(dy)), rel=1e-12) and c.antipodality >= math.cos(
            math.radians(20.0)
        )
        assert c.centre == pytest.approx((u0 + w / 2, v0 + h / 2), abs=1e-9)
    kept = {round(math.degrees(math.atan2(c.direction[1], c.direction[0])) % 180) for c in sweep}
    swept = [(pos, round(math.degrees(a))) for pos, a in missed if pos == pytest.approx((u0 + w / 2, v0 + h / 2))]
    assert kept.isdisjoint(a for _, a in swept) and kept | {a for _, a in swept} <= set(range(0, 180, 15))
    # 0 and 90 deg coincide with the mid-line edge placements (as antipodal, listed first): merged into those.
    assert not kept & {0, 90}


def test_equilateral_triangle_pinches_each_corner_against_the_opposite_face(leg: str) -> None:
    s = 40.0
    hgt = s * math.sqrt(3.0) / 2
    u0, v0 = 20.0, 80.0  # the base from (u0, v0) to (u0 + s, v0), the apex above it (v up is -v)
    tri = _polygon([(u0, v0), (u0 + s / 2, v0 - hgt), (u0 + s, v0)])
    cands, _ = place_tbeams(tri, TBeamConfig(sweep_directions=0, vertex_antipodality=0.9))
    # No two faces of a triangle are antipodal within 20 deg; from each face's middle the beam leaves through
    # the opposite corner.
    assert {c.source for c in cands} == {"vertex"}
    assert len(cands) == 3
    verts = tri.vertices
    for c in cands:
        assert c.width_px == pytest.approx(hgt - 1e-3, abs=1e-6)
        assert c.antipodality == 0.9
        # Midway between a face's middle and the opposite corner, closing along the face's normal.
        i = int(np.argmax(np.abs(tri.normals @ np.array(c.direction))))
        mid = 0.5 * (verts[i] + verts[(i + 1) % 3])
        apex = verts[(i + 2) % 3]
        np.testing.assert_allclose(c.centre, 0.5 * (mid + apex), atol=1e-3)
        assert abs(float(np.dot(c.direction, tri.normals[i]))) == pytest.approx(1.0)


def test_candidates_are_the_objects_the_dataclass_builds(leg: str) -> None:
    """place_tbeams builds BeamCandidate without its __init__: the same fields, equality, hash, pickling."""
    assert not hasattr(BeamCandidate, "__post_init__")
    box = _polygon([(0.0, 0.0), (30.0, 2.0), (28.0, 20.0), (12.0, 26.0), (-2.0, 18.0)])
    cands, missed = place_tbeams(box)
    assert cands and missed
    for c in cands:
        built = BeamCandidate(c.centre, c.direction, c.width_px, c.antipodality, c.source)
        assert c == built and hash(c) == hash(built) and repr(c) == repr(built) and vars(c) == vars(built)
        assert pickle.loads(pickle.dumps(c)) == built
        assert all(type(x) is float for x in (*c.centre, *c.direction, c.width_px, c.antipodality))
        with pytest.raises(AttributeError):
            c.width_px = 1.0  # type: ignore[misc]  # still frozen
    assert all(type(p) is tuple and type(a) is float for p, a in missed)


def test_place_tbeams_gives_the_same_lists_with_and_without_the_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    if _native.kernels is None:
        pytest.skip("graspalign._ckernels is not built (or GRASPALIGN_NO_C is set)")
    rng = np.random.default_rng(5)
    ext = _native.kernels
    for _ in range(40):
        kw = INPUTS["tbeam.place"](rng)
        contour = Contour(kw["vertices"], np.zeros((0, 2), np.int32), kw["normals"], kw["lengths"])
        cfg = TBeamConfig(sweep_directions=int(rng.choice([0, 4, 12])), dedupe_px=float(rng.choice([0.0, 2.0])))
        monkeypatch.setattr(_native, "kernels", None)
        want = place_tbeams(contour, cfg)
        monkeypatch.setattr(_native, "kernels", ext)
        got = place_tbeams(contour, cfg)
        _same(got, want)


def test_kernel_declines_a_polygon_that_is_not_finite() -> None:
    if _native.kernels is None:
        pytest.skip("graspalign._ckernels is not built (or GRASPALIGN_NO_C is set)")
    kw = INPUTS["tbeam.place"](np.random.default_rng(0))
    for bad in (math.nan, math.inf):
        v = kw["vertices"].copy()
        v[1, 0] = bad
        assert tbeam._place_c(_native.kernels, **{**kw, "vertices": v}) is None
    assert tbeam._place_c(_native.kernels, **{**kw, "vertex_antipodality": math.nan}) is None
    assert tbeam._place_c(_native.kernels, **{**kw, "vertices": np.asfortranarray(kw["vertices"])}) is None


def test_kernel_gives_the_references_bits_on_many_polygons_reaching_every_branch(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """400 polygons of the registry's generator (it compares 24): the same bits, and among the inputs every
    kind of placement, merged near-duplicates, misses, triangles, degenerate edges and extreme scales."""
    if _native.kernels is None:
        pytest.skip("graspalign._ckernels is not built (or GRASPALIGN_NO_C is set)")
    ext = _native.kernels
    rng = np.random.default_rng(2026)
    seen: Counter[str] = Counter()
    for case in range(400):
        kw = INPUTS["tbeam.place"](rng)
        monkeypatch.setattr(_native, "kernels", None)
        want = tbeam._place_numpy(**_copy(kw))
        every = tbeam._place_numpy(**{**_copy(kw), "dedupe_px": 0.0})  # nothing merged
        monkeypatch.setattr(_native, "kernels", ext)
        got = tbeam._place_c(ext, **_copy(kw))
        assert got is not None, f"case {case}: the kernel declined"
        _same(got, want, f"case {case}")
        n, scale = len(kw["vertices"]), float(np.abs(kw["vertices"]).max())
        for code, name in enumerate(tbeam._SOURCES):
            seen[name] += bool((want.sources == code).any())
        seen["merged"] += len(every.sources) > len(want.sources)
        seen["missed"] += len(want.missed_angles) > 0
        seen["triangle"] += n == 3 and len(want.sources) > 0
        seen["zero-length edge"] += bool((kw["lengths"] == 0).any())
        seen["clockwise"] += _shoelace(kw["vertices"]) < 0
        seen["huge"] += scale > 1e100 and len(want.sources) > 0
        seen["tiny"] += scale < 1e-100
        turns = np.sign(_cross(kw["normals"], np.roll(kw["normals"], -1, axis=0)))
        seen["concave"] += n >= 4 and bool((turns > 0).any() and (turns < 0).any())
    for branch in ("edge", "vertex", "sweep", "merged", "missed", "triangle", "zero-length edge", "clockwise"):
        assert seen[branch] >= 8, (branch, seen)
    for branch in ("huge", "tiny", "concave"):
        assert seen[branch] >= 8, (branch, seen)
