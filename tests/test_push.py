"""plan_push: where the closed fingers come down and which way they slide the object that offered no grasp.

Ground truth from the scenes the tests build: boxes on the table z = 0, seen straight down from 0.7 m by
the Kinect v1 model (noise on); the push is checked in the world frame against the boxes' known geometry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspalign.errors import InputError
from graspalign.push import Push, PushConfig, plan_push
from graspalign.synthetic import Box, top_down_pose

T = top_down_pose(0.7)
LID = Box((0.20, 0.15, 0.04), centre=(0.0, 0.0, 0.02))  # wider than the gripper every way


def _world(push: Push) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start, direction and support normal of a push in the world frame."""
    R, t = T[:3, :3], T[:3, 3]
    return R @ push.start + t, R @ push.direction, R @ push.normal


def _plan(render_scene, kinect, gripper, shapes, **kw):  # type: ignore[no-untyped-def]
    return plan_push(render_scene(shapes, pose=T, seed=0).depth, kinect, gripper, **kw)


def test_push_comes_down_beside_the_box_and_slides_it_along_the_table(render_scene, kinect, gripper) -> None:
    """Alone on the table the lid is pushed along its short side, through its centre, far enough to clear its
    own footprint; the fingers start on the table beside it, below its top."""
    p = _plan(render_scene, kinect, gripper, [LID])
    assert p is not None
    start, d, n = _world(p)
    assert n[2] == pytest.approx(1.0, abs=0.01)
    assert abs(d[2]) < 0.01 and abs(d[1]) > 0.98  # horizontal, along the 150 mm side
    assert start[2] == pytest.approx(p.height, abs=0.004)
    assert PushConfig().min_push_height <= p.height <= 0.04 - 0.005  # against the lid's side, below its top
    assert abs(start[0]) < 0.01  # on the line through the centre
    # behind the lid's back edge by the clearance plus the finger thickness, not inside it
    back = abs(start[1]) - 0.075
    assert back == pytest.approx(PushConfig().clearance + gripper.finger_thickness, abs=0.006)
    assert np.sign(d[1]) == -np.sign(start[1])  # towards the lid
    # the stroke clears the footprint: the clearance, the 150 mm side and the room
    cfg = PushConfig()
    assert p.travel == pytest.approx(cfg.clearance + 0.15 + cfg.room, abs=0.01)
    assert p.target_height == pytest.approx(0.04, abs=0.004)
    assert p.blocked == 0.0


def test_push_does_not_drive_the_box_into_a_tall_neighbour(render_scene, kinect, gripper) -> None:
    """A 150 mm tall block 40 mm from the lid's +y side: pushing towards it would land on it, and pushing
    away from it needs the palm above the block's top: neither is chosen."""
    tower = Box((0.06, 0.05, 0.15), centre=(0.0, 0.075 + 0.04 + 0.025, 0.075))
    p = _plan(render_scene, kinect, gripper, [LID, tower])
    assert p is not None
    _, d, _ = _world(p)
    assert abs(d[1]) < 0.5, d


def test_no_push_where_the_fingers_cannot_come_down(render_scene, kinect, gripper) -> None:
    """A block boxed in by walls 10 mm away on every side, taller than the palm clears: no push."""
    block = Box((0.08, 0.08, 0.04), centre=(0.0, 0.0, 0.02))
    walls = [
        Box((0.12, 0.02, 0.20), centre=(0.0, 0.06, 0.10)),
        Box((0.12, 0.02, 0.20), centre=(0.0, -0.06, 0.10)),
        Box((0.02, 0.10, 0.20), centre=(0.06, 0.0, 0.10)),
        Box((0.02, 0.10, 0.20), centre=(-0.06, 0.0, 0.10)),
    ]
    z = render_scene([block, *walls], pose=T, seed=0)
    mask = z.labels == 0
    assert plan_push(z.depth, kinect, gripper, target_mask=mask) is None
    # without the walls the same block is pushed
    assert _plan(render_scene, kinect, gripper, [block]) is not None


