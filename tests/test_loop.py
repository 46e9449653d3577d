"""The closed loop ``grasp_loop`` over a ray-cast ``view(pose)``.

``pose`` is the camera pose in the initial camera frame, so the view renders from
``T_world_cam = T_world_cam0 @ pose``; results expressed in the initial camera frame map to the world
with ``T_world_cam0``. Ground truth: the box the test places.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspalign.loop import grasp_loop, near_any, unchanged_around
from graspalign.synthetic import Box, DepthNoise, Scene, render, to_camera, to_world, top_down_pose

T0 = top_down_pose(0.65)
DOWN = np.array([0.0, 0.0, -1.0])
BOXES = [
    Box.on_table((0.06, 0.04, 0.05), x=0.08, y=-0.05, yaw_deg=25.0),
    Box.on_table((0.07, 0.035, 0.04), x=-0.06, y=0.07, yaw_deg=70.0),
]


def make_view(scene: Scene, camera, seed: int, calls: list[np.ndarray] | None = None):
    """``view(pose) -> depth`` rendering from ``T0 @ pose`` with Kinect noise of a fixed seed."""

    def view(pose: np.ndarray) -> np.ndarray:
        if calls is not None:
            calls.append(np.array(pose, copy=True))
        return render(scene, camera, T0 @ pose, noise=DepthNoise(), rng=np.random.default_rng(seed)).depth

    return view


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("box", BOXES, ids=["60x40x50", "70x35x40"])
def test_loop_grasps_box_in_the_centred_view_without_reorientation(
    box, seed, kinect, gripper, world_grasp, angle, grasp_conventions
):
    calls: list[np.ndarray] = []
    res = grasp_loop(make_view(Scene((box,)), kinect, seed, calls), kinect, gripper)
    assert res.reorientations == 0
    assert len(res.views) == 2 and len(calls) == 2
    for (pose, _), called in zip(res.views, calls, strict=True):
        np.testing.assert_array_equal(pose, called)
    (p0, d0), (p1, d1) = res.views
    np.testing.assert_allclose(p0, np.eye(4))
    # Centring (Fig. 1b): same orientation, the first view's target point on the new optical axis.
    np.testing.assert_allclose(p1[:3, :3], np.eye(3), atol=1e-12)
    q = to_camera(to_world(d0.target.point, T0), T0 @ p1)
    assert np.hypot(q[0], q[1]) < 1e-9 and q[2] == pytest.approx(d0.target.point[2], abs=1e-9)
    assert d1.best is not None
    # The loop's grasp is the centred view's best grasp, expressed in the initial camera frame.
    g = res.grasp
    assert g is not None
    grasp_conventions(g, gripper)
    np.testing.assert_allclose(res.grasp_pose, g.pose(), atol=1e-12)
    np.testing.assert_allclose(to_world(g.position, T0), to_world(d1.best.position, T0 @ p1), atol=1e-9)
    # Against the box.
    wg = world_grasp(g, T0)
    short = box.R[:, int(np.argmin(box.size[:2]))]
    assert g.width == pytest.approx(min(box.size[:2]), abs=0.006)
    assert angle(wg.closing, short, undirected=True) <= 6.0
    assert np.linalg.norm(wg.position[:2] - box.c[:2]) <= 0.005
    assert angle(wg.approach, DOWN) <= 5.0
    assert wg.position[2] == pytest.approx(box.size[2] - g.depth, abs=0.002)
    np.testing.assert_allclose(np.linalg.norm(wg.contacts - wg.position, axis=1), g.width / 2, atol=1e-6)


def test_loop_without_centring_takes_one_view(kinect, gripper, world_grasp):
    box = BOXES[0]
    res = grasp_loop(make_view(Scene((box,)), kinect, 0), kinect, gripper, centre=False)
    assert len(res.views) == 1 and res.reorientations == 0
    np.testing.assert_allclose(res.views[0][0], np.eye(4))
    assert res.grasp is not None
    assert np.linalg.norm(world_grasp(res.grasp, T0).position[:2] - box.c[:2]) <= 0.005


def test_loop_on_empty_table_returns_no_grasp(kinect, gripper):
    res = grasp_loop(make_view(Scene(()), kinect, 0), kinect, gripper)
    assert res.grasp is None and res.grasp_pose is None
    assert len(res.views) == 1 and res.views[0][1].target is None


def _json_without_timing(det) -> dict:
    d = json.loads(det.to_json())
    d.pop("timing_ms")  # wall-clock milliseconds, the only field allowed to differ between runs
    return d


def test_loop_is_deterministic(kinect, gripper):
    scene = Scene((BOXES[1],))
    a = grasp_loop(make_view(scene, kinect, 3), kinect, gripper)
    b = grasp_loop(make_view(scene, kinect, 3), kinect, gripper)
    assert len(a.views) == len(b.views)
    for (pa, da), (pb, db) in zip(a.views, b.views, strict=True):
        np.testing.assert_array_equal(pa, pb)
        assert _json_without_timing(da) == _json_without_timing(db)
    np.testing.assert_array_equal(a.grasp_pose, b.grasp_pose)


def test_the_loop_is_still_found_where_it_was_before_it_moved_to_its_module() -> None:
    import graspalign
    import graspalign.loop as loop
    import graspalign.pipeline as pipeline

    for name in ("LoopResult", "View", "centre_pose", "grasp_loop"):
        assert getattr(pipeline, name) is getattr(loop, name)
    assert graspalign.grasp_loop is loop.grasp_loop and graspalign.LoopResult is loop.LoopResult
    with pytest.raises(AttributeError, match="no_such_name"):
        _ = pipeline.no_such_name


def test_a_failed_grasp_is_not_offered_again(kinect, gripper, world_grasp):
    """``avoid``: the first loop's grasp, given back as failed, is replaced by a different grasp of the same box
    (centre 15 mm or more away, or closing axis 30 deg or more off); a memory of every grasp on offer leaves
    only repeats, and the latest view's best is offered again; a memory of a pose far away changes nothing."""
    box = BOXES[0]
    view = make_view(Scene((box,)), kinect, 0)
    first = grasp_loop(view, kinect, gripper, max_reorientations=0)
    assert first.grasp is not None
    again = grasp_loop(view, kinect, gripper, max_reorientations=0, avoid=[first.grasp_pose])
    assert again.grasp is not None
    moved = np.linalg.norm(again.grasp_pose[:3, 3] - first.grasp_pose[:3, 3])
    turned = np.degrees(np.arccos(min(1.0, abs(float(again.grasp_pose[:3, 0] @ first.grasp_pose[:3, 0])))))
    assert moved >= 0.015 or turned >= 30.0
    # Still a grasp of the box: centred on it within its half-length.
    assert np.linalg.norm(world_grasp(again.grasp, T0).position[:2] - box.c[:2]) <= max(box.size[:2]) / 2
    # Every grasp the views offer, remembered as failed: only repeats are left (no realignment allowed
    # here), and the latest view's best repeat is offered after all rather than nothing.
    offered = [p @ g.pose() for p, d in first.views for g in d.grasps]
    rep = grasp_loop(view, kinect, gripper, max_reorientations=0, avoid=offered, avoid_radius=0.1, avoid_angle_deg=90)
    assert rep.grasp is not None and rep.grasp_view == len(rep.views) - 1
    assert near_any(rep.grasp_pose, np.asarray(offered), 0.1, 90.0)
    assert all(not d.grasps for _, d in rep.views[:-1])  # the earlier views keep their repeats dropped
    np.testing.assert_allclose(rep.grasp_pose, first.grasp_pose, atol=1e-12)  # the same view, the same best
    far = first.grasp_pose.copy()
    far[:3, 3] += [0.3, 0.0, 0.0]
    same = grasp_loop(view, kinect, gripper, max_reorientations=0, avoid=[far])
    np.testing.assert_array_equal(same.grasp_pose, first.grasp_pose)


