"""A flat box lying on something narrower than itself: its top is wider than the gripper every way, and seen
from above its side faces are edge-on, so no side plane is found to face (``realign.side_plane``). The
realignment faces the side below its most raised edge from just above (``realign.raised_edge``), and from
there the grasp closes across the box's thickness, the lower finger in the air under the overhang; a box lying
on the table is looked at the same way, but there the table leaves the lower finger no room.

Ground truth from the scenes the test builds: a 200 x 140 x 40 mm box (yaw 20 deg) lying on a 100 x 60 x 50 mm
block hidden under its middle (top at 90 mm), or on the table (top at 40 mm); the Kinect v1 model 0.7 m above,
looking straight down, with its noise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspalign.contour import Contour
from graspalign.loop import grasp_loop
from graspalign.pipeline import detect
from graspalign.planes import PlaneConfig
from graspalign.realign import raised_edge
from graspalign.results import Plane
from graspalign.synthetic import Box, DepthNoise, Scene, render, to_camera, top_down_pose

T0 = top_down_pose(0.7)
SLAB = (0.20, 0.14, 0.04)
BLOCK = (0.10, 0.06, 0.05)
YAW = 20.0


def _raised() -> tuple[Box, ...]:
    return Box.on_table(SLAB, yaw_deg=YAW, z0=BLOCK[2]), Box.on_table(BLOCK, yaw_deg=YAW)


def _view(shapes: tuple[Box, ...], camera, seed: int):
    def view(pose: np.ndarray) -> np.ndarray:
        return render(Scene(shapes), camera, T0 @ pose, noise=DepthNoise(), rng=np.random.default_rng(seed)).depth

    return view


def _local(slab: Box, p_world: np.ndarray) -> np.ndarray:
    """``p_world`` in the slab's frame (its centre, its axes), m."""
    return slab.R.T @ (np.asarray(p_world) - slab.c)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_raised_slab_is_seen_from_its_side_and_grasped_across_its_thickness(seed, kinect, gripper, world_grasp):
    shapes = _raised()
    slab = shapes[0]
    view = _view(shapes, kinect, seed)
    d = detect(view(np.eye(4)), kinect, gripper)
    assert not d.grasps  # the block is hidden, the slab too wide every way
    r = d.realignment
    assert r is not None and r.raised_edge and not r.slab_first and r.plane.inliers == 0
    assert 60.0 <= r.tilt_deg <= PlaneConfig().max_tilt_deg
    # Aimed at the middle of one of the slab's edges, 12 mm below its top (in its 40 mm side face).
    aim = _local(slab, T0[:3, :3] @ r.plane.point + T0[:3, 3])
    half = np.array(SLAB) / 2
    assert aim[2] == pytest.approx(half[2] - 0.012, abs=0.004)
    on_x, on_y = abs(abs(aim[0]) - half[0]) < 0.006, abs(abs(aim[1]) - half[1]) < 0.006
    assert on_x != on_y, f"aimed at {aim}, not on one edge of the slab"
    assert (abs(aim[1]) < 0.02) if on_x else (abs(aim[0]) < 0.02)  # the edge's middle
    # The camera looks at that side from outside and 15-20 deg above it.
    axis = T0[:3, :3] @ r.camera_pose[:3, 2]
    elevation = math.degrees(math.asin(-float(axis[2])))
    assert 14.0 <= elevation <= 21.0
    outward = slab.R[:, 0] * np.sign(aim[0]) if on_x else slab.R[:, 1] * np.sign(aim[1])
    assert float(axis[:2] @ outward[:2]) < -0.9 * float(np.linalg.norm(axis[:2]))

    res = grasp_loop(view, kinect, gripper, max_reorientations=1, standoff=0.5)
    assert res.reorientations == 1 and res.grasp is not None and res.grasp_view == len(res.views) - 1
    wg = world_grasp(res.grasp, T0)
    assert res.grasp.width == pytest.approx(SLAB[2], abs=0.008)  # across the 40 mm thickness
    assert abs(float(wg.closing[2])) > math.cos(math.radians(10.0))  # closing vertically
    assert abs(float(wg.approach[2])) < math.sin(math.radians(30.0))  # approaching from the side
    g = _local(slab, wg.position)
    assert abs(g[2]) < 0.012  # between the slab's faces
    # The fingertips reach at most the fingers' depth in from the edge (grasp centre: between the fingertips).
    assert max(abs(g[0]) - half[0], abs(g[1]) - half[1]) > -gripper.finger_depth - 0.005


