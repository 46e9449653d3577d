"""Grasp detection (paper 3.1) against the geometry of ray-cast scenes.

Every expectation comes from the scene the test builds: box sizes and poses, cylinder radii, neighbour
volumes, all in the world frame (z up, table top z = 0, metres). Depth carries the Kinect v1 noise model
(``synthetic.DepthNoise``) unless a test says otherwise. The camera looks straight down from 0.65 m unless
a test tilts it.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from graspalign.gripper import Gripper
from graspalign.pipeline import DetectConfig, detect
from graspalign.results import SCHEMA, Detection, Grasp, Realignment
from graspalign.synthetic import Box, Cylinder, DepthNoise, box_top_corners, rot, to_camera, top_down_pose

# Tolerances of the issue text.
WIDTH_TOL = 0.006  # m
AXIS_TOL_DEG = 6.0
CENTRE_TOL = 0.005  # m
APPROACH_TOL_DEG = 5.0
DOWN = np.array([0.0, 0.0, -1.0])
DEFAULT_GRIPPER = Gripper()  # what detect() uses when given no gripper, and the `gripper` fixture

BOX_SIZES = [(0.06, 0.04, 0.05), (0.07, 0.035, 0.04)]
# Two random yaws, drawn once from a fixed seed so the parametrisation is reproducible.
RANDOM_YAWS = [round(float(y), 2) for y in np.random.default_rng(20220531).uniform(0.0, 180.0, 2)]
BOX_YAWS = [0.0, 20.0, 45.0, *RANDOM_YAWS]


def short_axis(box: Box) -> np.ndarray:
    """World unit vector ``(3,)`` of the box's shorter horizontal side (the direction to close along)."""
    return box.R[:, int(np.argmin(box.size[:2]))]


def box_grasp_errors(
    det: Detection, box: Box, T: np.ndarray, world_grasp, angle, gripper: Gripper = DEFAULT_GRIPPER
) -> dict[str, float]:
    """Errors of the best grasp against an upright box: width (m), closing axis (deg), centre xy (m),
    approach (deg), height of the grasp below the top minus its depth (m), and the lowest fingertip
    corner's height above the table (m)."""
    assert det.best is not None, f"no grasp; rejections: {sorted({r.reason for r in det.rejections})}"
    g = det.best
    wg = world_grasp(g, T)
    short = min(box.size[:2])
    # Pad corners reach (opening / 2 + thickness) along the closing axis and width / 2 along the jaw axis.
    low = (g.opening / 2 + gripper.finger_thickness) * abs(wg.closing[2]) + gripper.finger_width / 2 * abs(wg.jaw[2])
    return {
        "width": abs(g.width - short),
        "axis_deg": angle(wg.closing, short_axis(box), undirected=True),
        "centre": float(np.linalg.norm(wg.position[:2] - box.c[:2])),
        "approach_deg": angle(wg.approach, DOWN),
        "depth_gap": abs((box.size[2] - wg.position[2]) - g.depth),
        "fingertip_z": float(wg.position[2] - low),
    }


def assert_box_grasp(
    err: dict[str, float], width_tol: float = WIDTH_TOL, axis_tol: float = AXIS_TOL_DEG, centre_tol: float = CENTRE_TOL
) -> None:
    assert err["width"] <= width_tol, err
    assert err["axis_deg"] <= axis_tol, err
    assert err["centre"] <= centre_tol, err
    assert err["approach_deg"] <= APPROACH_TOL_DEG, err
    assert err["depth_gap"] <= 0.002, err
    assert err["fingertip_z"] >= 0.0, err


# ----------------------------------------------------------------------------------------------- boxes
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("yaw", BOX_YAWS)
@pytest.mark.parametrize("size", BOX_SIZES, ids=lambda s: "x".join(f"{1e3 * v:.0f}" for v in s))
def test_box_grasp_closes_on_short_side_at_centre(
    size, yaw, seed, render_scene, kinect, gripper, world_grasp, angle, grasp_conventions
):
    box = Box.on_table(size, yaw_deg=yaw)
    r = render_scene([box], seed=seed)
    det = detect(r.depth, kinect, gripper)
    err = box_grasp_errors(det, box, r.T_world_cam, world_grasp, angle)
    assert_box_grasp(err)
    for g in det.grasps:
        grasp_conventions(g, gripper)


