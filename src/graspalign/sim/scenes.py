"""The paper's three scene setups (Vogt et al. 2022, Section 4, Fig. 7) on a table or in a bin.

Setup 1: one object alone near the origin. Setup 2: several objects next to each other, a few centimetres
apart. Setup 3: a dense bin, objects dropped at random orientations and left to pile up.

World frame z up, metres; the table top (setups 1-2) or the bin floor (setup 3) is the plane z = 0, the
bin is centred on the origin. Objects are placed by :func:`sample_setup` (pure, seeded) and settled by
physics in :func:`build_scene`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from ..errors import InputError
from .objects import OBJECTS, add_object, parse_object_keys, quat_from_axis_angle, quat_multiply, quat_to_matrix
from .objects import support as _support
from .physics import GROUP_SCENE, new_spec, object_body_name

__all__ = [
    "BIN_INNER",
    "BIN_WALL_HEIGHT",
    "TABLE_SIZE",
    "Placement",
    "SceneModel",
    "add_bin",
    "add_table",
    "build_scene",
    "footprint_radius",
    "instance_names",
    "object_instances",
    "object_pose",
    "objects_on_table",
    "remove_object",
    "sample_setup",
    "settle",
]

TABLE_SIZE = (1.2, 0.8)  # m, x by y
TABLE_THICKNESS = 0.04
BIN_INNER = (0.34, 0.26)  # m, inner floor x by y
BIN_WALL_HEIGHT = 0.08  # m above the floor top
BIN_WALL = 0.008  # wall thickness
BIN_FLOOR = 0.010  # floor thickness; in setup 3 the table top is at z = -BIN_FLOOR

SETUP1_RANGE = 0.05  # setup 1: x, y uniform in +-5 cm
SETUP2_GAP = (0.02, 0.06)  # setup 2: clearance between neighbouring bounding circles
SETUP3_DROP = (0.05, 0.25)  # setup 3: height of an object's lowest point above the bin floor
DROP_GAP = 0.001  # setups 1-2 start 1 mm above the resting height so nothing starts in penetration

SETTLE_SPEED = 1e-3  # m/s: settled when every point of every object moves slower than this ...
SETTLE_WINDOW = 0.05  # s: ... for this long (a bounce's apex is momentarily still)
SETTLE_MAX_TIME = 3.0  # s of simulated time

REMOVED_X = 10.0  # removed objects hover at x = REMOVED_X + index, far outside every camera view
_REMOVED_Z = 1.0

_TABLE_COLOUR = [0.55, 0.45, 0.35, 1.0]
_BIN_COLOUR = [0.25, 0.35, 0.5, 1.0]


# --------------------------------------------------------------------------------------------------------
# Static scenery


def add_table(spec: mujoco.MjSpec, top_z: float = 0.0, size: tuple[float, float] = TABLE_SIZE) -> None:
    """Add a table box ``size`` (x, y) metres, 4 cm thick, whose top face is the plane ``z = top_z``."""
    spec.worldbody.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[size[0] / 2, size[1] / 2, TABLE_THICKNESS / 2],
        pos=[0.0, 0.0, top_z - TABLE_THICKNESS / 2],
        group=GROUP_SCENE,
        rgba=_TABLE_COLOUR,
    )


def add_bin(
    spec: mujoco.MjSpec,
    inner: tuple[float, float] = BIN_INNER,
    wall_height: float = BIN_WALL_HEIGHT,
    wall: float = BIN_WALL,
    floor: float = BIN_FLOOR,
) -> None:
    """Add a static bin centred on the origin whose floor top is the plane z = 0.

    Args:
        inner: inner floor size (x, y), metres.
        wall_height: wall height above the floor top, metres.
        wall: wall thickness, metres.
        floor: floor thickness, metres (the floor's underside is at ``z = -floor``).
    """
    ix, iy = inner[0] / 2, inner[1] / 2
    body = spec.worldbody.add_body(name="bin")
    box = mujoco.mjtGeom.mjGEOM_BOX
    body.add_geom(
        name="bin_floor",
        type=box,
        size=[ix + wall, iy + wall, floor / 2],
        pos=[0, 0, -floor / 2],
        group=GROUP_SCENE,
        rgba=_BIN_COLOUR,
    )
    hz = wall_height / 2
    for s in (-1, 1):
        body.add_geom(
            name=f"bin_wall_x{'-+'[s > 0]}",
            type=box,
            size=[wall / 2, iy + wall, hz],
            pos=[s * (ix + wall / 2), 0, hz],
            group=GROUP_SCENE,
            rgba=_BIN_COLOUR,
        )
        body.add_geom(
            name=f"bin_wall_y{'-+'[s > 0]}",
            type=box,
            size=[ix, wall / 2, hz],
            pos=[0, s * (iy + wall / 2), hz],
            group=GROUP_SCENE,
            rgba=_BIN_COLOUR,
        )


# --------------------------------------------------------------------------------------------------------
# Placement sampling (pure)


@dataclass(frozen=True)
class Placement:
    """Initial pose of one object: body origin ``pos`` (3,) metres, orientation ``quat`` (w, x, y, z)."""

    instance: str
    key: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]


def instance_names(keys: Sequence[str]) -> tuple[str, ...]:
    """Unique instance names: the key, then ``<key>_2``, ``<key>_3`` ... for repeats."""
    seen: dict[str, int] = {}
    names = []
    for k in keys:
        seen[k] = seen.get(k, 0) + 1
        names.append(k if seen[k] == 1 else f"{k}_{seen[k]}")
    return tuple(names)


def footprint_radius(key: str, quat: np.ndarray | Sequence[float], n_dirs: int = 720) -> float:
    """Radius (m) of the object's bounding circle about its origin, seen from above in orientation ``quat``."""
    th = np.arange(n_dirs) * 2 * np.pi / n_dirs
    dirs_world = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)
    dirs_body = dirs_world @ quat_to_matrix(np.asarray(quat))  # rows R^T d
    return float(np.max(_support(OBJECTS[key].parts, dirs_body)))


