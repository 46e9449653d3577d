"""Ground-truth renderer: every expectation below is derived by hand from the scene geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.errors import InputError
from graspalign.synthetic import (
    Box,
    Cylinder,
    DepthNoise,
    Prism,
    Scene,
    box_top_corners,
    demo_scenes,
    face_normals,
    look_at_pose,
    regular_polygon,
    render,
    rot,
    to_camera,
    to_world,
    top_down_pose,
    top_z,
)

KINECT = Camera.from_fov(640, 480, 57)
# Odd size: the principal point falls on a pixel centre, so the central ray is a pixel.
ODD = Camera(641, 481, 600.0, 600.0, 320.0, 240.0)


def _rx(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _down_pose(h: float, tilt_x_deg: float = 0.0) -> np.ndarray:
    """Hand-built top-down pose tilted about world x, pivoting about the world origin."""
    R = _rx(tilt_x_deg) @ np.diag([1.0, -1.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = R @ np.array([0.0, 0.0, -h])  # camera at distance h from the origin, looking at it
    return T


def _world_points(r, cam: Camera) -> np.ndarray:
    """World points (H, W, 3) of the rendered depth, by the camera model and the rendering's pose."""
    p = cam.backproject(r.depth.astype(np.float64))
    T = r.T_world_cam
    return p @ T[:3, :3].T + T[:3, 3]


def _shoelace(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


# -------------------------------------------------------------------------------------------- poses
def test_top_down_pose_matches_optical_convention():
    T = top_down_pose(0.7, x=0.1, y=-0.2)
    np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-15)
    np.testing.assert_allclose(T[:3, 3], [0.1, -0.2, 0.7])
    np.testing.assert_allclose(top_down_pose(0.5, tilt_deg=25.0), _down_pose(0.5, 25.0), atol=1e-12)


def test_tilted_top_down_pose_keeps_looking_at_target():
    for axis in ("x", "y"):
        T = top_down_pose(0.6, x=0.05, y=0.02, tilt_deg=30.0, tilt_axis=axis)
        p = to_camera(np.array([0.05, 0.02, 0.0]), T)
        np.testing.assert_allclose(p, [0.0, 0.0, 0.6], atol=1e-12)
        assert T[2, 3] == pytest.approx(0.6 * math.cos(math.radians(30.0)))


def test_look_at_straight_down_equals_top_down_pose():
    np.testing.assert_allclose(look_at_pose([0, 0, 0.65], [0, 0, 0]), top_down_pose(0.65), atol=1e-12)


def test_look_at_points_optical_axis_at_target_with_up_hint_up_in_image():
    T = look_at_pose([0.3, -0.4, 0.5], [0.0, 0.1, 0.0], up_hint=(0, 0, 1))
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    d = np.array([0.0, 0.1, 0.0]) - np.array([0.3, -0.4, 0.5])
    np.testing.assert_allclose(to_camera(np.array([0.0, 0.1, 0.0]), T), [0, 0, np.linalg.norm(d)], atol=1e-12)
    assert R[2, 1] < 0  # optical y (image down) has a negative world z component
    assert abs(R[2, 0]) < 1e-12  # no roll: image x stays horizontal


def test_to_camera_and_to_world_are_inverse():
    rng = np.random.default_rng(3)
    T = look_at_pose([0.2, 0.1, 0.6], [0.0, 0.0, 0.0])
    p = rng.normal(size=(10, 3))
    np.testing.assert_allclose(to_world(to_camera(p, T), T), p, atol=1e-12)


# -------------------------------------------------------------------------------------------- table
def test_table_depth_under_straight_down_camera_is_height_above_table():
    r = render(Scene((), table_height=0.05), KINECT, top_down_pose(0.7))
    np.testing.assert_allclose(r.depth, 0.65, atol=1e-7)
    assert np.all(r.labels == -1)
    np.testing.assert_allclose(r.normals[..., 2], 1.0)


