"""Clutter scenes as the clutter-removal benchmark builds them (VGN, Breyer et al. 2020, ``simulation.py``).

A 30 x 30 cm workspace centred on the origin of a table whose top is the plane z = 0 (world z up, metres):

- ``pile``: the N objects, each with a uniformly random orientation, are dropped one after the other from
  20 cm above the table at xy uniform in the workspace's middle third, into an open box (inner 20 x 20 cm,
  15 cm walls) that is taken away once they have settled; then everything settles again.
- ``packed``: each object upright (its body frame's canonical pose) at a uniformly random yaw, its lowest point
  2 mm above the table, xy uniform in the central 14 x 14 cm; a pose that touches an object already placed is
  drawn again, up to 12 times, else the object is left out.

After settling, objects whose origin left the workspace (or fell off the table) are taken out and the rest
settle again, until none leaves (VGN's ``remove_and_wait``); the rest are the scene's *placed* objects, the
denominator of the declutter rate. Scales (folder objects only; the paper's objects and the household shapes
keep their sizes): pile 0.8-1.0, packed 0.7-0.9.

Differences from VGN's PyBullet scenes: MuJoCo contacts and this project's friction model; VGN's packed loop
allows 12 tries in total, here 12 per object; VGN's drop box is a URDF of its own, here four walls.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from ..errors import InputError
from .object_sets import SceneItem, add_item, item_lowest, item_name
from .objects import quat_from_axis_angle, quat_multiply
from .physics import GROUP_SCENE, new_spec
from .scenes import _free_adr, add_table, object_pose, remove_object, settle

__all__ = [
    "SCALES",
    "SCENES",
    "WORKSPACE_HALF",
    "ClutterScene",
    "build_clutter_scene",
    "in_workspace",
    "remove_and_wait",
    "remove_outside",
]

SCENES = ("pile", "packed")
WORKSPACE_HALF = 0.15  # m: the 30 x 30 cm workspace is |x|, |y| <= 0.15
SCALES = {"pile": (0.8, 1.0), "packed": (0.7, 0.9)}
DROP_HEIGHT = 0.20  # m above the table
BOX_INNER_HALF = 0.10
BOX_WALL_HEIGHT = 0.15
PACKED_HALF = 0.07  # packed xy range: VGN's 0.08-0.22 of its 0.3 m workspace
PACKED_TRIES = 12
PACKED_GAP = 0.002
DROP_SETTLE_S = 1.0  # s per dropped object (VGN: wait_for_objects_to_rest(timeout=1.0))
FINAL_SETTLE_S = 2.0


@dataclass(frozen=True)
class ClutterScene:
    """A compiled, settled clutter scene (``model``/``data`` are MuJoCo's mutable structures).

    Attributes:
        scene: "pile" or "packed".
        items: what was drawn, by instance ("o0", "o1", ...).
        bodies: instance -> body id of every object in the model.
        placed: instances inside the workspace after settling (the objects to clear).
        settled: everything came to rest in time.
    """

    spec: mujoco.MjSpec
    model: mujoco.MjModel
    data: mujoco.MjData
    scene: str
    items: dict[str, SceneItem]
    bodies: dict[str, int]
    placed: tuple[str, ...]
    settled: bool

    def name_of(self, instance: str) -> str:
        return item_name(self.items[instance])


def in_workspace(model: mujoco.MjModel, data: mujoco.MjData, instance: str) -> bool:
    """The object's origin lies over the workspace and above z = -5 cm (not fallen, not removed)."""
    pos, _ = object_pose(model, data, instance)
    return bool(abs(pos[0]) <= WORKSPACE_HALF and abs(pos[1]) <= WORKSPACE_HALF and -0.05 < pos[2] < 0.9)


def remove_outside(model: mujoco.MjModel, data: mujoco.MjData, instances: Sequence[str]) -> list[str]:
    """Take the given instances that left the workspace out of the scene; returns them."""
    gone = [i for i in instances if not in_workspace(model, data, i)]
    for i in gone:
        remove_object(model, data, i)
    return gone


def remove_and_wait(
    model: mujoco.MjModel, data: mujoco.MjData, instances: Sequence[str], max_time: float = DROP_SETTLE_S
) -> list[str]:
    """VGN's ``remove_and_wait``: take out the instances that left the workspace and let the rest settle again
    (up to ``max_time`` s each time), until none leaves; returns those taken out. An object leaning on one
    that was taken out falls before the next view, instead of being seen where nothing holds it."""
    gone: list[str] = []
    while True:
        out = remove_outside(model, data, [i for i in instances if i not in gone])
        if not out:
            return gone
        gone += out
        settle(model, data, max_time=max_time)


def _add_box(spec: mujoco.MjSpec) -> None:
    body = spec.worldbody.add_body(name="dropbox", mocap=True, pos=[0.0, 0.0, 0.0])
    h, t, a = BOX_WALL_HEIGHT / 2, 0.005, BOX_INNER_HALF
    for k, (sx, sy, px, py) in enumerate(
        ((t, a + 2 * t, a + t, 0), (t, a + 2 * t, -a - t, 0), (a, t, 0, a + t), (a, t, 0, -a - t))
    ):
        body.add_geom(
            name=f"dropbox_{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[sx, sy, h],
            pos=[px, py, h],
            group=GROUP_SCENE,
            rgba=[0.6, 0.6, 0.65, 0.3],
        )


def _random_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _place(model: mujoco.MjModel, data: mujoco.MjData, instance: str, pos: np.ndarray, quat: np.ndarray) -> None:
    body, qadr, dadr = _free_adr(model, instance)
    data.qpos[qadr : qadr + 3] = pos
    data.qpos[qadr + 3 : qadr + 7] = quat
    data.qvel[dadr : dadr + 6] = 0.0
    data.xfrc_applied[body] = 0.0
    mujoco.mj_forward(model, data)


def _touches_objects(model: mujoco.MjModel, data: mujoco.MjData, body: int, others: set[int]) -> bool:
    for i in range(data.ncon):
        c = data.contact[i]
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        if c.dist < 0 and ((b1 == body and b2 in others) or (b2 == body and b1 in others)):
            return True
    return False


def _scene_top(model: mujoco.MjModel, data: mujoco.MjData, bodies: list[int]) -> float:
    if not bodies:
        return 0.0
    g = np.flatnonzero(np.isin(model.geom_bodyid, bodies))
    return float(np.max(data.geom_xpos[g, 2] + model.geom_rbound[g]))


def build_clutter_scene(
    scene: str,
    items: Sequence[SceneItem],
    rng: np.random.Generator,
    extra: Callable[[mujoco.MjSpec], None] | None = None,
) -> ClutterScene:
    """Build, compile and settle a pile or packed scene of ``items`` (instances "o0", "o1", ...).

    ``extra(spec)`` may add the gripper and the camera before compiling. Every random choice comes from
    ``rng``.
    """
    if scene not in SCENES:
        raise InputError(f"scene must be one of {', '.join(SCENES)}, got {scene!r}")
    if not items:
        raise InputError("a clutter scene needs at least one object")
    spec = new_spec()
    add_table(spec)
    if scene == "pile":
        _add_box(spec)
    names = [f"o{i}" for i in range(len(items))]
    for k, (n, it) in enumerate(zip(names, items, strict=True)):
        add_item(spec, it, n, (10.0 + k, 0.0, 1.0))
    if extra is not None:
        extra(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    bodies = {n: _free_adr(model, n)[0] for n in names}
    for n in names:
        remove_object(model, data, n)  # everything hovers out of the way until its turn
    placed: list[str] = []
    settled = True
    for n, it in zip(names, items, strict=True):
        if scene == "pile":
            q = _random_quat(rng)
            xy = rng.uniform(-WORKSPACE_HALF / 3, WORKSPACE_HALF / 3, size=2)
            # Above everything already dropped, so a large object never starts inside the pile.
            z = max(DROP_HEIGHT, _scene_top(model, data, [bodies[p] for p in placed]) + item_lowest(it, q) + 0.005)
            _place(model, data, n, np.array([xy[0], xy[1], z]), q)
            placed.append(n)
            settled &= settle(model, data, max_time=DROP_SETTLE_S)
            continue
        others = {bodies[p] for p in placed}
        for _ in range(PACKED_TRIES):
            q = quat_from_axis_angle((0, 0, 1), rng.uniform(0, 2 * np.pi))
            q = quat_multiply(q, np.array([1.0, 0.0, 0.0, 0.0]))
            xy = rng.uniform(-PACKED_HALF, PACKED_HALF, size=2)
            _place(model, data, n, np.array([xy[0], xy[1], item_lowest(it, q) + PACKED_GAP]), q)
            if not _touches_objects(model, data, bodies[n], others):
                placed.append(n)
                settled &= settle(model, data, max_time=DROP_SETTLE_S)
                break
        else:
            remove_object(model, data, n)
    if scene == "pile":
        data.mocap_pos[model.body("dropbox").mocapid[0]] = [0.0, 0.0, -5.0]
        mujoco.mj_forward(model, data)
    settled &= settle(model, data, max_time=FINAL_SETTLE_S)
    gone = set(remove_and_wait(model, data, placed))
    placed = [p for p in placed if p not in gone]
    return ClutterScene(
        spec, model, data, scene, dict(zip(names, items, strict=True)), bodies, tuple(placed), bool(settled)
    )