def test_box_under_camera_tilted_like_real_frames_closes_on_short_side(
    render_scene, kinect, gripper, world_grasp, angle
):
    """The real gqcnn frames look at the table 12.7 deg off vertical. The short side (40 mm) of a
    60 x 40 x 50 mm box lying across the tilt remains the narrow grasp."""
    T = top_down_pose(0.65, tilt_deg=12.7, tilt_axis="x")
    box = Box.on_table((0.06, 0.04, 0.05), yaw_deg=90.0)
    r = render_scene([box], pose=T, seed=0)
    det = detect(r.depth, kinect, gripper)
    assert_box_grasp(box_grasp_errors(det, box, T, world_grasp, angle))


def test_tilted_camera_never_puts_a_finger_into_space_it_cannot_see(render_scene, kinect, gripper, world_grasp):
    """With the box's short side along the tilt, the box hides a band of the table behind its far wall: a
    finger there could hit anything. Every short-side grasp keeps its far pad outside that band at the
    pad's fingertip height (it opens wider or pinches higher), and every grasp's width matches the box's
    true extent along its closing axis."""
    T = top_down_pose(0.65, tilt_deg=12.7, tilt_axis="x")
    box = Box.on_table((0.06, 0.04, 0.05), yaw_deg=0.0)
    r = render_scene([box], pose=T, seed=0)
    det = detect(r.depth, kinect, gripper, config=DetectConfig(top_k=50))
    assert det.grasps
    short = [g for g in det.grasps if abs(world_grasp(g, T).closing[1]) > 0.99]
    long_ = [g for g in det.grasps if abs(world_grasp(g, T).closing[0]) > 0.99]
    for g in short + long_:
        axis = np.abs(world_grasp(g, T).closing)
        extent = box.size[0] if axis[0] > axis[1] else box.size[1]
        assert abs(g.width - extent) < 0.006, (g.width, extent)
    assert short and long_
    eye = T[:3, 3]
    h = box.size[2]
    far_sign = -np.sign(eye[1] - box.c[1])  # the face on the side away from the camera
    far_y = box.c[1] + far_sign * box.size[1] / 2.0
    tan_ray = abs(far_y - eye[1]) / (eye[2] - h)  # the ray over the far top edge
    for g in short:
        wg = world_grasp(g, T)
        tip_z = float(wg.position[2])
        hidden = (h - tip_z) * tan_ray  # length of the hidden band beyond the far face at the tip height
        pad_inner = (g.opening - g.width) / 2.0  # gap from the far contact to the far pad's inner face
        assert pad_inner >= hidden - 0.002, (pad_inner, hidden, tip_z)


@pytest.mark.parametrize(("x", "y", "yaw"), [(0.10, 0.0, 0.0), (-0.10, 0.0, 0.0), (0.0, 0.08, 90.0)])
def test_box_off_the_optical_axis_gets_contacts_on_its_side_faces(
    x, y, yaw, render_scene, kinect, gripper, world_grasp, angle
):
    """A 40 x 60 x 50 mm box 8-10 cm off the optical axis shows the camera one side wall. The contacts at
    the grasp depth must still lie on the two side faces (within 3 mm), one on each."""
    box = Box.on_table((0.04, 0.06, 0.05), x=x, y=y, yaw_deg=yaw)
    r = render_scene([box], seed=0)
    det = detect(r.depth, kinect, gripper)
    err = box_grasp_errors(det, box, r.T_world_cam, world_grasp, angle)
    assert_box_grasp(err)
    wg = world_grasp(det.best, r.T_world_cam)
    s = (wg.contacts - box.c) @ short_axis(box)  # signed offsets of the contacts across the box
    assert s[0] * s[1] < 0, s
    np.testing.assert_allclose(np.abs(s), min(box.size[:2]) / 2.0, atol=0.003)


