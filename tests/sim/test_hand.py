"""Physical grasp trials with the simulated parallel-jaw gripper, judged against scene geometry."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from graspalign.errors import InputError
from graspalign.gripper import Gripper
from graspalign.sim.hand import (
    PARK_POS,
    GraspOutcome,
    HandHandles,
    add_hand,
    execute_grasp,
    hand_handles,
    park_hand,
    set_opening,
)
from graspalign.sim.physics import GROUP_HAND, GROUP_OBJECT, GROUP_SCENE, new_spec

BOX, CYL = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER
R_CYL = 0.025  # cylinder radius (d 5 cm)
# Test objects: key -> (geom type, MuJoCo size, body position, body quat, mass kg). Spaced 0.3 m apart.
OBJECTS = {
    "cube": (BOX, [0.025, 0.025, 0.025], [0.0, 0.0, 0.025], [1.0, 0.0, 0.0, 0.0], 0.10),
    "ucyl": (CYL, [R_CYL, 0.05, 0.0], [0.3, 0.0, 0.05], [1.0, 0.0, 0.0, 0.0], 0.10),  # upright, 10 cm tall
    # lying: cylinder axis (local z) turned onto world y, 10 cm long
    "lcyl": (CYL, [R_CYL, 0.05, 0.0], [-0.3, 0.0, R_CYL], [np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0], 0.10),
    # 40 x 40 x 120 mm, the 120 mm side along world y
    "long": (BOX, [0.02, 0.06, 0.02], [0.0, 0.3, 0.02], [1.0, 0.0, 0.0, 0.0], 0.15),
}


def _build(gripper: Gripper, keys: tuple[str, ...] = tuple(OBJECTS)) -> tuple[mujoco.MjModel, HandHandles]:
    spec = new_spec()
    # Table: top face at z = 0.
    spec.worldbody.add_geom(name="table", type=BOX, size=[0.6, 0.6, 0.02], pos=[0, 0, -0.02], group=GROUP_SCENE)
    for key in keys:
        kind, size, pos, quat, mass = OBJECTS[key]
        body = spec.worldbody.add_body(name=f"obj_{key}", pos=pos, quat=quat)
        body.add_freejoint(name=f"obj_{key}")
        body.add_geom(type=kind, size=size, mass=mass, group=GROUP_OBJECT)
    add_hand(spec, gripper)
    model = spec.compile()
    return model, hand_handles(model)


@pytest.fixture(scope="module")
def scene() -> tuple[mujoco.MjModel, HandHandles]:
    return _build(Gripper())


def _fresh(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return data


def _top_down(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """Grasp pose: approach straight down, closing axis at ``yaw`` from world x, TCP at (x, y, z)."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]]  # columns: closing, jaw, approach
    T[:3, 3] = [x, y, z]
    return T


def _trial(
    model: mujoco.MjModel,
    h: HandHandles,
    key: str,
    T: np.ndarray,
    opening: float,
    **kw: float,
) -> tuple[GraspOutcome, mujoco.MjData, float]:
    data = _fresh(model)
    body = model.body(f"obj_{key}").id
    z0 = float(data.xipos[body, 2])
    out = execute_grasp(model, data, h, T, opening, f"obj_{key}", **kw)
    return out, data, z0


def _held_between_pads(model: mujoco.MjModel, data: mujoco.MjData, h: HandHandles, key: str) -> bool:
    """Ground truth from the state: centre within the pad faces along the closing axis, touching a pad."""
    body = model.body(f"obj_{key}").id
    R, p = data.xmat[h.body].reshape(3, 3), data.xpos[h.body]
    x = (data.xipos[body] - p) @ R[:, 0]
    half = (data.qpos[h.finger_qpos[0]] + data.qpos[h.finger_qpos[1]]) / 2.0
    pads = {model.geom(f"hand_pad_{s}").id for s in ("left", "right")}
    touching = any(
        {int(c.geom[0]), int(c.geom[1])} & pads and body in (model.geom_bodyid[c.geom[0]], model.geom_bodyid[c.geom[1]])
        for c in data.contact[: data.ncon]
    )
    return bool(abs(x) <= half and touching)


def _assert_lifted(
    model: mujoco.MjModel, data: mujoco.MjData, h: HandHandles, key: str, z0: float, out: GraspOutcome
) -> None:
    rise = data.xipos[model.body(f"obj_{key}").id, 2] - z0
    assert out.success and out.reason == "ok", out
    assert rise >= 0.05
    assert out.lift_height == pytest.approx(rise, abs=1e-9)
    assert _held_between_pads(model, data, h, key)


