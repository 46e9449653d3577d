"""A flat box tilted with one end raised (leaning on something): its top is wider than the gripper every way,
so facing the top again (the paper's largest plane) cannot offer a grasp; the realignment faces the raised
end's side face instead, and from there the grasp closes across the box's thickness.

Ground truth from the scene the test builds: a 200 x 140 x 40 mm box tilted 25 deg about the world y axis,
its low edge on the table at z = 0 and its +x end raised, rendered with the Kinect noise model.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from graspalign.config import DetectConfig
from graspalign.loop import grasp_loop
from graspalign.pipeline import detect
from graspalign.realign import top_too_wide
from graspalign.synthetic import Box, DepthNoise, Scene, render, rot, shape_vertices, top_down_pose

TILT = 25.0
SIZE = (0.20, 0.14, 0.04)


def _tilted_box() -> Box:
    R = rot("y", -TILT)  # +x end up
    box = Box(SIZE, centre=(0.0, 0.0, 0.0), rotation=R)
    low = float(shape_vertices(box)[:, 2].min())
    return Box(SIZE, centre=(0.0, 0.0, -low), rotation=R)


def _deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


T0 = top_down_pose(0.7)


def _view(box: Box, camera, seed: int):
    def view(pose: np.ndarray) -> np.ndarray:
        return render(Scene((box,)), camera, T0 @ pose, noise=DepthNoise(), rng=np.random.default_rng(seed)).depth

    return view


@pytest.mark.parametrize("seed", [0, 1])
def test_tilted_slab_is_faced_at_its_raised_side_and_grasped_across_its_thickness(seed, kinect, gripper, world_grasp):
    box = _tilted_box()
    res = grasp_loop(_view(box, kinect, seed), kinect, gripper, max_reorientations=1, standoff=0.5)
    assert res.reorientations == 1 and res.grasp is not None
    # The realigned camera looks at the raised end face square on (its outward normal, 25 deg above the horizon).
    axis = T0[:3, :3] @ res.views[-1][0][:3, 2]
    raised_side = box.R[:, 0]
    assert _deg(axis, -raised_side) < 10.0, f"looks {_deg(axis, -raised_side):.1f} deg off the raised side"
    wg = world_grasp(res.grasp, T0)
    assert res.grasp.width == pytest.approx(SIZE[2], abs=0.008)  # across the 40 mm thickness
    assert min(_deg(wg.closing, box.R[:, 2]), _deg(-wg.closing, box.R[:, 2])) < 10.0
    assert wg.position[2] > 0.05  # at the raised end (the low edge is on the table)


def test_without_slab_sides_the_top_is_faced_again_and_offers_nothing(kinect, gripper):
    """The paper's choice (most inliers) on the same scene: the top face, which offers no grasp when faced."""
    box = _tilted_box()
    cfg = replace(DetectConfig(), slab_sides=False)
    res = grasp_loop(_view(box, kinect, 0), kinect, gripper, max_reorientations=1, standoff=0.5, config=cfg)
    assert res.reorientations == 1 and res.grasp is None
    axis = T0[:3, :3] @ res.views[-1][0][:3, 2]
    assert _deg(axis, -box.R[:, 2]) < 5.0


