"""Whether any parallel-jaw grasp can take an object in its present pose: geometry only, no detector.

The clutter-removal report counts the objects left at a trial's end that no parallel jaw could take where
they lie (a flat box wider than the gripper every way, lying flat on the table), beside the objects the
detector failed on. The test is on the object's collision shape in the world frame (z up, metres), on its
convex hull and on each of its convex parts (a part that fits the jaw, a mug's rim or a handle, is enough):

a point set fits a closing axis ``d`` (unit, sampled over the sphere) when

* its extent along ``d`` is at most the gripper's maximum opening, and
* on both sides the jaw's contact (the points within :data:`CONTACT_TOL` of the extreme plane along
  ``+d`` / ``-d``) reaches at least ``floor_margin + min_depth`` above the table: a fingertip kept
  ``floor_margin`` above the table with ``min_depth`` of finger against the object. A jaw that would have to
  close under an object resting on the table (a vertical closing axis on a lying box, or a steep tilt whose
  lower contact is the box's bottom edge) fails this.

Objects resting on other objects are judged against the table only (the support between them is not
modelled), so the count of ungraspable objects is a lower bound.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from ..collision import CollisionConfig
from ..gripper import Gripper

__all__ = ["CONTACT_TOL", "body_parts_world", "graspable_points", "parallel_jaw_graspable"]

CONTACT_TOL = 0.002  # m: points this close to a jaw's plane touch its pad (pad compliance, mesh facets)
_N_DIRS = 2000  # closing axes over the half sphere: ~2.3 deg apart


def _axes(n: int = _N_DIRS) -> np.ndarray:
    """``(n, 3)`` unit vectors spread evenly over the upper half sphere (a Fibonacci lattice); ``d`` and
    ``-d`` are the same closing axis."""
    k = np.arange(n) + 0.5
    z = k / n
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


_AXES = _axes()


def graspable_points(points: np.ndarray, table_z: float, max_opening: float, min_contact_height: float) -> bool:
    """Whether some closing axis fits the convex set of ``points`` (``(N, 3)``, world, m) resting above a
    table at height ``table_z``: extent <= ``max_opening`` and both jaws' contacts at least
    ``min_contact_height`` above the table."""
    p = np.asarray(points, dtype=float)
    if len(p) == 0:
        return False
    s = p @ _AXES.T  # (N, D) positions along each axis
    lo, hi = s.min(axis=0), s.max(axis=0)
    fits = hi - lo <= max_opening
    if not fits.any():
        return False
    s, lo, hi = s[:, fits], lo[fits], hi[fits]
    h = (p[:, 2] - table_z)[:, None]
    top_hi = np.where(s >= hi - CONTACT_TOL, h, -np.inf).max(axis=0)
    top_lo = np.where(s <= lo + CONTACT_TOL, h, -np.inf).max(axis=0)
    return bool(np.any((top_hi >= min_contact_height) & (top_lo >= min_contact_height)))


def parallel_jaw_graspable(
    parts: Sequence[np.ndarray], table_z: float, gripper: Gripper, floor_margin: float | None = None
) -> bool:
    """Whether a parallel jaw ``gripper`` can take an object whose collision shape is the convex ``parts``
    (each ``(N_i, 3)`` world points, m) on a table at ``table_z``: its hull or one of its parts fits a
    closing axis (module docstring). ``floor_margin`` (m): the detector's, ``CollisionConfig.floor_margin``,
    unless given."""
    h = (CollisionConfig().floor_margin if floor_margin is None else floor_margin) + gripper.min_depth
    sets = [np.asarray(p, dtype=float) for p in parts if len(p)]
    if not sets:
        return False
    if graspable_points(np.concatenate(sets), table_z, gripper.max_opening, h):
        return True
    return len(sets) > 1 and any(graspable_points(p, table_z, gripper.max_opening, h) for p in sets)


def _geom_points(model: mujoco.MjModel, g: int) -> np.ndarray:
    """Points of collision geom ``g`` in its own frame whose convex hull is the geom (primitives sampled)."""
    t, size = int(model.geom_type[g]), model.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        adr, n = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        return np.asarray(model.mesh_vert[adr : adr + n], dtype=float)
    if t == G.mjGEOM_BOX:
        sx, sy, sz = size
        return np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)])
    a = np.arange(32) * 2 * np.pi / 32
    if t == G.mjGEOM_CYLINDER:
        r, hz = size[0], size[1]
        ring = np.column_stack([r * np.cos(a), r * np.sin(a)])
        return np.vstack([np.column_stack([ring, np.full(32, z)]) for z in (-hz, hz)])
    # spheres, capsules, ellipsoids: points on a sphere, stretched or swept
    u = _axes(200)
    sphere = np.vstack([u, u * [1, 1, -1]])
    if t == G.mjGEOM_SPHERE:
        return sphere * size[0]
    if t == G.mjGEOM_CAPSULE:
        r, hz = size[0], size[1]
        return np.vstack([sphere * r + [0, 0, hz], sphere * r - [0, 0, hz]])
    if t == G.mjGEOM_ELLIPSOID:
        return sphere * size[:3]
    raise ValueError(f"geom type {t} is not an object shape")


def body_parts_world(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> list[np.ndarray]:
    """The colliding geoms of ``body`` as world-frame point sets (m), one per convex part."""
    out = []
    for g in np.flatnonzero(model.geom_bodyid == body):
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue  # visual only
        pts = _geom_points(model, int(g))
        out.append(pts @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
    return out
