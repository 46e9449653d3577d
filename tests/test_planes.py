"""Plane detection around the seed (paper 3.2): expectations come from analytic planes and ray-cast scenes."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.errors import InputError
from graspalign.planes import (
    PlaneConfig,
    PlaneSet,
    _draws,
    _smallest_eigvec,
    find_planes,
    fit_plane,
    paper_planes,
    ransac_planes,
    window_points,
)
from graspalign.results import Plane
from graspalign.synthetic import Box, DepthNoise, Scene, face_normals, render, rot, top_down_pose

KINECT = Camera.from_fov(640, 480, 57)
SEED = (300, 250)
Z_A = 0.6


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in degrees between two directions (sign matters)."""
    return math.degrees(math.acos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))


def _rays(cam: Camera) -> np.ndarray:
    xs, ys = cam.rays()
    x, y = np.meshgrid(xs, ys)
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def _plane_depth(cam: Camera, normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Exact depth (H, W) of the infinite plane through ``point``; inf where a ray misses it."""
    with np.errstate(divide="ignore"):
        t = (normal @ point) / (_rays(cam) @ normal)
    return np.where(t > 0, t, np.inf)


def _roof(
    cam: Camera, seed: tuple[int, int], z_a: float, ridge_deg: float, slopes_deg: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convex two-plane roof whose ridge passes through the seed's 3-D point, perpendicular to the optical
    axis at ``ridge_deg`` in the image; each face falls away from the ridge at its slope.

    Returns (depth (H, W) float32, normals (2, 3) towards the camera, ridge point A (3,))."""
    a = cam.backproject_pixels(np.array([seed[0]]), np.array([seed[1]]), np.array([z_a]))[0]
    t = np.array([math.cos(math.radians(ridge_deg)), math.sin(math.radians(ridge_deg)), 0.0])
    s = np.cross([0.0, 0.0, 1.0], t)
    normals = np.array(
        [
            -math.cos(math.radians(sl)) * np.array([0.0, 0.0, 1.0]) - sign * math.sin(math.radians(sl)) * s
            for sign, sl in ((1.0, slopes_deg[0]), (-1.0, slopes_deg[1]))
        ]
    )
    # Convex towards the camera: a ray sees the farther of the two plane intersections.
    depth = np.maximum(_plane_depth(cam, normals[0], a), _plane_depth(cam, normals[1], a))
    return depth.astype(np.float32), normals, a


def _match(planes: tuple[Plane, ...], normals: np.ndarray) -> list[float]:
    """For each true normal, the angle (deg) to the closest found plane normal."""
    return [min(_angle(p.normal, n) for p in planes) for n in normals]


# --------------------------------------------------------------------------------------- paper method
@pytest.mark.parametrize("ridge_deg", [0.0, 20.0, 45.0, 67.0])
def test_paper_consensus_on_noiseless_roof_gives_exactly_the_two_faces(ridge_deg: float) -> None:
    depth, normals, _ = _roof(KINECT, SEED, Z_A, ridge_deg, (30.0, 45.0))
    found = paper_planes(depth, KINECT, SEED)
    assert len(found.planes) == 2
    errs = sorted((_angle(p.normal, n), i) for p in found.planes for i, n in enumerate(normals))
    assert errs[0][0] < 0.01 and errs[1][0] < 0.01 and errs[0][1] != errs[1][1]
    assert all(p.normal @ p.point < 0 for p in found.planes)


def test_paper_clusters_obey_the_eq3_window_and_distance() -> None:
    depth, normals, a = _roof(KINECT, SEED, Z_A, 20.0, (30.0, 45.0))
    cfg = PlaneConfig(method="paper")
    found = paper_planes(depth, KINECT, SEED, cfg)
    scale = KINECT.width / cfg.reference_width
    grid = Z_A / math.sqrt(KINECT.fx * KINECT.fy) * scale  # one reference pixel at A's depth
    assert found.grid == pytest.approx(grid, rel=1e-6)
    for plane, px in zip(found.planes, found.pixels, strict=True):
        assert np.all(np.abs(px[:, 0] - SEED[0]) < cfg.window_px * scale)
        assert np.all(np.abs(px[:, 1] - SEED[1]) < cfg.window_px * scale)
        pts = KINECT.backproject_pixels(px[:, 0], px[:, 1], depth[px[:, 1], px[:, 0]])
        true_n = normals[int(np.argmin([_angle(plane.normal, n) for n in normals]))]
        assert np.all(np.abs((pts - a) @ true_n) < cfg.distance_grid * grid)
        assert np.all(np.abs(pts[:, 2] - Z_A) < cfg.depth_window_grid * grid)


def test_paper_depth_window_keeps_the_floor_out_of_the_face_clusters() -> None:
    # Fig. 5: a steep face meets the floor inside the window; floor points near the line where the face's
    # plane crosses the floor lie within 0.3 grid units of the face plane.
    depth, _, a = _roof(KINECT, SEED, Z_A, 0.0, (60.0, 60.0))
    grid = Z_A / math.sqrt(KINECT.fx * KINECT.fy) * 2.0
    floor = _plane_depth(KINECT, np.array([0.0, 0.0, -1.0]), a + np.array([0.0, 0.0, 20.0 * grid]))
    scene = np.minimum(depth, floor).astype(np.float32)
    is_floor = floor < depth
    loose = paper_planes(scene, KINECT, SEED, PlaneConfig(method="paper", depth_window_grid=None))
    strict = paper_planes(scene, KINECT, SEED, PlaneConfig(method="paper"))

    def floor_members(found: PlaneSet) -> int:
        return sum(int(is_floor[px[:, 1], px[:, 0]].sum()) for px in found.pixels)

    assert floor_members(loose) > 0
    assert floor_members(strict) == 0
    assert len(strict.planes) >= 2


def test_paper_method_is_inaccurate_under_kinect_noise_where_ransac_is_not() -> None:
    # Why the extension exists: 0.3 grid units (~0.6 mm here) is below the Kinect noise at 0.6 m.
    depth, normals, _ = _roof(KINECT, SEED, Z_A, 20.0, (30.0, 45.0))
    noisy = DepthNoise(edge_dropout=False).apply(depth, np.random.default_rng(3))
    ransac = ransac_planes(noisy, KINECT, SEED)
    assert len(ransac.planes) == 2
    assert max(_match(ransac.planes, normals)) < 2.0
    paper = paper_planes(noisy, KINECT, SEED)
    assert len(paper.planes) < 2 or max(_match(paper.planes, normals)) > max(_match(ransac.planes, normals))


# ------------------------------------------------------------------------------------------ ransac
def test_ransac_on_noiseless_roof_recovers_both_faces_exactly() -> None:
    depth, normals, a = _roof(KINECT, SEED, Z_A, 33.0, (25.0, 50.0))
    found = ransac_planes(depth, KINECT, SEED)
    assert len(found.planes) == 2
    assert max(_match(found.planes, normals)) < 0.01
    for plane in found.planes:
        assert abs(float((plane.point - a) @ plane.normal)) < 1e-5  # centroid lies on the true plane
        assert plane.rms < 1e-5


def test_ransac_inlier_sets_are_disjoint_and_ranked_by_size() -> None:
    depth, _, _ = _roof(KINECT, SEED, Z_A, 10.0, (20.0, 55.0))
    found = ransac_planes(depth, KINECT, SEED)
    sets = [{(int(u), int(v)) for u, v in px} for px in found.pixels]
    assert [len(s) for s in sets] == [p.inliers for p in found.planes]
    assert not sets[0] & sets[1]
    assert [p.inliers for p in found.planes] == sorted((p.inliers for p in found.planes), reverse=True)


@pytest.mark.parametrize("method", ["ransac", "paper"])
def test_planes_only_search_gives_the_same_planes_without_pixels(method: str) -> None:
    depth, _, _ = _roof(KINECT, SEED, Z_A, 10.0, (20.0, 55.0))
    noisy = DepthNoise().apply(depth, np.random.default_rng(2))
    cfg = PlaneConfig(method=method)
    full = find_planes(noisy, KINECT, SEED, cfg)
    lean = find_planes(noisy, KINECT, SEED, cfg, pixels=False)
    assert len(full.planes) >= 2 and len(full.pixels) == len(full.planes) and lean.pixels == ()
    assert repr(lean.planes) == repr(full.planes) and repr(lean.rejected) == repr(full.rejected)
    for p, q in zip(full.planes, lean.planes, strict=True):
        assert np.array_equal(p.normal, q.normal) and np.array_equal(p.point, q.point) and p.rms == q.rms


def test_ransac_same_seed_same_planes_other_seed_same_faces() -> None:
    depth, normals, _ = _roof(KINECT, SEED, Z_A, 20.0, (30.0, 45.0))
    noisy = DepthNoise().apply(depth, np.random.default_rng(5))
    a = ransac_planes(noisy, KINECT, SEED, PlaneConfig(seed=1))
    b = ransac_planes(noisy, KINECT, SEED, PlaneConfig(seed=1))
    assert len(a.planes) == len(b.planes) == 2
    for p, q in zip(a.planes, b.planes, strict=True):
        assert np.array_equal(p.normal, q.normal) and np.array_equal(p.point, q.point)
        assert p.inliers == q.inliers
    c = ransac_planes(noisy, KINECT, SEED, PlaneConfig(seed=7))
    assert max(_match(c.planes, normals)) < 2.0


def test_ransac_survives_20_percent_dropouts_and_nans() -> None:
    depth, normals, _ = _roof(KINECT, SEED, Z_A, 20.0, (30.0, 45.0))
    rng = np.random.default_rng(11)
    noisy = DepthNoise().apply(depth, rng)
    holes = rng.random(noisy.shape)
    noisy[holes < 0.20] = 0.0
    noisy[(holes >= 0.20) & (holes < 0.25)] = np.nan
    noisy[(holes >= 0.25) & (holes < 0.26)] = np.inf
    found = ransac_planes(noisy, KINECT, SEED)
    assert len(found.planes) == 2
    assert max(_match(found.planes, normals)) < 2.0
    assert all(np.isfinite(p.point).all() and np.isfinite(p.normal).all() for p in found.planes)


def test_seed_on_invalid_depth_moves_to_the_nearest_to_camera_pixel_close_by() -> None:
    depth, normals, a = _roof(KINECT, SEED, Z_A, 20.0, (30.0, 45.0))
    holed = depth.copy()
    u, v = SEED
    holed[v - 3 : v + 4, u - 2 : u + 3] = 0.0
    holed[v - 3, u - 3] = np.nan
    cfg = PlaneConfig()
    found = ransac_planes(holed, KINECT, SEED, cfg)
    radius = cfg.recentre_px * KINECT.width / cfg.reference_width
    vv, uu = np.nonzero(np.isfinite(holed) & (holed > 0))
    close = (uu - u) ** 2 + (vv - v) ** 2 <= radius**2
    au, av = found.anchor_px
    assert (au - u) ** 2 + (av - v) ** 2 <= radius**2
    assert holed[av, au] == holed[vv[close], uu[close]].min()
    # The nearest-to-camera pixel of a roof lies on its ridge: within a pixel of the ridge line.
    p = KINECT.backproject_pixels(np.array([au]), np.array([av]), np.array([holed[av, au]]))[0]
    ridge = np.cross(normals[0], normals[1])
    ridge /= np.linalg.norm(ridge)
    assert np.linalg.norm(np.cross(p - a, ridge)) < 1.5 * KINECT.pixel_size(Z_A)
    assert max(_match(found.planes, normals)) < 0.05


def test_seed_hole_larger_than_the_recentre_radius_falls_back_to_the_nearest_valid_pixel() -> None:
    depth, normals, _ = _roof(KINECT, SEED, Z_A, 20.0, (30.0, 45.0))
    holed = depth.copy()
    u, v = SEED
    holed[v - 8 : v + 9, u - 8 : u + 9] = 0.0  # every valid pixel is farther than the 6 px radius
    found = ransac_planes(holed, KINECT, SEED)
    vv, uu = np.nonzero(holed > 0)
    au, av = found.anchor_px
    assert (au - u) ** 2 + (av - v) ** 2 == np.min((uu - u) ** 2 + (vv - v) ** 2)
    assert len(found.planes) >= 1 and min(_match(found.planes, normals)) < 0.05


def test_window_without_valid_depth_gives_no_planes() -> None:
    depth = np.zeros((KINECT.height, KINECT.width), np.float32)
    depth[:, :100] = 0.7  # valid only far outside the window
    for fn in (ransac_planes, paper_planes):
        found = fn(depth, KINECT, SEED)
        assert found.planes == () and found.anchor_px is None


def test_mask_restricts_the_support_to_allowed_pixels() -> None:
    depth, normals, a = _roof(KINECT, SEED, Z_A, 0.0, (30.0, 45.0))
    # The true side of each pixel: which face's plane is farther (the visible one).
    pts = KINECT.backproject(depth).reshape(-1, 3)
    on_first = (np.abs((pts - a) @ normals[0]) < 1e-6).reshape(depth.shape)
    found = ransac_planes(depth, KINECT, SEED, mask=on_first)
    assert len(found.planes) == 1
    assert _angle(found.planes[0].normal, normals[0]) < 0.01
    assert np.all(on_first[found.pixels[0][:, 1], found.pixels[0][:, 0]])


def test_plane_tilted_beyond_max_tilt_is_rejected() -> None:
    # A plane tilted 80 deg from the optical axis through the seed's 3-D point.
    a = KINECT.backproject_pixels(np.array([320.0]), np.array([240.0]), np.array([Z_A]))[0]
    n = np.array([math.sin(math.radians(80.0)), 0.0, -math.cos(math.radians(80.0))])
    depth = _plane_depth(KINECT, n, a).astype(np.float32)
    cfg = PlaneConfig(depth_window_grid=None)
    found = ransac_planes(depth, KINECT, (320, 240), cfg)
    assert found.planes == ()
    assert [r for _, r in found.rejected] == ["too_tilted"]
    assert _angle(found.rejected[0][0].normal, n) < 0.05
    loose = ransac_planes(depth, KINECT, (320, 240), PlaneConfig(depth_window_grid=None, max_tilt_deg=85.0))
    assert len(loose.planes) == 1


def test_plane_whose_normal_points_away_from_the_optical_axis_is_rejected() -> None:
    # Near the left image border a plane can face the camera centre while its normal makes more than 90 deg
    # with the optical axis: facing it would mean turning the camera backwards.
    seed = (15, 240)
    a = KINECT.backproject_pixels(np.array([15.0]), np.array([240.0]), np.array([Z_A]))[0]
    n = np.array([math.sin(math.radians(100.0)), 0.0, -math.cos(math.radians(100.0))])
    assert n @ a < 0 and n[2] > 0
    depth = _plane_depth(KINECT, n, a).astype(np.float32)
    found = ransac_planes(depth, KINECT, seed, PlaneConfig(depth_window_grid=None, max_tilt_deg=90.0))
    assert found.planes == ()
    assert [r for _, r in found.rejected] == ["faces_away"]


def test_planes_do_not_depend_on_the_image_resolution() -> None:
    box = Box((0.10, 0.06, 0.03), (0.0, 0.0, 0.05), rot("y", -35.0))
    scene = Scene((box,))
    pose = top_down_pose(0.6)
    true = face_normals(box) @ pose[:3, :3]  # world -> camera frame
    results = []
    for cam in (Camera.from_fov(320, 240, 57), KINECT):
        r = render(scene, cam, pose)
        z = np.where(r.labels == 0, r.depth, np.inf)
        v, u = np.unravel_index(int(np.argmin(z)), z.shape)
        results.append(find_planes(r.depth, cam, (int(u), int(v))))
    lo, hi = results
    assert len(lo.planes) == len(hi.planes) == 2
    for p, q in zip(lo.planes, hi.planes, strict=True):
        assert _angle(p.normal, q.normal) < 1.0
        assert min(_angle(p.normal, t) for t in true) < 1.0
        assert q.inliers / p.inliers == pytest.approx(4.0, rel=0.2)  # 4x the pixels at twice the width


# -------------------------------------------------------------------------------------------- helpers
def test_fit_plane_recovers_a_noisy_plane_and_faces_the_camera() -> None:
    rng = np.random.default_rng(0)
    n_true = np.array([0.3, -0.2, -1.0])
    n_true /= np.linalg.norm(n_true)
    e1 = np.cross(n_true, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n_true, e1)
    c_true = np.array([0.05, 0.02, 0.7])
    ab = rng.uniform(-0.03, 0.03, size=(500, 2))
    pts = c_true + ab[:, :1] * e1 + ab[:, 1:] * e2 + rng.normal(0.0, 0.001, size=(500, 1)) * n_true
    n, c, rms = fit_plane(pts)
    assert _angle(n, n_true) < 1.0
    assert n @ c < 0
    assert abs((c - c_true) @ n_true) < 3e-4
    assert rms == pytest.approx(0.001, rel=0.15)


def test_fit_plane_is_exact_on_a_noiseless_plane_far_from_the_camera() -> None:
    # 5 m away, 2 cm across: raw second moments would cancel ~10 of 16 digits; the fit must not.
    n_true = np.array([0.2, -0.1, -1.0]) / math.sqrt(1.05)
    e1 = np.cross(n_true, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n_true, e1)
    ab = np.random.default_rng(1).uniform(-0.01, 0.01, size=(300, 2))
    c_true = np.array([0.3, -0.2, 5.0])
    n, c, rms = fit_plane(c_true + ab[:, :1] * e1 + ab[:, 1:] * e2)
    assert _angle(n, n_true) < 1e-6
    assert abs((c - c_true) @ n_true) < 1e-12 and rms < 1e-12


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


@pytest.mark.parametrize(
    "eigenvalues",
    [
        (1e-6, 2e-4, 5e-4),  # a noisy planar patch: noise^2 << in-plane spread^2
        (0.0, 1e-4, 3e-4),  # noise-free
        (1e-9, 4e-4, 4e-4),  # an isotropic patch: the two large eigenvalues coincide
        (1e-30, 1e-26, 1e-25),  # tiny units
        (1e-6, 3e-6, 3e-4),  # an elongated patch (a 6 mm x 6 cm strip): the two small ones are close
        (1e-5, 1e-2, 1e7),  # extremely elongated
    ],
)
def test_closed_form_eigenvector_is_the_smallest_eigendirection(
    eigenvalues: tuple[float, float, float],
) -> None:
    rng = np.random.default_rng(7)
    lo, mid, hi = eigenvalues
    tol = 1e-13 * hi / (mid - lo) + 1e-14  # rad: rounding of |A| against the gap
    for _ in range(50):
        rot = _rotation(rng)
        a = rot @ np.diag(eigenvalues) @ rot.T
        n = np.array(_smallest_eigvec(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2]))
        assert abs(float(np.linalg.norm(n)) - 1.0) < 1e-12
        assert float(np.linalg.norm(np.cross(n, rot[:, 0]))) < tol  # sin of the angle: exact when small