# -------------------------------------------------------------------------------------------- cylinders
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("radius", [0.015, 0.02, 0.025, 0.035])
def test_upright_cylinder_grasp_spans_its_diameter_through_the_axis(
    radius, seed, render_scene, kinect, gripper, world_grasp, angle, grasp_conventions
):
    cyl = Cylinder.upright(radius, 0.08, x=0.01, y=-0.02)
    r = render_scene([cyl], seed=seed)
    det = detect(r.depth, kinect, gripper)
    assert det.best is not None
    grasp_conventions(det.best, gripper)
    wg = world_grasp(det.best, r.T_world_cam)
    assert det.best.width == pytest.approx(2 * radius, abs=WIDTH_TOL)
    assert np.linalg.norm(wg.position[:2] - cyl.c[:2]) <= CENTRE_TOL
    assert angle(wg.approach, DOWN) <= APPROACH_TOL_DEG
    assert 0.0 <= wg.position[2] < 0.08
    # Contacts on the mantle: at the radius from the axis.
    np.testing.assert_allclose(np.linalg.norm(wg.contacts[:, :2] - cyl.c[:2], axis=1), radius, atol=0.003)


# ---------------------------------------------------------------------------------------- too wide
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("yaw", [0.0, 10.0])
def test_box_wider_than_gripper_both_ways_gives_no_grasp(yaw, seed, render_scene, kinect, gripper):
    """150 x 120 mm exceeds the 85 mm opening both ways: no grasp, and the rejections say "too_wide".

    Realignment: the only surface near the z_min point is the box's flat top, which the top-down camera
    already faces, so ``realign`` declines it (see realign.py) and ``realignment`` is ``None``; a plane
    would also be acceptable, and is then checked to be a valid pose facing a plane.
    """
    box = Box.on_table((0.15, 0.12, 0.04), yaw_deg=yaw)
    r = render_scene([box], seed=seed)
    det = detect(r.depth, kinect, gripper)
    assert det.target is not None
    u, v = det.target.pixel
    assert r.labels[v, u] == 0
    assert det.grasps == ()
    assert det.best is None
    assert "too_wide" in {rej.reason for rej in det.rejections}
    re = det.realignment
    assert re is None or isinstance(re, Realignment)
    if re is not None:
        assert np.linalg.norm(re.plane.normal) == pytest.approx(1.0, abs=1e-6)
        rr = re.camera_pose[:3, :3]
        np.testing.assert_allclose(rr.T @ rr, np.eye(3), atol=1e-6)
        np.testing.assert_allclose(rr[:, 2], -re.plane.normal, atol=1e-6)


# ---------------------------------------------------------------------------------- tight neighbours
def _around(
    target_yaw: float, offsets: list[tuple[float, float]], sizes: list[tuple[float, float, float]]
) -> list[Box]:
    """Boxes at ``offsets`` (target-local x, y) from the origin, all yawed with the target."""
    r = rot("z", target_yaw)[:2, :2]
    return [Box.on_table(s, *(r @ np.asarray(o)), yaw_deg=target_yaw) for o, s in zip(offsets, sizes, strict=True)]