def _resting_quat(key: str, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A stable pose drawn by weight, with random yaw (and random roll about the axis of symmetry)."""
    obj = OBJECTS[key]
    pose = obj.stable_poses[rng.choice(len(obj.stable_poses), p=obj.pose_weights())]
    q = np.asarray(pose.quat)
    if obj.axisymmetric:
        q = quat_multiply(q, quat_from_axis_angle((0, 0, 1), rng.uniform(0, 2 * np.pi)))
    q = quat_multiply(quat_from_axis_angle((0, 0, 1), rng.uniform(0, 2 * np.pi)), q)
    return q / np.linalg.norm(q), pose.z


def _as_keys(keys: Sequence[str] | str) -> tuple[str, ...]:
    ks = parse_object_keys(keys) if isinstance(keys, str) else tuple(keys)
    if not ks:
        raise InputError("a scene needs at least one object")
    for k in ks:
        if k not in OBJECTS:
            raise InputError(f"unknown object {k!r}; objects are {', '.join(OBJECTS)}")
    return ks


def _as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _cluster(radii: np.ndarray, rng: np.random.Generator, tries: int = 400) -> np.ndarray:
    """Circle centres (n, 2): each circle 2-6 cm from the one it was attached to, >= 2 cm from all."""
    lo, hi = SETUP2_GAP
    centres = np.zeros((len(radii), 2))
    for k in range(1, len(radii)):
        anchor = rng.integers(0, k, size=tries)
        theta = rng.uniform(0, 2 * np.pi, size=tries)
        gap = rng.uniform(lo, hi, size=tries)
        dist = radii[anchor] + radii[k] + gap
        cand = centres[anchor] + dist[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        clear = np.linalg.norm(cand[:, None, :] - centres[None, :k], axis=2) - radii[:k] - radii[k]
        ok = np.all(clear >= lo - 1e-9, axis=1)
        if not ok.any():
            raise RuntimeError("setup 2: could not place the objects; this should not happen")
        # Of the valid candidates, the one nearest the group's centroid keeps the group compact.
        valid = cand[ok]
        centres[k] = valid[np.argmin(np.linalg.norm(valid - centres[:k].mean(axis=0), axis=1))]
    return centres - centres.mean(axis=0)


def _random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def sample_setup(setup: int, keys: Sequence[str] | str, rng: np.random.Generator | int | None) -> tuple[Placement, ...]:
    """Initial object placements for one of the paper's setups.

    Args:
        setup: 1 (one object at a random stable pose and yaw, x and y uniform in +-5 cm), 2 (the objects
            next to each other at random stable poses and yaws: every object's bounding circle is
            2-6 cm from a neighbour's and at least 2 cm from all others', the group centred on the origin)
            or 3 (a bin: uniformly random orientations, each object's lowest point 5-25 cm above the bin
            floor, xy inside the bin, bounding spheres not intersecting; objects pile up when settled).
        keys: object keys (repeats allowed) or a selection string for :func:`parse_object_keys`.
        rng: a Generator or a seed.

    Returns:
        One :class:`Placement` per key, in order; instance names from :func:`instance_names`.

    Raises:
        InputError: unknown setup or key; setup 1 with other than one object.
    """
    ks = _as_keys(keys)
    gen = _as_rng(rng)
    names = instance_names(ks)
    if setup == 1:
        if len(ks) != 1:
            raise InputError(f"setup 1 places exactly one object, got {len(ks)}: {', '.join(ks)}")
        q, z = _resting_quat(ks[0], gen)
        xy = gen.uniform(-SETUP1_RANGE, SETUP1_RANGE, size=2)
        return (Placement(names[0], ks[0], (float(xy[0]), float(xy[1]), z + DROP_GAP), _tup(q)),)
    if setup == 2:
        poses = [_resting_quat(k, gen) for k in ks]
        radii = np.array([footprint_radius(k, q) for k, (q, _) in zip(ks, poses, strict=True)])
        centres = _cluster(radii, gen)
        return tuple(
            Placement(n, k, (float(c[0]), float(c[1]), z + DROP_GAP), _tup(q))
            for n, k, (q, z), c in zip(names, ks, poses, centres, strict=True)
        )
    if setup == 3:
        return _bin_drop(ks, names, gen)
    raise InputError(f"setup must be 1, 2 or 3, got {setup!r}")


def _bin_drop(ks: tuple[str, ...], names: tuple[str, ...], rng: np.random.Generator) -> tuple[Placement, ...]:
    quats = _random_quats(rng, len(ks))
    half = np.asarray(BIN_INNER) / 2
    placed: list[tuple[np.ndarray, float]] = []  # (centre, bounding radius)
    out = []
    for n, k, q in zip(names, ks, quats, strict=True):
        obj = OBJECTS[k]
        r = obj.radius
        lowest = float(_support(obj.parts, (np.array([0.0, 0.0, -1.0]) @ quat_to_matrix(q))[None])[0])
        margin = np.maximum(half - r, 0.0)
        for _ in range(200):
            xy = rng.uniform(-margin, margin)
            c = np.array([xy[0], xy[1], rng.uniform(*SETUP3_DROP) + lowest])
            if all(np.linalg.norm(c - c2) >= r + r2 for c2, r2 in placed):
                break
        else:  # crowded: drop it from above everything placed so far
            c[2] = max(c2[2] + r2 for c2, r2 in placed) + r + 0.005
        placed.append((c, r))
        out.append(Placement(n, k, (float(c[0]), float(c[1]), float(c[2])), _tup(q)))
    return tuple(out)


def _tup(q: np.ndarray) -> tuple[float, float, float, float]:
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


# --------------------------------------------------------------------------------------------------------
# Model building and physics


@dataclass(frozen=True)
class SceneModel:
    """A compiled, settled scene. ``model``/``data`` are MuJoCo's (mutable) structures.

    Attributes:
        spec: the spec it was compiled from.
        model, data: MuJoCo model and state after settling (``data.time`` = settling time).
        placements: the sampled initial placements.
        object_bodies: instance name -> body id.
        settled: whether every object came to rest within :data:`SETTLE_MAX_TIME`.
    """

    spec: mujoco.MjSpec
    model: mujoco.MjModel
    data: mujoco.MjData
    placements: tuple[Placement, ...]
    object_bodies: dict[str, int]
    settled: bool


def object_instances(model: mujoco.MjModel) -> list[str]:
    """Instance names of all object bodies (``obj_<instance>`` with a free joint), in body order."""
    out = []
    for b in range(model.nbody):
        name = model.body(b).name
        if (
            name.startswith("obj_")
            and model.body_jntnum[b] == 1
            and model.jnt_type[model.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE
        ):
            out.append(name[4:])
    return out


def _free_adr(model: mujoco.MjModel, instance: str) -> tuple[int, int, int]:
    """(body id, qpos address, dof address) of an object's free joint."""
    try:
        body = model.body(object_body_name(instance)).id
    except KeyError:
        raise InputError(f"no object instance {instance!r} in the model") from None
    jnt = model.body_jntadr[body]
    if model.body_jntnum[body] != 1 or model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
        raise InputError(f"body {object_body_name(instance)!r} has no free joint")
    return body, int(model.jnt_qposadr[jnt]), int(model.jnt_dofadr[jnt])


def settle(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    max_time: float = SETTLE_MAX_TIME,
    speed: float = SETTLE_SPEED,
    window: float = SETTLE_WINDOW,
) -> bool:
    """Step until every object on the table is at rest or ``max_time`` s of simulated time passed.

    At rest: for :data:`SETTLE_WINDOW` seconds, ``|v| + |w| r`` (an upper bound on the speed of any of the
    object's points; v origin velocity, w angular velocity, r bounding radius) stays below ``speed`` m/s
    for every object not removed. The whole model steps (with the current controls).

    Returns:
        True if everything came to rest.
    """
    insts = objects_on_table(model, data)
    if not insts:
        return True
    dofs = np.array([_free_adr(model, i)[2] for i in insts])
    radii = np.array([_body_radius(model, _free_adr(model, i)[0]) for i in insts])
    chunk = 10
    need = max(1, math.ceil(window / (chunk * model.opt.timestep)))
    calm = 0
    t_end = data.time + max_time
    while data.time < t_end:
        mujoco.mj_step(model, data, nstep=chunk)
        v = data.qvel[dofs[:, None] + np.arange(6)]
        fastest = np.max(np.linalg.norm(v[:, :3], axis=1) + np.linalg.norm(v[:, 3:], axis=1) * radii)
        calm = calm + 1 if fastest < speed else 0
        if calm >= need:
            return True
    return False


def _body_radius(model: mujoco.MjModel, body: int) -> float:
    """Radius (m) of a sphere about the body origin containing all its geoms."""
    geoms = np.flatnonzero(model.geom_bodyid == body)
    return float(np.max(np.linalg.norm(model.geom_pos[geoms], axis=1) + model.geom_rbound[geoms]))


def build_scene(
    setup: int,
    keys: Sequence[str] | str,
    rng: np.random.Generator | int | None,
    extra: Callable[[mujoco.MjSpec], None] | None = None,
) -> SceneModel:
    """Build, compile and settle a scene of one of the paper's setups.

    Creates :func:`new_spec`, adds the table (setups 1-2) or the bin standing on the table (setup 3), the
    objects at :func:`sample_setup` placements, then calls ``extra(spec)`` (e.g. to add the gripper and
    the camera), compiles and settles the physics with :func:`settle`.
    """
    placements = sample_setup(setup, keys, rng)
    spec = new_spec()
    if setup == 3:
        add_table(spec, top_z=-BIN_FLOOR)
        add_bin(spec)
    else:
        add_table(spec)
    for p in placements:
        add_object(spec, p.key, p.instance, p.pos, p.quat)
    if extra is not None:
        extra(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    bodies = {}
    for p in placements:
        body, qadr, _ = _free_adr(model, p.instance)
        data.qpos[qadr : qadr + 3] = p.pos
        data.qpos[qadr + 3 : qadr + 7] = p.quat
        bodies[p.instance] = body
    mujoco.mj_forward(model, data)
    settled = settle(model, data)
    return SceneModel(spec, model, data, placements, bodies, settled)


# --------------------------------------------------------------------------------------------------------
# Queries and edits of a running scene


def object_pose(model: mujoco.MjModel, data: mujoco.MjData, instance: str) -> tuple[np.ndarray, np.ndarray]:
    """Current world pose of an object: origin position (3,) metres and unit quaternion (4,) (w, x, y, z)."""
    _, qadr, _ = _free_adr(model, instance)
    pos = data.qpos[qadr : qadr + 3].copy()
    quat = data.qpos[qadr + 3 : qadr + 7].copy()
    return pos, quat / np.linalg.norm(quat)


def remove_object(model: mujoco.MjModel, data: mujoco.MjData, instance: str) -> None:
    """Take an object out of the scene: it hovers, at rest, at x = 10 + index, far from everything.

    An upward ``xfrc_applied`` equal to its weight holds it still (cleared by ``mj_resetData``).
    """
    body, qadr, dadr = _free_adr(model, instance)
    idx = object_instances(model).index(instance)
    data.qpos[qadr : qadr + 7] = [REMOVED_X + idx, 0.0, _REMOVED_Z, 1.0, 0.0, 0.0, 0.0]
    data.qvel[dadr : dadr + 6] = 0.0
    data.xfrc_applied[body] = 0.0
    data.xfrc_applied[body, 2] = -model.body_mass[body] * model.opt.gravity[2]
    mujoco.mj_forward(model, data)


def objects_on_table(model: mujoco.MjModel, data: mujoco.MjData) -> list[str]:
    """Instances inside the workspace: over the table (|x|, |y| within its extent), above z = -5 cm.

    Removed objects (see :func:`remove_object`) and objects that fell off the table are excluded; an
    object held in the gripper above the table counts.
    """
    out = []
    hx, hy = TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2
    for inst in object_instances(model):
        pos, _ = object_pose(model, data, inst)
        if abs(pos[0]) <= hx and abs(pos[1]) <= hy and pos[2] > -0.05:
            out.append(inst)
    return out
