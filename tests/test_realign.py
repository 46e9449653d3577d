"""End tool realignment (paper 3.2): the new pose is checked against the ray-cast scene's true faces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.errors import InputError
from graspalign.planes import PlaneConfig, find_planes
from graspalign.realign import look_along, realign
from graspalign.synthetic import (
    Box,
    DepthNoise,
    Prism,
    Rendering,
    Scene,
    face_normals,
    render,
    rot,
    to_camera,
    top_down_pose,
)

KINECT = Camera.from_fov(640, 480, 57)
# Odd size: the principal point is a pixel centre, so the new optical axis is the ray of one pixel.
ODD = Camera(641, 481, 580.0, 580.0, 320.0, 240.0)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))


def _leaning_box(theta_deg: float) -> tuple[Scene, Box, np.ndarray]:
    """A 100 x 60 x 30 mm plate rotated ``theta_deg`` about world y, its low edge on the table, leaning on a
    support box; the camera looks straight down from 0.6 m above the plate's centre."""
    th, length, thick = math.radians(theta_deg), 0.10, 0.03
    ax_x = np.array([math.cos(th), 0.0, math.sin(th)])
    ax_z = np.array([-math.sin(th), 0.0, math.cos(th)])
    centre = np.array([-0.04, 0.0, 0.0]) + length / 2 * ax_x + thick / 2 * ax_z
    plate = Box((length, 0.06, thick), tuple(centre), rot("y", -theta_deg))
    hs = 0.6 * length * math.sin(th)  # support height: touches the plate's bottom face
    x_edge = -0.04 + hs / math.tan(th)
    support = Box((0.06, 0.08, hs), (x_edge + 0.03, 0.0, hs / 2))
    return Scene((plate, support)), plate, top_down_pose(0.6, x=float(centre[0]))


def _z_min_pixel(rendering: Rendering, label: int) -> tuple[int, int]:
    """The paper's seed A: the object's pixel nearest to the camera in the exact depth."""
    z = np.where(rendering.labels == label, rendering.exact_depth, np.inf)
    v, u = np.unravel_index(int(np.argmin(z)), z.shape)
    return int(u), int(v)


def _true_normals(shape: Box | Prism, pose: np.ndarray) -> np.ndarray:
    """Outward face normals (F, 3) in the camera frame."""
    return face_normals(shape) @ pose[:3, :3]


def _assert_rigid(pose: np.ndarray) -> None:
    r = pose[:3, :3]
    assert pose.shape == (4, 4)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(pose[3], [0.0, 0.0, 0.0, 1.0])


# --------------------------------------------------------------------------------------- tilted box
@pytest.mark.parametrize(("theta_deg", "noise_seed"), [(25.0, 0), (32.0, 1), (40.0, 2)])
def test_tilted_box_realignment_faces_a_true_face(theta_deg: float, noise_seed: int) -> None:
    scene, plate, pose = _leaning_box(theta_deg)
    r = render(scene, KINECT, pose, noise=DepthNoise(), rng=noise_seed)
    seed = _z_min_pixel(r, 0)
    res = realign(r.depth, KINECT, seed)
    assert res is not None
    true = _true_normals(plate, pose)
    k = int(np.argmin([_angle(res.plane.normal, t) for t in true]))
    assert _angle(res.plane.normal, true[k]) < 4.0
    z_new = res.camera_pose[:3, 2]
    assert _angle(z_new, -true[k]) < 2.0
    assert _angle(z_new, -res.plane.normal) < 1e-6
    _assert_rigid(res.camera_pose)
    # Default standoff: the current camera's distance to the plane's centroid, along the new axis.
    dist = float(np.linalg.norm(res.plane.point))
    offset = res.plane.point - res.camera_pose[:3, 3]
    assert np.linalg.norm(offset) == pytest.approx(dist, abs=1e-9)
    assert _angle(offset, z_new) < 1e-6
    assert res.tilt_deg == pytest.approx(_angle(np.array([0.0, 0.0, 1.0]), z_new), abs=1e-9)
    assert res.tilt_deg >= 5.0
    assert res.candidates[0] is res.plane


def test_realigned_camera_sees_the_chosen_face_head_on_at_the_standoff() -> None:
    scene, _, pose = _leaning_box(30.0)
    r = render(scene, KINECT, pose, noise=DepthNoise(), rng=4)
    res = realign(r.depth, KINECT, _z_min_pixel(r, 0), standoff=0.45)
    assert res is not None
    offset = res.plane.point - res.camera_pose[:3, 3]
    assert np.linalg.norm(offset) == pytest.approx(0.45, abs=1e-9)
    # Render the scene from the new pose: the central ray hits the plate at the standoff, head-on.
    new_pose = pose @ res.camera_pose
    view = render(scene, ODD, new_pose)
    assert view.labels[240, 320] == 0
    assert view.depth[240, 320] == pytest.approx(0.45, abs=0.003)
    n_cam = view.normals[240, 320].astype(np.float64) @ new_pose[:3, :3]
    assert _angle(n_cam, np.array([0.0, 0.0, -1.0])) < 2.0