@pytest.mark.parametrize("avoid", [[np.eye(3)], [np.full((4, 4), np.nan)], ["pose"]])
def test_a_malformed_memory_is_refused(kinect, gripper, avoid):
    from graspalign.errors import InputError

    with pytest.raises(InputError, match="avoid"):
        grasp_loop(make_view(Scene((BOXES[0],)), kinect, 0), kinect, gripper, avoid=avoid)


def test_after_a_failure_another_object_is_taken_first(kinect, gripper, world_grasp):
    """``avoid_object_radius``: both boxes offer grasps; the first loop takes the taller one. Given that grasp
    back as failed, the loop takes the other box (the failed one is masked out of the re-detection); with the
    option off it takes another grasp of the same box; with the other box gone it returns to the failed box."""
    tall, low = BOXES
    view = make_view(Scene((tall, low)), kinect, 0)
    first = grasp_loop(view, kinect, gripper, max_reorientations=0)
    assert first.grasp is not None

    def on(box: Box, res) -> bool:
        return bool(np.linalg.norm(world_grasp(res.grasp, T0).position[:2] - box.c[:2]) <= max(box.size[:2]) / 2)

    assert on(tall, first)
    other = grasp_loop(view, kinect, gripper, max_reorientations=0, avoid=[first.grasp_pose])
    assert other.grasp is not None and on(low, other)
    same = grasp_loop(view, kinect, gripper, max_reorientations=0, avoid=[first.grasp_pose], avoid_object_radius=0)
    assert same.grasp is not None and on(tall, same)
    alone = grasp_loop(
        make_view(Scene((tall,)), kinect, 0), kinect, gripper, max_reorientations=0, avoid=[first.grasp_pose]
    )
    assert alone.grasp is not None and on(tall, alone)
    with pytest.raises(Exception, match="avoid_object_radius"):
        grasp_loop(view, kinect, gripper, avoid_object_radius=-1.0)