# ------------------------------------------------------------------------------------- successes


def test_centred_top_down_cube_grasp_lifts_the_cube(scene):
    model, h = scene
    out, data, z0 = _trial(model, h, "cube", _top_down(0.0, 0.0, 0.05 - 0.02), 0.07)
    _assert_lifted(model, data, h, "cube", z0, out)
    assert out.approach_contacts == ()
    assert out.final_opening == pytest.approx(0.05, abs=0.004)  # the cube's width, nearly unpenetrated


def test_upright_cylinder_grasp_lifts_it(scene):
    model, h = scene
    out, data, z0 = _trial(model, h, "ucyl", _top_down(0.3, 0.0, 0.10 - 0.02), 0.07)
    _assert_lifted(model, data, h, "ucyl", z0, out)


def test_lying_cylinder_grasp_with_tips_0p6_radius_below_top_lifts_it(scene):
    model, h = scene
    # Closing across the cylinder (world x), the jaw along its axis (world y).
    out, data, z0 = _trial(model, h, "lcyl", _top_down(-0.3, 0.0, 2 * R_CYL - 0.6 * R_CYL), 0.07)
    _assert_lifted(model, data, h, "lcyl", z0, out)


def test_long_box_grasped_across_its_short_side_lifts_it(scene):
    model, h = scene
    out, data, z0 = _trial(model, h, "long", _top_down(0.0, 0.3, 0.04 - 0.02), 0.07)
    _assert_lifted(model, data, h, "long", z0, out)


# ---------------------------------------------------------------------------------------- failures


def test_gripper_too_narrow_for_the_cube_does_not_lift_it():
    model, h = _build(Gripper(max_opening=0.02, min_depth=0.005), keys=("cube",))
    out, data, z0 = _trial(model, h, "cube", _top_down(0.0, 0.0, 0.03), 0.07)
    assert not out.success
    assert out.reason in ("collision_on_approach", "not_lifted")
    assert data.xipos[model.body("obj_cube").id, 2] - z0 < 0.01


def test_closing_on_an_empty_spot_is_an_empty_grasp(scene):
    model, h = scene
    out, data, _ = _trial(model, h, "cube", _top_down(0.15, 0.15, 0.03), 0.07)
    assert (out.success, out.reason) == (False, "empty_grasp")
    assert out.final_opening < 0.001
    assert np.allclose(data.xpos[model.body("obj_cube").id], OBJECTS["cube"][2], atol=1e-3)


@pytest.mark.parametrize(("dx", "dy"), [(0.0, 0.06), (0.06, 0.0)], ids=["beside_along_jaw", "beside_closing"])
def test_grasp_6cm_beside_the_cube_fails(scene, dx, dy):
    model, h = scene
    out, data, z0 = _trial(model, h, "cube", _top_down(dx, dy, 0.03), 0.07)
    assert not out.success
    # Along the jaw axis the pads pass the cube and close on air; along the closing axis a pad lands on it.
    assert out.reason == ("empty_grasp" if dy else "collision_on_approach")
    assert data.xipos[model.body("obj_cube").id, 2] - z0 < 0.005


def test_long_box_along_its_120mm_side_is_too_wide(scene):
    model, h = scene
    out, data, z0 = _trial(model, h, "long", _top_down(0.0, 0.3, 0.02, yaw=np.pi / 2), 0.085)
    assert (out.success, out.reason) == (False, "collision_on_approach")
    assert "obj_long" in out.approach_contacts
    assert data.xipos[model.body("obj_long").id, 2] - z0 < 0.005


def test_round_top_does_not_wedge_the_held_fingers_open(scene):
    model, h = scene
    # Opening 45 mm onto the 50 mm lying cylinder, aiming at its equator: the fingertips meet its flank at
    # z = r + sqrt(r^2 - 22.5^2 mm^2) = 35.9 mm, 10.9 mm above the grasp depth, where the surface is 64 deg
    # steep (beyond the 50 deg friction cone, so the pads slide): rigidly held fingers must stop there
    # instead of being spread open.
    out, _, _ = _trial(model, h, "lcyl", _top_down(-0.3, 0.0, R_CYL), 0.045)
    assert (out.success, out.reason) == (False, "collision_on_approach")
    assert out.final_opening == pytest.approx(0.045, abs=0.001)


