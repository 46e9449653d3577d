"""The simulated Kinect: depth conventions against geometry, backend agreement, hand hiding, noise model."""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import textwrap
import warnings

import cv2
import mujoco
import numpy as np
import pytest
from scipy import ndimage

from graspalign.camera import Camera
from graspalign.errors import InputError
from graspalign.sim import kinect
from graspalign.sim.kinect import KINECT_V1, DepthSensor, KinectNoise, add_camera, apply_noise
from graspalign.sim.physics import GROUP_HAND, GROUP_OBJECT, GROUP_SCENE, new_spec

BOX = mujoco.mjtGeom.mjGEOM_BOX
EGL_OK = kinect._probe_gl("egl") is None
BACKENDS = ["raycast", pytest.param("egl", marks=pytest.mark.skipif(not EGL_OK, reason="no working EGL"))]


# ------------------------------------------------------------------------------------------ geometry helpers


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def look_pose(
    target: np.ndarray, distance: float, tilt_deg: float = 0.0, roll_deg: float = 0.0, yaw_deg: float = 0.0
) -> np.ndarray:
    """T_world_cam of an optical frame looking at ``target``: straight down, then tilted and rolled."""
    R = rot_z(math.radians(yaw_deg)) @ np.diag([1.0, -1.0, -1.0])  # straight down: x = world x, y = -world y
    R = R @ rot_x(math.radians(tilt_deg)) @ rot_z(math.radians(roll_deg))  # tilt, then roll about the axis
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(target, dtype=float) - distance * R[:, 2]
    return T


def world_rays(camera: Camera, T: np.ndarray) -> np.ndarray:
    """(H, W, 3) world directions through the pixel centres, scaled so their optical z is 1."""
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones(u.shape)], axis=-1)
    return d @ T[:3, :3].T


def plane_depth(camera: Camera, T: np.ndarray, z_plane: float) -> tuple[np.ndarray, np.ndarray]:
    """Optical depth of the plane world z = z_plane at each pixel, and the (H, W, 3) hit points."""
    d = world_rays(camera, T)
    s = (z_plane - T[2, 3]) / d[..., 2]
    return s, T[:3, 3] + s[..., None] * d