def test_unchanged_around_sees_what_moved_within_the_hands_reach(kinect, gripper):
    """``unchanged_around``: the first box's grasp, looked at again after the other box (13 cm away) was taken:
    unchanged (a new noise draw too); after the first box moved 2 cm, or with a third box put 4 cm beside it:
    changed; at the other box's place once it is gone: changed. A centre behind the camera, or looked at
    outside the image: never the same; images of another size are refused."""
    near, far = BOXES
    assert np.linalg.norm(near.c[:2] - far.c[:2]) > 0.13
    reach = gripper.max_opening / 2 + gripper.finger_width

    def depth(boxes: tuple[Box, ...], seed: int = 0) -> np.ndarray:
        return render(Scene(boxes), kinect, T0, noise=DepthNoise(), rng=np.random.default_rng(seed)).depth

    before = depth((near, far))
    res = grasp_loop(make_view(Scene((near, far)), kinect, 0), kinect, gripper, max_reorientations=0, centre=False)
    assert res.grasp is not None
    pose = res.grasp_pose
    assert np.linalg.norm(to_world(pose[:3, 3], T0)[:2] - near.c[:2]) < 0.03  # the grasp is on the taller box
    assert unchanged_around(pose, before, depth((near, far), seed=1), kinect, reach)
    assert unchanged_around(pose, before, depth((near,), seed=2), kinect, reach)
    moved = Box.on_table(near.size, x=near.c[0] + 0.02, y=near.c[1], yaw_deg=25.0)
    assert not unchanged_around(pose, before, depth((moved,)), kinect, reach)
    beside = Box.on_table((0.03, 0.03, 0.04), x=near.c[0], y=near.c[1] + 0.06)
    assert not unchanged_around(pose, before, depth((near, beside)), kinect, reach)
    at_far = np.eye(4)
    at_far[:3, 3] = to_camera(np.array([far.c[0], far.c[1], far.size[2]]), T0)
    assert not unchanged_around(at_far, before, depth((near,)), kinect, reach)
    behind = pose.copy()
    behind[2, 3] = -0.5
    assert not unchanged_around(behind, before, before, kinect, reach)
    off = pose.copy()
    off[0, 3] += 5.0
    assert not unchanged_around(off, before, before, kinect, reach)
    with pytest.raises(Exception, match="depth images"):
        unchanged_around(pose, before, before[:-1], kinect, reach)
