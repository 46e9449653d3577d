"""Geometry of compiled MuJoCo bodies for the sim tests, measured on the model the physics and the depth
camera use, not on the builders' own bookkeeping."""

from __future__ import annotations

import mujoco
import numpy as np


def geoms(model: mujoco.MjModel, body: int) -> np.ndarray:
    """Ids of the body's geoms."""
    return np.flatnonzero(model.geom_bodyid == body)


def mesh_verts(model: mujoco.MjModel, g: int) -> np.ndarray:
    """Vertices (n, 3) of mesh geom ``g`` in its geom frame."""
    m = model.geom_dataid[g]
    a = model.mesh_vertadr[m]
    return model.mesh_vert[a : a + model.mesh_vertnum[m]]


def support(model: mujoco.MjModel, data: mujoco.MjData, body: int, dirs: np.ndarray) -> np.ndarray:
    """World-frame support function (n,) of the body's compiled geoms along unit directions (n, 3)."""
    best = np.full(len(dirs), -np.inf)
    for g in geoms(model, body):
        dl = dirs @ data.geom_xmat[g].reshape(3, 3)  # directions in the geom frame
        s, t = model.geom_size[g], model.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            h = np.abs(dl) @ s
        elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
            h = s[1] * np.abs(dl[:, 2]) + s[0] * np.hypot(dl[:, 0], dl[:, 1])
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            h = s[1] * np.abs(dl[:, 2]) + s[0]
        elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            h = np.linalg.norm(dl * s, axis=1)
        elif t == mujoco.mjtGeom.mjGEOM_MESH:
            h = np.max(dl @ mesh_verts(model, g).T, axis=1)
        else:
            raise AssertionError(f"unexpected geom type {t}")
        best = np.maximum(best, h + dirs @ data.geom_xpos[g])
    return best
