"""Mesh objects from URDF/OBJ folders: parsing, mass and friction, physics against the drawn shape, and the
decomposition cache. Every object is written by the test itself (no shared data needed)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")

from graspalign.errors import InputError
from graspalign.sim.kinect import KINECT_V1, DepthSensor, KinectNoise, add_camera
from graspalign.sim.mesh_objects import add_mesh_object, convex_parts, load_urdf_object, read_obj_groups
from graspalign.sim.physics import GROUP_COLLISION, GROUP_OBJECT, new_spec
from graspalign.sim.scenes import add_table, object_pose, settle
from graspalign.sim.trial import _top_down

# An L lying flat: a 100 x 30 x 20 mm bar along x and a 30 x 70 x 20 mm bar along y from its -x end.
BOXES = (((-0.05, -0.05, -0.01), (0.05, -0.02, 0.01)), ((-0.05, -0.02, -0.01), (-0.02, 0.05, 0.01)))
L_VOLUME = 0.100 * 0.030 * 0.020 + 0.030 * 0.070 * 0.020


def _box_obj(lo: tuple[float, ...], hi: tuple[float, ...], offset: int) -> tuple[list[str], list[str]]:
    v = [f"v {x} {y} {z}" for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    quads = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))
    f = [f"f {' '.join(str(offset + i + 1) for i in q)}" for q in quads]
    return v, f


def _write_l(folder: Path, name: str = "ell", mass: float = 0.3, friction: float = 0.7) -> Path:
    lines: list[str] = []
    for k, (lo, hi) in enumerate(BOXES):
        v, f = _box_obj(lo, hi, 8 * k)
        lines += [f"o convex_{k}", *v, *f]
    (folder / f"{name}_collision.obj").write_text("\n".join(lines) + "\n")
    (folder / f"{name}_visual.obj").write_text("\n".join(x for x in lines if not x.startswith("o ")) + "\n")
    (folder / f"{name}.urdf").write_text(
        f"""<?xml version="1.0"?>
<robot name="{name}"><link name="base_link">
  <contact><lateral_friction value="{friction}"/></contact>
  <inertial><mass value="{mass}"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
  <visual><geometry><mesh filename="{name}_visual.obj"/></geometry></visual>
  <collision><geometry><mesh filename="{name}_collision.obj"/></geometry></collision>