def test_top_width_is_measured_on_its_plane(kinect):
    """A 120 x 90 mm rectangle on a plane tilted 40 deg, 0.5 m away: wider than 85 mm every way, not than 95."""
    from graspalign.contour import Contour

    n = np.array([math.sin(math.radians(40)), 0.0, -math.cos(math.radians(40))])
    e1 = np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    p0 = np.array([0.0, 0.0, 0.5])
    corners = [p0 + a * 0.06 * e1 + b * 0.045 * e2 for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    uv = np.array([kinect.project(c[None])[0] for c in corners])
    contour = Contour(uv, uv.astype(int), np.zeros_like(uv), np.ones(4))
    assert top_too_wide(contour, kinect, n, p0, 0.085)
    assert not top_too_wide(contour, kinect, n, p0, 0.095)


# A slab leaning on a bar (``DetectConfig.slab_first``): the bar, 40 x 260 x 50 mm, sticks out on both sides of
# the 200 x 140 x 40 mm box tilted 25 deg whose underside rests on the bar's near top edge and whose low edge
# is on the table. The box is the nearest object and offers nothing from above; the bar offers grasps.
BAR = (0.04, 0.26, 0.05)


def _leaning_scene(tilt: float = TILT) -> tuple[Box, Box]:
    R = rot("y", -tilt)
    x0 = -0.10  # the box's low edge
    run = BAR[2] / math.tan(math.radians(tilt))
    bar = Box(BAR, centre=(x0 + run + BAR[0] / 2, 0.0, BAR[2] / 2))
    v = shape_vertices(Box(SIZE, centre=(0.0, 0.0, 0.0), rotation=R))
    low = v[np.argmin(v[:, 2])]
    return Box(SIZE, centre=(x0 - low[0], 0.0, -low[2]), rotation=R), bar


def _scene_view(shapes: tuple[Box, ...], camera, seed: int = 0):
    def view(pose: np.ndarray) -> np.ndarray:
        return render(Scene(shapes), camera, T0 @ pose, noise=DepthNoise(), rng=np.random.default_rng(seed)).depth

    return view


@pytest.mark.parametrize("seed", [0, 1])
def test_a_slab_leaning_on_a_bar_is_taken_before_the_bar(seed, kinect, gripper, world_grasp):
    box, bar = _leaning_scene()
    view = _scene_view((box, bar), kinect, seed)
    d = detect(view(np.eye(4)), kinect, gripper)
    assert d.grasps, "the bar offers grasps"
    assert all(abs(world_grasp(g, T0).position[0] - bar.centre[0]) < 0.03 for g in d.grasps)  # all on the bar
    assert d.realignment is not None and d.realignment.slab_first
    assert d.to_dict()["realignment"]["slab_first"] is True
    res = grasp_loop(view, kinect, gripper, max_reorientations=1, standoff=0.5)
    assert res.reorientations == 1 and res.grasp_view == len(res.views) - 1
    assert _deg(T0[:3, :3] @ res.views[-1][0][:3, 2], -box.R[:, 0]) < 10.0  # facing the raised end
    wg = world_grasp(res.grasp, T0)
    assert res.grasp.width == pytest.approx(SIZE[2], abs=0.008)
    assert min(_deg(wg.closing, box.R[:, 2]), _deg(-wg.closing, box.R[:, 2])) < 10.0  # across the thickness
    assert wg.position[2] > BAR[2]  # at the raised end, above the bar


def test_without_slab_first_the_bar_is_taken_at_once(kinect, gripper, world_grasp):
    box, bar = _leaning_scene()
    view = _scene_view((box, bar), kinect)
    cfg = replace(DetectConfig(), slab_first=False)
    assert detect(view(np.eye(4)), kinect, gripper, config=cfg).realignment is None
    res = grasp_loop(view, kinect, gripper, max_reorientations=1, standoff=0.5, config=cfg)
    assert res.reorientations == 0 and res.grasp is not None
    assert abs(world_grasp(res.grasp, T0).position[0] - bar.centre[0]) < 0.03


def test_a_slab_lying_flat_beside_a_bar_is_not_faced(kinect, gripper, world_grasp):
    """Lying flat its sides are vertical, 90 deg from the optical axis (beyond ``PlaneConfig.max_tilt_deg``):
    nothing to face first, and the bar's grasp is taken. (The view centred on the bar offers no grasp and asks
    for a realignment: the box's edge, looked at from the side, ``realign.raised_edge``, offers none either, the
    box lying on the table, so the first view's grasp on the bar stays the one taken.)"""
    box = Box(SIZE, centre=(-0.03, 0.0, SIZE[2] / 2))
    bar = Box((0.04, 0.26, 0.03), centre=(0.12, 0.0, 0.015))
    view = _scene_view((box, bar), kinect)
    d = detect(view(np.eye(4)), kinect, gripper)
    assert d.grasps and d.realignment is None
    res = grasp_loop(view, kinect, gripper, max_reorientations=1, standoff=0.5)
    assert res.grasp is not None and abs(world_grasp(res.grasp, T0).position[0] - 0.12) < 0.03
    assert all(not d.grasps for _, d in res.views[res.grasp_view + 1 :])
    for _, d in res.views[:-1]:
        assert d.realignment is None or (d.realignment.raised_edge and not d.realignment.slab_first)


def test_a_realignment_without_grasps_is_not_marked(kinect, gripper):
    """The tilted slab alone: the realignment of a view without a grasp is the ordinary one."""
    d = detect(_view(_tilted_box(), kinect, 0)(np.eye(4)), kinect, gripper)
    assert not d.grasps and d.realignment is not None and not d.realignment.slab_first
    assert "slab_first" not in d.to_dict()["realignment"]


def test_sides_only_needs_the_jaw_opening(kinect):
    from graspalign.planes import PlaneConfig
    from graspalign.realign import realign_target

    z = np.full((kinect.height, kinect.width), 0.7, np.float32)
    comp = np.ones_like(z, bool)
    with pytest.raises(ValueError, match="max_opening"):
        realign_target(z, kinect, (320, 240), comp, lambda: None, PlaneConfig(), sides_only=True)


def test_a_slab_top_lies_on_its_plane_and_a_merged_outline_does_not(kinect):
    """``surface_on_plane``: a rendered box top (Kinect noise) lies on the plane through it; a mask that also
    covers a neighbour's top tilted 30 deg (an outline merged from two objects) does not."""
    from graspalign.planes import PlaneConfig
    from graspalign.realign import surface_on_plane
    from graspalign.results import Plane

    flat = Box((0.10, 0.08, 0.04), centre=(-0.06, 0.0, 0.02))
    tilted = Box((0.10, 0.08, 0.02), centre=(0.07, 0.0, 0.04), rotation=rot("y", 30.0))
    depth = render(Scene((flat, tilted)), kinect, T0, noise=DepthNoise(), rng=np.random.default_rng(0)).depth
    z = np.nan_to_num(depth).astype(np.float32)
    vv, uu = np.mgrid[0 : kinect.height, 0 : kinect.width]
    pts = (T0[:3, :3] @ kinect.backproject_pixels(uu.ravel(), vv.ravel(), z.ravel()).T).T + T0[:3, 3]
    pts = pts.reshape(kinect.height, kinect.width, 3)
    valid = z > 0
    on_flat = valid & (np.abs(pts[..., 2] - 0.04) < 0.004) & (np.abs(pts[..., 0] + 0.06) < 0.045)
    on_flat &= np.abs(pts[..., 1]) < 0.035
    on_tilted = valid & (np.abs(pts[..., 0] - 0.07) < 0.04) & (np.abs(pts[..., 1]) < 0.035) & (pts[..., 2] > 0.045)
    assert on_flat.sum() > 1000 and on_tilted.sum() > 0.5 * on_flat.sum()  # merged: under 2/3 on the flat top
    # The flat top's plane in the camera frame (normal towards the camera), through its centre.
    n_cam = T0[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    n_cam = -n_cam if n_cam[2] > 0 else n_cam
    p_cam = T0[:3, :3].T @ (np.array([-0.06, 0.0, 0.04]) - T0[:3, 3])
    top = Plane(n_cam, p_cam, int(on_flat.sum()))
    assert surface_on_plane(top, z, kinect, on_flat, PlaneConfig())
    assert not surface_on_plane(top, z, kinect, on_flat | on_tilted, PlaneConfig())
    assert not surface_on_plane(top, z, kinect, np.zeros_like(on_flat), PlaneConfig())