def test_closed_form_eigenvector_of_a_multiple_of_the_identity_is_a_unit_vector() -> None:
    n = np.array(_smallest_eigvec(2.0, 0.0, 0.0, 2.0, 0.0, 2.0))
    assert abs(float(np.linalg.norm(n)) - 1.0) < 1e-12


@pytest.mark.parametrize("n", [1, 3, 2517, 3 * 2**30, 2**32 - 5, 2**32])
@pytest.mark.parametrize("t", [0, 1, 63, 64])
def test_cached_draws_equal_the_numpy_generator_stream(n: int, t: int) -> None:
    # The random triangles must be exactly those of numpy.random.default_rng(seed): integers, then doubles
    # (3 * 2^30 and 2^32 - 5 make Lemire's method reject often, exercising the exact replay).
    for seed in range(5):
        rng = np.random.default_rng(seed)
        k, u = _draws(seed, n, t, 4 * t + 1)
        np.testing.assert_array_equal(k, rng.integers(0, n, size=t))
        np.testing.assert_array_equal(u, rng.random(4 * t + 1))


def test_window_points_are_the_back_projected_window_pixels() -> None:
    # The roof's window: |du|, |dv| < window_px * scale, valid, within depth_window_grid of A's depth.
    depth, _, _ = _roof(KINECT, SEED, Z_A, 20.0, (30.0, 45.0))
    depth[SEED[1] + 5, SEED[0] - 7] = 0.0  # one invalid pixel in the window
    cfg = PlaneConfig()
    scale = KINECT.width / cfg.reference_width
    grid = Z_A / math.sqrt(KINECT.fx * KINECT.fy) * scale
    v, u = np.mgrid[0 : KINECT.height, 0 : KINECT.width]
    expect = (
        (np.abs(u - SEED[0]) < cfg.window_px * scale)
        & (np.abs(v - SEED[1]) < cfg.window_px * scale)
        & (depth > 0)
        & (np.abs(depth - Z_A) < cfg.depth_window_grid * grid)
    )
    points, pixels = window_points(depth, KINECT, SEED, cfg)
    assert {(int(a), int(b)) for a, b in pixels} == set(zip(u[expect].tolist(), v[expect].tolist(), strict=True))
    z = depth[pixels[:, 1], pixels[:, 0]]
    np.testing.assert_allclose(points, KINECT.backproject_pixels(pixels[:, 0], pixels[:, 1], z), atol=1e-12)
    # Every inlier find_planes reports is one of these points; a mask removes points.
    found = find_planes(depth, KINECT, SEED, cfg)
    window = {(int(a), int(b)) for a, b in pixels}
    assert all({(int(a), int(b)) for a, b in px} <= window for px in found.pixels)
    left = u < SEED[0]
    _, masked = window_points(depth, KINECT, SEED, cfg, mask=left | (u == SEED[0]))
    assert np.all(masked[:, 0] <= SEED[0]) and 0 < len(masked) < len(pixels)