def test_tilted_table_depth_matches_analytic_plane_depth():
    # Camera 0.6 m from the origin, tilted 25 deg about x; table at z = 0.02.
    th = math.radians(25.0)
    r = render(Scene((), table_height=0.02), ODD, top_down_pose(0.6, tilt_deg=25.0))
    h_perp = 0.6 * math.cos(th) - 0.02  # camera height above the table plane
    # Up in the camera frame is (0, -sin th, -cos th): a ray (x, y, 1) meets the plane at z = h / (c + s y).
    for u, v in [(320, 240), (0, 0), (640, 480), (100, 400), (600, 30)]:
        y = (v - ODD.cy) / ODD.fy
        assert r.depth[v, u] == pytest.approx(h_perp / (math.cos(th) + math.sin(th) * y), abs=1e-6)
    pts = _world_points(r, ODD)
    np.testing.assert_allclose(pts[..., 2], 0.02, atol=2e-7)


def test_finite_table_ends_at_its_edges():
    scene = Scene((), table_size=(0.2, 0.1), table_centre=(0.05, 0.0))
    r = render(scene, ODD, top_down_pose(0.5))
    # World x maps to u = cx + fx x / 0.5; world y to v = cy - fy y / 0.5.
    for x, y, inside in [(0.05, 0.0, True), (0.14, 0.04, True), (0.16, 0.0, False), (0.05, 0.06, False)]:
        u, v = round(ODD.cx + ODD.fx * x / 0.5), round(ODD.cy - ODD.fy * y / 0.5)
        assert (r.labels[v, u] == -1) == inside
        assert (r.depth[v, u] > 0) == inside


def test_nothing_hit_gives_zero_depth_and_label_minus_two():
    r = render(Scene((), table=False), KINECT, top_down_pose(0.5))
    assert np.all(r.depth == 0) and np.all(r.labels == -2) and np.all(r.normals == 0)


# ----------------------------------------------------------------------------------------------- box
def test_box_top_face_depth_is_camera_height_minus_box_height():
    box = Box.on_table((0.06, 0.04, 0.05), yaw_deg=20.0)
    r = render(Scene((box,)), KINECT, top_down_pose(0.65))
    top = r.labels == 0
    assert top.sum() > 1000
    np.testing.assert_allclose(r.depth[top], 0.60, atol=1e-7)
    np.testing.assert_allclose(r.normals[top], np.broadcast_to([0, 0, 1.0], (top.sum(), 3)), atol=1e-6)


def test_box_top_label_area_matches_projected_polygon_area():
    H, sx, sy, sz, yaw = 0.65, 0.07, 0.045, 0.05, math.radians(20.0)
    x0, y0 = 0.06, -0.04  # off-centre: the side faces are visible too
    box = Box.on_table((sx, sy, sz), x0, y0, 20.0)
    r = render(Scene((box,)), KINECT, top_down_pose(H))
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array(
        [
            [x0 + c * a - s * b, y0 + s * a + c * b]
            for a, b in [(-sx / 2, -sy / 2), (sx / 2, -sy / 2), (sx / 2, sy / 2), (-sx / 2, sy / 2)]
        ]
    )
    uv = np.stack(
        [KINECT.cx + KINECT.fx * corners[:, 0] / (H - sz), KINECT.cy - KINECT.fy * corners[:, 1] / (H - sz)], axis=1
    )
    top = (r.labels == 0) & (np.abs(r.depth - (H - sz)) < 1e-6)
    assert (r.labels == 0).sum() > top.sum()  # side faces seen
    assert top.sum() == pytest.approx(_shoelace(uv), rel=0.02)


def test_box_top_corners_are_yawed_rectangle_corners():
    box = Box.on_table((0.08, 0.02, 0.03), 0.1, 0.2, 30.0)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    expected = {
        (round(0.1 + c * a - s * b, 9), round(0.2 + s * a + c * b, 9)) for a in (-0.04, 0.04) for b in (-0.01, 0.01)
    }
    got = box_top_corners(box)
    assert got.shape == (4, 2)
    assert {(round(x, 9), round(y, 9)) for x, y in got} == expected
    assert top_z(box) == pytest.approx(0.03)


