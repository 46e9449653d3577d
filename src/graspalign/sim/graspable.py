"""Whether any parallel-jaw grasp can take an object in its present pose: geometry only, no detector.

The clutter-removal report counts the objects left at a trial's end that no parallel jaw could take where
they lie (a flat box wider than the gripper every way, lying flat on the table), beside the objects the
detector failed on. The test is on the object's collision shape in the world frame (z up, metres), on its
convex hull and on each of its convex parts (a part that fits the jaw, a mug's rim or a handle, is enough):

a point set fits a closing axis ``d`` (unit, sampled over the sphere) when

* its extent along ``d`` is at most the gripper's maximum opening, and
* on both sides the jaw's contact (the points within :data:`CONTACT_TOL` of the extreme plane along
  ``+d`` / ``-d``) reaches at least ``floor_margin + min_depth`` above what lies under it: a fingertip kept
  ``floor_margin`` above the support with ``min_depth`` of finger against the object. A jaw that would have
  to close under an object resting on the table or on another object (a vertical closing axis on a lying
  box, or a steep tilt whose lower contact is the box's bottom edge) fails this.

What lies under a point is the first surface straight below it (:func:`support_below`: the table or another
object, by ray casting in the scene; a plain table height for point sets alone). The approach direction is
not modelled (a box's edge overhanging a gap could be pinched from the side), so the count of ungraspable
objects is a lower bound.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import mujoco
import numpy as np

from ..collision import CollisionConfig
from ..gripper import Gripper
from .physics import GROUP_COLLISION, GROUP_OBJECT, GROUP_SCENE

__all__ = ["CONTACT_TOL", "body_parts_world", "graspable_points", "parallel_jaw_graspable", "support_below"]

CONTACT_TOL = 0.002  # m: points this close to a jaw's plane touch its pad (pad compliance, mesh facets)
RAY_LIFT = 0.003  # m: rays start this far above a point, so a contact's penetration does not start them inside
Support = float | Callable[[np.ndarray], np.ndarray]  # a table height, or points (N, 3) -> heights below them (N,)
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


def graspable_points(
    points: np.ndarray, below: float | np.ndarray, max_opening: float, min_contact_height: float
) -> bool:
    """Whether some closing axis fits the convex set of ``points`` (``(N, 3)``, world, m): extent <=
    ``max_opening`` and both jaws' contacts at least ``min_contact_height`` above the support under them
    (``below``: the support's height under every point, or one table height)."""
    p = np.asarray(points, dtype=float)
    if len(p) == 0:
        return False
    s = p @ _AXES.T  # (N, D) positions along each axis
    lo, hi = s.min(axis=0), s.max(axis=0)
    fits = hi - lo <= max_opening
    if not fits.any():
        return False
    s, lo, hi = s[:, fits], lo[fits], hi[fits]
    h = (p[:, 2] - below)[:, None]
    top_hi = np.where(s >= hi - CONTACT_TOL, h, -np.inf).max(axis=0)
    top_lo = np.where(s <= lo + CONTACT_TOL, h, -np.inf).max(axis=0)
    return bool(np.any((top_hi >= min_contact_height) & (top_lo >= min_contact_height)))


def parallel_jaw_graspable(
    parts: Sequence[np.ndarray], support: Support, gripper: Gripper, floor_margin: float | None = None
) -> bool:
    """Whether a parallel jaw ``gripper`` can take an object whose collision shape is the convex ``parts``
    (each ``(N_i, 3)`` world points, m) above ``support`` (a table height, or :func:`support_below`): its hull
    or one of its parts fits a closing axis (module docstring). ``floor_margin`` (m): the detector's,
    ``CollisionConfig.floor_margin``, unless given."""
    h = (CollisionConfig().floor_margin if floor_margin is None else floor_margin) + gripper.min_depth
    sets = [np.asarray(p, dtype=float) for p in parts if len(p)]
    if not sets:
        return False
    every = np.concatenate(sets)
    below = np.asarray(support(every), dtype=float) if callable(support) else np.full(len(every), float(support))
    if graspable_points(every, below, gripper.max_opening, h):
        return True
    ends = np.cumsum([len(p) for p in sets])[:-1]
    return len(sets) > 1 and any(
        graspable_points(p, b, gripper.max_opening, h) for p, b in zip(sets, np.split(below, ends), strict=True)
    )


def support_below(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    body: int,
    groups: Sequence[int] = (GROUP_SCENE, GROUP_OBJECT, GROUP_COLLISION),
) -> Callable[[np.ndarray], np.ndarray]:
    """``f(points) -> (N,)``: the height (world z, m) of the first surface straight below each point that
    does not belong to ``body``: the table or another object (static geoms and the geom ``groups``: the
    scene's, the objects' drawn and collision-only geoms; the hand is not among them). ``-inf`` where
    nothing lies below. Rays start :data:`RAY_LIFT` above each point; a surface facing down is passed (the
    ray started inside an object resting on the point, such as a box lying on a tool's handle)."""
    mask = np.zeros(6, np.uint8)
    mask[list(groups)] = 1
    down, lift = np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, RAY_LIFT])
    hit = np.zeros(1, np.int32)
    normal = np.zeros(3)

    def f(points: np.ndarray) -> np.ndarray:
        out = np.full(len(points), -np.inf)
        for k, p in enumerate(np.asarray(points, dtype=float)):
            start = p + lift
            for _ in range(4):
                d = mujoco.mj_ray(model, data, start, down, mask, 1, body, hit, normal)
                if d < 0:
                    break
                if normal[2] > 0.0:
                    out[k] = start[2] - d
                    break
                start = start + (d + 1e-4) * down
        return out

    return f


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