def _assert_pads_clear(
    det: Detection, T: np.ndarray, gripper: Gripper, target: Box, neighbours: list[Box], world_grasp, pad_collides
) -> None:
    """No returned grasp puts a finger pad inside a neighbour's or the target's volume."""
    for g in det.grasps:
        wg = world_grasp(g, T)
        for b in [*neighbours, target]:
            assert not pad_collides(wg, gripper, box_top_corners(b), b.size[2]), (
                f"pad of grasp at {wg.position} (width {g.width}, opening {g.opening}, depth {g.depth}) "
                f"hits the box at {b.c}"
            )


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("yaw", [0.0, 30.0])
@pytest.mark.parametrize("gap", [0.005, 0.008])
def test_box_flanked_closer_than_a_finger_is_grasped_only_along_the_free_direction(
    gap, yaw, seed, render_scene, kinect, gripper, world_grasp, angle, pad_collides
):
    """60 x 40 x 50 mm target; 60 x 40 x 40 mm neighbours on both long sides, ``gap`` < finger thickness
    away. Closing on the short side is blocked; closing along the long side (60 mm) is free, and a pinch
    would have to keep its fingertips above the neighbours' tops (40 mm)."""
    assert gap < gripper.finger_thickness
    target = Box.on_table((0.06, 0.04, 0.05), yaw_deg=yaw)
    d = 0.04 + gap
    neighbours = _around(yaw, [(0.0, d), (0.0, -d)], [(0.06, 0.04, 0.04)] * 2)
    r = render_scene([target, *neighbours], seed=seed)
    det = detect(r.depth, kinect, gripper, config=DetectConfig(top_k=100))
    assert det.target is not None and r.labels[det.target.pixel[1], det.target.pixel[0]] == 0
    assert det.grasps, "the long side is free: a grasp exists"
    _assert_pads_clear(det, r.T_world_cam, gripper, target, neighbours, world_grasp, pad_collides)
    long_axis = target.R[:, 0]
    for g in det.grasps:
        wg = world_grasp(g, r.T_world_cam)
        # Along the free direction: closing on the two free end faces, within the 20 deg cone about their
        # normals that the T-beam accepts as antipodal (TBeamConfig.antipodal_deg).
        along_free = angle(wg.closing, long_axis, undirected=True) <= 20.0
        pinch_above = wg.position[2] >= 0.04
        assert along_free or pinch_above, (wg.closing, wg.position)
    best = world_grasp(det.best, r.T_world_cam)
    assert det.best.width == pytest.approx(0.06, abs=WIDTH_TOL)
    assert np.linalg.norm(best.position[:2] - target.c[:2]) <= CENTRE_TOL


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("yaw", [0.0, 30.0])
@pytest.mark.parametrize("gap", [0.005, 0.008])
def test_box_walled_in_by_lower_neighbours_is_grasped_by_a_pinch_above_them(
    gap, yaw, seed, render_scene, kinect, gripper, world_grasp, pad_collides, finger_pads
):
    """60 x 40 x 50 mm target ringed on all four sides by 20 mm high boxes ``gap`` away: every deep grasp
    collides, the only free grasp is a shallow pinch of the top 30 mm whose fingertips stay above 20 mm."""
    target = Box.on_table((0.06, 0.04, 0.05), yaw_deg=yaw)
    hn = 0.02
    dy, dx = 0.04 + gap, 0.05 + gap
    ring_len = 0.06 + 2 * (gap + 0.04)  # covers the corners
    neighbours = _around(
        yaw, [(0.0, dy), (0.0, -dy), (dx, 0.0), (-dx, 0.0)], [(ring_len, 0.04, hn)] * 2 + [(0.04, 0.04, hn)] * 2
    )
    r = render_scene([target, *neighbours], seed=seed)
    det = detect(r.depth, kinect, gripper, config=DetectConfig(top_k=100))
    assert det.target is not None and r.labels[det.target.pixel[1], det.target.pixel[0]] == 0
    assert det.grasps, "a pinch above the 20 mm neighbours is free"
    _assert_pads_clear(det, r.T_world_cam, gripper, target, neighbours, world_grasp, pad_collides)
    for g in det.grasps:
        wg = world_grasp(g, r.T_world_cam)
        assert finger_pads(wg, gripper)[..., 2].min() >= hn, (g.depth, wg.position)
        assert g.depth <= 0.05 - hn + 1e-9


