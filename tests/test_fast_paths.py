"""The fast paths give the same bits as the straightforward numpy they replace.

Each fast helper is checked against the plain numpy expression it stands for, on random inputs that
include the awkward cases (ties, even/odd sizes, NaN, +-inf, -0.0, values just below the depth limit,
non-native byte order, Fortran order); the end-to-end results are pinned by the detection tests.
"""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest
from _fuzz import awkward_depth  # the shared generator (tests/_fuzz.py)

from graspalign import target
from graspalign.collision import _window_median
from graspalign.depthprep import MAX_DEPTH, fill_holes, prepare_depth


def _prepare_reference(d: np.ndarray) -> np.ndarray:
    """What ``prepare_depth`` computed before its OpenCV passes."""
    with np.errstate(invalid="ignore", over="ignore"):
        z = np.asarray(d).astype(np.float32)
        z[~((z > 0) & (z < MAX_DEPTH))] = 0.0
    return z


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("kind", ["f8", "f4", ">f4", "f4-fortran", "f2", "i2", "u2"])
def test_prepare_depth_matches_the_numpy_reference(seed: int, kind: str) -> None:
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(2, 40)), int(rng.integers(2, 40)))
    d = awkward_depth(rng, shape)
    if kind.startswith("f4"):
        d = d.astype(np.float32)
        if kind == "f4-fortran":
            d = np.asfortranarray(d)
    elif kind in ("i2", "u2"):
        d = np.nan_to_num(d, nan=0, posinf=30000, neginf=-5).clip(-5, 30000).astype(kind)
    else:
        with np.errstate(over="ignore"):
            d = d.astype(kind)
    d[0, 0] = 1  # at least one valid pixel
    before = d.copy()
    got = prepare_depth(d)
    want = _prepare_reference(before)
    np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))  # bits: +0.0, never -0.0
    assert got.dtype == np.float32 and got.flags.c_contiguous
    np.testing.assert_array_equal(d, before)  # the input is never written


def test_prepare_depth_float32_input_is_copied_not_aliased() -> None:
    d = np.full((4, 5), 0.5, np.float32)
    z = prepare_depth(d)
    z[0, 0] = 9.0
    assert d[0, 0] == np.float32(0.5)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("radius", [1, 2, 3])
def test_fill_holes_matches_the_numpy_reference(seed: int, radius: int) -> None:
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.4, 2.0, (int(rng.integers(1, 60)), int(rng.integers(1, 60)))).astype(np.float32)
    z[rng.random(z.shape) < 0.3] = 0.0
    far = cv2.dilate(z, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8))
    want = np.where(z == 0, far, z)
    got = fill_holes(z, radius)
    np.testing.assert_array_equal(got, want)
    assert got is not z or not (z == 0).any()
    full = np.ones((3, 3), np.float32)
    assert fill_holes(full, 2) is full  # nothing to fill: no copy


@pytest.mark.parametrize("seed", range(40))
def test_percentile_and_median_are_numpys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    x = rng.normal(0.05, 0.02, n).astype(np.float32)
    if seed % 3 == 0:
        x = np.round(x, 3)  # ties
    for q in (0.0, 1.0, 50.0, 95.0, 99.5, 100.0, float(rng.uniform(0, 100))):
        assert target._percentile(x, q) == float(np.percentile(x, q))
    assert target._median(x) == float(np.median(x))
    assert target._median(x.astype(np.float64)) == float(np.median(x.astype(np.float64)))


def test_seeded_rng_draws_like_default_rng_every_time_and_in_threads() -> None:
    def draws(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        return rng.integers(0, 4321, size=(128, 3)), rng.choice(4321, size=768, replace=False)

    for seed in (0, 7, np.int64(3)):
        want = draws(np.random.default_rng(seed))
        for _ in range(3):  # the shared generator is reset on every call
            got = draws(target._seeded_rng(seed))
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
    results: list[bool] = []

    def worker() -> None:
        want = draws(np.random.default_rng(0))
        for _ in range(50):
            got = draws(target._seeded_rng(0))
            results.append(bool(np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])))

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 200 and all(results)


@pytest.mark.parametrize("seed", range(20))
def test_window_median_is_numpys_median_of_each_window(seed: int) -> None:
    rng = np.random.default_rng(seed)
    c, n_l, s_n = 4, 3, 60
    s = np.arange(-0.03, 0.03 + 1e-9, 0.001)[:s_n]
    prof = rng.normal(0.0, 0.01, (c, s_n)).astype(np.float32)
    prof[rng.random(prof.shape) < 0.2] = -np.inf  # invalid depth
    lo = rng.uniform(-0.03, 0.03, (c, n_l))
    hi = lo + rng.uniform(0.0, 0.006, (c, n_l))
    med, has = _window_median(prof, s, lo, hi)
    for i in range(c):
        for j in range(n_l):
            seg = prof[i][(s >= lo[i, j]) & (s <= hi[i, j])]
            seg = seg[np.isfinite(seg)]
            assert has[i, j] == (seg.size > 0)
            if seg.size:
                assert med[i, j] == np.median(seg)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("seed", range(8))
def test_bbdt_components_equal_opencvs_default_labelling(seed: int, threads: int) -> None:
    # select_target labels with CCL_BBDT (faster with stats); its labels and stats must be the default's,
    # also where OpenCV labels in parallel.
    before = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        _check_bbdt(seed)
    finally:
        cv2.setNumThreads(before)


def _check_bbdt(seed: int) -> None:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((240, 320)).astype(np.float32), (0, 0), 1.0 + seed % 4) > 0.5
    img = img.astype(np.uint8)
    n0, lab0, st0, _ = cv2.connectedComponentsWithStats(img, connectivity=8)
    n1, lab1, st1, _ = cv2.connectedComponentsWithStatsWithAlgorithm(img, 8, cv2.CV_32S, cv2.CCL_BBDT)
    assert n0 == n1 and n0 > 2
    np.testing.assert_array_equal(lab0, lab1)
    np.testing.assert_array_equal(st0, st1)


def test_cross3_is_numpys_cross() -> None:
    from graspalign._linalg import cross3

    rng = np.random.default_rng(0)
    u, v = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    np.testing.assert_array_equal(cross3(u, v), np.cross(u, v))
    np.testing.assert_array_equal(cross3(u[0], v), np.cross(u[0], v))  # broadcasting a single vector


def test_centroid_is_numpys_mean_and_plane_lsq_fits_the_plane() -> None:
    from graspalign._linalg import centroid, plane_lsq

    rng = np.random.default_rng(1)
    for n in (1, 2, 7, 1000, 4801):
        p = rng.normal(0.5, 0.2, (n, 3))
        np.testing.assert_array_equal(centroid(p), p.mean(axis=0))
    # Points on z = 0.1 x - 0.2 y + 0.6 with 0.1 mm noise: the normal within 0.01 deg, the centroid exact.
    xy = rng.uniform(-0.1, 0.1, (500, 2))
    p = np.column_stack([xy, 0.6 + 0.1 * xy[:, 0] - 0.2 * xy[:, 1] + rng.normal(0, 1e-4, 500)])
    nrm, c = plane_lsq(p)
    true = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])
    assert np.degrees(np.arccos(min(1.0, abs(float(nrm @ true))))) < 0.01
    assert np.linalg.norm(nrm) == pytest.approx(1.0)
    np.testing.assert_array_equal(c, p.mean(axis=0))
