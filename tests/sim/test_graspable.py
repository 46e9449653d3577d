"""Which objects no parallel jaw can take where they lie (:mod:`graspalign.sim.graspable`), the clutter
protocol's settling after objects leave the workspace, and the allowed pixels of a tilted view.

Ground truth: boxes, cylinders and parts the tests place, against the 85 mm Robotiq-sized gripper.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")

import mujoco

from graspalign.gripper import Gripper
from graspalign.sim.clutter_scenes import WORKSPACE_HALF, remove_and_wait
from graspalign.sim.clutter_trial import _column_mask
from graspalign.sim.graspable import body_parts_world, parallel_jaw_graspable, support_below
from graspalign.sim.kinect import KINECT_V1
from graspalign.sim.mesh_objects import MeshObject, add_mesh_object, mass_properties_of_parts
from graspalign.sim.physics import new_spec
from graspalign.sim.scenes import add_table, object_pose, settle
from graspalign.synthetic import top_down_pose

GRIP = Gripper()


def _box(size: tuple[float, float, float], tilt_deg: float = 0.0, axis: int = 1) -> np.ndarray:
    """Corners of a box of edge lengths ``size`` (m), tilted ``tilt_deg`` about world x (axis 0) or y (1),
    resting with its lowest corner on the table z = 0."""
    h = np.asarray(size) / 2
    c = np.array([[x, y, z] for x in (-h[0], h[0]) for y in (-h[1], h[1]) for z in (-h[2], h[2])])
    a = math.radians(tilt_deg)
    ca, sa = math.cos(a), math.sin(a)
    R = (
        np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
        if axis == 0
        else np.array([[ca, 0, sa], [0, 1, 0], [-sa, 0, ca]])
    )
    p = c @ R.T
    return p - [0, 0, p[:, 2].min()]


def _cylinder_lying(r: float, length: float) -> np.ndarray:
    a = np.arange(32) * 2 * np.pi / 32
    ring = np.column_stack([r * np.cos(a), r * np.sin(a) + r])  # (y, z) around the axis along x
    return np.vstack([np.column_stack([np.full(32, x), ring]) for x in (-length / 2, length / 2)])


def test_a_flat_box_lying_flat_wider_than_the_gripper_every_way_is_ungraspable() -> None:
    assert not parallel_jaw_graspable([_box((0.20, 0.14, 0.04))], 0.0, GRIP)
    # a jaw closing across the 40 mm thickness would need a finger under the box: under the table
    assert not parallel_jaw_graspable([_box((0.20, 0.14, 0.04), tilt_deg=1.0)], 0.0, GRIP)


def test_the_same_box_on_edge_raised_or_narrow_is_graspable() -> None:
    assert parallel_jaw_graspable([_box((0.04, 0.14, 0.20))], 0.0, GRIP)  # standing on its 40 mm edge
    assert parallel_jaw_graspable([_box((0.20, 0.14, 0.04), tilt_deg=25.0)], 0.0, GRIP)  # one end raised
    assert parallel_jaw_graspable([_box((0.20, 0.07, 0.04))], 0.0, GRIP)  # 70 mm wide: from the top
    assert parallel_jaw_graspable([_cylinder_lying(0.035, 0.2)], 0.0, GRIP)  # a lying can, across it


def test_a_cube_wider_than_the_opening_is_ungraspable_and_a_narrow_part_of_it_makes_it_graspable() -> None:
    cube = _box((0.10, 0.10, 0.10))
    assert not parallel_jaw_graspable([cube], 0.0, GRIP)
    handle = _box((0.02, 0.06, 0.02)) + np.array([0.06, 0.0, 0.04])  # a 20 mm bar standing off the side, 40 mm up
    assert parallel_jaw_graspable([cube, handle], 0.0, GRIP)
    assert parallel_jaw_graspable([cube], 0.0, Gripper(max_opening=0.11))  # a wider jaw takes it


def _mesh(parts: tuple[np.ndarray, ...], mass: float) -> MeshObject:
    parts = tuple(np.asarray(p, dtype=float) - np.asarray(p, dtype=float).mean(axis=0) for p in parts)
    com, inertia = mass_properties_of_parts(parts, mass)
    return MeshObject("box", parts, mass, com, inertia)


def test_body_parts_world_follow_the_body_pose() -> None:
    spec = new_spec()
    add_table(spec)
    add_mesh_object(spec, _mesh((_box((0.20, 0.14, 0.04)),), 0.3), "o0", (0.0, 0.0, 0.02))
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    pts = np.vstack(body_parts_world(m, d, m.body("obj_o0").id))
    np.testing.assert_allclose(pts.min(axis=0), [-0.10, -0.07, 0.0], atol=1e-6)
    np.testing.assert_allclose(pts.max(axis=0), [0.10, 0.07, 0.04], atol=1e-6)


def test_a_flat_box_lying_on_another_is_judged_against_the_box_under_it() -> None:
    """A 200 x 140 x 40 mm box settled on a 220 x 160 x 40 mm one: against the table (z = 0) a jaw could close
    across its thickness, 40 mm up; against what lies under it (the lower box's top) it cannot. A 70 mm wide
    box on the same lower box stays graspable across its width, and the lower box (on the table) is
    ungraspable either way."""
    spec = new_spec()
    add_table(spec)
    add_mesh_object(spec, _mesh((_box((0.22, 0.16, 0.04)),), 0.5), "o0", (0.0, 0.0, 0.02))
    add_mesh_object(spec, _mesh((_box((0.20, 0.14, 0.04)),), 0.3), "o1", (0.0, 0.0, 0.061))
    add_mesh_object(spec, _mesh((_box((0.20, 0.07, 0.04)),), 0.3), "o2", (0.5, 0.0, 0.02))
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    settle(m, d, max_time=1.0)
    upper, lower = m.body("obj_o1").id, m.body("obj_o0").id
    assert object_pose(m, d, "o1")[0][2] == pytest.approx(0.06, abs=0.003)  # resting on the lower box
    below = support_below(m, d, upper)
    pts = np.vstack(body_parts_world(m, d, upper))
    np.testing.assert_allclose(below(pts), 0.04, atol=0.002)  # the lower box's top under every corner
    assert parallel_jaw_graspable(body_parts_world(m, d, upper), 0.0, GRIP)
    assert not parallel_jaw_graspable(body_parts_world(m, d, upper), below, GRIP)
    assert not parallel_jaw_graspable(body_parts_world(m, d, lower), support_below(m, d, lower), GRIP)
    np.testing.assert_allclose(support_below(m, d, lower)(np.vstack(body_parts_world(m, d, lower))), 0.0, atol=0.002)
    # under the upper box, a ray started just above the lower box's top begins inside the upper box: its
    # bottom face (facing down) is passed, and the table is what lies below
    assert support_below(m, d, lower)(np.array([[0.0, 0.0, 0.04]]))[0] == pytest.approx(0.0, abs=0.002)
    # the narrow box, moved onto the stack: across its 70 mm it is taken from the top
    qadr = m.jnt_qposadr[m.body_jntadr[m.body("obj_o2").id]]
    d.qpos[qadr : qadr + 3] = [0.0, 0.0, 0.101]
    mujoco.mj_forward(m, d)
    settle(m, d, max_time=1.0)
    narrow = m.body("obj_o2").id
    assert parallel_jaw_graspable(body_parts_world(m, d, narrow), support_below(m, d, narrow), GRIP)


def test_an_object_resting_on_one_that_left_the_workspace_falls_before_the_next_view() -> None:
    """A plank whose origin lies outside the workspace holds a block 6 cm up; taking the plank out without
    settling would leave the block hovering in the next view."""
    spec = new_spec()
    add_table(spec)
    plank = _mesh((_box((0.16, 0.08, 0.06)),), 0.5)
    block = _mesh((_box((0.04, 0.04, 0.04)),), 0.1)
    x0 = WORKSPACE_HALF + 0.02
    add_mesh_object(spec, plank, "o0", (x0, 0.0, 0.03))
    add_mesh_object(spec, block, "o1", (x0 - 0.06, 0.0, 0.08))
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    settle(m, d, max_time=1.0)
    assert object_pose(m, d, "o1")[0][2] == pytest.approx(0.08, abs=0.005)  # on the plank
    gone = remove_and_wait(m, d, ["o0", "o1"])
    assert gone == ["o0"]
    assert object_pose(m, d, "o1")[0][2] == pytest.approx(0.02, abs=0.005)  # fell onto the table


def test_a_tilted_view_allows_the_objects_above_the_workspace() -> None:
    """Straight down, the allowed pixels are the workspace's floor; tilted 60 deg, also the pixels of a point
    15 cm above the workspace's centre, which the floor's image misses."""
    poly = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float) * (WORKSPACE_HALF + 0.01)
    down = top_down_pose(0.7)
    top = _column_mask(KINECT_V1, down, poly)
    assert top[240, 320] and not top[5, 5]
    a = math.radians(60.0)
    target = np.array([0.0, 0.0, 0.15])
    z = np.array([-math.sin(a), 0.0, -math.cos(a)])  # optical axis
    x = np.array([0.0, 1.0, 0.0])
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = target - 0.5 * z
    mask = _column_mask(KINECT_V1, T, poly)
    assert mask[240, 320]  # the aimed point, 15 cm up, at the image centre
    assert mask.sum() > top.sum() / 4


def test_the_summary_counts_ungraspable_leftovers_beside_the_dr() -> None:
    from graspalign.evaluation.clutter import ClutterConfig, summarize_clutter

    cfg = ClutterConfig(scene="pile", objects="household", trials=2)
    base = {"object_set": "household", "object": "can", "executed": True, "success": True, "outcome": "success"}
    recs = [
        {**base, "task": "t0", "task_index": 0, "attempt": 0, "round": 0, "last": True, "placed": 4,
         "removed_total": 1, "trial_end": "no_grasp", "left_objects": ["flat_box", "flat_box", "mug"],
         "left_ungraspable": ["flat_box", "flat_box"]},
        {**base, "task": "t1", "task_index": 1, "attempt": 0, "round": 0, "last": True, "placed": 2,
         "removed_total": 2, "trial_end": "cleared", "left_objects": [], "left_ungraspable": []},
    ]  # fmt: skip
    s = summarize_clutter(cfg, recs)
    assert (s["dr"]["removed"], s["dr"]["placed"]) == (3, 6)  # the benchmark's DR is unchanged
    assert s["left_at_end"] == {"objects": 3, "ungraspable": 2, "ungraspable_objects": {"flat_box": 2}}
    assert (s["dr_graspable_at_end"]["removed"], s["dr_graspable_at_end"]["placed"]) == (3, 4)
    old = [{k: v for k, v in r.items() if not k.startswith("left_")} for r in recs]
    assert summarize_clutter(cfg, old)["dr_graspable_at_end"] is None  # records that do not say: not guessed