def test_box_top_corners_of_box_on_its_side_use_the_upward_face():
    # Rotate 90 deg about x: the shape's y axis points down, so the shape -y face is on top.
    box = Box((0.1, 0.04, 0.06), (0.0, 0.0, 0.02), rot("x", 90.0))
    got = box_top_corners(box)
    assert sorted(np.round(got[:, 0], 9)) == [-0.05, -0.05, 0.05, 0.05]
    assert sorted(np.round(got[:, 1], 9)) == [-0.03, -0.03, 0.03, 0.03]
    assert top_z(box) == pytest.approx(0.04)


def test_rotated_box_corners_project_onto_label_boundary():
    box = Box.on_table((0.08, 0.05, 0.04), 0.02, -0.01, 35.0)
    T = _down_pose(0.6, tilt_x_deg=15.0)
    r = render(Scene((box,)), KINECT, T)
    yaw = math.radians(35.0)
    c, s = math.cos(yaw), math.sin(yaw)
    centre = np.array([0.02, -0.01, 0.04])
    for a, b in [(-0.04, -0.025), (0.04, -0.025), (0.04, 0.025), (-0.04, 0.025)]:
        corner = centre + np.array([c * a - s * b, s * a + c * b, 0.0])
        toward = (centre - corner) / np.linalg.norm(centre - corner)
        for off, expect_box in [(0.003, True), (-0.003, False)]:
            p = corner + off * toward  # 3 mm inside / outside the top face along its diagonal
            pc = (p - T[:3, 3]) @ T[:3, :3]
            u, v = KINECT.fx * pc[0] / pc[2] + KINECT.cx, KINECT.fy * pc[1] / pc[2] + KINECT.cy
            label = r.labels[round(v), round(u)]
            if expect_box:
                assert label == 0
                assert r.depth[round(v), round(u)] == pytest.approx(pc[2], abs=2e-4)
            else:  # outside the top face the ray sees the table, or a side face below the corner
                assert label == -1 or r.depth[round(v), round(u)] > pc[2] + 1e-4


@pytest.mark.parametrize(
    "shape",
    [
        Box((0.06, 0.04, 0.05), (0.03, -0.02, 0.05), rot("z", 25) @ rot("x", 30) @ rot("y", 10)),
        Prism(tuple(map(tuple, regular_polygon(6, 0.03))), 0.05, (-0.02, 0.01, 0.05), rot("x", 40) @ rot("z", 5)),
    ],
)
def test_hits_on_rotated_polyhedron_lie_on_its_surface_with_matching_normals(shape):
    cam = KINECT.scaled(0.5)
    r = render(Scene((shape,), table=False), cam, _down_pose(0.5, 20.0))
    hit = r.labels == 0
    assert hit.sum() > 200
    local = (_world_points(r, cam)[hit] - np.array(shape.centre)) @ np.array(shape.rotation)
    nrm = r.normals[hit] @ np.array(shape.rotation)  # shape-frame normals
    if isinstance(shape, Box):
        half = np.array(shape.size) / 2
        ratio = np.abs(local) / half
        assert np.all(ratio <= 1 + 1e-5)
        on_face = np.argmax(ratio, axis=1)
        assert np.all(np.isclose(ratio.max(axis=1), 1.0, atol=1e-5))
        expected = np.zeros_like(local)
        expected[np.arange(len(local)), on_face] = np.sign(local[np.arange(len(local)), on_face])
    else:
        poly = np.asarray(shape.polygon)
        e = np.roll(poly, -1, axis=0) - poly
        n2 = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]
        if np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - poly[:, 1] * np.roll(poly[:, 0], -1)) < 0:
            n2 = -n2
        planes = np.vstack([np.hstack([n2, np.zeros((6, 1))]), [[0, 0, 1], [0, 0, -1]]])
        offs = np.concatenate([np.einsum("ij,ij->i", n2, poly), [0.025, 0.025]])
        sd = local @ planes.T - offs  # signed distances, <= 0 inside
        assert np.all(sd <= 1e-5)
        assert np.all(np.abs(sd.max(axis=1)) < 1e-5)
        expected = planes[np.argmax(sd, axis=1)]
    agree = np.einsum("ij,ij->i", nrm, expected) > 0.999
    assert agree.mean() > 0.98  # pixels exactly on an edge may report the neighbouring face


