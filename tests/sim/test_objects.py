"""The twelve test objects: compiled geometry, mass, concavity and resting poses, checked against the
compiled MuJoCo model (what the physics and the depth camera actually use) and against physics."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from _mjgeom import geoms as _geoms  # the shared compiled-geometry helpers (tests/sim/_mjgeom.py)
from _mjgeom import mesh_verts as _mesh_verts
from _mjgeom import support as _support
from scipy.spatial import ConvexHull

from graspalign.errors import InputError
from graspalign.sim.objects import OBJECTS, add_object, parse_object_keys
from graspalign.sim.physics import GROUP_OBJECT, new_spec
from graspalign.sim.scenes import add_table, settle

KEYS = tuple(OBJECTS)
DOWN = np.array([0.0, 0.0, -1.0])


def _model(key: str, pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0), table: bool = False):
    spec = new_spec()
    if table:
        add_table(spec)
    add_object(spec, key, key, pos, quat)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data, model.body(f"obj_{key}").id


def _inside(model: mujoco.MjModel, data: mujoco.MjData, body: int, pts: np.ndarray) -> np.ndarray:
    """Whether world points (n, 3) lie inside the union of the body's compiled geoms."""
    inside = np.zeros(len(pts), bool)
    for g in _geoms(model, body):
        near = np.flatnonzero(np.linalg.norm(pts - data.geom_xpos[g], axis=1) <= model.geom_rbound[g])
        p = (pts[near] - data.geom_xpos[g]) @ data.geom_xmat[g].reshape(3, 3)  # geom frame
        s = model.geom_size[g]
        t = model.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            hit = np.all(np.abs(p) <= s, axis=1)
        elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
            hit = (np.hypot(p[:, 0], p[:, 1]) <= s[0]) & (np.abs(p[:, 2]) <= s[1])
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            zc = np.clip(p[:, 2], -s[1], s[1])
            hit = np.hypot(np.hypot(p[:, 0], p[:, 1]), p[:, 2] - zc) <= s[0]
        elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            hit = np.sum((p / s) ** 2, axis=1) <= 1.0
        else:
            eq = np.unique(np.round(ConvexHull(_mesh_verts(model, g)).equations, 9), axis=0)  # merge coplanar
            hit = np.ones(len(p), bool)
            for e in eq:  # facet by facet: points x facets at once would need gigabytes
                hit &= p @ e[:3] + e[3] <= 1e-12
        inside[near] |= hit
    return inside


def _ray_body(model, data, start, direction) -> int:
    """Body id hit first by a ray, -1 for none."""
    geomid = np.array([-1], dtype=np.int32)
    d = np.asarray(direction, float)
    dist = mujoco.mj_ray(model, data, np.asarray(start, float), d / np.linalg.norm(d), None, 1, -1, geomid)
    return -1 if dist < 0 else int(model.geom_bodyid[geomid[0]])


def _rest_matches(obj, quat: np.ndarray):
    """The documented stable pose matching a resting orientation, with the angle (deg) between them."""
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, quat)
    down = rot.reshape(3, 3).T @ DOWN  # body-frame direction pointing at the table
    best = (math.inf, None)
    for pose in obj.stable_poses:
        if obj.axisymmetric:  # only the angle to the symmetry axis is defined
            ang = abs(math.degrees(math.acos(np.clip(down[2], -1, 1)) - math.acos(np.clip(pose.down[2], -1, 1))))
        else:
            ang = math.degrees(math.acos(np.clip(down @ np.asarray(pose.down), -1, 1)))
        if ang < best[0]:
            best = (ang, pose)
    return best


# --------------------------------------------------------------------------------------------------------
# Catalogue and keys


def test_catalogue_has_the_papers_twelve_objects_a_to_l():
    assert KEYS == tuple("abcdefghijkl")
    assert len({o.name for o in OBJECTS.values()}) == 12


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("a-f", "abcdef"),
        ("g-l", "ghijkl"),
        ("a,c,e", "ace"),
        ("all", "abcdefghijkl"),
        (" A - C, k ", "abck"),
        ("a,a", "aa"),
        ("l", "l"),
    ],
)
def test_parse_object_keys_expands_ranges_and_lists(text, expected):
    assert parse_object_keys(text) == tuple(expected)


@pytest.mark.parametrize("bad", ["", "m", "f-a", "a-z", "a,,b", "a-c-e", "cube"])
def test_parse_object_keys_rejects_bad_selections(bad):
    with pytest.raises(InputError):
        parse_object_keys(bad)


