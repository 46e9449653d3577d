"""Mesh objects for the simulation: a render mesh and the convex parts that collide, with mass and friction.

A :class:`MeshObject` is what the clutter scenes place besides the paper's objects a-l: the objects of a
folder in the clutter-removal benchmark's layout (``NAME.urdf`` with ``<mass>`` and ``<lateral_friction>``,
``NAME_visual.obj``, ``NAME_collision.obj`` whose ``o``/``g`` groups are the convex parts; see
:func:`load_urdf_object`) and the parametric ``household`` shapes (:mod:`.household`).

Physics and rendering see the same shape: the visual mesh is drawn (group ``GROUP_OBJECT``, no contacts),
the convex parts collide (group ``GROUP_COLLISION``, hidden from the depth sensor). A collision OBJ with a
single non-convex group is decomposed once with CoACD (never replaced by one hull of a concave mesh) and
the parts are cached on disk under :func:`cache_dir`, keyed by :data:`DECOMPOSITION_VERSION` and the
file's SHA-256, so a changed file or a new decomposition setting misses the cache.

Body frame: the mesh files' frame, metres (times the object's scale). Mass properties: from the parts'
hulls (overlaps count twice; the decompositions barely overlap) scaled to the URDF's mass.
"""

from __future__ import annotations

import functools
import hashlib
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..errors import InputError
from .physics import GROUP_COLLISION, GROUP_OBJECT, object_body_name

__all__ = [
    "DECOMPOSITION_VERSION",
    "MeshObject",
    "add_mesh_object",
    "cache_dir",
    "convex_parts",
    "list_urdf_objects",
    "load_urdf_object",
    "mass_properties_of_parts",
    "read_obj_groups",
]

# Bump when the decomposition (library, parameters) changes: every cached decomposition then misses.
DECOMPOSITION_VERSION = "coacd-1-t0.05"
CONVEX_TOL = 0.02  # a group whose hull is within 2 % of its own volume is convex already
_DEFAULT_FRICTION = 1.0


@dataclass(frozen=True, eq=False)
class MeshObject:
    """One object made of convex parts, optionally drawn with a separate visual mesh.

    Attributes:
        name: identity of the object (file stem, or household kind with its index).
        parts: convex parts, each an (n_i, 3) array of hull vertices in the body frame, metres.
        mass: kg.
        com: (3,) centre of mass, body frame, metres.
        inertia: (3, 3) inertia tensor about the COM, kg m^2.
        friction: sliding friction coefficient (the URDF's ``lateral_friction``).
        visual: (vertices (m, 3) metres, faces (k, 3) int) drawn instead of the parts, or ``None`` (the
            parts are drawn: they are the shape).
        rolls: round surfaces: geoms get condim 6 (rolling friction) so the object comes to rest.
        rgba: colour.
        source: the file it came from ("" for built-in shapes).
    """

    name: str
    parts: tuple[np.ndarray, ...]
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    friction: float = _DEFAULT_FRICTION
    visual: tuple[np.ndarray, np.ndarray] | None = None
    rolls: bool = False
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    source: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def vertices(self) -> np.ndarray:
        """(n, 3) all part vertices (the shape's hull points), body frame, metres."""
        return np.concatenate(self.parts, axis=0)

    @property
    def radius(self) -> float:
        """Radius of a sphere about the body origin containing the object, metres."""
        return float(np.max(np.linalg.norm(self.vertices, axis=1)))

    def lowest(self, quat: np.ndarray) -> float:
        """Depth of the lowest point below the body origin in orientation ``quat`` (w, x, y, z), metres."""
        from .objects import quat_to_matrix

        return float(-np.min(self.vertices @ quat_to_matrix(np.asarray(quat)).T[:, 2]))

    def scaled(self, s: float) -> MeshObject:
        """The object scaled uniformly by ``s`` about its body origin (mass kept, inertia as for a scaled body)."""
        if s == 1.0:
            return self
        vis = None if self.visual is None else (self.visual[0] * s, self.visual[1])
        return replace(
            self, parts=tuple(p * s for p in self.parts), com=self.com * s, inertia=self.inertia * s * s, visual=vis
        )


# --------------------------------------------------------------------------------------------------------
# Files