def scene(*geoms: dict, table_half: float = 1.5) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Table (top at z = 0) plus the given geoms (add_geom keyword dicts) and the Kinect camera."""
    spec = new_spec()
    spec.worldbody.add_geom(type=BOX, size=[table_half, table_half, 0.02], pos=[0, 0, -0.02], group=GROUP_SCENE)
    for g in geoms:
        g = dict(g)
        free = g.pop("free", False)
        parent = spec.worldbody
        if free:
            parent = spec.worldbody.add_body(pos=g.pop("pos"))
            parent.add_freejoint()
        parent.add_geom(**g)
    add_camera(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def box_geom(center, half, yaw_deg=0.0, group=GROUP_OBJECT) -> dict:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot_z(math.radians(yaw_deg)).ravel())
    return {"type": BOX, "size": list(half), "pos": list(center), "quat": quat, "group": group}


CLEAN = KinectNoise.off()
TILTED = look_pose([0.05, -0.03, 0.0], 0.75, tilt_deg=28.0, roll_deg=35.0, yaw_deg=-20.0)
DOWN = look_pose([0.0, 0.0, 0.0], 0.8)


# ---------------------------------------------------------------------------------------- depth conventions


@pytest.mark.parametrize("backend", BACKENDS)
def test_straight_down_view_sees_table_at_camera_height_in_every_pixel(backend: str) -> None:
    model, data = scene()
    with DepthSensor(model, backend=backend, noise=CLEAN) as sensor:
        assert sensor.backend == backend
        depth = sensor.render(data, DOWN)
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    # Optical z, not ray length: the corners (ray length 0.8 / cos 35 deg = 0.98 m) read 0.8 m too.
    for v, u in [(240, 320), (0, 0), (0, 639), (479, 0), (479, 639)]:
        assert depth[v, u] == pytest.approx(0.8, abs=5e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_tilted_rolled_view_of_table_matches_ray_plane_intersection(backend: str) -> None:
    model, data = scene()
    T = look_pose([0.0, 0.0, 0.0], 0.9, tilt_deg=30.0, roll_deg=40.0)
    with DepthSensor(model, backend=backend, noise=CLEAN) as sensor:
        depth = sensor.render(data, T)
    expected, _ = plane_depth(KINECT_V1, T, 0.0)
    assert np.abs(depth - expected).max() < 2e-4
    # From height h, the optical axis tilted 30 deg meets the table at depth h / cos(30 deg); the axis
    # passes between the four centre pixels.
    h = T[2, 3]
    centre = depth[239:241, 319:321].mean()
    assert centre == pytest.approx(h / math.cos(math.radians(30.0)), abs=1e-4)
    assert expected.max() - expected.min() > 0.3  # the check spans a real depth range


@pytest.mark.parametrize("backend", BACKENDS)
def test_box_top_outline_lands_where_its_projected_corners_say(backend: str) -> None:
    center, half, yaw = np.array([0.03, 0.02, 0.04]), np.array([0.06, 0.035, 0.04]), 25.0
    model, data = scene(box_geom(center, half, yaw))
    with DepthSensor(model, backend=backend, noise=CLEAN) as sensor:
        depth = sensor.render(data, TILTED)
    z_top = center[2] + half[2]
    s_top, hit = plane_depth(KINECT_V1, TILTED, z_top)
    local = (hit[..., :2] - center[:2]) @ rot_z(math.radians(yaw))[:2, :2]  # into the box frame
    analytic = np.all(np.abs(local) <= half[:2], axis=-1) & (s_top > 0)
    seen = np.abs(depth - s_top) < 2e-4  # GL depth is good to ~5 um; a side face just below the edge is not
    assert analytic.sum() > 2000
    # Same region up to a 1 px band along the analytic outline.
    assert not np.any(ndimage.binary_erosion(analytic) & ~seen)
    assert not np.any(seen & ~ndimage.binary_dilation(analytic))
    # Each top corner, projected with Camera.project, sits at the corner of the seen region.
    R, t = TILTED[:3, :3], TILTED[:3, 3]
    vs, us = np.nonzero(seen)
    for sx, sy in [(-1, -1), (-1, 1), (1, -1), (1, 1)]:
        corner = center + rot_z(math.radians(yaw)) @ (half * [sx, sy, 1])
        u, v = KINECT_V1.project(R.T @ (corner - t))
        assert np.hypot(us - u, vs - v).min() < 1.5


@pytest.mark.skipif(not EGL_OK, reason="no working EGL")
@pytest.mark.parametrize("pose", [DOWN, TILTED], ids=["straight-down", "tilted-rolled"])
def test_egl_depth_agrees_with_ray_cast_depth(pose: np.ndarray) -> None:
    model, data = scene(
        box_geom([0.08, 0.05, 0.03], [0.05, 0.03, 0.03], yaw_deg=15),
        box_geom([-0.12, -0.06, 0.02], [0.02, 0.06, 0.02], yaw_deg=-40),
        {
            "type": mujoco.mjtGeom.mjGEOM_CYLINDER,
            "size": [0.035, 0.05, 0],
            "pos": [-0.05, 0.1, 0.05],
            "group": GROUP_OBJECT,
        },
        {"type": mujoco.mjtGeom.mjGEOM_SPHERE, "size": [0.04, 0, 0], "pos": [0.1, -0.1, 0.04], "group": GROUP_OBJECT},
    )
    with DepthSensor(model, backend="egl", noise=CLEAN) as gl, DepthSensor(model, backend="raycast", noise=CLEAN) as rc:
        a, b = gl.render(data, pose), rc.render(data, pose)
    valid = (a > 0) & (b > 0)
    assert valid.mean() > 0.99
    span = ndimage.maximum_filter(b, size=3) - ndimage.minimum_filter(b, size=3)
    interior = valid & (span < 0.01)  # away from depth edges
    diff = np.abs(a - b)
    assert np.median(diff[valid]) < 1e-3
    assert np.mean(diff[interior] < 5e-3) > 0.99
    assert (b[valid] < b[valid].max() - 0.03).mean() > 0.02  # the objects are in view


def test_raycast_takes_any_pinhole_camera() -> None:
    cam = Camera(200, 150, fx=180.0, fy=200.0, cx=90.0, cy=80.0)  # non-square pixels, off-centre
    model, data = scene()
    with DepthSensor(model, camera=cam, noise=CLEAN) as sensor:  # auto: no fovy camera fits
        assert sensor.backend == "raycast"
        depth = sensor.render(data, TILTED)
    expected, _ = plane_depth(cam, TILTED, 0.0)
    assert np.abs(depth - expected).max() < 1e-5


@pytest.mark.parametrize("backend", BACKENDS)
def test_hand_geoms_are_invisible_to_the_sensor(backend: str) -> None:
    obstacle = {"center": [0.0, 0.0, 0.5], "half": [0.1, 0.1, 0.02]}  # 0.28 m below the camera at 0.8 m
    hand, _ = scene(box_geom(**obstacle, group=GROUP_HAND))
    control, _ = scene(box_geom(**obstacle, group=GROUP_OBJECT))
    for model, expected in [(hand, 0.8), (control, 0.8 - 0.52)]:
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        with DepthSensor(model, backend=backend, noise=CLEAN) as sensor:
            depth = sensor.render(data, DOWN)
        assert depth[200:280, 280:360] == pytest.approx(expected, abs=1e-4)


@pytest.mark.parametrize("backend", BACKENDS)
def test_rendering_does_not_change_the_physics(backend: str) -> None:
    falling = box_geom([0.0, 0.0, 0.3], [0.03, 0.03, 0.03]) | {"free": True}
    model, data = scene(falling)
    twin = mujoco.MjData(model)
    for d in (data, twin):
        d.qvel[:] = [0.1, -0.2, 0.0, 1.0, 0.5, -0.3]
        mujoco.mj_forward(model, d)
    for _ in range(30):
        mujoco.mj_step(model, data)
        mujoco.mj_step(model, twin)
    qpos, qvel, qacc, time = data.qpos.copy(), data.qvel.copy(), data.qacc.copy(), data.time
    with DepthSensor(model, backend=backend) as sensor:
        sensor.render(data, TILTED, rng=0)
        sensor.render(data, DOWN, rng=1)
    assert np.array_equal(data.qpos, qpos) and np.array_equal(data.qvel, qvel)
    assert np.array_equal(data.qacc, qacc) and data.time == time
    for _ in range(30):
        mujoco.mj_step(model, data)
        mujoco.mj_step(model, twin)
    assert np.array_equal(data.qpos, twin.qpos) and np.array_equal(data.qvel, twin.qvel)


# --------------------------------------------------------------------------------------------- noise model


def sigma_nguyen(z: float) -> float:
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


@pytest.mark.parametrize("quantization", [0.0, 0.001])
def test_axial_noise_on_a_plane_at_1m_has_the_nguyen_std(quantization: float) -> None:
    flat = np.full((480, 640), 1.0, dtype=np.float32)
    noisy = apply_noise(flat, KinectNoise(quantization=quantization), rng=3)
    valid = noisy > 0
    assert valid.mean() > 0.98
    std = float(np.std(noisy[valid] - 1.0))
    assert std == pytest.approx(sigma_nguyen(1.0), rel=0.10)
    double = apply_noise(flat, KinectNoise(quantization=quantization, scale=2.0), rng=3)
    assert float(np.std(double[double > 0])) == pytest.approx(2 * sigma_nguyen(1.0), rel=0.10)


def test_depths_are_quantized_to_whole_millimetres() -> None:
    ramp = np.tile(np.linspace(0.5, 2.5, 640, dtype=np.float32), (480, 1))
    noisy = apply_noise(ramp, KinectNoise(), rng=4).astype(np.float64)
    mm = noisy[noisy > 0] * 1000.0
    assert np.abs(mm - np.rint(mm)).max() < 1e-3
    assert len(np.unique(np.rint(mm))) > 1000  # not a trivial image


def test_pixels_outside_the_working_range_are_invalid() -> None:
    ramp = np.tile(np.linspace(0.2, 4.4, 640, dtype=np.float32), (480, 1))
    noisy = apply_noise(ramp, KinectNoise(dropout=0.0, shadow=False), rng=5)
    assert not np.any(noisy[:, ramp[0] < 0.39] > 0)
    assert not np.any(noisy[:, ramp[0] > 4.1] > 0)
    inside = (ramp[0] > 0.42) & (ramp[0] < 3.9)
    assert np.all(noisy[:, inside] > 0)
    assert noisy[noisy > 0].min() >= 0.4 and noisy.max() <= 4.0


def test_dropout_invalidates_the_requested_fraction_of_pixels() -> None:
    flat = np.full((480, 640), 1.0)
    noisy = apply_noise(flat, KinectNoise(dropout=0.02, shadow=False), rng=6)
    assert np.mean(noisy == 0) == pytest.approx(0.02, rel=0.1)


def step_scene_depth() -> np.ndarray:
    """A slanted wall (0.6-2.98 m) with a plate at 0.75 m (projector shadow), invalid rows and NaNs."""
    v, u = np.mgrid[0:480, 0:640]
    depth = 0.6 + u * 0.003 + v * 0.001
    depth[150:300, 200:420] = 0.75
    depth[:5] = 0.0
    depth[5:8, :100] = np.nan
    return depth.astype(np.float32)


# sha256 of apply_noise(step_scene_depth(), KinectNoise(**kw), rng=seed) at commit 8dc6066, before the holes
# fault existed: the evaluation results pin these images, so new noise options must leave them unchanged.
PINNED_NOISE = [
    ({}, 0, "12ab0b8e4a2990a201405277d7adffff95e277352cdcabc20504089687c5120d"),
    ({"lateral": 0.8}, 2, "d87fd3743a441edb9a2abe18d9fb5013d4982981c7251ed27514b1ff4df0a407"),
    ({"dropout": 0.1, "scale": 2.0}, 3, "d0f3cf609b34516642ceac21f927c8313d1e9b6c164788210126083df469e7f3"),
]


@pytest.mark.parametrize(("kw", "seed", "digest"), PINNED_NOISE, ids=["kinect", "lateral", "faults"])
def test_noise_images_are_the_pinned_ones_and_holes_off_changes_nothing(kw: dict, seed: int, digest: str) -> None:
    depth = step_scene_depth()
    img = apply_noise(depth, KinectNoise(**kw), rng=seed)
    assert hashlib.sha256(img.tobytes()).hexdigest() == digest
    g1, g2 = np.random.default_rng(seed), np.random.default_rng(seed)
    off = apply_noise(depth, KinectNoise(**kw, holes=0.0, hole_radius=9.0), rng=g2)
    assert np.array_equal(apply_noise(depth, KinectNoise(**kw), rng=g1), off)
    assert g1.random() == g2.random()  # no extra draws: a sensor's later frames are unchanged too


@pytest.mark.parametrize(("holes", "radius"), [(0.05, 6.0), (0.1, 6.0), (0.05, 12.0)])
def test_holes_cover_the_requested_fraction_in_blobs_of_the_requested_size(holes: float, radius: float) -> None:
    flat = np.full((480, 640), 1.0, dtype=np.float32)  # in range everywhere: every pixel valid without faults
    base = apply_noise(flat, KinectNoise(dropout=0.0, shadow=False), rng=21)
    assert np.all(base > 0)
    img = apply_noise(flat, KinectNoise(dropout=0.0, shadow=False, holes=holes, hole_radius=radius), rng=21)
    blobs = img == 0
    n, _, stats, _ = cv2.connectedComponentsWithStats(blobs.astype(np.uint8), connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    # Blobs are added until they cover the fraction: at most the last one's area more.
    assert holes <= blobs.mean() <= holes + areas.max() / blobs.size
    assert 0.3 * math.pi * radius**2 <= np.median(areas) <= 3.0 * math.pi * radius**2
    assert 0.3 <= (n - 1) / (blobs.sum() / (math.pi * radius**2)) <= 1.5  # separate patches, not pixels
    assert np.array_equal(img[~blobs], base[~blobs])  # outside the blobs: the fault-free image, same seed


def test_holes_only_add_invalid_pixels_to_the_kinect_image() -> None:
    depth = step_scene_depth()
    for seed, kw in ((4, {}), (5, {"lateral": 0.8})):
        base = apply_noise(depth, KinectNoise(**kw), rng=seed)
        img = apply_noise(depth, KinectNoise(**kw, holes=0.1, hole_radius=6.0), rng=seed)
        assert img.dtype == np.float32 and np.all(np.isfinite(img))
        new = (img == 0) & (base > 0)
        assert np.array_equal(np.where(new, 0.0, base), img)  # blob pixels exactly 0, the rest unchanged
        # 10 % of the image, less the part of it that was invalid anyway (about 4 % of the image).
        assert 0.1 * np.mean(base > 0) * 0.8 <= new.mean() <= 0.1 * 1.05


def test_holes_are_deterministic_per_seed() -> None:
    flat = np.full((480, 640), 1.0, dtype=np.float32)
    noise = KinectNoise(shadow=False, holes=0.05, hole_radius=6.0)
    a = apply_noise(flat, noise, rng=3)
    assert np.array_equal(a, apply_noise(flat, noise, rng=np.random.default_rng(3)))
    b = apply_noise(flat, noise, rng=4)
    base_a = apply_noise(flat, KinectNoise(shadow=False), rng=3)
    base_b = apply_noise(flat, KinectNoise(shadow=False), rng=4)
    holes_a, holes_b = (a == 0) & (base_a > 0), (b == 0) & (base_b > 0)
    assert np.mean(holes_a & holes_b) < 0.2 * np.mean(holes_a)  # other places, not only other noise


def test_projector_shadow_band_matches_occlusion_geometry() -> None:
    """A plate at 0.9 m in front of a wall at 1.0 m: shadow where the projector's ray hits the plate."""
    cam, b, z_far, z_near = KINECT_V1, kinect.KINECT_BASELINE, 1.0, 0.9
    depth = np.full((480, 640), z_far)
    rows, cols = slice(200, 280), slice(300, 400)
    depth[rows, cols] = z_near
    # Ground truth: segment projector (b, 0, 0) -> wall point, crossing the plate's plane z = z_near.
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    wall = np.stack([(u - cam.cx) / cam.fx * z_far, (v - cam.cy) / cam.fy * z_far], axis=-1)
    proj = np.array([b, 0.0])
    q = proj + (z_near / z_far) * (wall - proj)
    x0, x1 = (np.array([299.5, 399.5]) - cam.cx) / cam.fx * z_near
    y0, y1 = (np.array([199.5, 279.5]) - cam.cy) / cam.fy * z_near
    blocked = (q[..., 0] >= x0) & (q[..., 0] <= x1) & (q[..., 1] >= y0) & (q[..., 1] <= y1)
    truth = blocked & (depth == z_far)
    width = cam.fx * b * (1 / z_near - 1 / z_far)
    assert truth[240].sum() == math.ceil(width - 0.5)  # the 4.9 px band (pixel centres), left of the plate
    assert np.all(np.nonzero(truth)[1] < 300)
    noisy = apply_noise(depth, KinectNoise(scale=0.0, quantization=0.0, dropout=0.0), rng=7)
    shadow = noisy == 0
    assert not np.any(ndimage.binary_erosion(truth) & ~shadow)
    assert not np.any(shadow & ~ndimage.binary_dilation(truth))
    flipped = apply_noise(depth, KinectNoise(scale=0.0, quantization=0.0, dropout=0.0, baseline=-b), rng=7)
    assert np.all(np.nonzero(flipped == 0)[1] >= 400)  # projector on the left: the band moves right