def test_add_object_rejects_unknown_key_and_duplicate_instance():
    spec = new_spec()
    with pytest.raises(InputError):
        add_object(spec, "z", "z", (0, 0, 0))
    add_object(spec, "a", "a", (0, 0, 0))
    with pytest.raises(InputError):
        add_object(spec, "b", "a", (0, 0, 0))


# --------------------------------------------------------------------------------------------------------
# Compiled geometry


@pytest.mark.parametrize("key", KEYS)
def test_object_compiles_alone_as_free_body_with_object_group_geoms(key):
    model, _data, body = _model(key)
    joint = model.joint(f"obj_{key}")
    assert model.jnt_type[joint.id] == mujoco.mjtJoint.mjJNT_FREE
    assert model.jnt_bodyid[joint.id] == body
    geoms = _geoms(model, body)
    assert 1 <= len(geoms) < 40
    assert np.all(model.geom_group[geoms] == GROUP_OBJECT)
    # Every geom collides (what the camera sees is what collides).
    assert np.all(model.geom_contype[geoms] != 0) and np.all(model.geom_conaffinity[geoms] != 0)


@pytest.mark.parametrize("key", KEYS)
def test_bounding_box_matches_documented_extents_within_2mm(key):
    model, data, body = _model(key)
    axes = np.vstack([np.eye(3), -np.eye(3)])
    h = _support(model, data, body, axes)
    extent = h[:3] + h[3:]
    centre = (h[:3] - h[3:]) / 2
    np.testing.assert_allclose(extent, OBJECTS[key].extents, atol=0.002)
    np.testing.assert_allclose(centre, 0.0, atol=0.001)  # the body origin is the box centre


@pytest.mark.parametrize("key", KEYS)
def test_gripper_fits_and_mass_is_plausible(key):
    """Some width leaves room for the 85 mm stroke with clearance; mass 40-400 g."""
    model, _, body = _model(key)
    assert min(OBJECTS[key].extents) <= 0.070
    assert 0.040 <= model.body_mass[body] <= 0.400


@pytest.mark.parametrize("key", KEYS)
def test_mass_com_and_inertia_match_the_union_of_the_compiled_geoms(key):
    """Compiled mass matches the documented mass within 5 %, and density times the union volume measured
    by a jittered grid (overlaps counted once) within 2 %; COM and inertia tensor agree too."""
    obj = OBJECTS[key]
    model, data, body = _model(key)
    assert model.body_mass[body] == pytest.approx(obj.mass, rel=0.05)

    half = np.asarray(obj.extents) / 2 + 0.001
    step = 0.0008
    axes = [np.arange(-h, h, step) + step / 2 for h in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    grid += np.random.default_rng(0).uniform(-step / 2, step / 2, grid.shape)
    pts = grid[_inside(model, data, body, grid)]
    cell = step**3
    mass = obj.density * len(pts) * cell
    assert model.body_mass[body] == pytest.approx(mass, rel=0.02)

    com = pts.mean(axis=0)
    np.testing.assert_allclose(model.body_ipos[body], com, atol=3e-4)
    r = pts - com
    inertia = obj.density * cell * (np.sum(r * r) * np.eye(3) - r.T @ r)
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[body])
    rot = rot.reshape(3, 3)
    compiled = rot @ np.diag(model.body_inertia[body]) @ rot.T
    assert np.linalg.norm(compiled - inertia) <= 0.03 * np.linalg.norm(inertia)


# --------------------------------------------------------------------------------------------------------
# Concavity: rays through gaps and holes pass the object, rays through material hit it


def _object_on_table(key: str, z: float):
    return _model(key, pos=(0.0, 0.0, z), table=True)


def test_gear_tooth_gaps_are_open_and_teeth_solid():
    model, data, body = _object_on_table("g", 0.011)  # flat, hub up
    table = model.geom("table").id
    r = 0.028  # between root (24 mm) and tip (32 mm) radius
    for k in range(14):  # 14 teeth at multiples of 360/14 deg, gaps halfway between
        a_gap = (k + 0.5) * 2 * np.pi / 14
        a_tooth = k * 2 * np.pi / 14
        gap_hit = _ray_body(model, data, (r * np.cos(a_gap), r * np.sin(a_gap), 0.1), DOWN)
        assert gap_hit != body
        assert gap_hit == model.geom_bodyid[table]
        assert _ray_body(model, data, (r * np.cos(a_tooth), r * np.sin(a_tooth), 0.1), DOWN) == body


def test_eye_bolt_ring_has_a_through_hole():
    model, data, body = _object_on_table("h", 0.005)  # flat
    ring_centre_x = -0.045 + 0.0225  # ring outer diameter 45 mm at the -x end of the 90 mm bolt
    assert _ray_body(model, data, (ring_centre_x, 0.0, 0.1), DOWN) != body
    assert _ray_body(model, data, (ring_centre_x + 0.010, 0.0, 0.1), DOWN) != body  # hole d ~24 mm
    assert _ray_body(model, data, (ring_centre_x - 0.0175, 0.0, 0.1), DOWN) == body  # the wire
    assert _ray_body(model, data, (0.030, 0.0, 0.1), DOWN) == body  # the shank