</link></robot>
"""
    )
    return folder / f"{name}.urdf"


def _write_l_one_group(path: Path, scale: float = 1.0) -> None:
    """The L as one closed, non-convex mesh (an L-shaped prism, its section extruded along z)."""
    sec = np.array([(-0.05, -0.05), (0.05, -0.05), (0.05, -0.02), (-0.02, -0.02), (-0.02, 0.05), (-0.05, 0.05)])
    sec = sec * scale
    n = len(sec)
    v = [f"v {x} {y} {z * scale}" for z in (-0.01, 0.01) for x, y in sec]
    faces = [f"f {i + 1} {(i + 1) % n + 1} {(i + 1) % n + n + 1} {i + n + 1}" for i in range(n)]  # sides, outward
    # caps as triangles of the concave hexagon (bottom facing -z, top facing +z)
    tris = ((0, 2, 1), (0, 3, 2), (0, 5, 3), (3, 5, 4))
    faces += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tris]
    faces += [f"f {a + n + 1} {c + n + 1} {b + n + 1}" for a, b, c in tris]
    path.write_text("o l_prism\n" + "\n".join(v + faces) + "\n")


def test_urdf_object_has_the_files_mass_friction_and_two_convex_parts(tmp_path: Path) -> None:
    obj = load_urdf_object(_write_l(tmp_path), scale=0.5)
    assert obj.mass == pytest.approx(0.3) and obj.friction == pytest.approx(0.7)
    assert len(obj.parts) == 2 and obj.meta["parts_from"] == "groups"
    for part, (lo, hi) in zip(obj.parts, BOXES, strict=True):
        np.testing.assert_allclose(part.min(axis=0), 0.5 * np.array(lo), atol=1e-9)
        np.testing.assert_allclose(part.max(axis=0), 0.5 * np.array(hi), atol=1e-9)
    # COM of the two boxes (uniform density), scaled
    vols = [np.prod(np.subtract(hi, lo)) for lo, hi in BOXES]
    cents = [np.add(lo, hi) / 2 for lo, hi in BOXES]
    np.testing.assert_allclose(obj.com, 0.5 * np.average(cents, axis=0, weights=vols), atol=1e-9)


def test_mesh_object_collides_with_its_parts_and_is_seen_as_its_visual_mesh(tmp_path: Path) -> None:
    obj = load_urdf_object(_write_l(tmp_path))
    spec = new_spec()
    add_table(spec)
    add_mesh_object(spec, obj, "ell", (0.0, 0.0, 0.05))
    add_camera(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    body = model.body("obj_ell").id
    geoms = np.flatnonzero(model.geom_bodyid == body)
    assert model.body_mass[body] == pytest.approx(0.3)
    colliding = [g for g in geoms if model.geom_contype[g]]
    assert len(colliding) == 2 and all(model.geom_group[g] == GROUP_COLLISION for g in colliding)
    assert all(model.geom_friction[g][0] == pytest.approx(0.7) for g in colliding)
    drawn = [g for g in geoms if model.geom_group[g] == GROUP_OBJECT]
    assert len(drawn) == 1 and model.geom_contype[drawn[0]] == 0 and model.geom_conaffinity[drawn[0]] == 0
    mujoco.mj_forward(model, data)
    assert settle(model, data, max_time=2.0)
    pos, quat = object_pose(model, data, "ell")
    # Resting flat on the table: the origin 10 mm up (contacts may sink a fraction of a millimetre).
    assert pos[2] == pytest.approx(0.010, abs=0.001)
    assert abs(quat[0]) == pytest.approx(1.0, abs=1e-3)
    # The depth sensor (collision parts hidden) sees the top of the L 20 mm above the table, and the table
    # where the L's hull (but not the L) would be.
    with DepthSensor(model, KINECT_V1, backend="raycast", noise=KinectNoise.off()) as sensor:
        depth = sensor.render(data, _top_down(float(pos[0]), float(pos[1]), 0.5))

    def at(x: float, y: float) -> float:  # depth at body-frame point (x, y); optical y is world -y
        u, v = KINECT_V1.project(np.array([[x, -y, 0.5]]))[0]
        return float(depth[round(v), round(u)])

    assert at(0.02, -0.035) == pytest.approx(0.48, abs=0.002)  # on the bar along x
    assert at(-0.035, 0.03) == pytest.approx(0.48, abs=0.002)  # on the bar along y
    assert at(0.03, 0.03) == pytest.approx(0.50, abs=0.002)  # inside the L's hull: the table


def test_one_group_concave_mesh_is_decomposed_once_and_cached_by_file_hash(tmp_path: Path) -> None:
    pytest.importorskip("coacd", reason="decomposition needs CoACD (graspalign[mesh])")
    from scipy.spatial import ConvexHull

    obj = tmp_path / "ell_collision.obj"
    _write_l_one_group(obj)
    v, faces = read_obj_groups(obj)
    assert len(faces) == 1
    cache = tmp_path / "cache"
    parts, how = convex_parts(obj, cache)
    assert how == "decomposed" and len(parts) >= 2
    # The parts cover the L, not its hull: their volumes add up to the L's (hull is 0.1 x 0.1 x 0.02 minus a corner).
    vol = sum(ConvexHull(p).volume for p in parts)
    hull = ConvexHull(v).volume
    assert vol == pytest.approx(L_VOLUME, rel=0.08)
    assert hull > 1.4 * L_VOLUME
    again, how2 = convex_parts(obj, cache)
    assert how2 == "cache" and len(again) == len(parts)
    for a, b in zip(again, parts, strict=True):
        np.testing.assert_array_equal(a, b)
    _write_l_one_group(obj, scale=1.2)  # a changed file misses the cache
    changed, how3 = convex_parts(obj, cache)
    assert how3 == "decomposed"
    assert sum(ConvexHull(p).volume for p in changed) == pytest.approx(L_VOLUME * 1.2**3, rel=0.08)
    assert len(list(cache.glob("*.npz"))) == 2


def test_one_convex_group_is_its_own_part(tmp_path: Path) -> None:
    v, f = _box_obj(*BOXES[0], 0)
    p = tmp_path / "bar.obj"
    p.write_text("o bar\n" + "\n".join(v + f) + "\n")
    parts, how = convex_parts(p, tmp_path / "cache")
    assert how == "convex" and len(parts) == 1 and len(parts[0]) == 8
    assert not (tmp_path / "cache").exists()


def test_urdf_without_mass_or_file_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError):
        load_urdf_object(tmp_path / "missing.urdf")
    u = _write_l(tmp_path)
    u.write_text(u.read_text().replace('<mass value="0.3"/>', ""))
    with pytest.raises(InputError, match="mass"):
        load_urdf_object(u)