def test_a_direction_to_avoid_is_not_tried_again(render_scene, kinect, gripper) -> None:
    first = _plan(render_scene, kinect, gripper, [LID])
    assert first is not None
    again = _plan(render_scene, kinect, gripper, [LID], avoid=[first.direction])
    assert again is not None
    angle = math.degrees(math.acos(float(np.clip(first.direction @ again.direction, -1, 1))))
    assert angle > PushConfig().avoid_angle_deg
    # avoiding every direction leaves nothing
    cfg = PushConfig(directions=4)
    assert _plan(render_scene, kinect, gripper, [LID], config=cfg) is not None
    R = T[:3, :3].T
    every = [R @ np.array([math.cos(a), math.sin(a), 0.0]) for a in np.arange(8) * math.pi / 4]
    assert _plan(render_scene, kinect, gripper, [LID], config=cfg, avoid=every) is None


def test_target_mask_chooses_the_object_pushed(render_scene, kinect, gripper) -> None:
    """Two lids side by side: the mask of the lower one makes it the one pushed, not the highest."""
    low = Box((0.12, 0.10, 0.03), centre=(-0.10, 0.0, 0.015))
    high = Box((0.12, 0.10, 0.06), centre=(0.10, 0.0, 0.03))
    r = render_scene([low, high], pose=T, seed=0)
    by_default = plan_push(r.depth, kinect, gripper)
    masked = plan_push(r.depth, kinect, gripper, target_mask=r.labels == 0)
    assert by_default is not None and masked is not None
    assert by_default.target_height == pytest.approx(0.06, abs=0.005)
    assert masked.target_height == pytest.approx(0.03, abs=0.005)
    start, d, _ = _world(masked)
    # the stroke line runs through the low lid's centre
    c = np.array([-0.10, 0.0])
    off = c - start[:2]
    assert abs(off[0] * d[1] - off[1] * d[0]) < 0.01


def test_push_pose_is_a_hand_frame_pointing_into_the_support(render_scene, kinect, gripper) -> None:
    p = _plan(render_scene, kinect, gripper, [LID])
    assert p is not None
    P = p.pose()
    R = P[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(P[:3, 0], p.direction) and np.allclose(P[:3, 2], -p.normal)
    assert np.allclose(p.end, p.start + p.travel * p.direction)
    js = p.to_json()
    assert js["travel"] == pytest.approx(p.travel, abs=1e-4) and len(js["start"]) == 3


def test_inputs_are_checked(kinect, gripper) -> None:
    with pytest.raises(InputError):
        plan_push(np.zeros((10, 10), np.float32), kinect, gripper)
    with pytest.raises(InputError):
        plan_push(np.zeros((480, 640), np.float32), kinect, gripper, allowed=np.ones((4, 4), bool))
    with pytest.raises(InputError):
        PushConfig(cell=0.0)
    with pytest.raises(InputError):
        PushConfig(min_travel=0.5)
    with pytest.raises(InputError):
        PushConfig(cell=True)  # a bool is not a length
    # nothing seen: no support, no push
    assert plan_push(np.zeros((480, 640), np.float32), kinect, gripper) is None
    # an empty table: nothing to push
    flat = np.full((480, 640), 0.7, np.float32)
    assert plan_push(flat, kinect, gripper) is None


def test_grasp_loop_returns_a_push_only_without_a_grasp(render_scene, kinect, gripper) -> None:
    """grasp_loop(push=...): the too-wide lid gets a push in the result (planned on the first view: on the
    table beside the lid, below its top), the graspable box none; without push= the lid gets none either."""
    from graspalign.loop import grasp_loop

    def viewer(shapes):  # type: ignore[no-untyped-def]
        return lambda pose: render_scene(shapes, pose=T @ pose, seed=0).depth

    box = [Box((0.06, 0.04, 0.05), centre=(0.0, 0.0, 0.025))]
    res = grasp_loop(viewer([LID]), kinect, gripper, max_reorientations=1, push=PushConfig())
    assert res.grasp is None and res.push is not None
    start, d, _ = _world(res.push)
    assert 0.005 < start[2] < 0.04 and abs(d[2]) < 0.01
    assert abs(start[0]) > 0.10 or abs(start[1]) > 0.075  # outside the lid's footprint
    assert grasp_loop(viewer([LID]), kinect, gripper, max_reorientations=1).push is None
    ok = grasp_loop(viewer(box), kinect, gripper, max_reorientations=1, push=PushConfig())
    assert ok.grasp is not None and ok.push is None