def test_face_normals_of_yawed_box_and_prism():
    n = face_normals(Box.on_table((0.1, 0.1, 0.1), yaw_deg=90.0))
    np.testing.assert_allclose(n[:3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)
    sq = Prism.upright([(-0.01, -0.01), (0.01, -0.01), (0.01, 0.01), (-0.01, 0.01)], 0.02)
    ns = face_normals(sq)
    np.testing.assert_allclose(ns, [[0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]], atol=1e-12)


# ------------------------------------------------------------------------------------------ cylinder
def test_upright_cylinder_silhouette_is_a_circle_of_projected_radius():
    H, rad, h = 0.65, 0.025, 0.08
    r = render(Scene((Cylinder.upright(rad, h),)), ODD, top_down_pose(H))
    mask = r.labels == 0
    r_px = ODD.fx * rad / (H - h)
    vv, uu = np.nonzero(mask)
    dist = np.hypot(uu - ODD.cx, vv - ODD.cy)
    assert dist.max() == pytest.approx(r_px, abs=1.0)
    assert mask.sum() == pytest.approx(math.pi * r_px**2, rel=0.01)
    np.testing.assert_allclose(r.depth[mask], H - h, atol=1e-7)
    assert top_z(Cylinder.upright(rad, h)) == pytest.approx(h)


def test_lying_cylinder_depth_follows_the_circular_cross_section():
    H, rad = 0.6, 0.03
    cyl = Cylinder.lying(rad, 0.12)  # axis along world x through (0, 0, rad)
    r = render(Scene((cyl,)), ODD, top_down_pose(H))
    assert top_z(cyl) == pytest.approx(2 * rad)
    u = int(ODD.cx)
    for v in range(200, 281, 5):
        ray_y = -(v - ODD.cy) / ODD.fy  # world y per unit depth along this column
        # Ray (t ray_y, H - t) meets y^2 + (z - rad)^2 = rad^2: solve the quadratic for the nearer t.
        a, b, c = ray_y**2 + 1, -2 * (H - rad), (H - rad) ** 2 - rad**2
        disc = b * b - 4 * a * c
        if disc < 0:
            assert r.labels[v, u] == -1
            continue
        assert r.labels[v, u] == 0
        assert r.depth[v, u] == pytest.approx((-b - math.sqrt(disc)) / (2 * a), abs=1e-6)


def test_tilted_cylinder_hits_lie_on_its_surface():
    cyl = Cylinder(0.03, 0.1, (0.01, 0.02, 0.06), rot("x", 50) @ rot("y", 20))
    cam = KINECT.scaled(0.5)
    r = render(Scene((cyl,), table=False), cam, _down_pose(0.5, -15.0))
    hit = r.labels == 0
    assert hit.sum() > 200
    local = (_world_points(r, cam)[hit] - np.array(cyl.centre)) @ np.array(cyl.rotation)
    radial = np.hypot(local[:, 0], local[:, 1])
    on_side = np.abs(radial - 0.03) < 1e-5
    on_cap = np.abs(np.abs(local[:, 2]) - 0.05) < 1e-5
    assert np.all(on_side | on_cap)
    assert np.all(radial <= 0.03 + 1e-5) and np.all(np.abs(local[:, 2]) <= 0.05 + 1e-5)
    assert on_side.sum() > 50 and on_cap.sum() > 50
    n_local = r.normals[hit] @ np.array(cyl.rotation)
    side_n = np.stack([local[:, 0] / radial, local[:, 1] / radial, np.zeros(len(local))], axis=1)
    ok_side = np.einsum("ij,ij->i", n_local[on_side & ~on_cap], side_n[on_side & ~on_cap]) > 0.9999
    ok_cap = np.abs(n_local[on_cap & ~on_side, 2]) > 0.9999
    assert ok_side.all() and ok_cap.all()


def test_nearer_shape_occludes_farther_one():
    low = Box.on_table((0.1, 0.1, 0.02))
    high = Cylinder.upright(0.02, 0.06)
    r = render(Scene((low, high)), ODD, top_down_pose(0.5))
    assert r.labels[240, 320] == 1 and r.depth[240, 320] == pytest.approx(0.44, abs=1e-7)
    u = round(ODD.cx + ODD.fx * 0.04 / 0.48)
    assert r.labels[240, u] == 0 and r.depth[240, u] == pytest.approx(0.48, abs=1e-7)


# -------------------------------------------------------------------------------------------- prisms
def test_lying_triangular_prism_is_a_ridge_with_apex_on_top():
    a = 0.06
    tri = [(-a / 2, 0.0), (a / 2, 0.0), (0.0, a * math.sqrt(3) / 2)]
    prism = Prism.lying(tri, 0.1)  # axis along world x, base on the table
    H = 0.6
    r = render(Scene((prism,)), ODD, top_down_pose(H))
    apex = a * math.sqrt(3) / 2
    assert top_z(prism) == pytest.approx(apex)
    col = int(ODD.cx)
    # Along the central column the depth rises linearly to the ridge: z = apex - sqrt(3) |y|.
    for v in (225, 235, 240, 245, 255):
        yr = -(v - ODD.cy) / ODD.fy
        t = (H - apex) / (1 - math.sqrt(3) * abs(yr))  # solve H - t = apex - sqrt(3) |t yr|
        assert r.labels[v, col] == 0
        assert r.depth[v, col] == pytest.approx(t, abs=1e-6)
    # The footprint spans |y| <= a/2 at the table, seen at the slope edge nearer the camera.
    rows = np.nonzero(r.labels[:, col] == 0)[0]
    half_px = ODD.fy * (a / 2) / H
    assert (rows.max() - rows.min()) / 2 == pytest.approx(half_px, abs=1.0)


def test_upright_hexagonal_prism_top_area():
    R, H, h = 0.03, 0.6, 0.04
    prism = Prism.upright(regular_polygon(6, R), h, yaw_deg=13.0)
    r = render(Scene((prism,)), KINECT, top_down_pose(H))
    area_px = 1.5 * math.sqrt(3) * R**2 * (KINECT.fx / (H - h)) * (KINECT.fy / (H - h))
    assert (r.labels == 0).sum() == pytest.approx(area_px, rel=0.02)


def test_invalid_shapes_are_refused():
    with pytest.raises(InputError):
        Box((0.1, -0.1, 0.1))
    with pytest.raises(InputError):
        Cylinder(0.0, 0.1)
    with pytest.raises(InputError):
        Prism(((0, 0), (1, 1), (2, 2)), 0.1)  # collinear
    with pytest.raises(InputError):
        Prism(((0, 0), (1, 0), (0.2, 0.2), (0, 1)), 0.1)  # non-convex
    with pytest.raises(InputError):
        Box((0.1, 0.1, 0.1), rotation=np.diag([1.0, 1.0, -1.0]))


# ---------------------------------------------------------------------------------------------- noise
def _plane_noise(height: float, noise: DepthNoise, seed: int = 0) -> np.ndarray:
    return render(Scene(()), KINECT, top_down_pose(height), noise=noise, rng=seed).depth


@pytest.mark.parametrize("z", [1.0, 2.0])
def test_noise_std_matches_kinect_axial_model(z):
    d = _plane_noise(z, DepthNoise(quantization=0.0, dropout=0.0, edge_dropout=False))
    expected = 0.0012 + 0.0019 * (z - 0.4) ** 2
    assert np.all(d > 0)
    assert float(np.std(d.astype(np.float64) - z)) == pytest.approx(expected, rel=0.10)
    assert abs(float(np.mean(d)) - z) < 0.1 * expected  # unbiased


def test_noise_scale_multiplies_std():
    d = _plane_noise(1.0, DepthNoise(scale=3.0, quantization=0.0, dropout=0.0, edge_dropout=False))
    assert float(np.std(d.astype(np.float64) - 1.0)) == pytest.approx(3 * 0.001884, rel=0.10)


def test_dropout_fraction_matches_parameter():
    d = _plane_noise(1.0, DepthNoise(dropout=0.05, edge_dropout=False))
    assert float(np.mean(d == 0)) == pytest.approx(0.05, abs=0.003)


def test_quantization_rounds_to_multiples_of_step():
    d = _plane_noise(1.2, DepthNoise(quantization=0.002, dropout=0.0, edge_dropout=False)).astype(np.float64)
    np.testing.assert_allclose(d / 0.002, np.round(d / 0.002), atol=1e-4)
    assert len(np.unique(np.round(d, 6))) > 3


def test_out_of_range_depth_is_invalid():
    assert np.all(_plane_noise(0.3, DepthNoise(dropout=0.0)) == 0)  # nearer than min_range 0.4
    assert np.all(_plane_noise(4.5, DepthNoise(dropout=0.0)) == 0)


def test_edge_dropout_invalidates_far_side_of_depth_jumps_only():
    box = Box.on_table((0.06, 0.06, 0.08))
    noise = DepthNoise(dropout=0.0, edge_width=2, edge_threshold=0.02)
    r = render(Scene((box,)), ODD, top_down_pose(0.65), noise=noise, rng=1)
    obj = r.labels == 0
    assert np.all(r.depth[obj] > 0)  # the nearer side keeps its pixels
    # Table pixels 1-2 px from the box silhouette are shadowed, those 4+ px away are kept.
    from scipy.ndimage import binary_dilation

    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], bool)
    ring1 = binary_dilation(obj, cross) & ~obj
    far = ~binary_dilation(obj, np.ones((9, 9), bool))
    assert np.all(r.depth[ring1] == 0)
    assert np.all(r.depth[far] > 0)


