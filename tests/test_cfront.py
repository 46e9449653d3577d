"""The optional C kernels (graspalign._ckernels) give the same bits as the numpy reference paths.

Each test runs a public or internal entry point twice, with the kernels and with ``_native.kernels = None``
(what ``GRASPALIGN_NO_C=1`` or a missing build gives), on awkward random inputs: NaN, +-inf, -0.0, values
at the depth limit, ties, odd sizes, image borders, all-hole and hole-free images.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import pytest
from _fuzz import awkward_depth  # the shared generator (tests/_fuzz.py)

from graspalign import _linalg, _native, contour, depthprep, pipeline, planes, surface, target
from graspalign.camera import Camera
from graspalign.realign import edge_window_counts, new_side_counts
from graspalign.synthetic import DepthNoise, demo_scenes, render

pytestmark = pytest.mark.skipif(_native.kernels is None, reason="graspalign._ckernels is not built")


def _set_kernels(monkeypatch: pytest.MonkeyPatch, ext: Any) -> None:
    """Every dispatcher to ``ext`` (None: the numpy references)."""
    monkeypatch.setattr(_native, "kernels", ext)


def _both(monkeypatch: pytest.MonkeyPatch, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, Any]:
    """``(C result, numpy result)`` of ``fn(*args, **kwargs)`` (each given fresh copies of array args)."""
    c_mod = _native.kernels
    copy = lambda: (  # noqa: E731
        [a.copy() if isinstance(a, np.ndarray) else a for a in args],
        {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in kwargs.items()},
    )
    a, k = copy()
    got = fn(*a, **k)
    _set_kernels(monkeypatch, None)
    a, k = copy()
    want = fn(*a, **k)
    _set_kernels(monkeypatch, c_mod)
    return got, want


def _bits(x: np.ndarray) -> np.ndarray:
    x = np.ascontiguousarray(x)
    return x.view(np.uint8) if x.dtype == bool else x.view(f"u{x.dtype.itemsize}")


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("kind", ["f4", "f8", ">f4", "f4-fortran", "u2"])
def test_prepare_and_fill_match_numpy(monkeypatch: pytest.MonkeyPatch, seed: int, kind: str) -> None:
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(2, 70)), int(rng.integers(2, 70)))
    d = awkward_depth(rng, shape, float(rng.choice([0.0, 0.01, 0.2, 0.6, 0.97])))
    if kind == "u2":
        d = np.nan_to_num(d * 1000, nan=0, posinf=0, neginf=0).clip(0, 60000).astype(np.uint16)
    else:
        with np.errstate(over="ignore"):
            d = d.astype(kind.split("-")[0])
        if kind.endswith("fortran"):
            d = np.asfortranarray(d)
    d.flat[int(rng.integers(0, d.size))] = 1  # at least one valid pixel
    got, want = _both(monkeypatch, pipeline.prepare_depth, d)
    np.testing.assert_array_equal(_bits(got), _bits(want))
    for r in (1, 2, 3):

        def prepared_filled(x: np.ndarray, r: int = r) -> np.ndarray:
            z, filled = depthprep.clean_depth(depthprep.check_depth(x, None), r)
            return z if filled else depthprep.fill_holes(z, r)

        got, want = _both(monkeypatch, prepared_filled, d)
        np.testing.assert_array_equal(_bits(got), _bits(want))


def test_prepare_rejects_all_invalid_with_both_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    d = np.array([[0.0, np.nan], [-1.0, np.inf]], np.float32)
    for c_mod in (_native.kernels, None):
        _set_kernels(monkeypatch, c_mod)
        with pytest.raises(depthprep.InputError, match="no valid pixel"):
            pipeline.prepare_depth(d)


@pytest.mark.parametrize("seed", range(10))
def test_centred_and_plane_lsq_match_numpy(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.choice([1, 2, 3, 7, 500, 4001]))
    k = int(rng.choice([2, 3]))
    p = rng.normal(size=(n, k)) * 10.0 ** rng.uniform(-3, 3) + rng.uniform(-5, 5)
    if seed % 3 == 0 and n > 3:
        p[rng.integers(0, n)] = [np.nan, np.inf, -0.0][:k] if k == 3 else [np.inf, -0.0]
    with np.errstate(invalid="ignore"):
        got, want = _both(monkeypatch, _linalg.centred, p)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(_bits(g), _bits(w))
    if k == 3 and n >= 3 and np.isfinite(p).all():
        got, want = _both(monkeypatch, _linalg.plane_lsq, p)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(_bits(g), _bits(w))


@pytest.mark.parametrize("kind", ["patch", "strip", "one point", "repeated point", "two points"])
def test_plane_lsq_is_lapacks_plane_on_every_path(monkeypatch: pytest.MonkeyPatch, kind: str) -> None:
    """The closed form agrees with LAPACK's eigenvector of the same scatter, and the case it leaves to
    LAPACK (one point: a zero scatter) gives the same bits with and without the kernel."""
    rng = np.random.default_rng(len(kind))
    n_true = np.array([0.2, -0.3, -0.93])
    n_true /= np.linalg.norm(n_true)
    e1 = np.cross(n_true, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n_true, e1)
    if kind in ("patch", "strip"):
        spread = (0.05, 0.05) if kind == "patch" else (0.08, 0.002)  # the strip takes the Jacobi branch
        ab = rng.normal(size=(3000, 2)) * spread
        p = 0.7 * -n_true + ab[:, :1] * e1 + ab[:, 1:] * e2 + rng.normal(size=(3000, 1)) * 1e-4 * n_true
    elif kind == "two points":
        p = np.array([[0.1, 0.2, 0.7], [0.12, 0.2, 0.71]])
    else:
        p = np.tile([[0.1, 0.2, 0.7]], (1 if kind == "one point" else 50, 1))
    # The kernel declines (None) exactly when the eigenvector needs LAPACK.
    assert (_native.kernels.lsq_plane(p, len(p)) is None) == (kind == "one point")
    got, want = _both(monkeypatch, _linalg.plane_lsq, p)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(_bits(g), _bits(w))
    n, c = got
    assert abs(np.linalg.norm(n) - 1.0) < 1e-12
    np.testing.assert_allclose(c, p.mean(axis=0), rtol=0, atol=1e-15)
    if kind in ("patch", "strip"):
        d = p - c
        lapack = np.linalg.eigh(d.T @ d)[1][:, 0]
        assert abs(abs(float(n @ lapack)) - 1.0) < 1e-12
        assert abs(abs(float(n @ n_true)) - 1.0) < 1e-6


@pytest.mark.parametrize("seed", range(8))
def test_contour_line_fit_is_the_svds_line(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    """contour._fit_line: the same bits with and without the kernel, and the direction of the SVD's first
    right singular vector (up to sign) on rasterised edges, vertical, horizontal and diagonal ones."""
    rng = np.random.default_rng(seed)
    k = int(rng.choice([2, 3, 5, 40, 400]))
    ang = float(rng.choice([0.0, np.pi / 2, np.pi / 4, rng.uniform(0, np.pi)]))
    t = np.arange(k, dtype=np.float64)
    p = np.round(np.stack([300 + t * np.cos(ang), 200 + t * np.sin(ang)], axis=1) + rng.normal(size=(k, 2)) * 0.3)
    got, want = _both(monkeypatch, contour._fit_line, p)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(_bits(g), _bits(w))
    c, d = got
    np.testing.assert_allclose(c, p.mean(axis=0), rtol=0, atol=1e-12)
    s = np.linalg.svd(p - c, compute_uv=False)
    if s[0] > 1.01 * s[-1]:  # a defined major axis
        vt = np.linalg.svd(p - c, full_matrices=False)[2][0]
        assert abs(abs(float(d @ vt)) - 1.0) < 1e-12
    same = np.tile([[5.0, 7.0]], (4, 1))  # no spread: the direction is (1, 0) on both paths
    got, want = _both(monkeypatch, contour._fit_line, same)
    np.testing.assert_array_equal(got[1], [1.0, 0.0])
    np.testing.assert_array_equal(want[1], [1.0, 0.0])


def _scene_depth(seed: int) -> tuple[np.ndarray, Camera]:
    rng = np.random.default_rng(seed)
    cam = Camera.from_fov(int(rng.choice([320, 640, 333])), int(rng.choice([240, 480, 251])), 57.0)
    names = list(demo_scenes(cam))
    scene, pose = demo_scenes(cam)[names[seed % len(names)]]
    d = render(scene, cam, pose, noise=DepthNoise(), rng=seed).depth.astype(np.float32)
    return pipeline.prepare_depth(d), cam


@pytest.mark.parametrize("seed", range(8))
def test_support_and_target_kernels_match_numpy(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    z, cam = _scene_depth(seed)
    rng = np.random.default_rng(seed)
    allowed = rng.random(z.shape) < 0.97
    for s in (1, 3, 8):
        got, want = _both(monkeypatch, target._support_points, z, cam, allowed, s)
        np.testing.assert_array_equal(_bits(got), _bits(want))
    got, want = _both(monkeypatch, target.fit_support_plane, z, cam, allowed)
    assert (got is None) == (want is None)
    if got is not None:
        assert (_bits(got.normal) == _bits(want.normal)).all() and got.offset == want.offset
        assert got.inlier_fraction == want.inlier_fraction
    plane = want or target.SupportPlane(np.array([0.0, 0.1, -1.0]) / np.sqrt(1.01), 0.6, 1.0)
    h, w = z.shape
    for stride, box in (
        (1, None),
        (2, None),
        (3, (1, 2, w - 3, h - 1)),
        (1, (w // 3, h // 4, w // 3 + 5, h - 7)),
        (2, (1, 3, w - 2, h - 1)),
        (2, (5, 0, w, h)),
        (1, (3, 1, w - 1, h)),
    ):
        for mh in (0.006, 0.0, -1.0, 7):
            got, want = _both(monkeypatch, target._height_above, z, cam, plane, allowed, mh, stride, box)
            np.testing.assert_array_equal(_bits(got[0]), _bits(want[0]))
            np.testing.assert_array_equal(got[1], want[1])
    for q in (95.0, 50.0, 100.0, 0.0):  # the percentile kernel's lerp branches and its max shortcut
        cfg = target.TargetConfig(top_percentile=q)
        for pref in (None, (w // 2, h // 2)):
            got, want = _both(monkeypatch, target.select_target, z, cam, plane, allowed, cfg, prefer_px=pref)
            assert (got is None) == (want is None)
            if got is not None:
                assert got.seed_px == want.seed_px and got.height == want.height and got.bbox == want.bbox
                np.testing.assert_array_equal(got.component, want.component)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("with_c", [True, False])
def test_no_workspace_mask_is_the_all_true_mask(monkeypatch: pytest.MonkeyPatch, seed: int, with_c: bool) -> None:
    """allowed=None (no ROI, no mask: nothing to write or read) gives what an all-true mask gives, bit for
    bit, for the support points and plane, the heights and the target, with and without the kernels."""
    if not with_c:
        _set_kernels(monkeypatch, None)
    z, cam = _scene_depth(seed)
    ones = np.ones(z.shape, bool)
    for s in (1, 3, 8):
        np.testing.assert_array_equal(
            _bits(target._support_points(z, cam, None, s)), _bits(target._support_points(z, cam, ones, s))
        )
    plane = target.fit_support_plane(z, cam, None)
    want = target.fit_support_plane(z, cam, ones)
    assert want is not None and plane is not None
    assert (_bits(plane.normal) == _bits(want.normal)).all() and plane.offset == want.offset
    h, w = z.shape
    for stride, box in ((2, None), (1, (3, 1, w - 1, h))):
        got, ref = (target._height_above(z, cam, plane, a, 0.006, stride, box) for a in (None, ones))
        np.testing.assert_array_equal(_bits(got[0]), _bits(ref[0]))
        np.testing.assert_array_equal(got[1], ref[1])
    got, ref = (target.select_target(z, cam, plane, a) for a in (None, ones))
    assert got is not None and ref is not None
    assert (got.seed_px, got.height, got.bbox) == (ref.seed_px, ref.height, ref.bbox)
    np.testing.assert_array_equal(got.component, ref.component)


@pytest.mark.parametrize("seed", range(8))
def test_surface_kernels_match_numpy(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    """segment_surface with the membership and masked-fit kernels: the same mask, plane and pixel count as
    the numpy code, from seeds on and beside the target (dropouts and image borders included)."""
    z, cam = _scene_depth(seed)
    rng = np.random.default_rng(seed)
    allowed = np.ones(z.shape, bool)
    plane = target.fit_support_plane(z, cam, allowed)
    sel = target.select_target(z, cam, plane, allowed)
    assert sel is not None  # every demo scene has a target
    z = z.copy()
    z[rng.random(z.shape) < 0.02] = 0.0  # dropouts the surface must bridge
    for du, dv in ((0, 0), (3, -2), (-6, 5)):
        px = (min(max(sel.seed_px[0] + du, 0), cam.width - 1), min(max(sel.seed_px[1] + dv, 0), cam.height - 1))
        for box in (sel.bbox, None):
            got, want = _both(monkeypatch, pipeline.segment_surface, z, cam, px, sel.component, bbox=box)
            assert (got is None) == (want is None)
            if got is not None:
                np.testing.assert_array_equal(got.mask, want.mask)
                np.testing.assert_array_equal(_bits(got.normal), _bits(want.normal))
                np.testing.assert_array_equal(_bits(got.point), _bits(want.point))
                assert got.pixels == want.pixels > 0


@pytest.mark.parametrize("seed", range(6))
def test_grow_surface_is_the_seeds_component_of_the_closed_candidates(seed: int) -> None:
    """grow_surface (evaluated lazily from the seed) gives exactly the numpy/OpenCV composition it replaces:
    the edge cut, the plane band, a 3x3 closing, the region, and the seed's 4-connected component
    (cv2.connectedComponents); sp is that component inside the cut, and the rows/columns bound it."""
    rng = np.random.default_rng(seed)
    k3 = np.ones((3, 3), np.uint8)
    for _ in range(60):
        h, w = (int(x) for x in rng.integers(1, 48 if seed % 2 else 160, 2))
        z = rng.uniform(0.49, 0.51, (h, w)).astype(np.float32)
        z[rng.random((h, w)) < 0.05] = np.float32(rng.choice([0.0, 0.2, 30.0, 50.0]))  # holes, steps, far depth
        valid = ((z > 0) & (rng.random((h, w)) < 0.97)).astype(np.uint8)
        reg = (rng.random((h, w)) < rng.uniform(0.8, 1.0)).astype(np.uint8)
        ax = rng.normal(0.0, 0.01, w).astype(np.float32)
        ay = (1.0 + rng.normal(0.0, 0.01, h)).astype(np.float32)
        nc, tol, edge = (float(np.float32(x)) for x in (0.5, rng.uniform(0.002, 0.01), rng.uniform(0.004, 0.03)))
        r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        surf, sp = np.full((h, w), 7, np.uint8), np.full((h, w), 7, np.uint8)
        got = _native.kernels.grow_surface(z, valid, reg, h, w, ax, ay, nc, tol, edge, r0, c0, surf, sp)
        v = valid.view(bool)
        zf = np.where(v, z, np.float32(0.0))
        stepped = v & (cv2.dilate(zf, k3) - cv2.erode(np.where(v, zf, np.float32(10.0)), k3) < np.float32(edge))
        a = (ax[None, :] + ay[:, None]) * z - np.float32(nc)
        cand = stepped & (np.abs(a) < np.float32(tol))
        closed = cv2.morphologyEx(cand.view(np.uint8), cv2.MORPH_CLOSE, k3) & reg
        if not closed[r0, c0]:
            assert got is None
            continue
        lab = cv2.connectedComponents(closed, connectivity=4)[1]
        want = lab == lab[r0, c0]
        np.testing.assert_array_equal(surf.view(bool), want)
        np.testing.assert_array_equal(sp.view(bool), want & stepped)
        rows, cols = np.nonzero(want.any(axis=1))[0], np.nonzero(want.any(axis=0))[0]
        assert got == (int(want.sum()), int((want & stepped).sum()), rows[0], rows[-1] + 1, cols[0], cols[-1] + 1)
        # With the last fit's pixels and the ray tables: the comparison and grid_plane's fit of sp as well.
        gx, gy = np.linspace(-0.3, 0.3, w), np.linspace(-0.2, 0.2, h)
        fit = _native.kernels.grid_plane(z, sp, h, w, gx, gy)
        other = sp.copy()
        other.flat[int(rng.integers(0, other.size))] ^= 1
        for prev, same in ((sp.copy(), True), (other, False), (b"", False)):
            # budget: -1 the default switch to whole-box passes, 0 those passes at once, 1 a switch after
            # the seed, 10^9 never: the same fill.
            for budget in (-1, 0, 1, 10**9):
                s2, p2 = np.empty_like(surf), np.empty_like(sp)
                more = _native.kernels.grow_surface(
                    z, valid, reg, h, w, ax, ay, nc, tol, edge, r0, c0, s2, p2, prev, gx, gy, budget
                )
                assert more[:6] == got and more[6] == same and more[7] == (fit is not None)
                np.testing.assert_array_equal(s2, surf)
                np.testing.assert_array_equal(p2, sp)
                if fit is not None:
                    assert more[8] == fit


@pytest.mark.parametrize("seed", range(4))
def test_window_plane_is_the_trimmed_refit(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    """window_plane: segment_surface's seed-window fit and its two trimmed refits, bit for bit against the
    numpy loop (windows straddling a step, so that refits happen, and clean ones, where none does)."""
    rng = np.random.default_rng(seed)
    refits = 0
    for _ in range(50):
        h, w = int(rng.integers(8, 30)), int(rng.integers(8, 30))
        gx, gy = rng.uniform(-0.4, 0.4) + np.arange(w) / 525.0, rng.uniform(-0.3, 0.3) + np.arange(h) / 525.0
        z = (0.6 + 0.05 * gx[None, :] - 0.03 * gy[:, None] + rng.normal(0, 0.0008, (h, w))).astype(np.float32)
        m = (rng.random((h, w)) < 0.9).astype(np.uint8)
        i0, j0 = int(rng.integers(0, h // 2)), int(rng.integers(0, w // 2))
        i1, j1 = int(rng.integers(i0 + 3, h + 1)), int(rng.integers(j0 + 3, w + 1))
        if rng.random() < 0.7:  # a step over the window's last columns: the refits drop them
            z[:, j1 - int(rng.integers(1, 3)) :] += np.float32(rng.uniform(0.01, 0.03))
        tol = float(rng.uniform(0.002, 0.01))
        if np.count_nonzero(m[i0:i1, j0:j1]) < 6:
            continue
        got = _native.kernels.window_plane(z, m, h, w, gx, gy, i0, i1, j0, j1, tol)
        rr, cc = np.nonzero(m[i0:i1, j0:j1])
        zz = z[rr + i0, cc + j0].astype(np.float64)
        wp = np.stack([zz * gx[cc + j0], zz * gy[rr + i0], zz], axis=1)
        _set_kernels(monkeypatch, None)
        try:
            n, c = surface._towards_camera(_linalg.plane_lsq(wp))
            fitted = None
            for _ in range(2):
                keep = _linalg.plane_distance(wp - c, n, 0.0) < tol
                if np.count_nonzero(keep) < 6 or (keep.all() if fitted is None else np.array_equal(keep, fitted)):
                    break
                n, c = surface._towards_camera(_linalg.plane_lsq(wp.compress(keep, axis=0)))
                fitted = keep
                refits += 1
        finally:
            monkeypatch.undo()
        assert got is not None
        np.testing.assert_array_equal(_bits(np.array(got)), _bits(np.concatenate([n, c])))
    assert refits >= 5


@pytest.mark.parametrize("seed", range(3))
def test_step_free_matches_the_opencv_edge_cut(seed: int) -> None:
    """step_free (the shared edge_free passes): valid & (3x3 max - 3x3 min < edge) of z where valid (else 0
    for the max, 10 for the min), as cv2.dilate / cv2.erode with their default border, at every box size."""
    rng = np.random.default_rng(seed)
    k3 = np.ones((3, 3), np.uint8)
    for _ in range(60):
        h, w = (int(x) for x in rng.integers(1, 50, 2))
        z = rng.uniform(0.49, 0.53, (h, w)).astype(np.float32)
        z[rng.random((h, w)) < 0.05] = np.float32(rng.choice([0.2, 30.0]))
        valid = (rng.random((h, w)) < 0.9).astype(np.uint8)
        edge = float(np.float32(rng.uniform(0.004, 0.03)))
        out = np.full((h, w), 7, np.uint8)
        _native.kernels.step_free(z, valid, h, w, edge, out)
        v = valid.view(bool)
        zf = np.where(v, z, np.float32(0.0))
        want = v & (cv2.dilate(zf, k3) - cv2.erode(np.where(v, zf, np.float32(10.0)), k3) < np.float32(edge))
        np.testing.assert_array_equal(out.view(bool), want)


@pytest.mark.parametrize("seed", range(3))
def test_surface_rim_matches_numpy(seed: int) -> None:
    """surface_rim: the surface plus the pixels of its 3x3 dilation (within the given rows and columns) that
    are valid and within tol of the plane, as the numpy/OpenCV rim step, sub-ranges at the box's edges too."""
    rng = np.random.default_rng(seed)
    k3 = np.ones((3, 3), np.uint8)
    for _ in range(60):
        h, w = (int(x) for x in rng.integers(3, 40, 2))
        z = rng.uniform(0.49, 0.51, (h, w)).astype(np.float32)
        valid = (rng.random((h, w)) < 0.9).astype(np.uint8)
        surf = (rng.random((h, w)) < rng.uniform(0.1, 0.7)).astype(np.uint8)
        ax = rng.normal(0.0, 0.01, w).astype(np.float32)
        ay = (1.0 + rng.normal(0.0, 0.01, h)).astype(np.float32)
        nc, tol = float(np.float32(0.5)), float(np.float32(rng.uniform(0.002, 0.01)))
        b0, a0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        b1, a1 = int(rng.integers(b0 + 1, h + 1)), int(rng.integers(a0 + 1, w + 1))
        out = np.empty((b1 - b0, a1 - a0), np.uint8)
        _native.kernels.surface_rim(z, valid, h, w, ax, ay, nc, tol, surf, b0, b1, a0, a1, out)
        sub = np.ascontiguousarray(surf[b0:b1, a0:a1])
        d = (ax[None, a0:a1] + ay[b0:b1, None]) * z[b0:b1, a0:a1] - np.float32(nc)
        rim = valid[b0:b1, a0:a1].view(bool) & (np.abs(d) < np.float32(tol))
        want = cv2.dilate(sub, k3).view(bool) & rim | sub.view(bool)
        np.testing.assert_array_equal(out.view(bool), want)