def test_pad_collision_helper_detects_overlap_and_clearance(gripper, world_grasp, pad_collides):
    """The ground-truth footprint check itself: a pad overlapping a box by 1 mm is caught, one 1 mm clear of
    it is not, and neither is a pad whose fingertips are above the box top."""
    rot_down = np.diag([1.0, -1.0, -1.0])  # closing +x, jaw -y, approach -z: right-handed

    def grasp_at(z: float) -> object:
        g = Grasp(
            position=np.array([0.0, 0.0, z]),
            rotation=rot_down,
            width=0.04,
            opening=0.05,
            depth=0.02,
            score=0.5,
            pixel=(0.0, 0.0),
            contacts=np.array([[-0.02, 0.0, z], [0.02, 0.0, z]]),
        )
        return world_grasp(g, np.eye(4))

    def square(x0: float) -> np.ndarray:
        return np.array([[x0, -0.01], [x0 + 0.02, -0.01], [x0 + 0.02, 0.01], [x0, 0.01]])

    outer = 0.05 / 2 + gripper.finger_thickness  # outer face of the +x pad
    assert pad_collides(grasp_at(0.01), gripper, square(outer - 0.001), 0.03)
    assert not pad_collides(grasp_at(0.01), gripper, square(outer + 0.001), 0.03)
    assert not pad_collides(grasp_at(0.035), gripper, square(outer - 0.001), 0.03)
    inner = np.array([[-0.01, -0.005], [0.01, -0.005], [0.01, 0.005], [-0.01, 0.005]])  # between the pads
    assert not pad_collides(grasp_at(0.01), gripper, inner, 0.03)


# ------------------------------------------------------------------------------------ holes, downsampling
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_box_grasp_survives_dropouts_nan_and_inf(seed, render_scene, kinect, gripper, world_grasp, angle):
    box = Box.on_table((0.06, 0.04, 0.05), yaw_deg=30.0)
    r = render_scene([box], noise=DepthNoise(dropout=0.2), seed=seed)
    depth = r.depth.copy()
    u = np.random.default_rng(seed).random(depth.shape)
    depth[u < 0.03] = np.nan
    depth[(u >= 0.03) & (u < 0.05)] = np.inf
    depth[(u >= 0.05) & (u < 0.06)] = -np.inf
    assert (~np.isfinite(depth) | (depth <= 0)).mean() > 0.2
    before = depth.copy()
    det = detect(depth, kinect, gripper)
    np.testing.assert_array_equal(depth, before)  # the caller's array is not modified
    assert_box_grasp(box_grasp_errors(det, box, r.T_world_cam, world_grasp, angle))


def _bitten_top(box: Box, r, camera, radius_px: float = 30.0) -> np.ndarray:
    """``r.depth`` with its depth lost (0) in a disc of ``radius_px`` pixels centred on the middle of the
    box's +y top edge: a specular or dark patch biting into the top."""
    edge_mid = box.c + box.R @ np.array([0.0, box.size[1] / 2, box.size[2] / 2])
    u, v = camera.project(to_camera(edge_mid[None], r.T_world_cam))[0]
    yy, xx = np.mgrid[0 : camera.height, 0 : camera.width]
    depth = r.depth.copy()
    depth[(xx - u) ** 2 + (yy - v) ** 2 <= radius_px**2] = 0.0
    return depth


@pytest.mark.parametrize("yaw", [0.0, 30.0, 60.0])
def test_depth_lost_inside_the_tops_outline_is_not_room_for_a_finger(
    yaw, render_scene, kinect, gripper, world_grasp, pad_collides
):
    """A 70 x 45 x 60 mm box whose depth is lost in a 30 px disc on the middle of a long top edge (a specular
    or dark patch: 2.2 cm into the top, wider than a finger's 2 cm side gap). The visible top then has a
    bite out of it. Taking the invalid pixels inside the top's convex hull as the top, no grasp puts a pad
    into the box; with every invalid pixel as free space (the ablation), fingers go into the bite."""
    box = Box.on_table((0.07, 0.045, 0.06), yaw_deg=yaw)
    r = render_scene([box], seed=0)
    depth = _bitten_top(box, r, kinect)
    corners = box_top_corners(box)
    det = detect(depth, kinect, gripper)
    assert det.grasps
    _assert_pads_clear(det, r.T_world_cam, gripper, box, [], world_grasp, pad_collides)
    for g in det.grasps:  # and at least 3 mm clear (the detector plans min_gap = 4 mm per side), not just 0
        assert not pad_collides(world_grasp(g, r.T_world_cam), gripper, corners, box.size[2], tol=-0.003)
    ablation = detect(depth, kinect, gripper, config=DetectConfig(unknown_inside_top=False))
    assert any(pad_collides(world_grasp(g, r.T_world_cam), gripper, corners, box.size[2]) for g in ablation.grasps), (
        "the bite must be a trap without the policy, or this test shows nothing"
    )