def test_same_seed_same_noise_and_different_seed_differs():
    scene, T = demo_scenes(KINECT)["clutter"]
    a = render(scene, KINECT, T, noise=DepthNoise(), rng=7).depth
    b = render(scene, KINECT, T, noise=DepthNoise(), rng=np.random.default_rng(7)).depth
    c = render(scene, KINECT, T, noise=DepthNoise(), rng=8).depth
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


# ----------------------------------------------------------------------------------------------- demo
def test_demo_scenes_show_every_shape_from_a_top_down_camera():
    scenes = demo_scenes(KINECT)
    assert set(scenes) >= {"box", "cylinder", "clutter", "wide_box", "lying_prism", "tilted_box"}
    assert 5 <= len(scenes["clutter"][0].shapes) <= 6
    for name, (scene, T) in scenes.items():
        assert 0.6 <= T[2, 3] <= 0.7, name
        assert T[:3, 2] @ [0, 0, -1.0] > 0.99, name
        r = render(scene, KINECT, T)
        for i in range(len(scene.shapes)):
            assert (r.labels == i).sum() > 300, (name, i)


def test_tilted_box_leans_thirty_degrees_from_table_onto_support():
    plate, support = demo_scenes(KINECT)["tilted_box"][0].shapes
    v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * np.array(plate.size) / 2
    world = v @ np.array(plate.rotation).T + np.array(plate.centre)
    assert world[:, 2].min() == pytest.approx(0.0, abs=1e-12)  # rests on the table
    long_axis = np.array(plate.rotation)[:, 0]
    assert math.degrees(math.asin(abs(long_axis[2]))) == pytest.approx(30.0)
    assert top_z(support) < top_z(plate)


def test_wide_box_is_wider_than_an_85mm_gripper_both_ways():
    (box,) = demo_scenes(KINECT)["wide_box"][0].shapes
    assert min(box.size[:2]) > 0.085


def test_center_spellings_still_read_the_centre_with_a_deprecation_warning():
    box = Box((0.02, 0.03, 0.04), (0.1, -0.2, 0.3))
    cyl = Cylinder(0.01, 0.05, (0.0, 0.05, 0.025))
    scene = Scene((box,), table_size=(0.4, 0.3), table_centre=(0.05, -0.02))
    with pytest.warns(DeprecationWarning, match="centre"):
        assert box.center == box.centre == (0.1, -0.2, 0.3)
    with pytest.warns(DeprecationWarning, match="centre"):
        assert cyl.center == (0.0, 0.05, 0.025)
    with pytest.warns(DeprecationWarning, match="table_centre"):
        assert scene.table_center == (0.05, -0.02)
