"""Thin objects: the fingertips go as deep as the support allows (not a shallow pinch), and a 9 mm flat object
is a target in the 0.7 m view while table noise is none.

Ground truth from the scenes the tests build: objects on the table at z = 0, rendered with the Kinect noise
model from the heights of the clutter protocol's views (0.5 m centred view, 0.7 m start view).
"""

from __future__ import annotations

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.collision import CollisionConfig, support_as_plane
from graspalign.pipeline import DetectConfig, detect
from graspalign.synthetic import Box, top_down_pose


@pytest.mark.parametrize("height", [0.009, 0.012, 0.020])
@pytest.mark.parametrize("cam_h", [0.5, 0.7])
@pytest.mark.parametrize("seed", [0, 1])
def test_thin_lying_box_is_grasped_with_fingertips_just_above_the_table(
    height, cam_h, seed, render_scene, kinect, gripper, world_grasp
):
    """Kinect noise on the table (1-2 mm at these ranges) must not keep the fingertips 5-7 mm up: the best
    grasp's fingertips sit at the floor margin (1.5 mm) above the table, within 1 mm, and the pads span the box's
    short side."""
    box = Box.on_table((0.10, 0.03, height), yaw_deg=20.0 + 15.0 * seed)
    T = top_down_pose(cam_h)
    r = render_scene([box], pose=T, seed=seed)
    det = detect(r.depth, kinect, gripper)
    assert det.grasps, "a 30 mm wide box must be grasped"
    wg = world_grasp(det.grasps[0], T)
    margin = CollisionConfig().floor_margin
    assert wg.position[2] == pytest.approx(margin, abs=0.001), f"fingertips {wg.position[2] * 1e3:.1f} mm up"
    assert det.grasps[0].width == pytest.approx(0.03, abs=0.006)


def test_without_flattening_the_noise_blocks_the_deepest_grasp(render_scene, kinect, gripper, world_grasp):
    """The same scene with the flattening off: the table's noise blocks the deepest level in at least one of
    these views (the failure the option removes), while noise-free depth reaches it."""
    off = DetectConfig(collision=CollisionConfig(support_noise=0.0))
    box = Box.on_table((0.10, 0.03, 0.020), yaw_deg=20.0)
    T = top_down_pose(0.5)
    margin = CollisionConfig().floor_margin
    heights = []
    for seed in range(3):
        det = detect(render_scene([box], pose=T, seed=seed).depth, kinect, gripper, config=off)
        heights.append(world_grasp(det.grasps[0], T).position[2])
    assert max(heights) > margin + 0.002, [round(h * 1e3, 1) for h in heights]
    exact = detect(render_scene([box], pose=T, noise=False).depth, kinect, gripper, config=off)
    assert world_grasp(exact.grasps[0], T).position[2] == pytest.approx(margin, abs=0.0005)


def test_support_as_plane_moves_only_readings_just_above_the_plane():
    """Pixels 0-5 mm above a known plane become the plane's depth; higher, lower and invalid ones keep theirs."""
    cam = Camera.from_fov(64, 48, 60.0)
    table = 0.6  # the plane z = 0.6 in the camera frame, normal towards the camera
    n, offset = np.array([0.0, 0.0, -1.0]), table
    z = np.full((48, 64), table, np.float32)
    z[10, 10] = table - 0.002  # noise 2 mm up
    z[11, 11] = table - 0.0049
    z[12, 12] = table - 0.010  # an object 10 mm tall
    z[13, 13] = table + 0.003  # below the plane
    z[14, 14] = 0.0  # invalid
    out = support_as_plane(z, cam, n, offset, (0, 0, 64, 48), 0.005)
    assert out.dtype == np.float32
    assert out[10, 10] == np.float32(table) and out[11, 11] == np.float32(table)
    assert out[12, 12] == z[12, 12] and out[13, 13] == z[13, 13] and out[14, 14] == 0.0
    assert np.array_equal(support_as_plane(z, cam, n, offset, (0, 0, 64, 48), 0.0), z)
    # Outside the box nothing changes.
    part = support_as_plane(z, cam, n, offset, (20, 20, 64, 48), 0.005)
    assert part[10, 10] == z[10, 10]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(
    "size", [(0.05, 0.03, 0.009), (0.10, 0.025, 0.009), (0.04, 0.04, 0.010)], ids=["50x30", "100x25", "40x40"]
)
def test_thin_flat_object_is_a_target_from_0_7_m(size, seed, render_scene, kinect, gripper):
    """In the 0.7 m start view (1.2 mm pixels, 1.4 mm noise) a 9-10 mm flat object is the target and is
    grasped, on the object."""
    shape = Box.on_table(size, yaw_deg=30.0 * seed)
    T = top_down_pose(0.7, x=0.03 * seed - 0.04, y=0.02 * seed - 0.02)
    r = render_scene([shape], pose=T, seed=seed)
    det = detect(r.depth, kinect, gripper)
    assert det.target is not None, "no object above the support plane"
    assert det.grasps
    u, v = (round(c) for c in det.grasps[0].pixel)
    assert r.labels[v, u] == 0, "the grasp is on the object"


@pytest.mark.parametrize("cam_h", [0.5, 0.7, 0.9])
def test_bare_table_noise_is_no_target(cam_h, render_scene, kinect, gripper):
    """Kinect noise on a bare table never makes an object, at any of the protocol's ranges."""
    for seed in range(8):
        det = detect(render_scene([], pose=top_down_pose(cam_h), seed=seed).depth, kinect, gripper)
        assert det.target is None and not det.grasps
