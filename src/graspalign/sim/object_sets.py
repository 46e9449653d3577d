"""Object sets of the clutter scenes, selected by ``--objects``: the paper's a-l, ``household``, or a folder.

An item of a scene is either an a-l key (``str``, placed with :func:`graspalign.sim.objects.add_object`,
never scaled: the paper's objects stay as they are) or a :class:`~graspalign.sim.mesh_objects.MeshObject`
(a folder's URDF objects, scaled per object as the benchmark draws them, or a household shape whose sizes
are drawn per instance).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ..errors import InputError
from .household import HOUSEHOLD_KINDS, make_household
from .mesh_objects import MeshObject, add_mesh_object, list_urdf_objects, load_urdf_object
from .objects import OBJECTS, add_object, parse_object_keys, quat_to_matrix, support

__all__ = [
    "ObjectSet",
    "SceneItem",
    "add_item",
    "item_lowest",
    "item_name",
    "item_radius",
    "resolve_object_set",
]

SceneItem = str | MeshObject


@dataclass(frozen=True)
class ObjectSet:
    """A set to draw scene objects from.

    Attributes:
        name: "a-l" style key selection, "household", or the folder's name.
        kind: "paper", "household" or "folder".
        members: a-l keys, household kinds or URDF paths.
    """

    name: str
    kind: str
    members: tuple[str, ...]

    def draw(self, rng: np.random.Generator, n: int, scale: tuple[float, float] = (1.0, 1.0)) -> list[SceneItem]:
        """``n`` items drawn uniformly with replacement (as the benchmark does); folder objects scaled by a
        factor drawn uniformly in ``scale``; household sizes drawn per item."""
        idx = rng.integers(0, len(self.members), size=n)
        out: list[SceneItem] = []
        for i in idx:
            m = self.members[int(i)]
            if self.kind == "paper":
                out.append(m)
            elif self.kind == "household":
                out.append(make_household(m, rng))
            else:
                out.append(load_urdf_object(m, scale=float(rng.uniform(*scale))))
        return out


def resolve_object_set(spec: str) -> ObjectSet:
    """``"household"``, a folder of ``*.urdf`` objects, or a-l keys (``"a-l"``, ``"a-f"``, ``"all"``...).

    Raises:
        InputError: neither a known set, nor a folder with URDFs, nor valid keys.
    """
    s = str(spec).strip()
    if s.lower() == "household":
        return ObjectSet("household", "household", HOUSEHOLD_KINDS)
    p = Path(s).expanduser()
    if p.is_dir():
        return ObjectSet(
            p.name if p.name not in ("train", "test") else f"{p.parent.name}/{p.name}",
            "folder",
            tuple(str(f.resolve()) for f in list_urdf_objects(p)),
        )
    if "/" in s or s.startswith("."):
        raise InputError(f"object folder {s} does not exist")
    try:
        keys = parse_object_keys(s)
    except InputError:
        raise InputError(
            f"--objects must be a folder of URDF objects, 'household' or object keys like a-l; got {s!r}"
        ) from None
    return ObjectSet(s.lower(), "paper", keys)


def item_name(item: SceneItem) -> str:
    return item if isinstance(item, str) else item.name


def item_radius(item: SceneItem) -> float:
    """Radius (m) of a sphere about the body origin containing the item."""
    return OBJECTS[item].radius if isinstance(item, str) else item.radius


def item_lowest(item: SceneItem, quat: np.ndarray) -> float:
    """How far (m) the item's lowest point lies below its origin in orientation ``quat`` (w, x, y, z)."""
    if isinstance(item, str):
        down = np.array([0.0, 0.0, -1.0]) @ quat_to_matrix(np.asarray(quat))
        return float(support(OBJECTS[item].parts, down[None])[0])
    return item.lowest(quat)


def add_item(
    spec: mujoco.MjSpec,
    item: SceneItem,
    instance: str,
    pos: np.ndarray | tuple[float, float, float],
    quat: np.ndarray | tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
) -> str:
    """Add a scene item as the free body ``obj_<instance>``; returns the body name."""
    if isinstance(item, str):
        return add_object(spec, item, instance, pos, quat)
    return add_mesh_object(spec, item, instance, pos, quat)