def test_new_camera_keeps_its_x_axis_closest_to_the_old_one() -> None:
    scene, _, pose = _leaning_box(35.0)
    # A yawed camera: the plate's slope is then diagonal in the image and the roll choice matters.
    yawed = pose.copy()
    yawed[:3, :3] = rot("z", 30.0) @ pose[:3, :3]
    r = render(scene, KINECT, yawed, noise=DepthNoise(), rng=6)
    res = realign(r.depth, KINECT, _z_min_pixel(r, 0))
    assert res is not None
    z_new = res.camera_pose[:3, 2]
    x_old = np.array([1.0, 0.0, 0.0])
    proj = x_old - (x_old @ z_new) * z_new  # the closest unit vector to x_old that is perpendicular to z_new
    np.testing.assert_allclose(res.camera_pose[:3, 0], proj / np.linalg.norm(proj), atol=1e-12)
    # Any other roll about z_new moves x further from the old x axis.
    for roll in (-5.0, 5.0):
        c, s = math.cos(math.radians(roll)), math.sin(math.radians(roll))
        x_rolled = c * res.camera_pose[:3, 0] + s * res.camera_pose[:3, 1]
        assert x_rolled @ x_old < res.camera_pose[:3, 0] @ x_old


def test_same_seed_gives_the_same_realignment() -> None:
    scene, _, pose = _leaning_box(30.0)
    r = render(scene, KINECT, pose, noise=DepthNoise(), rng=8)
    seed = _z_min_pixel(r, 0)
    a = realign(r.depth, KINECT, seed, PlaneConfig(seed=3))
    b = realign(r.depth, KINECT, seed, PlaneConfig(seed=3))
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.camera_pose, b.camera_pose)
    assert [p.inliers for p in a.candidates] == [p.inliers for p in b.candidates]


def test_realignment_survives_20_percent_dropouts_and_nans() -> None:
    scene, plate, pose = _leaning_box(32.0)
    r = render(scene, KINECT, pose, noise=DepthNoise(), rng=9)
    depth = r.depth.copy()
    holes = np.random.default_rng(10).random(depth.shape)
    depth[holes < 0.20] = 0.0
    depth[(holes >= 0.20) & (holes < 0.24)] = np.nan
    res = realign(depth, KINECT, _z_min_pixel(r, 0))
    assert res is not None
    true = _true_normals(plate, pose)
    assert min(_angle(res.plane.normal, t) for t in true) < 4.0
    assert min(_angle(res.camera_pose[:3, 2], -t) for t in true) < 2.0


def test_seed_on_invalid_depth_uses_the_nearest_valid_pixel() -> None:
    scene, plate, pose = _leaning_box(30.0)
    r = render(scene, KINECT, pose, noise=DepthNoise(), rng=12)
    u, v = _z_min_pixel(r, 0)
    depth = r.depth.copy()
    depth[v - 2 : v + 3, u - 2 : u + 3] = 0.0
    res = realign(depth, KINECT, (u, v))
    assert res is not None
    assert min(_angle(res.plane.normal, t) for t in _true_normals(plate, pose)) < 4.0
    blank = np.zeros_like(depth)
    assert realign(blank, KINECT, (u, v)) is None


def test_surface_mask_limits_the_choice_to_the_masked_face() -> None:
    scene, plate, pose = _leaning_box(30.0)
    r = render(scene, KINECT, pose, noise=DepthNoise(), rng=13)
    true = _true_normals(plate, pose)
    top = true[2]  # the plate's +z face
    n_cam = r.normals.astype(np.float64) @ pose[:3, :3]
    on_top = (r.labels == 0) & (n_cam @ top > 0.999)
    res = realign(r.depth, KINECT, _z_min_pixel(r, 0), surface_mask=on_top)
    assert res is not None
    assert all(_angle(p.normal, top) < 4.0 for p in res.candidates)


# ----------------------------------------------------------------------------------------- prism
@pytest.mark.parametrize(
    "polygon",
    [
        [(-0.03, 0.0), (0.03, 0.0), (0.0, 0.03 * math.sqrt(3.0))],  # equilateral: faces sloped 60 deg
        [(-0.045, 0.0), (0.045, 0.0), (0.0, 0.026)],  # low roof: faces sloped 30 deg
    ],
)
def test_lying_prism_from_above_gives_the_two_sloped_faces(polygon: list[tuple[float, float]]) -> None:
    prism = Prism.lying(polygon, 0.10, yaw_deg=15.0)
    pose = top_down_pose(0.6)
    r = render(Scene((prism,)), KINECT, pose, noise=DepthNoise(), rng=2)
    res = realign(r.depth, KINECT, _z_min_pixel(r, 0))
    assert res is not None
    true = _true_normals(prism, pose)
    sloped = [t for t in true if 1e-3 < -t[2] < 0.999]  # neither the end caps nor the bottom
    assert len(sloped) == 2
    assert len(res.candidates) >= 2
    best = [int(np.argmin([_angle(p.normal, t) for t in sloped])) for p in res.candidates[:2]]
    assert sorted(best) == [0, 1]
    for p, k in zip(res.candidates[:2], best, strict=True):
        assert _angle(p.normal, sloped[k]) < 4.0