def test_lost_depth_inside_the_top_becomes_the_top_plane_and_nothing_else_changes(render_scene, kinect):
    """The depth the collision check reads: invalid pixels inside the top's convex hull get the top plane's
    depth (exact render: the top is 0.65 - 0.06 = 0.59 m away); invalid pixels elsewhere stay invalid; an
    image without lost depth inside the top is passed through as the same array."""
    from graspalign.collision import unknown_as_top
    from graspalign.targetview import target_view as _target_view

    box = Box.on_table((0.07, 0.045, 0.06), yaw_deg=30.0)
    r = render_scene([box], noise=False)
    view = _target_view(r.depth, kinect, None, None, DetectConfig(), 1.0, None)
    assert unknown_as_top(view.z, kinect, view.surf, view.target.bbox) is view.z
    depth = _bitten_top(box, r, kinect)
    depth[:5, :] = 0.0  # lost depth far from the object
    view = _target_view(depth, kinect, None, None, DetectConfig(fill_holes_px=0), 1.0, None)
    out = unknown_as_top(view.z, kinect, view.surf, view.target.bbox)
    changed = out != view.z
    assert changed.sum() > 500 and np.all(view.z[changed] == 0)
    np.testing.assert_allclose(out[changed], 0.59, atol=1e-4)
    # Only pixels of the true top, which the lost disc hid: its footprint in the image, within a pixel.
    true_top = np.abs(r.depth - 0.59) < 1e-4
    near_top = np.zeros_like(true_top)
    near_top[1:-1, 1:-1] = (
        true_top[1:-1, 1:-1] | true_top[:-2, 1:-1] | true_top[2:, 1:-1] | true_top[1:-1, :-2] | true_top[1:-1, 2:]
    )
    assert np.all(near_top[changed])
    assert np.all(out[:5] == 0)