def test_grasp_deeper_than_the_fingers_hits_the_palm(scene):
    model, h = scene
    g = Gripper()
    top = 0.10  # upright cylinder
    ok, _, _ = _trial(model, h, "ucyl", _top_down(0.3, 0.0, top - g.finger_depth), 0.07, hold_s=0.0)
    assert ok.success  # finger_depth below the top is reachable without touching the palm
    out, _, _ = _trial(model, h, "ucyl", _top_down(0.3, 0.0, top - h.finger_length - 0.012), 0.07)
    assert (out.success, out.reason) == (False, "collision_on_approach")
    assert "obj_ucyl" in out.approach_contacts


def test_hand_spawned_inside_an_object_is_parked_and_leaves_it_alone(scene):
    model, h = scene
    # pregrasp 0 and a pad face at the cube's centre: the pre-grasp pose already overlaps the cube.
    out, data, _ = _trial(model, h, "cube", _top_down(0.035, 0.0, 0.03), 0.07, pregrasp=0.0)
    assert (out.success, out.reason) == (False, "collision_on_approach")
    assert "obj_cube" in out.approach_contacts
    assert np.allclose(data.xpos[h.body], PARK_POS, atol=1e-9)
    mujoco.mj_step(model, data, 200)
    assert np.allclose(data.xpos[model.body("obj_cube").id], OBJECTS["cube"][2], atol=1e-3)


# ------------------------------------------------------------------------------- physics honesty


@pytest.mark.parametrize(
    ("key", "T"),
    [
        ("cube", _top_down(0.0, 0.0, 0.03)),
        ("lcyl", _top_down(-0.3, 0.0, 2 * R_CYL - 0.6 * R_CYL)),
    ],
)
def test_object_does_not_slip_while_held(scene, key, T):
    model, h = scene
    # Deterministic physics: the runs agree up to the hold, so their difference is the slip during 1 s.
    before, _, _ = _trial(model, h, key, T, 0.07, hold_s=0.0)
    after, _, _ = _trial(model, h, key, T, 0.07, hold_s=1.0)
    assert before.success and after.success
    assert abs(after.lift_height - before.lift_height) < 0.005


def test_fingers_stay_within_their_closing_limit_under_max_force(scene):
    model, h = scene
    _, data, _ = _trial(model, h, "cube", _top_down(0.15, 0.15, 0.03), 0.07, hold_s=0.0)
    for adr in h.finger_qpos:  # joint range starts at 0 (pads touching)
        assert data.qpos[adr] > -0.001


def test_opening_beyond_the_stroke_is_clamped_to_the_joint_limit(scene):
    model, h = scene
    data = _fresh(model)
    assert set_opening(data, h, 0.5) == pytest.approx(Gripper().max_opening)
    mujoco.mj_step(model, data, 300)
    for adr in h.finger_qpos:
        assert data.qpos[adr] <= Gripper().max_opening / 2 + 0.001


@pytest.mark.parametrize(
    ("key", "T", "width"),
    [
        ("cube", _top_down(0.0, 0.0, 0.03), 0.05),
        ("ucyl", _top_down(0.3, 0.0, 0.08), 2 * R_CYL),
    ],
)
def test_pads_penetrate_the_held_object_less_than_2mm(scene, key, T, width):
    model, h = scene
    out, data, _ = _trial(model, h, key, T, 0.07)
    assert out.success
    assert (width - out.final_opening) / 2 < 0.002
    body = model.body(f"obj_{key}").id
    pads = {model.geom(f"hand_pad_{s}").id for s in ("left", "right")}
    dists = [
        c.dist
        for c in data.contact[: data.ncon]
        if {int(c.geom[0]), int(c.geom[1])} & pads and body in model.geom_bodyid[c.geom]
    ]
    assert dists and min(dists) > -0.002


def test_same_inputs_give_the_same_outcome_and_final_state(scene):
    model, h = scene
    T = _top_down(0.0, 0.0, 0.03, yaw=0.3)
    a, da, _ = _trial(model, h, "cube", T, 0.07, hold_s=0.3)
    b, db, _ = _trial(model, h, "cube", T, 0.07, hold_s=0.3)
    assert (a.success, a.reason, a.lift_height, a.approach_contacts, a.final_opening, a.sim_time) == (
        b.success,
        b.reason,
        b.lift_height,
        b.approach_contacts,
        b.final_opening,
        b.sim_time,
    )
    assert np.array_equal(da.qpos, db.qpos) and np.array_equal(da.qvel, db.qvel)