# -------------------------------------------------------------------------------------- flat box top
def test_flat_box_top_facing_the_camera_gives_no_realignment() -> None:
    box = Box.on_table((0.06, 0.04, 0.05), yaw_deg=20.0)
    pose = top_down_pose(0.6)
    r = render(Scene((box,)), KINECT, pose, noise=DepthNoise(), rng=3)
    centre = KINECT.project(to_camera(np.array([0.0, 0.0, 0.05]), pose))
    seed = (round(float(centre[0])), round(float(centre[1])))
    # Documented behaviour: the only plane is the faced top, so there is nothing new to look at.
    assert realign(r.depth, KINECT, seed) is None
    # It is the tilt rule that excludes it: allowed, the top face is found and faced again.
    same = realign(r.depth, KINECT, seed, min_tilt_deg=0.0)
    assert same is not None
    assert _angle(same.plane.normal, np.array([0.0, 0.0, -1.0])) < 2.0
    assert same.tilt_deg < 5.0


def test_paper_method_faces_the_largest_cluster() -> None:
    # Noise-free roof: the steeper face loses pixels to the eq. (3) depth limit, so the gentle face wins.
    scene = Scene((Prism.lying([(-0.06, 0.0), (0.03, 0.0), (0.0, 0.03)], 0.10),))
    pose = top_down_pose(0.6)
    r = render(scene, KINECT, pose)
    seed = _z_min_pixel(r, 0)
    cfg = PlaneConfig(method="paper")
    res = realign(r.depth, KINECT, seed, cfg)
    assert res is not None
    true = _true_normals(scene.shapes[0], pose)
    gentle = true[int(np.argmin([_angle(t, np.array([0.0, 0.0, -1.0])) if -t[2] < 0.999 else 180.0 for t in true]))]
    assert _angle(res.plane.normal, gentle) < 0.5
    assert res.plane.inliers == max(p.inliers for p in find_planes(r.depth, KINECT, seed, cfg).planes)


# ---------------------------------------------------------------------------------------- look_along
def test_look_along_places_the_camera_on_the_normal_side_at_the_standoff() -> None:
    n = np.array([0.2, -0.3, -0.9])
    p = np.array([0.05, -0.02, 0.55])
    pose = look_along(n, p, 0.4, up_hint=np.array([0.0, -1.0, 0.0]))
    _assert_rigid(pose)
    n_hat = n / np.linalg.norm(n)
    np.testing.assert_allclose(pose[:3, 2], -n_hat, atol=1e-12)
    np.testing.assert_allclose(pose[:3, 3], p + 0.4 * n_hat, atol=1e-12)
    up = np.array([0.0, -1.0, 0.0]) - (np.array([0.0, -1.0, 0.0]) @ n_hat) * n_hat
    np.testing.assert_allclose(-pose[:3, 1], up / np.linalg.norm(up), atol=1e-12)


def test_look_along_rejects_degenerate_input() -> None:
    with pytest.raises(InputError):
        look_along(np.array([0.0, 0.0, -1.0]), np.zeros(3), 0.3, np.array([0.0, 0.0, 1.0]))
    with pytest.raises(InputError):
        look_along(np.zeros(3), np.zeros(3), 0.3, np.array([0.0, 1.0, 0.0]))
    with pytest.raises(InputError):
        look_along(np.array([0.0, 0.0, -1.0]), np.zeros(3), 0.0, np.array([0.0, 1.0, 0.0]))


def test_look_along_rejects_non_finite_or_misshaped_vectors() -> None:
    good = np.array([0.0, 0.0, -1.0])
    for bad in (
        np.array([np.nan, 0.0, -1.0]),
        np.array([0.0, np.inf, -1.0]),
        np.zeros(2),
        [[0.0, 0.0, -1.0]],
    ):
        with pytest.raises(InputError):
            look_along(bad, np.zeros(3), 0.3, np.array([0.0, -1.0, 0.0]))  # type: ignore[arg-type]
        with pytest.raises(InputError):
            look_along(good, bad, 0.3, np.array([0.0, -1.0, 0.0]))  # type: ignore[arg-type]
    with pytest.raises(InputError):
        look_along(good, np.zeros(3), float("nan"), np.array([0.0, -1.0, 0.0]))


def test_realign_rejects_bad_options() -> None:
    depth = np.full((KINECT.height, KINECT.width), 0.6, np.float32)
    with pytest.raises(InputError):
        realign(depth, KINECT, (320, 240), min_tilt_deg=-1.0)
    with pytest.raises(InputError):
        realign(depth, KINECT, (320, 240), min_tilt_deg=80.0)  # above max_tilt_deg 75
    with pytest.raises(InputError):
        realign(depth, KINECT, (320, 240), standoff=-0.2)
    with pytest.raises(InputError):
        realign(depth[:, :10], KINECT, (320, 240))