def test_rendered_box_casts_its_shadow_band_on_its_left() -> None:
    model, data = scene(box_geom([0.0, 0.0, 0.025], [0.05, 0.05, 0.025]))  # top 0.75 m, table 0.8 m
    with DepthSensor(model, noise=KinectNoise(scale=0.0, quantization=0.0, dropout=0.0)) as sensor:
        clean = sensor.render(data, DOWN, noisy=False)
        noisy = sensor.render(data, DOWN, rng=0)
    width = KINECT_V1.fx * kinect.KINECT_BASELINE * (1 / 0.75 - 1 / 0.8)  # 3.7 px
    for v in (220, 240, 260):
        top = np.nonzero(np.abs(clean[v] - 0.75) < 1e-3)[0]
        left, right = top.min(), top.max()
        band = np.nonzero(noisy[v, :left] == 0)[0]
        assert len(band) >= 1 and abs(len(band) - width) <= 1.0
        assert band.min() == left - len(band)  # contiguous and adjacent to the box
        assert np.all(noisy[v, right + 1 :] > 0)
        assert np.array_equal(noisy[v, left : right + 1], clean[v, left : right + 1])


def test_same_seed_gives_the_same_image_and_another_seed_does_not() -> None:
    model, data = scene(box_geom([0.0, 0.0, 0.03], [0.05, 0.04, 0.03], yaw_deg=10))
    with (
        DepthSensor(model, noise=KinectNoise(lateral=0.8), seed=11) as s1,
        DepthSensor(model, noise=KinectNoise(lateral=0.8), seed=11) as s2,
    ):
        a, b = s1.render(data, TILTED), s2.render(data, TILTED)
        assert np.array_equal(a, b)
        assert not np.array_equal(a, s1.render(data, TILTED))  # the sensor's stream moves on
        assert np.array_equal(s1.render(data, TILTED, rng=5), s2.render(data, TILTED, rng=5))
        assert not np.array_equal(s1.render(data, TILTED, rng=5), s1.render(data, TILTED, rng=6))