def _distance_to_outline(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance ``(N,)`` of pixel points ``(N, 2)`` to the boundary of a closed polygon ``(M, 2)``."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    rel = points[:, None, :] - a[None]  # (N, M, 2)
    t = np.clip(np.einsum("nmk,mk->nm", rel, ab) / np.einsum("mk,mk->m", ab, ab), 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - foot, axis=2).min(axis=1)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("yaw", [20.0, 60.0])
def test_downsampled_detection_is_correct_and_reports_full_resolution_pixels(
    yaw, seed, render_scene, kinect, gripper, world_grasp, angle
):
    box = Box.on_table((0.06, 0.04, 0.05), yaw_deg=yaw)
    r = render_scene([box], seed=seed)
    det = detect(r.depth, kinect, gripper, config=DetectConfig(downsample=0.5))
    assert (det.width, det.height) == (kinect.width, kinect.height)
    assert_box_grasp(
        box_grasp_errors(det, box, r.T_world_cam, world_grasp, angle), width_tol=0.008, axis_tol=8.0, centre_tol=0.008
    )
    g = det.best
    # The grasp pixel is the full-resolution projection of the grasp centre on the top surface.
    top_point = g.position - g.depth * g.approach
    np.testing.assert_allclose(g.pixel, kinect.project(top_point), atol=1.0)
    u, v = np.rint(g.pixel).astype(int)
    assert r.labels[v, u] == 0
    tu, tv = det.target.pixel
    assert r.labels[tv, tu] == 0
    # Contour vertices in full-resolution pixels: on the projected top outline (2 px = 1 half-res px).
    corners = kinect.project(to_camera(np.c_[box_top_corners(box), np.full(4, box.size[2])], r.T_world_cam))
    assert det.contour is not None
    dist = _distance_to_outline(det.contour, corners)
    assert dist.max() <= 2.5, dist


# -------------------------------------------------------------------------------- JSON and determinism
def _strict_json(text: str) -> dict:
    def refuse(tok: str) -> None:
        raise ValueError(f"non-standard JSON constant {tok}")

    return json.loads(text, parse_constant=refuse)


def _without_timing(text: str) -> dict:
    d = _strict_json(text)
    d.pop("timing_ms")  # wall-clock milliseconds: the only part allowed to differ between runs
    return d


def test_detection_json_has_schema_and_documented_keys(render_scene, kinect, gripper):
    box = Box.on_table((0.06, 0.04, 0.05), yaw_deg=20.0)
    det = detect(render_scene([box], seed=0).depth, kinect, gripper)
    d = _strict_json(det.to_json(source="box.npy"))
    assert d["schema"] == SCHEMA == "graspalign/detection-v1"
    assert set(d) == {"schema", "source", "image", "target", "grasps", "realignment", "workspace", "timing_ms"}
    assert d["source"] == "box.npy"
    assert d["image"] == {"width": 640, "height": 480}
    assert set(d["target"]) == {"pixel", "point", "surface_pixels", "height"}
    assert d["target"]["pixel"] == list(det.target.pixel)
    assert d["target"]["height"] == pytest.approx(det.target.height, abs=1e-6)
    assert len(d["grasps"]) == len(det.grasps) > 0
    for jg, g in zip(d["grasps"], det.grasps, strict=True):
        assert set(jg) == {"position", "rotation", "width", "opening", "depth", "score", "pixel", "contacts"}
        np.testing.assert_allclose(jg["position"], g.position, atol=1e-6)
        np.testing.assert_allclose(jg["rotation"], g.rotation, atol=1e-6)
        np.testing.assert_allclose(jg["contacts"], g.contacts, atol=1e-6)
        assert np.shape(jg["rotation"]) == (3, 3) and np.shape(jg["contacts"]) == (2, 3)
        assert jg["width"] == pytest.approx(g.width, abs=1e-6)
        assert jg["opening"] == pytest.approx(g.opening, abs=1e-6)
        assert jg["pixel"] == pytest.approx(list(g.pixel), abs=0.01)
    assert d["realignment"] is None
    assert all(isinstance(v, float | int) for v in d["timing_ms"].values())
    assert "source" not in _strict_json(det.to_json())


def test_detection_json_of_failures_is_strict_json(render_scene, kinect, gripper):
    wide = detect(render_scene([Box.on_table((0.15, 0.12, 0.04))], seed=0).depth, kinect, gripper)
    d = _strict_json(wide.to_json())
    assert d["grasps"] == [] and d["target"] is not None
    empty = detect(render_scene([], seed=0).depth, kinect, gripper)
    d = _strict_json(empty.to_json())
    assert d["target"] is None and d["grasps"] == [] and d["realignment"] is None


def test_detect_is_deterministic(render_scene, kinect, gripper):
    r = render_scene(
        [Box.on_table((0.07, 0.035, 0.04), yaw_deg=33.0), Cylinder.upright(0.02, 0.03, x=0.09, y=0.05)], seed=4
    )
    a = detect(r.depth, kinect, gripper).to_json()
    b = detect(r.depth.copy(), kinect, gripper).to_json()
    assert _without_timing(a) == _without_timing(b)
    assert math.isfinite(_strict_json(a)["grasps"][0]["score"])


def test_the_old_center_spellings_still_read_the_centre_with_a_deprecation_warning() -> None:
    from graspalign.collision import CollisionConfig
    from graspalign.tbeam import BeamCandidate

    cand = BeamCandidate((12.5, 40.0), (1.0, 0.0), 30.0, 0.99, "edge")
    with pytest.warns(DeprecationWarning, match="centre"):
        assert cand.center == cand.centre == (12.5, 40.0)
    cfg = CollisionConfig(max_centre_shift=0.03)
    with pytest.warns(DeprecationWarning, match="max_centre_shift"):
        assert cfg.max_center_shift == 0.03
