"""Scene setups 1-3: table and bin geometry, placement promises, settling, determinism, scene edits.

Geometry is measured on the compiled model (ray casts, support functions of the compiled geoms), not taken
from the sampler's own bookkeeping."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from _mjgeom import support as _support  # tests/sim/_mjgeom.py

from graspalign.errors import InputError
from graspalign.sim.objects import OBJECTS, add_object
from graspalign.sim.physics import GROUP_SCENE, new_spec
from graspalign.sim.scenes import (
    BIN_INNER,
    BIN_WALL_HEIGHT,
    TABLE_SIZE,
    add_bin,
    add_table,
    build_scene,
    object_pose,
    objects_on_table,
    remove_object,
    sample_setup,
)

DOWN = np.array([0.0, 0.0, -1.0])


def _ray(model, data, start, direction) -> tuple[float, int]:
    """Distance to the first hit and the geom id (-1, -1 for none)."""
    geomid = np.array([-1], dtype=np.int32)
    d = np.asarray(direction, float)
    dist = mujoco.mj_ray(model, data, np.asarray(start, float), d / np.linalg.norm(d), None, 1, -1, geomid)
    return dist, int(geomid[0])


_THETA = np.linspace(0, 2 * np.pi, 720, endpoint=False)
_HORIZONTAL = np.stack([np.cos(_THETA), np.sin(_THETA), np.zeros_like(_THETA)], axis=1)


def _placed(placements, bin_scene: bool = False):
    """Compile the placements without settling; returns model, data, {instance: body id}."""
    spec = new_spec()
    if bin_scene:
        add_table(spec, top_z=-0.01)
        add_bin(spec)
    else:
        add_table(spec)
    for p in placements:
        add_object(spec, p.key, p.instance, p.pos, p.quat)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data, {p.instance: model.body(f"obj_{p.instance}").id for p in placements}


def _circles(model, data, bodies: dict[str, int]) -> tuple[np.ndarray, np.ndarray]:
    """Bounding circles about each body origin seen from above: centres (n, 2), radii (n,)."""
    centres = np.array([data.xpos[b, :2] for b in bodies.values()])
    radii = np.array(
        [np.max(_support(model, data, b, _HORIZONTAL) - _HORIZONTAL[:, :2] @ data.xpos[b, :2]) for b in bodies.values()]
    )
    return centres, radii


def _gaps(centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    g = np.linalg.norm(centres[:, None] - centres[None], axis=2) - radii[:, None] - radii[None]
    np.fill_diagonal(g, np.inf)
    return g


def _down_matches_a_documented_pose(key: str, quat) -> bool:
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat, float))
    down = rot.reshape(3, 3).T @ DOWN
    obj = OBJECTS[key]
    for pose in obj.stable_poses:
        if obj.axisymmetric:
            ok = abs(math.acos(np.clip(down[2], -1, 1)) - math.acos(np.clip(pose.down[2], -1, 1))) < 1e-6
        else:
            ok = down @ np.asarray(pose.down) > 1 - 1e-9
        if ok and pose.weight > 0:
            return True
    return False


# --------------------------------------------------------------------------------------------------------
# Static scenery


def test_table_top_is_the_plane_z0_with_the_documented_extent():
    spec = new_spec()
    add_table(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    hx, hy = TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2
    dist, g = _ray(model, data, (0.3, -0.2, 1.0), DOWN)
    assert dist == pytest.approx(1.0, abs=1e-9) and model.geom_group[g] == GROUP_SCENE
    assert _ray(model, data, (hx - 0.01, hy - 0.01, 1.0), DOWN)[0] == pytest.approx(1.0)
    assert _ray(model, data, (hx + 0.01, 0.0, 1.0), DOWN)[1] == -1
    assert _ray(model, data, (0.0, hy + 0.01, 1.0), DOWN)[1] == -1


def test_bin_floor_is_z0_and_walls_enclose_the_inner_area():
    spec = new_spec()
    add_table(spec, top_z=-0.01)
    add_bin(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ix, iy = BIN_INNER[0] / 2, BIN_INNER[1] / 2
    assert _ray(model, data, (0.05, 0.05, 1.0), DOWN)[0] == pytest.approx(1.0)  # floor top z = 0
    z = BIN_WALL_HEIGHT / 2
    for direction, inner in (((1, 0, 0), ix), ((-1, 0, 0), ix), ((0, 1, 0), iy), ((0, -1, 0), iy)):
        dist, g = _ray(model, data, (0.0, 0.0, z), direction)
        assert dist == pytest.approx(inner, abs=1e-9) and model.geom_group[g] == GROUP_SCENE
    assert _ray(model, data, (0.0, 0.0, BIN_WALL_HEIGHT + 0.005), (1, 0, 0))[1] == -1  # walls end there
    assert _ray(model, data, (ix + 0.004, 0.0, 1.0), DOWN)[0] == pytest.approx(1.0 - BIN_WALL_HEIGHT)
    assert _ray(model, data, (0.4, 0.0, 1.0), DOWN)[0] == pytest.approx(1.01)  # the table under the bin


# --------------------------------------------------------------------------------------------------------
# Placement sampling


@pytest.mark.parametrize("seed", range(12))
def test_setup1_places_one_object_near_origin_at_a_stable_pose(seed):
    key = "abcdefghijkl"[seed]
    (p,) = sample_setup(1, key, seed)
    assert p.instance == key and p.key == key
    assert abs(p.pos[0]) <= 0.05 and abs(p.pos[1]) <= 0.05
    assert _down_matches_a_documented_pose(key, p.quat)
    model, data, bodies = _placed([p])
    lowest = -_support(model, data, bodies[key], DOWN[None])[0]
    assert 0.0 <= lowest <= 0.002  # just above the table, not in it
    assert data.ncon == 0


def test_setup1_yaw_and_position_are_random():
    headings, xs = [], []
    for seed in range(20):
        (p,) = sample_setup(1, "b", seed)  # the bar's long body x axis lies horizontal in every drawn pose
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, np.asarray(p.quat))
        x_axis = rot.reshape(3, 3)[:, 0]
        assert abs(x_axis[2]) < 1e-9
        headings.append(math.atan2(x_axis[1], x_axis[0]) % math.pi)
        xs.append(p.pos[0])
    assert np.ptp(headings) > 2.0 and np.ptp(xs) > 0.05


@pytest.mark.parametrize(("keys", "seed"), [("a-f", s) for s in range(4)] + [("g-l", s) for s in range(3)])
def test_setup2_neighbours_are_2_to_6_cm_apart_and_nothing_overlaps(keys, seed):
    placements = sample_setup(2, keys, seed)
    assert "".join(p.key for p in placements) == {"a-f": "abcdef", "g-l": "ghijkl"}[keys]
    model, data, bodies = _placed(placements)
    assert data.ncon == 0  # no object touches another or the table yet
    centres, radii = _circles(model, data, bodies)
    gaps = _gaps(centres, radii)
    assert np.all(gaps >= 0.02 - 1e-4)
    assert np.all(gaps.min(axis=1) <= 0.06 + 1e-4)
    assert np.linalg.norm(centres.mean(axis=0)) < 1e-9  # the group is centred on the origin
    for p in placements:
        assert _down_matches_a_documented_pose(p.key, p.quat)


@pytest.mark.parametrize("seed", range(4))
def test_setup3_drops_objects_5_to_25_cm_above_the_floor_inside_the_bin(seed):
    placements = sample_setup(3, "a-f", seed)
    model, data, bodies = _placed(placements, bin_scene=True)
    assert data.ncon == 0  # dropped from clear positions
    for inst, b in bodies.items():
        lowest = -_support(model, data, b, DOWN[None])[0]
        assert 0.05 <= lowest <= 0.25, inst
        footprint = _support(model, data, b, np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0.0]]))
        assert np.all(footprint <= np.repeat(np.asarray(BIN_INNER) / 2, 2) + 1e-9), inst  # falls inside


def test_bad_setup_arguments_raise_input_error():
    with pytest.raises(InputError):
        sample_setup(1, "a,b", 0)
    with pytest.raises(InputError):
        sample_setup(4, "a", 0)
    with pytest.raises(InputError):
        sample_setup(2, ("a", "q"), 0)
    with pytest.raises(InputError):
        sample_setup(2, (), 0)


def test_same_seed_same_placements_other_seed_other_placements():
    for setup, keys in ((1, "e"), (2, "a-f"), (3, "a-f")):
        assert sample_setup(setup, keys, 7) == sample_setup(setup, keys, 7)
        assert sample_setup(setup, keys, np.random.default_rng(7)) == sample_setup(setup, keys, 7)
        assert sample_setup(setup, keys, 7) != sample_setup(setup, keys, 8)


def test_repeated_keys_get_numbered_instances():
    placements = sample_setup(3, ("a", "b", "a", "a"), 0)
    assert [p.instance for p in placements] == ["a", "b", "a_2", "a_3"]


# --------------------------------------------------------------------------------------------------------
# Built and settled scenes


@pytest.mark.parametrize("key", ["c", "i"])
def test_setup1_scene_settles_where_it_was_put(key):
    scene = build_scene(1, key, 3)
    assert scene.settled
    (p,) = scene.placements
    pos, _ = object_pose(scene.model, scene.data, key)
    assert np.linalg.norm(pos[:2] - p.pos[:2]) < 0.002
    assert pos[2] == pytest.approx(p.pos[2] - 0.001, abs=0.003)  # placed 1 mm above the resting height


def test_setup2_scene_settles_without_objects_pushing_each_other():
    scene = build_scene(2, "g-l", 1)
    assert scene.settled
    model, data = scene.model, scene.data
    for p in scene.placements:
        pos, _ = object_pose(model, data, p.instance)
        assert np.linalg.norm(pos[:2] - p.pos[:2]) < 0.003, p.instance
    centres, radii = _circles(model, data, scene.object_bodies)
    assert np.all(_gaps(centres, radii) >= 0.015)


@pytest.mark.parametrize("seed", [0, 2])
def test_setup3_objects_settle_inside_the_bin(seed):
    scene = build_scene(3, "a-f", seed)
    assert scene.settled
    model, data = scene.model, scene.data
    ix, iy = BIN_INNER[0] / 2, BIN_INNER[1] / 2
    for inst, b in scene.object_bodies.items():
        com = data.xipos[b]
        assert abs(com[0]) < ix and abs(com[1]) < iy and 0.0 < com[2] < BIN_WALL_HEIGHT + 0.05, inst
        assert -_support(model, data, b, DOWN[None])[0] > -0.002, inst  # not sunk into the floor
    assert sorted(objects_on_table(model, data)) == sorted(scene.object_bodies)


def test_same_seed_builds_the_same_settled_scene():
    a = build_scene(3, "a-f", 5)
    b = build_scene(3, "a-f", 5)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)


def test_extra_callback_edits_the_spec_before_compiling():
    calls = []

    def extra(spec: mujoco.MjSpec) -> None:
        calls.append(spec)
        spec.worldbody.add_body(name="probe", pos=[0, 0, 1]).add_site(name="probe_site")

    scene = build_scene(1, "a", 0, extra=extra)
    assert calls == [scene.spec]
    assert scene.model.body("probe").id > 0


# --------------------------------------------------------------------------------------------------------
# Queries and edits


def test_object_pose_is_the_body_frame_in_the_world():
    scene = build_scene(2, "a,f", 0)
    model, data = scene.model, scene.data
    mujoco.mj_forward(model, data)
    for inst, b in scene.object_bodies.items():
        pos, quat = object_pose(model, data, inst)
        np.testing.assert_allclose(pos, data.xpos[b], atol=1e-12)
        np.testing.assert_allclose(quat, data.xquat[b] * np.sign(data.xquat[b] @ quat), atol=1e-9)
        assert np.linalg.norm(quat) == pytest.approx(1.0)
    with pytest.raises(InputError):
        object_pose(model, data, "zz")


def test_removed_object_leaves_the_workspace_and_stays_put():
    scene = build_scene(2, "a,c,e", 4)
    model, data = scene.model, scene.data
    others = {i: object_pose(model, data, i)[0] for i in ("c", "e")}
    remove_object(model, data, "a")
    assert objects_on_table(model, data) == ["c", "e"]
    parked, _ = object_pose(model, data, "a")
    assert parked[0] >= 10.0
    mujoco.mj_step(model, data, nstep=500)
    np.testing.assert_allclose(object_pose(model, data, "a")[0], parked, atol=1e-6)  # hovers, at rest
    for inst, pos in others.items():
        np.testing.assert_allclose(object_pose(model, data, inst)[0], pos, atol=1e-4)
    remove_object(model, data, "c")
    assert objects_on_table(model, data) == ["e"]
    assert object_pose(model, data, "c")[0][0] != parked[0]  # parked apart, not on top of each other


def test_object_pushed_off_the_table_is_not_on_the_table():
    scene = build_scene(1, "a", 0)
    model, data = scene.model, scene.data
    adr = model.jnt_qposadr[model.joint("obj_a").id]
    data.qpos[adr] = TABLE_SIZE[0] / 2 + 0.05
    mujoco.mj_forward(model, data)
    assert objects_on_table(model, data) == []