def test_park_hand_clears_the_scene_for_the_next_attempt(scene):
    model, h = scene
    data = _fresh(model)
    qpos0 = data.qpos.copy()
    T = _top_down(0.0, 0.0, 0.03)
    first = execute_grasp(model, data, h, T, 0.07, "obj_cube", hold_s=0.2)
    park_hand(model, data, h)
    assert np.allclose(data.xpos[h.body], PARK_POS)
    assert data.qpos[h.finger_qpos[0]] + data.qpos[h.finger_qpos[1]] == pytest.approx(Gripper().max_opening)
    # The other objects were never touched and stay put while the released cube falls.
    others = [model.body(f"obj_{k}").id for k in ("ucyl", "lcyl", "long")]
    still = data.xpos[others].copy()
    mujoco.mj_step(model, data, 500)
    assert np.allclose(data.xpos[others], still, atol=1e-4)
    assert np.allclose(data.xpos[h.body], PARK_POS, atol=1e-4)
    # Reset the cube, try again on the reused scene.
    cube = model.joint("obj_cube")
    data.qpos[cube.qposadr[0] : cube.qposadr[0] + 7] = qpos0[cube.qposadr[0] : cube.qposadr[0] + 7]
    data.qvel[cube.dofadr[0] : cube.dofadr[0] + 6] = 0.0
    mujoco.mj_forward(model, data)
    second = execute_grasp(model, data, h, T, 0.07, "obj_cube", hold_s=0.2)
    assert first.success and second.success
    assert second.lift_height == pytest.approx(first.lift_height, abs=1e-3)


# ------------------------------------------------------------------------------- model and inputs


def test_hand_model_matches_the_gripper_geometry(scene):
    model, h = scene
    g = Gripper()
    data = _fresh(model)
    opening = set_opening(data, h, 0.06, teleport=True)
    mujoco.mj_forward(model, data)
    R, p = data.xmat[h.body].reshape(3, 3), data.xpos[h.body]
    tips = []
    for side, sign in (("left", -1.0), ("right", 1.0)):
        gid = model.geom(f"hand_pad_{side}").id
        half = model.geom_size[gid]
        assert np.allclose(sorted(2 * half[:2]), sorted([g.finger_thickness, g.finger_width]))
        assert 2 * half[2] >= g.finger_depth
        local = R.T @ (data.geom_xpos[gid] - p)  # pad centre in the hand frame
        tips.append(local + np.array([-sign * half[0], 0.0, half[2]]))  # inner face at the fingertip
        assert model.geom_group[gid] == GROUP_HAND
    tips = np.array(tips)
    assert np.allclose(tips.mean(axis=0), 0.0, atol=1e-9)  # TCP = midpoint between the fingertips
    assert tips[1, 0] - tips[0, 0] == pytest.approx(opening)  # closing axis = hand x
    palm = model.geom("hand_palm").id
    palm_bottom = (R.T @ (data.geom_xpos[palm] - p))[2] + model.geom_size[palm, 2]
    assert palm_bottom == pytest.approx(-h.finger_length) and h.finger_length >= g.finger_depth
    hand_geoms = np.isin(model.geom_bodyid, h.bodies)
    assert np.all(model.geom_group[hand_geoms] == GROUP_HAND)
    assert np.all(model.geom_group[~hand_geoms] != GROUP_HAND)
    assert sum(model.body_mass[b] for b in h.bodies) == pytest.approx(0.9, abs=0.1)


def test_bad_inputs_raise_input_error(scene):
    model, h = scene
    data = _fresh(model)
    T = _top_down(0.0, 0.0, 0.03)
    with pytest.raises(InputError):
        execute_grasp(model, data, h, np.eye(3), 0.07, "obj_cube")
    with pytest.raises(InputError):
        execute_grasp(model, data, h, 2 * T, 0.07, "obj_cube")  # not a rotation
    with pytest.raises(InputError):
        execute_grasp(model, data, h, T, 0.07, "obj_nope")
    with pytest.raises(InputError):
        execute_grasp(model, data, h, T, 0.07, "obj_cube", lift=0.02)
    with pytest.raises(InputError):
        hand_handles(model, "gripper")
