"""UR5e kinematics and reachability against geometry the tests build (an independent DH product, boxes)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.errors import InputError
from graspalign.robot import Bin, Tool, UR5e, load_transform, reachable, reachable_realignment, tools

D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def _rz(t: float) -> np.ndarray:
    m = np.eye(4)
    m[:2, :2] = [[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]]
    return m


def _rx(t: float) -> np.ndarray:
    m = np.eye(4)
    m[1:3, 1:3] = [[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]]
    return m


def _tr(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def dh_product(q: np.ndarray) -> list[np.ndarray]:
    """Frames 0..6 as the product Rz(theta) Tz(d) Tx(a) Rx(alpha), one matrix at a time."""
    frames = [np.eye(4)]
    for i in range(6):
        frames.append(frames[-1] @ _rz(q[i]) @ _tr(0, 0, D[i]) @ _tr(A[i], 0, 0) @ _rx(ALPHA[i]))
    return frames


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_fk_equals_the_dh_product_for_10000_random_joint_vectors():
    rng = np.random.default_rng(0)
    q = rng.uniform(-2 * np.pi, 2 * np.pi, size=(10_000, 6))
    T = UR5e().fk(q)
    ref = np.array([dh_product(qi)[-1] for qi in q])
    assert np.max(np.abs(T[:, :3, 3] - ref[:, :3, 3])) < 1e-12
    assert np.max(np.abs(T[:, :3, :3] - ref[:, :3, :3])) < 1e-12
    assert np.allclose(T[:, 3], [0, 0, 0, 1])
    # frames() (used for the link capsules) agrees too
    F = UR5e().frames(q[:50])
    assert np.allclose(F, np.array([dh_product(qi) for qi in q[:50]]), atol=1e-12)


def test_ik_of_fk_contains_q_modulo_2pi_and_every_solution_reproduces_the_pose():
    rng = np.random.default_rng(1)
    arm = UR5e()
    q = rng.uniform(-np.pi, np.pi, size=(4000, 6))
    # away from the singularities: wrist (sin q5 = 0), elbow (sin q3 = 0), shoulder (wrist centre at d4 from
    # the base axis)
    wrist = np.array([dh_product(qi)[5][:3, 3] for qi in q])
    away = (
        (np.abs(np.sin(q[:, 4])) > 0.05)
        & (np.abs(np.sin(q[:, 2])) > 0.05)
        & (np.hypot(wrist[:, 0], wrist[:, 1]) > D[3] + 0.01)
    )
    q = q[away][:1500]
    T = np.array([dh_product(qi)[-1] for qi in q])
    sols = arm.ik(T)
    for qi, Ti, s in zip(q, T, sols, strict=True):
        assert 1 <= len(s) <= 8
        diff = np.abs((s - qi + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
        assert diff.min() < 1e-7
        for sj in s:
            Tj = dh_product(sj)[-1]
            assert np.max(np.abs(Tj - Ti)) < 1e-9
            assert np.all(np.abs(sj) <= 2 * np.pi) and abs(sj[2]) <= np.pi


def test_single_pose_gives_k_by_6_and_generic_pose_has_8_solutions():
    arm = UR5e()
    q = np.array([0.3, -1.2, 1.4, -1.6, -1.5, 0.7])
    s = arm.ik(dh_product(q)[-1])
    assert s.shape == (8, 6)
    # 8 distinct configurations
    assert len({tuple(np.round(r, 6)) for r in s}) == 8


def test_batch_ik_gives_each_poses_own_solutions_and_a_wrist_singularity_no_duplicates():
    arm = UR5e()
    rng = np.random.default_rng(4)
    q = rng.uniform(-np.pi, np.pi, size=(40, 6))
    q[::4, 4] = 0.0  # wrist singular: q4 and q6 turn about one axis, the closed form's two wrist branches meet
    T = np.array([dh_product(qi)[-1] for qi in q])
    batch = arm.ik(T)
    assert len(batch) == len(T) and arm.ik(np.zeros((0, 4, 4))) == []
    for i, (qi, Ti, s) in enumerate(zip(q, T, batch, strict=True)):
        single = arm.ik(Ti)
        assert s.shape == single.shape and np.array_equal(s, single)
        if i % 4 and abs(math.sin(qi[2])) > 0.05:  # away from the singularities q is one of them (modulo 2 pi)
            assert np.abs((s - qi + np.pi) % (2 * np.pi) - np.pi).max(axis=1).min() < 1e-7
        for sj in s:
            assert np.max(np.abs(dh_product(sj)[-1] - Ti)) < 1e-9
        # no two solutions are the same configuration
        assert len({tuple(np.round(r, 7)) for r in s}) == len(s)


def test_a_pose_beyond_the_reach_has_no_solution():
    rng = np.random.default_rng(2)
    arm = UR5e()
    shoulder = np.array([0.0, 0.0, D[0]])
    # The published reach is 0.85 m; with the wrist stretched out the flange gets at most
    # |a2| + |a3| + wrist lengths away from the shoulder (< 1.0 m): 1.0 m is beyond any orientation.
    for _ in range(300):
        T = np.eye(4)
        T[:3, :3] = _random_rotation(rng)
        d = rng.normal(size=3)
        T[:3, 3] = shoulder + 1.0 * d / np.linalg.norm(d)
        assert len(arm.ik(T)) == 0
    # and the reach test is not vacuous: a stretched arm reaching 0.85 m sideways is found
    q = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    T = dh_product(q)[-1]
    assert np.hypot(*T[:2, 3]) > 0.8
    assert len(arm.ik(T)) > 0


def test_a_pose_inside_the_base_cylinder_has_no_solution():
    rng = np.random.default_rng(3)
    arm = UR5e()
    for _ in range(300):
        R = _random_rotation(rng)
        r = rng.uniform(0.0, D[3] - 0.005)  # wrist centre closer to the base axis than the shoulder offset d4
        phi = rng.uniform(0, 2 * np.pi)
        wrist = np.array([r * math.cos(phi), r * math.sin(phi), rng.uniform(-0.3, 0.6)])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = wrist + D[5] * R[:, 2]
        assert len(arm.ik(T)) == 0
    # batch form: a list of empty arrays
    assert all(len(s) == 0 for s in arm.ik(np.stack([T, T])))


def test_joint_limits_are_applied():
    q = np.array([0.3, -1.2, 1.4, -1.6, -1.5, 0.7])
    T = dh_product(q)[-1]
    tight = UR5e(limits=((-1.0, 1.0),) * 6)
    for s in tight.ik(T):
        assert np.all(np.abs(s) <= 1.0)
    assert len(tight.ik(T)) < len(UR5e().ik(T))


def _down(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """A grasp/TCP pose approaching straight down (base frame)."""
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


def _segment_hits_box(a: np.ndarray, b: np.ndarray, r: float, centre: np.ndarray, half: np.ndarray) -> bool:
    t = np.linspace(0, 1, 400)[:, None]
    p = a + t * (b - a)
    return bool(np.any(np.linalg.norm(np.maximum(np.abs(p - centre) - half, 0), axis=1) < r))


def test_a_forearm_through_a_bin_wall_is_reported_as_a_collision():
    arm = UR5e()
    tool = Tool()
    # Grasp in front of the robot, straight down, 0.55 m out at table height (base frame = world).
    grasp = _down(0.0, -0.55, 0.05)
    free = reachable([grasp], np.eye(4), arm=arm, tool=tool)
    assert free.grasps[0].reachable, free.grasps[0].reason
    q = free.grasps[0].grasp.q
    F = dh_product(q)
    # the forearm runs from the elbow (frame 2) to wrist 1 (frame 3): put a tall wall across its middle
    mid = (F[2][:3, 3] + F[3][:3, 3]) / 2
    wall_centre = np.array([0.0, mid[1], 0.25])
    half = np.array([0.3, 0.004, 0.25])
    # the test's own check that this wall really crosses the forearm of that configuration
    assert _segment_hits_box(F[2][:3, 3], F[3][:3, 3], 1e-6, wall_centre, half)
    # a bin whose +y wall (seen from the grasp) is that wall: inner y half-size = distance grasp -> wall
    hy = abs(wall_centre[1] - grasp[1, 3]) - 0.004
    pose = np.eye(4)
    pose[:3, 3] = (0.0, grasp[1, 3], 0.0)
    tall = Bin(pose, inner=(0.6, 2 * hy), wall_height=0.5)
    got = reachable([grasp], np.eye(4), arm=arm, tool=tool, bins=[tall])
    assert not got.grasps[0].reachable
    assert got.grasps[0].reason.endswith(":collision")
    # a low bin of the same size clears the arm
    low = Bin(pose, inner=(0.6, 2 * hy), wall_height=0.03)
    assert reachable([grasp], np.eye(4), arm=arm, tool=tool, bins=[low]).grasps[0].reachable


def test_depth_points_are_obstacles_for_the_links():
    cam = Camera(160, 120, 120.0, 120.0, 79.5, 59.5)
    # camera looking straight down from 0.9 m above the table at (0, -0.5); a flat table 0.9 m away
    B = _down(0.0, -0.5, 0.9)
    table = np.full((120, 160), 0.9, np.float32)
    grasp_cam = np.linalg.inv(B) @ _down(0.0, -0.55, 0.05)
    assert reachable([grasp_cam], B, depth=table, camera=cam).grasps[0].reachable
    # a shelf 0.25 m above the table under the whole view: the pre-grasp's flange (0.26 m) is above it, the
    # grasp's wrist (0.1 m lower) inside it
    shelf = np.full((120, 160), 0.65, np.float32)
    r = reachable([grasp_cam], B, depth=shelf, camera=cam).grasps[0]
    assert not r.reachable and r.reason == "grasp:collision" and r.pregrasp.reachable
    # a shelf 0.4 m up: already the pre-grasp's wrist is inside it
    r = reachable([grasp_cam], B, depth=np.full((120, 160), 0.5, np.float32), camera=cam).grasps[0]
    assert r.reason == "pregrasp:collision"
    # unreachable grasp far away
    far = np.linalg.inv(B) @ _down(0.0, -1.3, 0.05)
    assert reachable([far], B).grasps[0].reason == "pregrasp:no_ik"


def test_self_collision_is_detected():
    arm = UR5e()
    # elbow folded so the wrist comes back onto the base: wrist near the shoulder housing
    q = np.array([0.0, -1.2, 2.9, 0.0, 0.0, 0.0])
    F = dh_product(q)
    assert np.linalg.norm(F[5][:3, 3] - F[1][:3, 3]) < 0.2
    assert arm.self_collision(q)
    assert not arm.self_collision(np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]))


def test_realignment_choice_skips_unreachable_candidates():
    from graspalign.planes import PlaneSet
    from graspalign.realign import choose_plane
    from graspalign.results import Plane

    p1 = Plane(np.array([0.6, 0.0, -0.8]), np.array([0.0, 0.0, 0.5]), 500)
    p2 = Plane(np.array([-0.6, 0.0, -0.8]), np.array([0.0, 0.0, 0.5]), 400)
    found = PlaneSet(
        planes=(p1, p2), pixels=(), rejected=(), anchor_px=None, anchor=None, grid=float("nan"), threshold=0.0
    )
    real = choose_plane(found)
    assert real is not None and real.plane is p1
    # only views with the camera on the -x side (p2's) are reachable
    pick = reachable_realignment(real, lambda pose: pose[0, 3] < 0)
    assert pick is not None and pick.plane is p2
    assert np.allclose(pick.camera_pose[:3, 2], -p2.normal / np.linalg.norm(p2.normal))
    assert reachable_realignment(real, lambda pose: False) is None


def test_tools_of_the_presets_put_the_tcp_beyond_the_fingers():
    for name, tool in tools().items():
        assert tool.name == name
        assert 0.08 < tool.flange_grasp[2, 3] < 0.2
        assert np.allclose(tool.flange_camera[:3, :3], np.eye(3))


def test_load_transform_json_and_tf(tmp_path):
    T = _down(0.1, -0.5, 0.7, yaw=0.3)
    (tmp_path / "a.json").write_text(json.dumps(T.tolist()))
    assert np.allclose(load_transform(tmp_path / "a.json"), T)
    lines = ["camera", "base", " ".join(map(str, T[:3, 3]))] + [" ".join(map(str, r)) for r in T[:3, :3]]
    (tmp_path / "a.tf").write_text("\n".join(lines) + "\n")
    assert np.allclose(load_transform(tmp_path / "a.tf"), T)
    (tmp_path / "bad.json").write_text("[[1, 2], [3, 4]]")
    with pytest.raises(InputError):
        load_transform(tmp_path / "bad.json")


# ------------------------------------------------------------------------------------------------ the CLI
def _box_scene():
    from graspalign.synthetic import Box, DepthNoise, Scene, render, top_down_pose

    cam = Camera.from_fov(640, 480, 57)
    pose = top_down_pose(0.65)  # T_world_cam, the box at the world origin
    box = Box.on_table((0.06, 0.04, 0.05), x=0.02, y=-0.01, yaw_deg=20.0)
    return render(Scene((box,)), cam, pose, noise=DepthNoise(), rng=0).depth, pose


@pytest.mark.parametrize("form", ["json", "tf"])
def test_cli_detect_with_ur5e_marks_each_grasp_reachable_with_a_reason(tmp_path, capsys, form):
    from graspalign.cli import main

    depth, T_world_cam = _box_scene()
    np.save(tmp_path / "box.npy", depth)

    def write(name: str, base_xy: tuple[float, float]) -> str:
        T_world_base = np.eye(4)
        T_world_base[:2, 3] = base_xy
        T = np.linalg.inv(T_world_base) @ T_world_cam  # base_from_camera
        if form == "json":
            (tmp_path / f"{name}.json").write_text(json.dumps(T.tolist()))
            return str(tmp_path / f"{name}.json")
        rows = ["camera", "base", " ".join(f"{x!r}" for x in T[:3, 3].tolist())]
        rows += [" ".join(f"{x!r}" for x in r) for r in T[:3, :3].tolist()]
        (tmp_path / f"{name}.tf").write_text("\n".join(rows) + "\n")
        return str(tmp_path / f"{name}.tf")

    # the base 0.5 m beside the box on the table: the box's grasps are within reach
    near = write("near", (0.0, 0.5))
    assert main(["detect", str(tmp_path / "box.npy"), "--robot", "ur5e", "--base-from-camera", near]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["grasps"] and doc["robot"]["model"] == "ur5e"
    for g in doc["grasps"]:
        assert g["reachability"]["reachable"] and g["reachability"]["reason"] == "ok"
        q = np.array(g["reachability"]["q"]["grasp"])
        # the joint angles put the TCP where the grasp is (world frame built by the test)
        T_world_base = np.eye(4)
        T_world_base[:2, 3] = (0.0, 0.5)
        tcp = T_world_base @ dh_product(q)[-1] @ Tool().flange_grasp
        assert np.allclose(tcp[:3, 3], (T_world_cam @ np.r_[g["position"], 1.0])[:3], atol=2e-6)
    # 2 m away: nothing is reachable, and the JSON says why
    far = write("far", (0.0, 2.0))
    assert main(["detect", str(tmp_path / "box.npy"), "--robot", "ur5e", "--base-from-camera", far]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["grasps"]
    assert all(
        g["reachability"]
        == {"reachable": False, "reason": "pregrasp:no_ik", "q": {"pregrasp": None, "grasp": None, "lift": None}}
        for g in doc["grasps"]
    )


def test_cli_robot_needs_the_base_transform(tmp_path, capsys):
    from graspalign.cli import main

    np.save(tmp_path / "box.npy", _box_scene()[0])
    assert main(["detect", str(tmp_path / "box.npy"), "--robot", "ur5e"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "--base-from-camera" in err[0]


# ------------------------------------------------------------------------------------- the loop's hooks
def test_grasp_loop_keeps_only_reachable_grasps_and_views():
    from graspalign.pipeline import grasp_loop
    from graspalign.synthetic import Box, Scene, render, top_down_pose

    cam = Camera.from_fov(640, 480, 57)
    T_world_cam0 = top_down_pose(0.65)
    scene = Scene((Box.on_table((0.06, 0.04, 0.05), x=0.05, y=-0.03, yaw_deg=20.0),))

    def view(pose: np.ndarray) -> np.ndarray:
        return render(scene, cam, T_world_cam0 @ pose).depth

    free = grasp_loop(view, cam, max_reorientations=1)
    assert free.grasp is not None and len(free.views) == 2  # overview + centred view
    # every view but the first is out of reach: no centring, the grasp comes from the overview
    only_first = grasp_loop(view, cam, max_reorientations=1, view_ok=lambda p: bool(np.allclose(p, np.eye(4))))
    assert len(only_first.views) == 1 and only_first.grasp is not None
    # no grasp is reachable: none is chosen
    none = grasp_loop(view, cam, max_reorientations=1, grasp_ok=lambda p: False)
    assert none.grasp is None

    # grasps closing along the box's long side's direction only (the world x axis within 45 deg)
    def along_x(p: np.ndarray) -> bool:
        closing = (T_world_cam0 @ p)[:3, 0]
        return abs(closing[0]) > math.cos(math.radians(45))

    picky = grasp_loop(view, cam, max_reorientations=1, grasp_ok=along_x)
    # the free loop closes across the box's 40 mm side, 20 deg from the world y axis: filtered out here
    assert abs((T_world_cam0 @ free.grasp_pose)[0, 0]) < math.cos(math.radians(45))
    assert picky.grasp is None or along_x(picky.grasp_pose)
    for pose, det in picky.views:
        assert all(along_x(pose @ g.pose()) for g in det.grasps)

    # grasp_ok (an IK call for an arm) is asked once per grasp pose of a view, although the best grasp is
    # judged twice (for a realignment, then with the others)
    asked: list[bytes] = []

    def counted(p: np.ndarray) -> bool:
        asked.append(p.tobytes())
        return along_x(p)

    again = grasp_loop(view, cam, max_reorientations=1, grasp_ok=counted)
    assert asked and len(asked) == len(set(asked))
    assert again.grasp_pose is None if picky.grasp_pose is None else np.array_equal(again.grasp_pose, picky.grasp_pose)


def test_load_transform_refuses_a_pipe_and_a_device_without_blocking(tmp_path):
    """A named pipe with no writer would block a plain read forever; /dev/zero never ends."""
    import os

    fifo = tmp_path / "pose.json"
    os.mkfifo(fifo)
    for path in (fifo, "/dev/zero"):
        with pytest.raises(InputError, match="expected a regular transform file"):
            load_transform(path)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def test_a_grasp_is_reachable_only_when_one_branch_clears_the_whole_approach():
    arm = UR5e()
    tool = Tool()
    grasp = _down(0.0, -0.55, 0.05)
    pregrasp, lift = 0.15, 0.01
    free = reachable([grasp], np.eye(4), arm=arm, tool=tool, pregrasp=pregrasp, lift=lift).grasps[0]
    assert free.reachable, free.reason
    inv_g = np.linalg.inv(tool.flange_grasp)
    cap = next(c for c in arm.capsules if c.name == "wrist_1")

    def wrist_1(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        F = dh_product(q)
        return (F[cap.frame_a] @ np.r_[cap.point_a, 1])[:3], (F[cap.frame_b] @ np.r_[cap.point_b, 1])[:3]

    def tcp_at(h: float) -> np.ndarray:  # the TCP h metres above the grasp
        T = grasp.copy()
        T[2, 3] += h
        return T @ inv_g

    def branch(q0: np.ndarray, heights: np.ndarray) -> list[np.ndarray]:
        out, q = [], q0
        for h in heights:
            q = arm.nearest(arm.ik(tcp_at(h)), q)[0]
            out.append(q)
        return out

    # an obstacle point on wrist 1's axis half-way down the approach of the branch taken without it
    q_mid = branch(free.pregrasp.q, np.linspace(pregrasp, pregrasp / 2, 8))[-1]
    a, b = wrist_1(q_mid)
    point = (a + b) / 2
    # the three poses of that branch are each clear of it (a separate check of each would pass them) ...
    for q in (free.pregrasp.q, free.grasp.q, free.lift.q):
        assert _point_segment(point, *wrist_1(q)) > cap.radius + 0.01
    # the point seen by a 1-pixel depth camera 0.5 m above it, looking down
    B = _down(*point[:2], point[2] + 0.5)
    cam = Camera(1, 1, 1.0, 1.0, 0.0, 0.0)
    depth = np.full((1, 1), 0.5, np.float32)
    got = reachable(
        [np.linalg.inv(B) @ grasp], B, arm=arm, tool=tool, depth=depth, camera=cam, pregrasp=pregrasp, lift=lift
    ).grasps[0]
    # ... but that branch's approach sweeps wrist 1 through it: it is not the answer
    if got.reachable:
        assert np.max(np.abs(np.angle(np.exp(1j * (got.pregrasp.q - free.pregrasp.q))))) > 0.5
        # whatever branch is reported clears the point all the way (the test's own 1 cm walk)
        walk = branch(
            got.pregrasp.q, np.r_[np.arange(pregrasp - 0.01, -1e-9, -0.01), np.arange(0.01, lift + 1e-9, 0.01)]
        )
        assert min(_point_segment(point, *wrist_1(q)) for q in walk) > cap.radius
    else:
        assert got.reason in ("grasp:collision", "grasp:no_ik", "lift:collision")
