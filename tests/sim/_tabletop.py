"""Table-top scenes of boxes for the physics tests: the boxes as mesh objects, and the scene built with the
hand and the camera, settled, with a ray-cast depth sensor without noise (world frame: z up, the table's
top at z = 0, metres)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import mujoco
import numpy as np

from graspalign.gripper import Gripper
from graspalign.sim import hand as hand_mod
from graspalign.sim.kinect import KINECT_V1, DepthSensor, KinectNoise, add_camera
from graspalign.sim.mesh_objects import MeshObject, mass_properties_of_parts
from graspalign.sim.object_sets import add_item
from graspalign.sim.physics import new_spec
from graspalign.sim.scenes import add_table, settle

Placed = tuple[MeshObject, tuple[float, float, float], tuple[float, float, float, float]]  # object, pos, quat


def box_object(name: str, size: tuple[float, float, float], mass: float) -> MeshObject:
    """A solid box ``size`` (m) of ``mass`` (kg) centred on its origin."""
    lx, ly, lz = size
    p = np.array([[x, y, z] for x in (-lx / 2, lx / 2) for y in (-ly / 2, ly / 2) for z in (-lz / 2, lz / 2)])
    com, inertia = mass_properties_of_parts((p,), mass, None)
    return MeshObject(name, (p,), mass, com, inertia, rolls=False, rgba=(0.6, 0.6, 0.6, 1.0))


@contextmanager
def tabletop(
    gripper: Gripper, items: Sequence[Placed], settle_s: float = 1.0
) -> Iterator[tuple[mujoco.MjModel, mujoco.MjData, hand_mod.HandHandles, DepthSensor]]:
    """The table with ``items`` (each the free body ``obj_<name>``), the hand parked and the camera, settled
    for ``settle_s`` seconds: ``(model, data, hand handles, sensor)``; the sensor is closed on exit."""
    spec = new_spec()
    add_table(spec)
    for obj, pos, quat in items:
        add_item(spec, obj, obj.name, pos, quat)
    hand_mod.add_hand(spec, gripper)
    add_camera(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    h = hand_mod.hand_handles(model)
    hand_mod.park_hand(model, data, h)
    settle(model, data, max_time=settle_s)
    sensor = DepthSensor(model, KINECT_V1, backend="raycast", noise=KinectNoise.off())
    try:
        yield model, data, h, sensor
    finally:
        sensor.close()