def test_connector_holes_go_through_the_plate():
    model, data, body = _object_on_table("k", 0.0175)  # on its plate
    for x in (-0.028, 0.028):
        for dx, dy in ((0, 0), (0.006, 0.006), (-0.006, -0.006)):  # 16 mm square holes
            assert _ray_body(model, data, (x + dx, dy, 0.1), DOWN) != body
        assert _ray_body(model, data, (x, 0.014, 0.1), DOWN) == body  # plate beside the hole
    assert _ray_body(model, data, (0.0, 0.0, 0.1), DOWN) == body  # the block


def test_candlestick_waist_is_concave():
    """A horizontal ray past the stem, between foot and cup, misses although it crosses the convex hull."""
    model, data, body = _object_on_table("i", 0.046)  # upright
    z = 0.046 - 0.010  # 10 mm below the body centre: stem (d 18), below the bead
    assert _ray_body(model, data, (-0.2, 0.012, z), (1, 0, 0)) == -1
    assert _ray_body(model, data, (-0.2, 0.006, z), (1, 0, 0)) == body  # the stem itself


def test_pepper_top_has_a_dimple_around_the_stem():
    model, data, _body = _object_on_table("j", 0.034)  # upright
    dist_lobe = mujoco.mj_ray(model, data, np.array([0.014, 0.0, 0.2]), DOWN, None, 1, -1, np.array([-1], np.int32))
    dist_dimple = mujoco.mj_ray(
        model, data, np.array([0.0045, 0.0045, 0.2]), DOWN, None, 1, -1, np.array([-1], np.int32)
    )
    assert dist_dimple - dist_lobe > 0.003  # 6 mm from the axis the surface is > 3 mm below the shoulders


# --------------------------------------------------------------------------------------------------------
# Resting poses, checked by physics on the table


def _drop(key: str, quat: np.ndarray, lift: float):
    """Drop an object from ``lift`` above its lowest point in orientation ``quat``; settle for <= 3 s."""
    model0, data0, body0 = _model(key, quat=quat)
    lowest = -_support(model0, data0, body0, DOWN[None])[0]
    model, data, _body = _model(key, pos=(0.0, 0.0, -lowest + lift), quat=quat, table=True)
    assert data.ncon == 0  # starts clear of the table
    at_rest = settle(model, data, max_time=3.0)
    return at_rest, data.qpos[:3].copy(), data.qpos[3:7].copy(), data.time


def _yaw(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _mul(a, b):
    out = np.empty(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


@pytest.mark.parametrize("key", KEYS)
def test_object_stays_at_each_documented_stable_pose(key):
    """Put down 2 mm above each documented pose at a random yaw, it rests there, origin at the documented
    height within 3 mm."""
    obj = OBJECTS[key]
    rng = np.random.default_rng(ord(key))
    for pose in obj.stable_poses:
        q = _mul(_yaw(rng.uniform(0, 2 * np.pi)), pose.quat)
        at_rest, pos, quat, t = _drop(key, q, 0.002)
        assert at_rest, f"{key} {pose.label}: still moving after {t:.2f} s"
        ang, match = _rest_matches(obj, quat)
        assert match is pose and ang < 3.0, f"{key} {pose.label}: ended at {match.label} ({ang:.1f} deg)"
        assert pos[2] == pytest.approx(pose.z, abs=0.003)


@pytest.mark.parametrize("key", KEYS)
def test_object_dropped_at_random_orientations_rests_at_a_documented_pose(key):
    obj = OBJECTS[key]
    rng = np.random.default_rng(100 + ord(key))
    for _ in range(3):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        at_rest, pos, quat, t = _drop(key, q, 0.01)
        assert at_rest, f"{key}: still moving after {t:.2f} s"
        ang, match = _rest_matches(obj, quat)
        assert ang < 5.0, f"{key}: rest orientation {ang:.1f} deg from every documented pose"
        assert pos[2] == pytest.approx(match.z, abs=0.003)


def test_stable_pose_quat_turns_down_direction_to_the_table():
    for obj in OBJECTS.values():
        for pose in obj.stable_poses:
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, np.asarray(pose.quat))
            np.testing.assert_allclose(rot.reshape(3, 3) @ np.asarray(pose.down), DOWN, atol=1e-9)
        assert sum(p.weight for p in obj.stable_poses) > 0