def test_grid_plane_reads_only_the_given_rows_and_columns() -> None:
    """grid_plane on a sub-range holding every mask pixel gives the same bits as on the whole array, and
    pixels outside the range are ignored."""
    rng = np.random.default_rng(5)
    z = rng.uniform(0.4, 0.6, (30, 40)).astype(np.float32)
    gx, gy = np.linspace(-0.3, 0.3, 40), np.linspace(-0.2, 0.2, 30)
    m = np.zeros((30, 40), np.uint8)
    m[8:20, 5:33] = rng.random((12, 28)) < 0.7
    whole = _native.kernels.grid_plane(z, m, 30, 40, gx, gy)
    assert whole is not None
    assert _native.kernels.grid_plane(z, m, 30, 40, gx, gy, 8, 20, 5, 33) == whole
    m2 = m.copy()
    m2[0, 0] = m2[29, 39] = 1
    assert _native.kernels.grid_plane(z, m2, 30, 40, gx, gy, 8, 20, 5, 33) == whole
    with pytest.raises(ValueError, match="bad size"):
        _native.kernels.grid_plane(z, m, 30, 40, gx, gy, 8, 31, 5, 33)


@pytest.mark.parametrize("seed", range(6))
def test_edge_window_counts_match_numpy(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    """The flat-top fallback's test of its edge windows (realign.edge_window_counts): the C kernel's
    summed-area table gives the numpy box filter's count in every pixel's window, and the same decision,
    for the seed window's planes, a box at the image border, a seen window partly outside the box, and
    thresholds on both sides of the largest count."""
    z, cam = _scene_depth(seed)
    allowed = np.ones(z.shape, bool)
    plane = target.fit_support_plane(z, cam, allowed)
    sel = target.select_target(z, cam, plane, allowed)
    assert sel is not None  # every demo scene has a target
    found = planes.find_planes(z, cam, sel.seed_px, planes.PlaneConfig(), mask=sel.component, pixels=False)
    assert found.planes
    u, v = found.anchor_px
    h, w = z.shape
    decided = set()
    for box, anchor, r in ((sel.bbox, (u, v), 29), ((0, 0, w, h // 2), (3, 4), 7)):
        x0, y0, x1, y1 = box
        counts = new_side_counts(
            z, cam, sel.component, found, box, (anchor[0] - r, anchor[1] - r, anchor[0] + r + 1, anchor[1] + r + 1), r
        )
        far = (
            (np.abs(np.arange(x0, x1) - anchor[0]) >= 7.5)[None, :]
            | (np.abs(np.arange(y0, y1) - anchor[1]) >= 7.5)[:, None]
        ) & sel.component[y0:y1, x0:x1]
        top = int(counts[far].max()) if far.any() else 0
        for need in sorted({1, max(1, top), top + 1, 175}):
            got, want = _both(monkeypatch, edge_window_counts, z, cam, sel.component, found, box, anchor, r, 7.5, need)
            assert (got is None) == (want is None) == (need > top)  # the decision at its boundary
            decided.add(got is None)
            if got is not None:
                ys, xs = np.mgrid[y0:y1:7, x0:x1:5]
                for pu, pv in zip(xs.ravel().tolist(), ys.ravel().tolist(), strict=True):
                    assert got(pu, pv) == want(pu, pv) == counts[pv - y0, pu - x0]
    assert True in decided


@pytest.mark.parametrize("seed", range(6))
def test_median_kernels_are_numpys_median(seed: int) -> None:
    """The zref medians select the same order statistics from strided views: odd and even counts, ties,
    float32 halving, no valid value."""
    rng = np.random.default_rng(seed)
    c_mod = _native.kernels
    for trial in range(200):
        (h, w), s = (int(x) for x in rng.integers(1, 50, 2)), int(rng.integers(1, 10))
        if trial % 3 == 0:  # ties and exact halves
            z = rng.choice([0.0, 0.5, 0.7, 1.0, 1.25], size=(h, w)).astype(np.float32)
        else:
            z = rng.uniform(-0.5, 2.0, (h, w)).astype(np.float32)
        if trial % 11 == 0:
            z[:] = 0.0
        sub = z[::s, ::s]
        valid = sub[sub > 0]
        want = (float(np.median(valid)), target._median(valid)) if valid.size else (None, None)
        assert c_mod.valid_median(z, h, w, s) == want[0] == want[1]
        n = int(rng.integers(1, 400))
        x = rng.normal(size=(n, 3)) if trial % 2 else rng.choice([0.1, 0.2, 0.3], size=(n, 3))
        assert c_mod.strided_median(x, -(-n // 16), 2, 48) == float(np.median(x[::16, 2])) == target._median(x[::16, 2])


@pytest.mark.parametrize("case", ["collinear", "isotropic"])
def test_support_fit_leaves_the_degenerate_cases_to_the_same_answers(
    monkeypatch: pytest.MonkeyPatch, case: str
) -> None:
    """The support-plane kernel on points without any plane hypothesis (collinear: both paths give None)
    and on inliers whose scatter is a multiple of the identity (the kernel declines, LAPACK answers)."""
    cam = Camera.from_fov(64, 48, 57.0)
    z, allowed = np.ones((48, 64), np.float32), np.ones((48, 64), bool)
    if case == "collinear":
        pts = np.outer(np.arange(40.0), [0.01, 0.02, 0.0]) + np.array([0.0, 0.0, 1.0])
        cfg = target.TargetConfig()
    else:  # octahedron vertices (exact binary fractions), all inliers under a huge threshold
        pts = np.tile(np.vstack([np.eye(3), -np.eye(3)]) * 0.25 + np.array([0.0, 0.0, 1.0]), (6, 1))
        cfg = target.TargetConfig(support_threshold=10.0)
    monkeypatch.setattr(target, "_support_points", lambda *a: pts)
    idx = np.random.default_rng(0).integers(0, len(pts), size=(cfg.support_iterations, 3))
    r = _native.kernels.support_fit(pts, len(pts), idx, len(idx), np.arange(len(pts)), len(pts), 1.0)
    assert (r[0] == 0) if case == "collinear" else (r is None)
    got, want = _both(monkeypatch, target.fit_support_plane, z, cam, allowed, cfg)
    if case == "collinear":
        assert got is None and want is None
    else:
        assert got is not None and want is not None
        assert (_bits(got.normal) == _bits(want.normal)).all() and got.offset == want.offset
        assert got.inlier_fraction == want.inlier_fraction == 1.0


@pytest.mark.parametrize("seed", range(10))
def test_plane_window_matches_numpy(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    z, cam = _scene_depth(seed)
    rng = np.random.default_rng(100 + seed)
    z = z.astype(np.float64)
    z[rng.random(z.shape) < 0.05] = rng.choice([0.0, np.nan, np.inf, -0.0])
    mask = rng.random(z.shape) < 0.9
    for _ in range(4):
        u, v = int(rng.integers(0, cam.width)), int(rng.integers(0, cam.height))
        for cfg in (
            planes.PlaneConfig(),
            planes.PlaneConfig(depth_window_grid=None),
            planes.PlaneConfig(window_px=4),
            planes.PlaneConfig(max_planes=6, merge_angle_deg=40.0),
        ):  # the merge of split faces
            for m in (None, mask):
                got, want = _both(monkeypatch, planes._window, z, cam, u, v, cfg, m)
                assert (got is None) == (want is None)
                if got is None:
                    continue
                for a, b in zip(got, want, strict=True):
                    if isinstance(a, np.ndarray):
                        assert a.dtype == b.dtype and a.shape == b.shape and a.flags.c_contiguous
                        np.testing.assert_array_equal(_bits(a), _bits(b))
                    else:
                        assert a == b
                got, want = _both(monkeypatch, planes.find_planes, z, cam, (u, v), cfg, mask=m)
                assert repr(got) == repr(want)


@pytest.mark.parametrize("seed", range(20))
def test_contour_bbox_and_corner_indices(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    rng = np.random.default_rng(seed)
    mask = np.zeros((int(rng.integers(20, 90)), int(rng.integers(20, 90))), np.uint8)
    for _ in range(int(rng.integers(1, 4))):
        c = (int(rng.integers(0, mask.shape[1])), int(rng.integers(0, mask.shape[0])))
        axes = (int(rng.integers(2, 30)), int(rng.integers(2, 30)))
        cv2.ellipse(mask, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    if seed % 4 == 0:
        mask[:, int(rng.integers(0, mask.shape[1]))] = 1  # thin parts: boundary points repeat
    mask = mask.view(bool)
    ys, xs = np.nonzero(mask)
    want = contour.extract_contour(mask)
    if xs.size:
        box = (
            int(xs.min()) - int(rng.integers(0, 3)),
            int(ys.min()) - int(rng.integers(0, 3)),
            int(xs.max()) + 1 + int(rng.integers(0, 3)),
            int(ys.max()) + 1 + int(rng.integers(0, 3)),
        )
        got = contour.extract_contour(mask, bbox=box)
        assert repr(got) == repr(want)
    if want is not None:
        b = want.boundary
        approx = b[rng.integers(0, len(b), 6)]
        ref = np.argmin(np.abs(b[None, :, :] - approx[:, None, :]).sum(axis=2), axis=1)
        np.testing.assert_array_equal(contour._first_indices(b, approx), ref)
        off = approx + np.array([[1, 0]])  # not all on the boundary: the distance-table fallback
        ref = np.argmin(np.abs(b[None, :, :] - off[:, None, :]).sum(axis=2), axis=1)
        np.testing.assert_array_equal(contour._first_indices(b, off), ref)


@pytest.mark.parametrize("seed", range(16))
def test_contour_polygon_kernel_matches_numpy(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    """extract_contour's polygon (edge lines, corners, orientation, normals, half-pixel move, lengths) gives
    the same bits with and without the kernel, on rotated boxes, ellipses, thin strips, notched and noisy
    shapes, and on polygons with many corners (numpy's pairwise sum above 8 and 128 terms)."""
    rng = np.random.default_rng(seed)
    checked = 0
    for trial in range(12):
        h, w = int(rng.integers(24, 200)), int(rng.integers(24, 200))
        mask = np.zeros((h, w), np.uint8)
        kind = (seed + trial) % 4
        c = (float(rng.uniform(0.3, 0.7) * w), float(rng.uniform(0.3, 0.7) * h))
        if kind == 0:
            size = (float(rng.uniform(3, 0.8 * w)), float(rng.uniform(2, 0.8 * h)))
            pts = cv2.boxPoints((c, size, float(rng.uniform(0, 180)))).astype(np.int32)
            cv2.fillPoly(mask, [pts], 1)
        elif kind == 1:
            cv2.ellipse(
                mask,
                (int(c[0]), int(c[1])),
                (int(rng.integers(2, w // 2)), int(rng.integers(2, h // 2))),
                float(rng.uniform(0, 180)),
                0,
                360,
                1,
                -1,
            )
        elif kind == 2:  # a star: many corners
            k = int(rng.integers(5, 80))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = rng.uniform(0.15, 0.45, k) * min(h, w)
            pts = np.stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)], axis=1).astype(np.int32)
            cv2.fillPoly(mask, [pts], 1)
        else:  # noisy blob with a notch and holes
            mask[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4] = 1
            mask[h // 2 :, w // 2 - 1 : w // 2 + 1] = 0
            mask[rng.random((h, w)) < 0.05] ^= 1
        for eps_px in (1.5, 0.5):
            cfg = contour.ContourConfig(epsilon_px=eps_px, epsilon_rel=float(rng.choice([0.02, 0.0])))
            got, want = _both(monkeypatch, contour.extract_contour, mask.view(bool), cfg)
            assert (got is None) == (want is None)
            if got is not None:
                checked += 1
                for a, b in (
                    (got.vertices, want.vertices),
                    (got.normals, want.normals),
                    (got.lengths, want.lengths),
                    (got.boundary, want.boundary),
                ):
                    np.testing.assert_array_equal(_bits(a), _bits(b))
    assert checked >= 12


def test_polygon_kernel_rejects_bad_corner_indices() -> None:
    b = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], np.float64)
    out = (np.empty((3, 2)), np.empty((3, 2)), np.empty(3))
    for idx in ([0, 2, 1], [0, 1, 4], [-1, 1, 2]):
        with pytest.raises(ValueError, match="corner indices"):
            _native.kernels.polygon(b, 4, np.array(idx, np.int64), 3, 1.5, *out)


@pytest.mark.parametrize("name", ["box", "cylinder", "wide_box", "tilted_box", "clutter"])
def test_end_to_end_identical_with_and_without_c(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    cam = Camera.from_fov(640, 480, 57.0)
    scene, pose = demo_scenes(cam)[name]
    d = render(scene, cam, pose, noise=DepthNoise(), rng=3).depth
    got, want = _both(monkeypatch, pipeline.realign_detection, d, cam)
    assert repr(got.realignment) == repr(want.realignment) and repr(got.target) == repr(want.target)
    got, want = _both(monkeypatch, pipeline.detect, d, cam)
    assert repr(got.grasps) == repr(want.grasps) and repr(got.rejections) == repr(want.rejections)
    assert repr(got.realignment) == repr(want.realignment)


def _finite_bits_and_nans(got: np.ndarray, want: np.ndarray) -> None:
    """Equal NaN positions and equal bits elsewhere (a NaN's sign bit carries no meaning here)."""
    assert got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    ok = ~np.isnan(want)
    np.testing.assert_array_equal(_bits(got[ok]), _bits(want[ok]))


@pytest.mark.parametrize("seed", range(10))
def test_triangle_planes_match_numpy(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    z, cam = _scene_depth(seed)
    rng = np.random.default_rng(200 + seed)
    z = z.astype(np.float64)
    z[rng.random(z.shape) < 0.05] = rng.choice([0.0, np.nan, np.inf])
    mask = rng.random(z.shape) < 0.9
    cfg = planes.PlaneConfig()
    checked = 0
    for _ in range(6):
        u, v = int(rng.integers(0, cam.width)), int(rng.integers(0, cam.height))
        win = planes._window(z, cam, u, v, cfg, mask if seed % 2 else None)
        if win is None:
            continue
        m = int(rng.integers(1, 90))
        n_fan = int(rng.integers(0, m + 1))
        # Offsets up to twice the window: vertices outside the slice, on invalid pixels, repeated (collinear).
        off_i = rng.integers(-70, 71, (3, m))
        off_j = rng.integers(-70, 71, (3, m))
        off_i[:, :2] = [[0, 0], [0, 3], [0, 6]]  # collinear: no plane
        off_j[:, :2] = [[0, 0], [3, 0], [6, 0]]
        k = rng.integers(0, win.n_points, m - n_fan)
        got, want = _both(monkeypatch, planes._centred_triangle_planes, win, off_i, off_j, k)
        _finite_bits_and_nans(got, want)
        checked += int(np.count_nonzero(~np.isnan(want[3])))
        # The call sites: the paper's fan and every RANSAC hypothesis.
        got, want = _both(monkeypatch, planes._seed_planes, win, cfg)
        _finite_bits_and_nans(got, want)
        got, want = _both(monkeypatch, planes._hypotheses, win, cfg)
        _finite_bits_and_nans(got, want)
    assert checked > 0  # some triangles were planes


def _moments(q: np.ndarray) -> np.ndarray:
    """The (10,) window moment sums of the window points ``q`` (N, 3), as ``_Window.moments @ sel``."""
    x, y, z = q.T
    rows = np.stack([x, y, z, np.ones_like(x), x * x, x * y, x * z, y * y, y * z, z * z])
    return rows @ np.ones(q.shape[0])


@pytest.mark.parametrize("seed", range(12))
def test_plane_fit_matches_python(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    win = planes._window(*_scene_depth(seed), 100, 100, planes.PlaneConfig(), None)
    if win is None:  # a window without depth at (100, 100): any anchor will do for the arithmetic
        win = planes._window(
            np.full((240, 320), 0.7), Camera.from_fov(320, 240, 57.0), 100, 100, planes.PlaneConfig(), None
        )
    c_mod = _native.kernels
    kinds = {"planar": 0, "elongated": 0, "fallback": 0}
    for trial in range(60):
        n = int(rng.integers(3, 400))
        kind = ("planar", "elongated", "isotropic", "line", "point", "special")[trial % 6]
        if kind == "planar":  # a noisy tilted patch: the smallest eigenvalue is well separated
            q = rng.uniform(-0.03, 0.03, (n, 3)) * [1.0, 1.0, 0.0] + rng.normal(0, 1e-4, (n, 3))
            q[:, 2] += q[:, 0] * rng.uniform(-1, 1) + q[:, 1] * rng.uniform(-1, 1)
        elif kind == "elongated":  # a thin strip: the two small eigenvalues are close, the Jacobi branch
            t = rng.uniform(-0.05, 0.05, n)
            q = np.outer(t, rng.normal(size=3)) + rng.normal(0, 1e-4, (n, 3))
        elif kind == "isotropic":  # a multiple of the identity after centring: LAPACK
            q = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float) * 0.01
        elif kind == "line":  # rank one: LAPACK
            q = np.outer(np.arange(5.0) - 2.0, [0.01, 0.02, -0.005])
        elif kind == "point":  # all points equal: zero scatter
            q = np.full((4, 3), 0.02)
        else:  # NaN and inf moments: whatever Python does, C does
            q = rng.normal(0, 0.01, (n, 3))
            q[0, int(rng.integers(0, 3))] = rng.choice([np.nan, np.inf, -np.inf])
        s = _moments(q)

        def fit_or_error(s: np.ndarray = s) -> planes._Fit | str:
            try:
                return planes._fit(s, win)
            except (np.linalg.LinAlgError, ValueError, ZeroDivisionError) as exc:
                return type(exc).__name__

        with np.errstate(invalid="ignore", over="ignore"):
            r = c_mod.fit(s, *win.anchor.tolist(), win.unit)
            got, want = _both(monkeypatch, fit_or_error)
        if isinstance(want, str):  # NaN moments: LAPACK fails on both paths alike
            assert kind == "special" and got == want and r is None
            kinds["fallback"] += 1
            continue
        assert not isinstance(got, str)
        if kind in ("planar", "elongated"):
            assert r is not None
            kinds[kind] += 1
        if r is None:
            kinds["fallback"] += 1
        _finite_bits_and_nans(got.h, want.h)
        _finite_bits_and_nans(got.centroid, want.centroid)
        assert _bits(np.array([got.rms])) == _bits(np.array([want.rms])) or (np.isnan(got.rms) and np.isnan(want.rms))
        assert got.inliers == want.inliers and type(got.inliers) is int
    assert kinds["planar"] and kinds["elongated"] and kinds["fallback"]
