"""The UR5e in the MuJoCo scenes: link placement from an independent DH product, the camera on the flange,
joint-space moves that report what the links touch, and one evaluated trial with the arm."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from _mjgeom import support  # the shared compiled-geometry helpers (tests/sim/_mjgeom.py)

from graspalign.robot import UR5e
from graspalign.sim import arm as arm_mod
from graspalign.sim import hand as hand_mod
from graspalign.sim import scenes
from graspalign.sim.kinect import KINECT_V1, add_camera

D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def dh_frames(q: np.ndarray) -> list[np.ndarray]:
    out = [np.eye(4)]
    for i in range(6):
        c, s, ca, sa = math.cos(q[i]), math.sin(q[i]), math.cos(ALPHA[i]), math.sin(ALPHA[i])
        out.append(
            out[-1]
            @ np.array(
                [[c, -s * ca, s * sa, A[i] * c], [s, c * ca, -c * sa, A[i] * s], [0, sa, ca, D[i]], [0, 0, 0, 1.0]]
            )
        )
    return out


@pytest.fixture(scope="module")
def scene():
    mount = arm_mod.ArmMount()

    def extra(spec: mujoco.MjSpec) -> None:
        hand_mod.add_hand(spec, mount_gripper())
        add_camera(spec)
        arm_mod.add_arm(spec, mount)

    sc = scenes.build_scene(1, "a", np.random.default_rng(0), extra=extra)
    return sc, mount, arm_mod.arm_handles(sc.model, mount, 1)


def mount_gripper():
    from graspalign.gripper import Gripper

    return Gripper()


def test_link_capsules_sit_where_the_dh_frames_put_them(scene):
    sc, mount, h = scene
    model, data = sc.model, sc.data
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 6)
        h.place(data, q)
        mujoco.mj_forward(model, data)
        F = [mount.base @ f for f in dh_frames(q)]
        for cap, g in zip(mount.arm.capsules, h.geoms, strict=True):
            a = (F[cap.frame_a] @ np.r_[cap.point_a, 1])[:3]
            b = (F[cap.frame_b] @ np.r_[cap.point_b, 1])[:3]
            # a compiled capsule: centre, axis along its z, half-length size[1], radius size[0]
            c, z = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)[:, 2]
            half = model.geom_size[g, 1]
            ends = sorted([c + half * z, c - half * z], key=lambda p: np.linalg.norm(p - a))
            assert np.allclose(ends[0], a, atol=1e-9) and np.allclose(ends[1], b, atol=1e-9)
            assert model.geom_size[g, 0] == pytest.approx(cap.radius)


def test_the_camera_rides_on_the_flange_and_the_first_view_is_reached(scene):
    sc, mount, h = scene
    T0 = np.eye(4)
    T0[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T0[:3, 3] = (0.0, 0.0, 0.70)
    run = arm_mod.ArmRun(sc.model, sc.data, h, KINECT_V1, T0)
    F = dh_frames(h.q)
    cam = mount.base @ F[6] @ mount.tool.flange_camera
    assert np.allclose(cam, T0, atol=1e-9)
    assert run.view_ok(np.eye(4))
    # 3 m away along the table: out of reach
    far = np.eye(4)
    far[0, 3] = 3.0
    assert not run.view_ok(far) and run.counts["views_unreachable"] == 1


def test_a_joint_space_move_into_an_object_reports_it_and_a_move_above_does_not(scene):
    sc, mount, h = scene
    model, data = sc.model, sc.data
    body = sc.object_bodies["a"]
    mujoco.mj_forward(model, data)
    top = float(support(model, data, body, np.array([[0.0, 0.0, 1.0]]))[0])
    centre = data.xipos[body].copy()

    def down(z: float, x: float = centre[0], y: float = centre[1]) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = (x, y, z)
        return np.linalg.inv(mount.base) @ T  # flange pose in the base frame

    high = h.solve(down(0.40), points=None)
    assert high.reachable
    h.q = high.q.copy()
    # 30 cm sideways at the same height: the links stay clear of everything
    side = h.solve(down(0.40, x=centre[0] + 0.3))
    assert side.reachable and h.move(model, data, side.q) == set()
    h.q = high.q.copy()
    # down until the flange is 1 cm below the object's top: the wrist capsule (reaching the flange) is inside it
    low = UR5e().ik(down(top - 0.01))
    low = UR5e().nearest(low, h.q)[0]
    assert np.max(np.abs(low - h.q)) < 1.5  # the same branch: a short move
    # independent check that the last link's end is in the object's top
    flange = (mount.base @ dh_frames(low)[6])[:3, 3]
    assert flange[2] < top
    hit = h.move(model, data, low)
    assert "obj_a" in hit and "table" not in hit
    # down through the table: the table is reported
    h.q = high.q.copy()
    under = UR5e().nearest(UR5e().ik(down(-0.05, x=centre[0] + 0.3)), h.q)[0]
    assert "table" in h.move(model, data, under)


def test_one_trial_with_the_arm_records_reachability():
    from graspalign.sim.trial import RunConfig, run_scene

    attempts = run_scene(RunConfig(setup=1, objects=("a",), seed=3, robot="ur5e"))
    rec = attempts[0].record
    assert rec["success"], rec["reason"]
    arm = rec["arm"]
    assert arm["execute"] == "ok" and arm["arm_collisions"] == 0
    # the arm ends at the lift configuration: the TCP 10 cm above the executed grasp
    q = np.array(arm["q"])
    m = arm_mod.ArmMount()
    tcp = m.base @ dh_frames(q)[6] @ m.tool.flange_grasp
    assert np.allclose(tcp[:3, 3], np.array(rec["grasp"]["position_world"]) + np.array([0, 0, 0.10]), atol=1e-3)


def _top_down(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # closing x, approach down
    T[:3, 3] = (x, y, z)
    return T


def _arm_scene(extra_body=None):
    mount = arm_mod.ArmMount()

    def extra(spec: mujoco.MjSpec) -> None:
        hand_mod.add_hand(spec, mount_gripper())
        add_camera(spec)
        arm_mod.add_arm(spec, mount)
        if extra_body is not None:
            extra_body(spec)

    sc = scenes.build_scene(1, "a", np.random.default_rng(0), extra=extra)
    T0 = _top_down(0.0, 0.0, 0.70)
    T0[:3, :3] = np.diag([1.0, -1.0, -1.0])
    h = arm_mod.arm_handles(sc.model, mount, 1)
    return sc, mount, h, arm_mod.ArmRun(sc.model, sc.data, h, KINECT_V1, T0)


def test_the_links_follow_the_hand_through_approach_squeeze_and_lift():
    sc, mount, h, run = _arm_scene()
    model, data = sc.model, sc.data
    body = sc.object_bodies["a"]
    mujoco.mj_forward(model, data)
    top = float(support(model, data, body, np.array([[0.0, 0.0, 1.0]]))[0])
    c = data.xipos[body]
    T = _top_down(c[0], c[1], top - 0.02)  # TCP 2 cm below the top: the fingers close on the object's sides
    hh = hand_mod.hand_handles(model)
    assert run.to_pregrasp(T, body, None) is None
    follow = run.follower(hh.mocap, frozenset(hh.bodies))
    out = hand_mod.execute_grasp(model, data, hh, T, 0.08, body, on_step=follow)
    assert out.success, out.reason
    assert follow.steps > 1000 and not follow.lost and follow.touched == set()
    # where the hand was commanded at the end: 10 cm above the grasp (independent of the arm code)
    up = T.copy()
    up[2, 3] += 0.10
    assert np.allclose(data.mocap_pos[hh.mocap], up[:3, 3], atol=1e-12)
    # the links sit at the DH frames (independent product) of a configuration whose TCP is there ...
    F = [mount.base @ f for f in dh_frames(h.q)]
    assert np.allclose(F[6] @ mount.tool.flange_grasp, up, atol=1e-9)
    for m, f in zip(h.mocap, h.frames, strict=True):
        assert np.allclose(data.mocap_pos[m], F[f][:3, 3], atol=1e-12)
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, data.mocap_quat[m])
        assert np.allclose(R.reshape(3, 3), F[f][:3, :3], atol=1e-9)
    assert run.note_execution(follow) is None and run.counts["arm_collisions"] == 0


def test_a_link_driven_through_a_box_during_the_approach_records_the_contact():
    mount = arm_mod.ArmMount()
    arm = UR5e()
    T = _top_down(0.15, -0.15, 0.05)
    pre = T.copy()
    pre[2, 3] += 0.10
    # where the forearm's middle is half-way down the approach, from the independent DH product
    inv_b, inv_g = np.linalg.inv(mount.base), np.linalg.inv(mount.tool.flange_grasp)
    q_pre = arm.nearest(arm.within_limits(arm.ik(inv_b @ pre @ inv_g))[0], np.array(arm_mod.HOME_Q))[0]
    mid = T.copy()
    mid[2, 3] += 0.05
    q_mid = arm.nearest(arm.ik(inv_b @ mid @ inv_g), q_pre)[0]
    k = [c.name for c in arm.capsules].index("forearm")
    cap = arm.capsules[k]
    F = [mount.base @ f for f in dh_frames(q_mid)]
    centre = 0.5 * ((F[cap.frame_a] @ np.r_[cap.point_a, 1])[:3] + (F[cap.frame_b] @ np.r_[cap.point_b, 1])[:3])

    def box(spec: mujoco.MjSpec) -> None:
        b = spec.worldbody.add_body(name="box", pos=list(centre), gravcomp=1.0)
        b.add_freejoint()
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.03, 0.03], mass=0.2)

    sc, mount, h, run = _arm_scene(box)
    model, data = sc.model, sc.data
    hh = hand_mod.hand_handles(model)
    # straight to the pre-grasp (the pre-check would refuse the path: the physics is what is tested here)
    h.q = q_pre.copy()
    h.place(data, h.q)
    mujoco.mj_forward(model, data)
    follow = run.follower(hh.mocap, frozenset(hh.bodies))
    hand_mod.execute_grasp(model, data, hh, T, 0.08, sc.object_bodies["a"], on_step=follow)
    assert "box" in follow.touched
    assert run.note_execution(follow) == "arm_collision" and run.counts["arm_collisions"] == 1
