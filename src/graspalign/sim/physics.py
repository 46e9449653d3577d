"""Shared MuJoCo conventions for every simulated scene.

World frame: z up, metres, the table top is the plane z = 0. Camera poses are 4x4 ``T_world_cam`` of the
OpenCV optical frame (x right, y down, z forward).

Geom groups (``geom.group``), used to hide the gripper from the depth camera:
``GROUP_SCENE`` table/bin/floor, ``GROUP_OBJECT`` graspable objects, ``GROUP_HAND`` gripper geoms,
``GROUP_COLLISION`` the convex collision parts of mesh objects (hidden: the sensor sees their visual mesh).
Names: object bodies are ``obj_<key>`` (key like "a" or "a_2" for repeats) with a free joint ``obj_<key>``.
"""

from __future__ import annotations

import mujoco
import numpy as np

GROUP_SCENE = 0
GROUP_OBJECT = 1
GROUP_HAND = 3
GROUP_COLLISION = 4

TIMESTEP = 0.001  # 2 ms made stiff grips chatter; 1 ms is stable
# Stiff contacts: default softness let a 50 N grip push 3 cm into light objects.
CONTACT_SOLREF = (0.004, 1.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
FRICTION = (1.0, 0.005, 0.0001)  # sliding, torsional, rolling


def new_spec() -> mujoco.MjSpec:
    """An empty spec with the physics options every scene uses.

    Elliptic friction cones and impratio 10 give stable friction grasps; implicitfast integration
    keeps stiff position-controlled fingers stable at 1 ms.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "graspalign"
    opt = spec.option
    opt.timestep = TIMESTEP
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.impratio = 10.0
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.gravity = np.array([0.0, 0.0, -9.81])
    spec.compiler.degree = False
    dg = spec.default.geom
    dg.solref = np.array(CONTACT_SOLREF)
    dg.solimp = np.array(CONTACT_SOLIMP)
    dg.friction = np.array(FRICTION)
    dg.condim = 4  # torsional friction keeps a pinched object from spinning out
    spec.visual.global_.offwidth = 1920
    spec.visual.global_.offheight = 1080
    return spec


def object_body_name(key: str) -> str:
    return f"obj_{key}"