def test_noise_off_returns_the_clean_depth() -> None:
    model, data = scene(box_geom([0.0, 0.0, 0.03], [0.05, 0.04, 0.03]))
    with DepthSensor(model, noise=CLEAN) as sensor:
        clean = sensor.render(data, TILTED, noisy=False)
        assert np.array_equal(sensor.render(data, TILTED, rng=1), clean)
    assert np.array_equal(apply_noise(clean, KinectNoise.off(), rng=2), clean)
    sky = clean.copy()
    sky[:10] = 0.0  # invalid pixels stay invalid, out-of-range ones untouched
    sky[10:20] = 0.2
    assert np.array_equal(apply_noise(sky, KinectNoise.off()), sky)


# ------------------------------------------------------------------------------------- backends and errors


def test_auto_falls_back_to_raycast_when_egl_context_creation_fails() -> None:
    # MUJOCO_EGL_DEVICE_ID out of range: mujoco.egl imports fine and fails only when a context is made.
    script = textwrap.dedent("""
        import json, mujoco
        from graspalign.sim.kinect import DepthSensor, add_camera
        from graspalign.sim.physics import new_spec
        spec = new_spec(); add_camera(spec); model = spec.compile()
        s = DepthSensor(model, backend="auto")
        try:
            DepthSensor(model, backend="egl")
            forced = "no error"
        except RuntimeError as exc:
            forced = str(exc)
        print(json.dumps({"auto": s.backend, "forced": forced}))
    """)
    env = dict(os.environ, MUJOCO_EGL_DEVICE_ID="99")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["auto"] == "raycast"
    assert "egl" in result["forced"]