def read_obj_groups(path: str | os.PathLike[str]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Vertices (n, 3) and, per ``o``/``g`` group, its triangles (k, 3) as indices into them.

    Polygons are fanned into triangles; texture and normal indices are ignored; faces before the first
    group form a group of their own. Groups without faces are dropped.
    """
    verts: list[list[float]] = []
    groups: list[list[list[int]]] = [[]]
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"cannot read OBJ {path}: {exc}") from None
    for line in text.splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            groups[-1].extend([idx[0], idx[j], idx[j + 1]] for j in range(1, len(idx) - 1))
        elif line.startswith(("o ", "g ")) and groups[-1]:
            groups.append([])
    v = np.asarray(verts, dtype=float).reshape(-1, 3)
    faces = [np.asarray(g, dtype=np.int64).reshape(-1, 3) for g in groups if g]
    if not len(v) or not faces:
        raise InputError(f"OBJ {path} has no triangles")
    return v, faces


def cache_dir() -> Path:
    """Where decompositions are cached: ``$GRASPALIGN_CACHE``, else ``$XDG_CACHE_HOME/graspalign``, else
    ``~/.cache/graspalign`` (a subfolder ``decompositions``)."""
    root = os.environ.get("GRASPALIGN_CACHE")
    if not root:
        root = str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "graspalign")
    return Path(root) / "decompositions"


def _hull_volume(points: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    try:
        return float(ConvexHull(points).volume)
    except Exception:  # flat or degenerate: no volume
        return 0.0


def _mesh_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh (divergence theorem); meaningless if it is not closed."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _is_convex(v: np.ndarray, f: np.ndarray) -> bool:
    hull = _hull_volume(v[np.unique(f)])
    vol = abs(_mesh_volume(v, f))
    return hull <= 0 or vol >= hull * (1 - CONVEX_TOL)


def _decompose(v: np.ndarray, f: np.ndarray) -> list[np.ndarray]:
    try:
        import coacd  # type: ignore[import-untyped]
    except ImportError:
        raise InputError(
            "a non-convex collision mesh needs a decomposition: pip install 'graspalign[mesh]' (CoACD)"
        ) from None
    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(v, f),
        threshold=0.05,
        max_convex_hull=16,
        preprocess_mode="off",
        resolution=1000,
        mcts_iterations=60,
        mcts_max_depth=2,
        seed=0,
    )
    return [np.asarray(pv, dtype=float) for pv, _ in parts]


def convex_parts(
    path: str | os.PathLike[str], cache: str | os.PathLike[str] | None = None
) -> tuple[tuple[np.ndarray, ...], str]:
    """The convex parts of a collision OBJ and how they were obtained.

    Several groups: each group is a part. One convex group: itself. One non-convex group: a CoACD
    decomposition, cached as ``<cache>/<DECOMPOSITION_VERSION>-<sha256 of the file>.npz``.

    Returns:
        (parts, how): parts as (n_i, 3) vertex arrays in the file's units; ``how`` is "groups", "convex",
        "cache" (decomposition read from the cache) or "decomposed" (computed now and cached).
    """
    v, faces = read_obj_groups(path)
    if len(faces) > 1:
        return tuple(v[np.unique(f)] for f in faces), "groups"
    if _is_convex(v, faces[0]):
        return (v[np.unique(faces[0])],), "convex"
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    folder = Path(cache) if cache is not None else cache_dir()
    file = folder / f"{DECOMPOSITION_VERSION}-{digest}.npz"
    if file.exists():
        with np.load(file) as z:
            return tuple(z[k] for k in sorted(z.files, key=lambda s: int(s[1:]))), "cache"
    parts = _decompose(v, faces[0])
    folder.mkdir(parents=True, exist_ok=True)
    tmp = file.with_name(f".{file.name}.{os.getpid()}.tmp.npz")
    arrays: dict[str, Any] = {f"p{i}": p for i, p in enumerate(parts)}  # Any: numpy's stub types **kwds as bool
    np.savez(tmp, **arrays)
    os.replace(tmp, file)
    return tuple(parts), "decomposed"


def mass_properties_of_parts(
    parts: tuple[np.ndarray, ...], mass: float, weights: tuple[float, ...] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """COM (3,) and inertia about it (3, 3) of the union of convex parts with total ``mass`` (kg).

    ``weights`` are relative densities per part (default all 1): a tool's steel head and wooden handle.
    Overlapping parts count twice.
    """
    import trimesh

    ws = weights or (1.0,) * len(parts)
    hulls = [trimesh.convex.convex_hull(p) for p in parts]
    ms = np.array([h.volume * w for h, w in zip(hulls, ws, strict=True)])
    if ms.sum() <= 0:
        raise InputError("an object's parts have no volume")
    k = mass / ms.sum()
    com = sum(m * h.center_mass for m, h in zip(ms, hulls, strict=True)) / ms.sum()
    inertia = np.zeros((3, 3))
    for m, h, w in zip(ms, hulls, ws, strict=True):
        d = h.center_mass - com
        inertia += k * (h.moment_inertia * w + m * (d @ d * np.eye(3) - np.outer(d, d)))
    return np.asarray(com, dtype=float), inertia


def _urdf_fields(path: Path) -> tuple[float, float, Path, Path, float]:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise InputError(f"cannot read URDF {path}: {exc}") from None
    link = root.find("link")
    if link is None:
        raise InputError(f"URDF {path} has no <link>")
    m = link.find("inertial/mass")
    if m is None:
        raise InputError(f"URDF {path} has no <inertial><mass>")
    fr = link.find("contact/lateral_friction")
    vis = link.find("visual/geometry/mesh")
    col = link.find("collision/geometry/mesh")
    if col is None:
        raise InputError(f"URDF {path} has no collision mesh")
    vis = col if vis is None else vis
    sc = col.get("scale")
    scale = float(sc.split()[0]) if sc else 1.0
    return (
        float(m.get("value", "nan")),
        float(fr.attrib["value"]) if fr is not None else _DEFAULT_FRICTION,
        path.parent / vis.get("filename", ""),
        path.parent / col.get("filename", ""),
        scale,
    )


@functools.lru_cache(maxsize=1024)
def _load(path: str, mtime: float, cache: str | None) -> MeshObject:
    p = Path(path)
    mass, friction, vis_path, col_path, scale = _urdf_fields(p)
    if not np.isfinite(mass) or mass <= 0:
        raise InputError(f"URDF {p}: mass must be > 0, got {mass}")
    parts, how = convex_parts(col_path, cache)
    parts = tuple(np.ascontiguousarray(q * scale) for q in parts)
    v, faces = read_obj_groups(vis_path)
    visual = (v * scale, np.concatenate(faces, axis=0))
    com, inertia = mass_properties_of_parts(parts, mass)
    rng = np.random.default_rng(int(hashlib.sha256(p.stem.encode()).hexdigest()[:8], 16))
    rgba = (*(0.35 + 0.6 * rng.random(3)), 1.0)
    return MeshObject(
        p.stem,
        parts,
        mass,
        com,
        inertia,
        friction,
        visual,
        rolls=True,  # scanned objects are mostly round somewhere: rolling friction lets them come to rest
        rgba=(float(rgba[0]), float(rgba[1]), float(rgba[2]), float(rgba[3])),
        source=str(p),
        meta={"parts_from": how},
    )


def load_urdf_object(
    path: str | os.PathLike[str], scale: float = 1.0, cache: str | os.PathLike[str] | None = None
) -> MeshObject:
    """Load ``NAME.urdf`` (mass, ``lateral_friction``, visual and collision mesh) as a :class:`MeshObject`.

    Args:
        path: the URDF; its mesh file names are relative to its folder.
        scale: uniform scale applied on top of the URDF's mesh scale (the benchmark draws it per object).
        cache: decomposition cache folder (default :func:`cache_dir`).
    """
    p = Path(path).resolve()
    if not p.is_file():
        raise InputError(f"no URDF at {path}")
    obj = _load(str(p), p.stat().st_mtime, None if cache is None else str(cache))
    return obj.scaled(scale)


def list_urdf_objects(folder: str | os.PathLike[str]) -> tuple[Path, ...]:
    """The URDF files of a folder in the benchmark's layout, sorted by name.

    Raises:
        InputError: not a folder, or no ``*.urdf`` in it.
    """
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"object folder {folder} does not exist")
    files = tuple(sorted(d.glob("*.urdf")))
    if not files:
        raise InputError(f"object folder {folder} holds no *.urdf files")
    return files


# --------------------------------------------------------------------------------------------------------
# Model building


def add_mesh_object(
    spec: mujoco.MjSpec,
    obj: MeshObject,
    instance: str,
    pos: np.ndarray | tuple[float, float, float],
    quat: np.ndarray | tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
) -> str:
    """Add ``obj`` as a free body ``obj_<instance>`` (free joint of the same name); returns the body name.

    The convex parts collide (``GROUP_COLLISION``, friction from the object); the visual mesh, when there is
    one, is drawn without contacts (``GROUP_OBJECT``); without one the parts are drawn. Mass and inertia are
    explicit. Meshes are named per instance (scales differ between instances).
    """
    name = object_body_name(instance)
    if spec.body(name) is not None:
        raise InputError(f"an object instance named {instance!r} already exists")
    q = np.asarray(quat, dtype=float)
    body = spec.worldbody.add_body(name=name, pos=np.asarray(pos, dtype=float), quat=q / np.linalg.norm(q))
    body.add_freejoint(name=name)
    friction = [obj.friction, 0.005, 0.0001]
    drawn = obj.visual is None
    for i, part in enumerate(obj.parts):
        mesh = f"objmesh_{instance}_{i}"
        spec.add_mesh(name=mesh, uservert=np.asarray(part, dtype=float).ravel().tolist())
        g = body.add_geom(
            name=f"{name}_{i}",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=mesh,
            group=GROUP_OBJECT if drawn else GROUP_COLLISION,
            rgba=list(obj.rgba),
            friction=friction,
        )
        g.mass = 0.0
        if obj.rolls:
            g.condim = 6
    if obj.visual is not None:
        mesh = f"objvis_{instance}"
        v, f = obj.visual
        spec.add_mesh(
            name=mesh,
            uservert=np.asarray(v, dtype=float).ravel().tolist(),
            userface=np.asarray(f, dtype=np.int32).ravel().tolist(),
            inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL,
        )
        g = body.add_geom(
            name=f"{name}_visual",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=mesh,
            group=GROUP_OBJECT,
            rgba=list(obj.rgba),
            contype=0,
            conaffinity=0,
        )
        g.mass = 0.0
    body.explicitinertial = True
    body.mass = obj.mass
    body.ipos = np.asarray(obj.com, dtype=float).tolist()
    j = obj.inertia
    body.fullinertia = [j[0, 0], j[1, 1], j[2, 2], j[0, 1], j[0, 2], j[1, 2]]
    return name