def test_window_points_without_valid_depth_is_none() -> None:
    assert window_points(np.zeros((KINECT.height, KINECT.width), np.float32), KINECT, SEED) is None


@pytest.mark.parametrize("scale", [1e-30, 1e-6, 1e6, 1e30])
def test_tiny_and_huge_depth_scales_give_valid_planes_without_warnings(scale: float) -> None:
    # Nonsense units must not overflow or underflow: the inlier threshold (metric Kinect noise) then
    # swallows or splits the window, but every plane is a valid, camera-facing plane of the points.
    depth, _, _ = _roof(KINECT, SEED, Z_A, 20.0, (30.0, 45.0))
    scaled = depth.astype(np.float64) * scale
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for method in ("ransac", "paper"):
            found = find_planes(scaled, KINECT, SEED, PlaneConfig(method=method))
            assert len(found.planes) >= 1
            for p in found.planes:
                assert abs(float(np.linalg.norm(p.normal)) - 1.0) < 1e-9 and float(p.normal @ p.point) < 0
                assert np.all(np.isfinite(p.point)) and math.isfinite(p.rms)
                assert np.linalg.norm(p.point - found.anchor) < 0.1 * scale  # in the window around A


def test_bad_inputs_raise_input_error() -> None:
    depth = np.full((KINECT.height, KINECT.width), 0.6, np.float32)
    with pytest.raises(InputError):
        find_planes(depth[:100], KINECT, SEED)
    with pytest.raises(InputError):
        find_planes(depth, KINECT, (640, 10))
    with pytest.raises(InputError):
        find_planes(depth, KINECT, SEED, mask=np.ones((10, 10), bool))
    with pytest.raises(InputError):
        PlaneConfig(window_px=0)
    with pytest.raises(InputError):
        PlaneConfig(method="hough")  # type: ignore[arg-type]
    with pytest.raises(InputError):
        PlaneConfig(max_tilt_deg=120.0)
    with pytest.raises(InputError):
        fit_plane(np.zeros((2, 3)))