def test_a_slab_lying_on_the_table_is_looked_at_the_same_way_but_offers_no_grasp(kinect, gripper):
    shapes = (Box.on_table(SLAB, yaw_deg=YAW),)
    view = _view(shapes, kinect, 0)
    d = detect(view(np.eye(4)), kinect, gripper)
    assert not d.grasps and d.realignment is not None and d.realignment.raised_edge
    res = grasp_loop(view, kinect, gripper, max_reorientations=1, standoff=0.5)
    assert res.reorientations == 1 and res.grasp is None  # the table under the edge leaves the lower finger no room


def _top(slab: Box, camera) -> tuple[Plane, Contour]:
    """The slab's top plane and outline in the camera at ``T0`` (the rectangle's projected corners)."""
    hx, hy, hz = np.array(slab.size) / 2
    corners = [slab.c + slab.R @ np.array([a * hx, b * hy, hz]) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    cam = to_camera(np.array(corners), T0)
    uv = camera.project(cam)
    a, b = uv[1] - uv[0], uv[2] - uv[1]
    if a[0] * b[1] - a[1] * b[0] < 0:  # counter-clockwise in (u, v): positive shoelace area
        uv, cam = uv[::-1], cam[::-1]
    e = np.roll(uv, -1, axis=0) - uv
    normals = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
    contour = Contour(uv, uv.astype(int), normals, np.linalg.norm(e, axis=1))
    n = to_camera(np.array([slab.c + slab.R[:, 2]]), T0)[0] - to_camera(np.array([slab.c]), T0)[0]
    return Plane(n / np.linalg.norm(n), cam.mean(axis=0), 1000), contour


def test_the_most_raised_edge_is_faced_and_a_blocked_edge_never(kinect):
    """The slab on its block, a 150 mm wall along its +y edge (nothing drops below that edge: the wall rises
    above the top) and a 25 mm plate under its -x overhang (65 mm below the top there, 90 mm at the other two
    edges): the +x or the -y edge is faced. A top that fits the gripper, or no outline, gives nothing."""
    slab, block = _raised()

    def beside(offset: np.ndarray, size: tuple[float, float, float]) -> Box:
        c = slab.c[:2] + slab.R[:2, :2] @ offset
        return Box.on_table(size, x=float(c[0]), y=float(c[1]), yaw_deg=YAW)

    wall = beside(np.array([0.0, SLAB[1] / 2 + 0.012]), (0.30, 0.02, 0.15))
    plate = beside(np.array([-SLAB[0] / 2 + 0.02, 0.0]), (0.06, 0.12, 0.025))
    z = render(Scene((slab, block, wall, plate)), kinect, T0).depth
    top, contour = _top(slab, kinect)
    r = raised_edge(top, contour, z, kinect, 0.085, PlaneConfig())
    assert r is not None and r.raised_edge
    aim = _local(slab, T0[:3, :3] @ r.plane.point + T0[:3, 3])
    half = np.array(SLAB) / 2
    on_px = abs(aim[0] - half[0]) < 0.006 and abs(aim[1]) < 0.02
    on_my = abs(aim[1] + half[1]) < 0.006 and abs(aim[0]) < 0.02
    assert on_px or on_my, f"aimed at {aim}"

    small = Box.on_table((0.08, 0.06, 0.04), yaw_deg=YAW, z0=BLOCK[2])
    z = render(Scene((small, block)), kinect, T0).depth
    top, contour = _top(small, kinect)
    assert raised_edge(top, contour, z, kinect, 0.085, PlaneConfig()) is None
    assert raised_edge(top, None, z, kinect, 0.085, PlaneConfig()) is None