def test_closed_sensor_refuses_to_render() -> None:
    model, data = scene()
    with DepthSensor(model, backend="raycast") as sensor:
        pass
    with pytest.raises(RuntimeError):
        sensor.render(data, DOWN)
    sensor.close()  # idempotent


def test_bad_arguments_raise_input_error() -> None:
    model, data = scene()
    with pytest.raises(InputError, match="no camera named"):
        DepthSensor(model, camera_name="nope")
    with pytest.raises(InputError, match="backend"):
        DepthSensor(model, backend="vulkan")
    with DepthSensor(model, backend="raycast") as sensor:
        skewed = DOWN.copy()
        skewed[:3, :3] *= 1.1
        with pytest.raises(InputError, match="orthonormal"):
            sensor.render(data, skewed)
        with pytest.raises(InputError, match="4x4"):
            sensor.render(data, DOWN[:3])
    with pytest.raises(InputError):
        apply_noise(np.ones((10, 10)), KinectNoise())  # not the camera's size
    for bad in [{"sigma0": -1.0}, {"dropout": 1.5}, {"min_range": 5.0}, {"scale": float("nan")}]:
        with pytest.raises(InputError):
            KinectNoise(**bad)
    for bad, msg in [
        ({"holes": 1.0}, r"holes is a fraction of the image in \[0, 1\)"),
        ({"holes": -0.1}, "holes must be >= 0"),
        ({"holes": float("inf")}, "holes must be finite"),
        ({"holes": "0.1"}, "holes must be a number"),
        ({"hole_radius": 0.0}, "hole_radius must be > 0 pixels"),
        ({"hole_radius": -3.0}, "hole_radius must be >= 0"),
    ]:
        with pytest.raises(InputError, match=msg):
            KinectNoise(**bad)
    with pytest.raises(InputError, match="fovy"):
        kinect.camera_fovy_deg(Camera(64, 48, 50.0, 60.0, 31.5, 23.5))


@pytest.mark.parametrize("backend", BACKENDS)
def test_close_views_in_a_large_scene_are_not_clipped(backend: str) -> None:
    model, data = scene(box_geom([0.0, 0.0, 0.02], [0.05, 0.05, 0.02]), table_half=25.0)
    assert model.vis.map.znear * model.stat.extent > 0.05  # MuJoCo's own near plane would clip at 3 cm
    with DepthSensor(model, backend=backend, noise=CLEAN) as sensor:
        depth = sensor.render(data, look_pose([0.0, 0.0, 0.04], 0.03))
    assert depth[200:280, 280:360] == pytest.approx(0.03, abs=1e-4)


def test_invalid_input_pixels_stay_invalid_without_warnings() -> None:
    depth = np.full((480, 640), 1.0, dtype=np.float32)
    depth[:10], depth[10:20], depth[20:30], depth[30:40] = 0.0, np.nan, np.inf, -1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        noisy = apply_noise(depth, KinectNoise(lateral=0.0), rng=8)
    assert not np.any(noisy[:40]) and np.mean(noisy[40:] > 0) > 0.98
