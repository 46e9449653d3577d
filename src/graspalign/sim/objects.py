"""The paper's twelve test objects (Vogt et al. 2022, Section 4, Fig. 6) as MuJoCo bodies.

Objects a-f are basic geometries, g-l concave or curved industrial/everyday parts in the spirit of the
Siléane / Fraunhofer IPA bin-picking sets. Every object fits a Robotiq 2F-85 (85 mm stroke, 22 mm pads,
~35 mm reach below the top surface) in at least one way: some width <= 70 mm leaves the 16 mm approach
clearance.

Body frame: the origin is the centre of the object's axis-aligned bounding box in its canonical
orientation (the one ``dims_mm`` and ``extents`` refer to), metres. A :class:`StablePose` says which
body-frame direction points at the table and how high the origin then sits above the table top.

=== ================ ================================ ========= ====== =================================
key name             dims (mm)                        material  mass g top view in the main resting pose
=== ================ ================================ ========= ====== =================================
a   cube             50 x 50 x 50                     beech       87.5 flat square
b   long cuboid      140 x 45 x 35                    beech      154.4 flat 140 x 45 (or 140 x 35)
c   cylinder         d 50 x 90                        ABS        185.6 disc upright; round ridge lying
d   triangular prism side 60, 60 long                 beech       65.5 ridge: no flat top
e   hexagonal prism  45 across flats x 70             ABS        128.9 hexagon; lying a 26 mm flat
f   wedge            80 x 50 x 40                     beech       56.0 slope: no level top
g   gear             d 64, 14 teeth, 22 with hub      steel      282.5 toothed disc, hub
h   eye bolt         90 x 45 x 10, ring hole d 24     steel       95.3 rounded ring and shank
i   candlestick      d 60 x 92, stem d 18             aluminium  195.1 cup disc over a concave waist
j   pepper           64 x 64 x 68, four lobes         produce     71.6 no flat surface at all
k   connector        90 x 40 x 35, two 16 mm holes    aluminium  164.4 block over a plate with holes
l   brick            70 x 45 x 30, 4 mm chamfers      clay       171.4 flat chamfered rectangle
=== ================ ================================ ========= ====== =================================

Geometry: each object is a union of primitive or convex-mesh parts, never one hull of a concave shape.
Every geom both collides and renders (group ``GROUP_OBJECT``), so the depth camera sees exactly what
collides. Mass properties come from the exact boolean union of the parts (trimesh + manifold3d) times
the material density and are set as an explicit inertial, so overlapping parts do not count twice.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from ..errors import InputError
from .physics import GROUP_OBJECT, object_body_name

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "OBJECTS",
    "ObjectDef",
    "Part",
    "StablePose",
    "add_object",
    "mass_properties",
    "parse_object_keys",
    "quat_from_axis_angle",
    "quat_multiply",
    "quat_to_matrix",
    "support",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

_IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def _quat(q: object) -> Quat:
    """``q`` (any 4 numbers) as a tuple of Python floats."""
    w, x, y, z = (float(v) for v in np.asarray(q).ravel())
    return (w, x, y, z)


_KINDS = ("box", "cylinder", "capsule", "ellipsoid", "mesh")
_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    "mesh": mujoco.mjtGeom.mjGEOM_MESH,
}

# Densities, kg/m^3.
_BEECH = 700.0
_ABS = 1050.0
_STEEL = 7850.0
_ALU = 2700.0
_CLAY = 1900.0
_PRODUCE = 600.0  # a hollow pepper modelled as a solid: effective density of flesh + air


# --------------------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z), MuJoCo's convention; R(q) maps body to world coordinates.


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first) of quaternions, shapes (4,) or (n, 4)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_from_axis_angle(axis: np.ndarray | tuple[float, float, float], angle: float) -> np.ndarray:
    """Unit quaternion (4,) rotating by ``angle`` radians about ``axis`` (3,), any length > 0."""
    ax = np.asarray(axis, dtype=float)
    ax = ax / np.linalg.norm(ax)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * ax])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (4,) (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _quat_down_to_table(down: np.ndarray) -> np.ndarray:
    """The smallest rotation that turns body-frame direction ``down`` (3,) into world -z."""
    u = np.asarray(down, dtype=float) / np.linalg.norm(down)
    target = np.array([0.0, 0.0, -1.0])
    axis = np.cross(u, target)
    s = np.linalg.norm(axis)
    c = float(u @ target)
    if s < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0]) if c > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    return quat_from_axis_angle(axis, math.atan2(s, c))


# --------------------------------------------------------------------------------------------------------
# Definitions


@dataclass(frozen=True)
class Part:
    """One convex piece of an object, in the body frame.

    Attributes:
        kind: "box", "cylinder", "capsule", "ellipsoid" or "mesh" (a convex hull of ``vertices``).
        size: MuJoCo geom size, metres: box half-extents (3); cylinder and capsule (radius, half-length
            along the part's z); ellipsoid semi-axes (3); unused for meshes.
        pos: part centre in the body frame, metres.
        quat: part orientation in the body frame (w, x, y, z).
        vertices: (n, 3) hull vertices in the part frame, metres (meshes only).
    """

    kind: str
    size: tuple[float, ...] = ()
    pos: Vec3 = (0.0, 0.0, 0.0)
    quat: Quat = _IDENTITY
    vertices: tuple[Vec3, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise InputError(f"unknown part kind {self.kind!r}; expected one of {_KINDS}")
        if (self.kind == "mesh") != bool(self.vertices):
            raise InputError("mesh parts need vertices, other parts must not have any")


@dataclass(frozen=True)
class StablePose:
    """A resting orientation on a horizontal table.

    Attributes:
        down: body-frame unit vector that points at the table (into the support plane).
        quat: a body-to-world rotation (w, x, y, z) realising it (yaw arbitrary; any rotation about world z
            gives the same pose).
        z: height of the body origin above the table top, metres.
        weight: relative frequency with which scene setups draw this pose (0 = documented, never drawn).
        label: short human description.
    """

    down: Vec3
    quat: Quat
    z: float
    weight: float
    label: str


def _pose(down: tuple[float, float, float], z: float, weight: float, label: str) -> StablePose:
    u = np.asarray(down, dtype=float)
    u = u / np.linalg.norm(u)
    q = _quat_down_to_table(u)
    return StablePose((float(u[0]), float(u[1]), float(u[2])), _quat(q), float(z), weight, label)


@dataclass(frozen=True)
class ObjectDef:
    """One test object.

    Attributes:
        key: "a" ... "l" (the paper's labels).
        name: short name.
        description: shape, material and why it is in the set.
        dims_mm: human-readable dimensions, millimetres.
        mass: documented mass, kg (the compiled body, density times the union volume, is within 1 %).
        stable_poses: resting orientations on a table, see :class:`StablePose`.
        extents: (3,) full bounding-box size along body x, y, z, metres; the box is centred on the origin.
        density: material density, kg/m^3.
        parts: the convex pieces whose union is the object.
        axisymmetric: rotating about body z maps the object onto itself (up to gear teeth), so poses that
            differ only by such a rotation are the same.
        rolls: has round surfaces; its geoms get condim 6 (rolling friction) so it comes to rest.
        concave: the union is not convex (holes, gaps, dimples).
        rgba: colour.
    """

    key: str
    name: str
    description: str
    dims_mm: str
    mass: float
    stable_poses: tuple[StablePose, ...]
    extents: Vec3
    density: float
    parts: tuple[Part, ...]
    axisymmetric: bool = False
    rolls: bool = False
    concave: bool = False
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)

    @property
    def radius(self) -> float:
        """Radius of a sphere about the origin that contains the object, metres (a cheap upper bound)."""
        return max(_part_radius(p) for p in self.parts)

    def pose_weights(self) -> np.ndarray:
        """Normalised sampling weights (n_poses,) of :attr:`stable_poses`."""
        w = np.array([p.weight for p in self.stable_poses], dtype=float)
        return w / w.sum()


def _part_radius(p: Part) -> float:
    c = float(np.linalg.norm(p.pos))
    if p.kind == "box":
        return c + float(np.linalg.norm(p.size))
    if p.kind == "cylinder":
        return c + math.hypot(p.size[0], p.size[1])
    if p.kind == "capsule":
        return c + p.size[0] + p.size[1]
    if p.kind == "ellipsoid":
        return c + max(p.size)
    return c + float(np.max(np.linalg.norm(np.asarray(p.vertices), axis=1)))


# --------------------------------------------------------------------------------------------------------
# Part builders


def _rot_z(angle: float) -> Quat:
    return _quat(quat_from_axis_angle((0, 0, 1), angle))


_Z_TO_X: Quat = _quat(quat_from_axis_angle((0, 1, 0), math.pi / 2))


def _prism(section_xz: list[tuple[float, float]], half_y: float) -> Part:
    """A convex prism: polygon in the x-z plane extruded along y to +-half_y."""
    verts = tuple((x, s * half_y, z) for x, z in section_xz for s in (-1.0, 1.0))
    return Part("mesh", vertices=verts)


def _turned(rings: list[tuple[float, float]], sections: int = 48) -> Part:
    """A convex solid of revolution about body z: the hull of polygon rings (radius, height), metres.

    A 48-gon is within 0.07 mm of the circle at r = 30 mm; unlike MuJoCo's cylinder its rim rests on
    vertices, so a part lying on two rims comes to rest instead of creeping on the box table.
    """
    ang = np.arange(sections) * 2 * np.pi / sections
    verts = [(r * math.cos(a), r * math.sin(a), z) for r, z in rings for a in ang]
    return Part("mesh", vertices=tuple(verts))


def _cyl_z(r: float, z0: float, z1: float) -> Part:
    """A cylinder about body z from height z0 to z1."""
    return Part("cylinder", (r, (z1 - z0) / 2), (0.0, 0.0, (z0 + z1) / 2))


def _triangular_prism() -> tuple[Part, ...]:
    side = 0.060
    h = side * math.sqrt(3) / 2
    return (_prism([(-side / 2, -h / 2), (side / 2, -h / 2), (0.0, h / 2)], 0.030),)


def _hex_prism() -> tuple[Part, ...]:
    r = 0.045 / math.sqrt(3)  # circumradius for 45 mm across flats; flats face +-x
    verts = tuple(
        (r * math.cos(a), r * math.sin(a), z) for a in np.radians(30 + 60 * np.arange(6)) for z in (-0.035, 0.035)
    )
    return (Part("mesh", vertices=verts),)


def _wedge() -> tuple[Part, ...]:
    # 80 long (x), 50 wide (y), 40 high at the back (x = -40), sloping to a sharp edge at x = +40.
    return (_prism([(-0.040, -0.020), (0.040, -0.020), (-0.040, 0.020)], 0.025),)


def _gear() -> tuple[Part, ...]:
    # Disc 48 mm root diameter x 12 mm, hub 28 x 10 mm on top, 14 teeth 6 mm wide reaching to 64 mm.
    parts = [_cyl_z(0.024, -0.011, 0.001), _cyl_z(0.014, 0.001, 0.011)]
    r0, r1 = 0.0235, 0.032  # teeth start just inside the disc so no sliver gap remains
    for k in range(14):
        a = 2 * math.pi * k / 14
        rc = (r0 + r1) / 2
        parts.append(
            Part("box", ((r1 - r0) / 2, 0.003, 0.006), (rc * math.cos(a), rc * math.sin(a), -0.005), _rot_z(a))
        )
    return tuple(parts)


# Eye bolt: ring of 16 capsules (wire 10 mm) on a 35 mm mean diameter, shank 10 mm x 45 mm beyond the ring.
_EYE_R = 0.0175
_EYE_WIRE = 0.005
_EYE_DX = -0.0225  # shifts the bounding box centre to the origin


def _eye_bolt() -> tuple[Part, ...]:
    n = 16
    parts = []
    half_chord = _EYE_R * math.sin(math.pi / n)
    for k in range(n):
        a = 2 * math.pi * (k + 0.5) / n  # chord between vertices at k and k + 1
        mid = _EYE_R * math.cos(math.pi / n)
        q = quat_multiply(quat_from_axis_angle((0, 0, 1), a), quat_from_axis_angle((1, 0, 0), math.pi / 2))
        parts.append(
            Part(
                "capsule",
                (_EYE_WIRE, half_chord),
                (_EYE_DX + mid * math.cos(a), mid * math.sin(a), 0.0),
                _quat(q),
            )
        )
    x0, x1 = _EYE_R, _EYE_R + _EYE_WIRE + 0.045
    parts.append(Part("cylinder", (_EYE_WIRE, (x1 - x0) / 2), (_EYE_DX + (x0 + x1) / 2, 0.0, 0.0), _Z_TO_X))
    return tuple(parts)


# Candlestick profile (radius, height above the foot), metres; body z = height - 0.046.
_CANDLE_Z0 = -0.046


def _candlestick() -> tuple[Part, ...]:
    z = _CANDLE_Z0
    return (
        _turned([(0.030, z), (0.030, z + 0.008), (0.012, z + 0.018)]),  # foot with its cone
        _cyl_z(0.009, z + 0.018, z + 0.070),  # stem
        _cyl_z(0.014, z + 0.045, z + 0.053),  # bead
        _turned([(0.009, z + 0.070), (0.018, z + 0.078), (0.018, z + 0.092)]),  # cup with its cone
    )


def _resting_on_edges(p1: tuple[float, float], p2: tuple[float, float]) -> tuple[Vec3, float]:
    """Resting on the hull line through two edges seen in the body x-z plane, points (x, z) in metres.

    Returns the down direction (its outward normal, +x side) and the height of the origin above the table.
    The COM projects between the edges for the objects that use this (checked by the drop tests).
    """
    a, b = np.asarray(p1), np.asarray(p2)
    t = (b - a) / np.linalg.norm(b - a)
    n = np.array([-t[1], t[0]])
    n = -n if n[0] < 0 else n
    return (float(n[0]), 0.0, float(n[1])), float(a @ n)


def _pepper() -> tuple[Part, ...]:
    # Four lobes around the axis, each a shoulder ellipsoid over a smaller foot ellipsoid (a bell pepper is
    # wider at the shoulders); the shoulders' overlap leaves an 8 mm dimple around the stem. Lying on its
    # side it rests on the shoulders and feet of two lobes, four contacts, so it does not rock for seconds
    # as a single smooth ellipsoid side would.
    parts = []
    for a in np.radians([0, 90, 180, 270]):
        c, s = math.cos(a), math.sin(a)
        parts.append(Part("ellipsoid", (0.018, 0.018, 0.022), (0.014 * c, 0.014 * s, 0.004)))
        parts.append(Part("ellipsoid", (0.015, 0.015, 0.017), (0.0125 * c, 0.0125 * s, -0.017)))
    return (*parts, _cyl_z(0.004, 0.016, 0.034))


def _connector() -> tuple[Part, ...]:
    # Plate 90 x 40 x 10 with two 16 x 16 mm through-holes centred at x = +-28; block 30 x 40 x 25 on top.
    zc, hz = -0.0125, 0.005
    parts = [Part("box", (0.020, 0.020, hz), (0.0, 0.0, zc))]  # plate between the holes
    for s in (-1.0, 1.0):
        parts.append(Part("box", (0.0045, 0.020, hz), (s * 0.0405, 0.0, zc)))  # plate end beyond the hole
        for t in (-1.0, 1.0):
            parts.append(Part("box", (0.008, 0.006, hz), (s * 0.028, t * 0.014, zc)))  # beside the hole
    parts.append(Part("box", (0.015, 0.020, 0.0125), (0.0, 0.0, 0.005)))  # block
    return tuple(parts)


def _chamfered_box(half: tuple[float, float, float], c: float) -> tuple[Part, ...]:
    hx, hy, hz = half
    verts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sz in (-1, 1):
                verts += [
                    (sx * hx, sy * (hy - c), sz * (hz - c)),
                    (sx * (hx - c), sy * hy, sz * (hz - c)),
                    (sx * (hx - c), sy * (hy - c), sz * hz),
                ]
    return (Part("mesh", vertices=tuple(verts)),)


def _faces(half: tuple[float, float, float], weights: tuple[float, float, float]) -> tuple[StablePose, ...]:
    """The six face poses of a box-like object with half-extents ``half`` (x, y, z)."""
    poses = []
    for axis, name in enumerate("xyz"):
        for s in (-1, 1):
            d = [0.0, 0.0, 0.0]
            d[axis] = float(s)
            poses.append(_pose((d[0], d[1], d[2]), half[axis], weights[axis], f"on its {'-+'[s > 0]}{name} face"))
    return tuple(poses)


# --------------------------------------------------------------------------------------------------------
# The catalogue. Masses were computed from the union geometry (see mass_properties) and rounded.


def _catalogue() -> dict[str, ObjectDef]:
    # Candlestick lying: on the foot's top rim (r 30, h 8) and the cup's top rim (r 18, h 92), heights in mm
    # above the foot. Connector tipped upside down: on the block's top edge and a plate end's top edge.
    cl_down, cl_z = _resting_on_edges((0.030, 0.008 + _CANDLE_Z0), (0.018, 0.092 + _CANDLE_Z0))
    kt_down, kt_z = _resting_on_edges((0.015, 0.0175), (0.045, -0.0075))
    side60 = 0.060 * math.sqrt(3) / 2  # triangle height
    tri_side_n = (math.sqrt(3) / 2, 0.0, 0.5)  # outward normal of the +x sloped face of d
    objs = [
        ObjectDef(
            "a",
            "cube",
            "Beech cube; flat top, graspable across any pair of faces.",
            "50 x 50 x 50",
            0.0875,
            _faces((0.025, 0.025, 0.025), (1, 1, 1)),
            (0.050, 0.050, 0.050),
            _BEECH,
            (Part("box", (0.025, 0.025, 0.025)),),
            rgba=(0.85, 0.65, 0.4, 1),
        ),
        ObjectDef(
            "b",
            "long cuboid",
            "Beech bar; graspable across 45 or 35 mm, too long along x.",
            "140 x 45 x 35",
            0.1544,
            _faces((0.070, 0.0225, 0.0175), (0, 0.3, 0.7)),
            (0.140, 0.045, 0.035),
            _BEECH,
            (Part("box", (0.070, 0.0225, 0.0175)),),
            rgba=(0.8, 0.55, 0.3, 1),
        ),
        ObjectDef(
            "c",
            "cylinder",
            "ABS cylinder, upright or lying; lying, its round top offers no flat surface.",
            "d 50 x 90",
            0.1856,
            (
                _pose((0, 0, -1), 0.045, 0.25, "upright"),
                _pose((0, 0, 1), 0.045, 0.25, "upside down"),
                _pose((1, 0, 0), 0.025, 0.5, "lying"),
            ),
            (0.050, 0.050, 0.090),
            _ABS,
            (Part("cylinder", (0.025, 0.045)),),
            axisymmetric=True,
            rolls=True,
            rgba=(0.2, 0.5, 0.85, 1),
        ),
        ObjectDef(
            "d",
            "triangular prism",
            "Beech prism, equilateral section (side 60), lying on a rectangular face: its top is a ridge with "
            "no flat surface, so a grasp needs realignment onto a sloped face; standing on an end, its "
            "triangular top has no antipodal edges.",
            "side 60 (section height 52) x 60 long",
            0.0655,
            (
                _pose((0, 0, -1), side60 / 2, 0.4, "on its base face"),
                _pose(tri_side_n, side60 / 4, 0.3, "on its +x sloped face"),
                _pose((-tri_side_n[0], 0.0, tri_side_n[2]), side60 / 4, 0.3, "on its -x sloped face"),
                _pose((0, 1, 0), 0.030, 0.0, "standing on its +y end"),
                _pose((0, -1, 0), 0.030, 0.0, "standing on its -y end"),
            ),
            (0.060, 0.060, side60),
            _BEECH,
            _triangular_prism(),
            rgba=(0.9, 0.75, 0.2, 1),
        ),
        ObjectDef(
            "e",
            "hexagonal prism",
            "ABS hexagonal bar, 45 across flats (flats face +-x), 70 long (z).",
            "45 across flats (52 across corners) x 70",
            0.1289,
            (
                _pose((0, 0, -1), 0.035, 0.2, "standing"),
                _pose((0, 0, 1), 0.035, 0.2, "standing, flipped"),
                *(
                    _pose(
                        (math.cos(a), math.sin(a), 0), 0.0225, 0.1, f"lying on the flat at {round(math.degrees(a))} deg"
                    )
                    for a in np.radians(60 * np.arange(6))
                ),
            ),
            (0.045, 0.090 / math.sqrt(3), 0.070),
            _ABS,
            _hex_prism(),
            rgba=(0.3, 0.75, 0.4, 1),
        ),
        ObjectDef(
            "f",
            "wedge",
            "Beech wedge (doorstop): its sloped top offers no level surface; flat back and base.",
            "80 x 50 x 40 (slope 26.6 deg)",
            0.0560,
            (
                _pose((0, 0, -1), 0.020, 0.5, "on its base"),
                _pose((1, 0, 2), 0.0, 0.2, "on its slope"),
                _pose((-1, 0, 0), 0.040, 0.1, "on its back"),
                _pose((0, 1, 0), 0.025, 0.1, "on its +y side"),
                _pose((0, -1, 0), 0.025, 0.1, "on its -y side"),
            ),
            (0.080, 0.050, 0.040),
            _BEECH,
            _wedge(),
            rgba=(0.85, 0.35, 0.3, 1),
        ),
        ObjectDef(
            "g",
            "gear",
            "Steel spur gear, 14 teeth, hub on one side; the tooth gaps make the rim concave.",
            "d 64 (root 48) x 12, hub d 28 x 10 (total height 22)",
            0.2825,
            (
                _pose((0, 0, -1), 0.011, 0.7, "flat, hub up"),
                _pose((0, 0, 1), 0.011, 0.3, "flat, hub down"),
                _pose((1, 0, 0), 0.032, 0.0, "standing on its rim (rare; 31.9-32 mm with the teeth)"),
            ),
            (0.064, 0.0637, 0.022),
            _STEEL,
            _gear(),
            axisymmetric=True,
            rolls=True,
            concave=True,
            rgba=(0.55, 0.57, 0.6, 1),
        ),
        ObjectDef(
            "h",
            "eye bolt",
            "Steel eye bolt (M10-like): ring of 10 mm wire with a 24 mm hole, plain shank; lies flat.",
            "90 x 45 x 10 (ring d 45, shank d 10 x 45)",
            0.0953,
            (_pose((0, 0, -1), _EYE_WIRE, 0.5, "flat"), _pose((0, 0, 1), _EYE_WIRE, 0.5, "flat, flipped")),
            (0.090, 0.045, 0.010),
            _STEEL,
            _eye_bolt(),
            concave=True,
            rolls=True,
            rgba=(0.6, 0.6, 0.55, 1),
        ),
        ObjectDef(
            "i",
            "candlestick",
            "Aluminium turned part: foot d 60, cone, stem d 18 with a bead d 28, cup d 36; concave waist.",
            "d 60 x 92",
            0.1951,
            (
                _pose((0, 0, -1), 0.046, 0.6, "upright"),
                _pose((0, 0, 1), 0.046, 0.1, "upside down"),
                _pose(cl_down, cl_z, 0.3, "lying on foot rim and cup"),
            ),
            (0.060, 0.060, 0.092),
            _ALU,
            _candlestick(),
            axisymmetric=True,
            rolls=True,
            concave=True,
            rgba=(0.75, 0.75, 0.8, 1),
        ),
        ObjectDef(
            "j",
            "pepper",
            "Bell-pepper-like blob: four lobes (shoulder and foot ellipsoids) with a dimple around the stem; "
            "no flat surface anywhere.",
            "64 x 64 x 68 (incl. stem)",
            0.0716,
            # Side and tipped poses: local minima of the COM height over orientations (support function).
            (
                _pose((0, 0, -1), 0.034, 0.6, "upright on its feet"),
                *(
                    _pose((sx * 0.6933, sy * 0.6933, -0.1966), 0.02709, 0.1, f"on its side ({sx:+d}x{sy:+d}y)")
                    for sx in (-1, 1)
                    for sy in (-1, 1)
                ),
                *(
                    _pose((sx * 0.4186, sy * 0.4186, 0.806), 0.02977, 0.0, f"upside down, tipped ({sx:+d}x{sy:+d}y)")
                    for sx in (-1, 1)
                    for sy in (-1, 1)
                ),
            ),
            (0.064, 0.064, 0.068),
            _PRODUCE,
            _pepper(),
            rolls=True,
            concave=True,
            rgba=(0.85, 0.1, 0.1, 1),
        ),
        ObjectDef(
            "k",
            "connector",
            "Aluminium connector: plate with two 16 mm square through-holes and a block on top.",
            "90 x 40 x 35 (plate 10 thick, block 30 x 40 x 25)",
            0.1644,
            (
                _pose((0, 0, -1), 0.0175, 0.6, "on its plate"),
                _pose((0, 0, 1), 0.0175, 0.1, "on its block"),
                _pose((0, 1, 0), 0.020, 0.1, "on its +y side"),
                _pose((0, -1, 0), 0.020, 0.1, "on its -y side"),
                _pose(kt_down, kt_z, 0.05, "upside down, tipped on +x edges"),
                _pose((-kt_down[0], 0.0, kt_down[2]), kt_z, 0.05, "upside down, tipped on -x edges"),
            ),
            (0.090, 0.040, 0.035),
            _ALU,
            _connector(),
            concave=True,
            rgba=(0.4, 0.45, 0.7, 1),
        ),
        ObjectDef(
            "l",
            "brick",
            "Clay brick with 4 mm chamfers on all edges (convex).",
            "70 x 45 x 30, 4 mm chamfers",
            0.1714,
            _faces((0.035, 0.0225, 0.015), (0.05, 0.25, 0.7)),
            (0.070, 0.045, 0.030),
            _CLAY,
            _chamfered_box((0.035, 0.0225, 0.015), 0.004),
            rgba=(0.7, 0.3, 0.2, 1),
        ),
    ]
    return {o.key: o for o in objs}


OBJECTS: dict[str, ObjectDef] = _catalogue()


# --------------------------------------------------------------------------------------------------------
# Geometry queries


def support(parts: tuple[Part, ...], directions: np.ndarray) -> np.ndarray:
    """Support function of a union of parts: max over the object of ``x . d`` for each direction.

    Args:
        parts: the object's parts (body frame).
        directions: (n, 3) unit vectors in the body frame.

    Returns:
        (n,) support distances in metres. ``support(parts, [down])`` is the height of the origin above a
        table the object rests on with body direction ``down`` pointing at it; the maximum over horizontal
        directions is the radius of the object's bounding circle about the origin.
    """
    d = np.atleast_2d(np.asarray(directions, dtype=float))
    best = np.full(len(d), -np.inf)
    for p in parts:
        dl = d @ quat_to_matrix(np.asarray(p.quat))  # directions in the part frame, (n, 3)
        if p.kind == "box":
            h = np.abs(dl) @ np.asarray(p.size)
        elif p.kind == "cylinder":
            h = p.size[1] * np.abs(dl[:, 2]) + p.size[0] * np.hypot(dl[:, 0], dl[:, 1])
        elif p.kind == "capsule":
            h = p.size[1] * np.abs(dl[:, 2]) + p.size[0]
        elif p.kind == "ellipsoid":
            h = np.linalg.norm(dl * np.asarray(p.size), axis=1)
        else:
            h = np.max(dl @ np.asarray(p.vertices).T, axis=1)
        best = np.maximum(best, h + d @ np.asarray(p.pos))
    return best


def _part_mesh(p: Part) -> trimesh.Trimesh:
    import trimesh  # lazy: only needed once per object for its mass properties

    if p.kind == "box":
        m = trimesh.creation.box(extents=2 * np.asarray(p.size))
    elif p.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=p.size[0], height=2 * p.size[1], sections=96)
    elif p.kind == "capsule":
        m = trimesh.creation.capsule(height=2 * p.size[1], radius=p.size[0], count=[32, 32])
    elif p.kind == "ellipsoid":
        m = trimesh.creation.icosphere(subdivisions=4)
        m.apply_scale(p.size)
    else:
        m = trimesh.convex.convex_hull(np.asarray(p.vertices))
    tf = np.eye(4)
    tf[:3, :3] = quat_to_matrix(np.asarray(p.quat))
    tf[:3, 3] = p.pos
    m.apply_transform(tf)
    return m


@functools.cache
def mass_properties(key: str) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass (3,) and inertia tensor about the COM (3, 3) in the body frame.

    From the boolean union of the parts (manifold3d), so overlaps count once; curved parts are
    tessellated finely enough that the volume is within 0.2 % of the exact one.
    """
    import trimesh

    obj = OBJECTS[key]
    meshes = [_part_mesh(p) for p in obj.parts]
    union = meshes[0] if len(meshes) == 1 else trimesh.boolean.union(meshes, engine="manifold")
    union.density = obj.density
    com = np.asarray(union.center_mass, dtype=float)
    inertia = np.asarray(union.moment_inertia, dtype=float)
    com.setflags(write=False)
    inertia.setflags(write=False)
    return float(union.mass), com, inertia


# --------------------------------------------------------------------------------------------------------
# Keys and model building


def parse_object_keys(spec: str) -> tuple[str, ...]:
    """Object keys from a selection string.

    Accepts ``"all"``, single keys and ranges separated by commas, e.g. ``"a-f"``, ``"g-l"``, ``"a,c,e"``,
    ``"a-c,k"`` (case and spaces ignored). Order is kept; a repeated key means another copy.

    Raises:
        InputError: empty selection, unknown key, or a range that runs backwards.
    """
    if not isinstance(spec, str):
        raise InputError(f"object selection must be a string like 'a-f', got {spec!r}")
    s = spec.strip().lower().replace(" ", "")
    if s == "all":
        return tuple(OBJECTS)
    if not s:
        raise InputError("empty object selection; use e.g. 'a-f', 'g-l', 'a,c,e' or 'all'")
    keys: list[str] = []
    for item in s.split(","):
        lo, sep, hi = item.partition("-")
        for k in (lo, hi) if sep else (lo,):
            if k not in OBJECTS:
                raise InputError(f"unknown object {k!r} in {spec!r}; objects are {', '.join(OBJECTS)}")
        if not sep:
            keys.append(lo)
            continue
        if hi < lo:
            raise InputError(f"object range {item!r} runs backwards")
        keys += [k for k in OBJECTS if lo <= k <= hi]
    return tuple(keys)


def add_object(
    spec: mujoco.MjSpec,
    key: str,
    instance: str,
    pos: np.ndarray | tuple[float, float, float],
    quat: np.ndarray | tuple[float, float, float, float] = _IDENTITY,
) -> str:
    """Add object ``key`` as a free body ``obj_<instance>`` (with a free joint of the same name).

    Args:
        spec: the spec to add to (from :func:`graspalign.sim.physics.new_spec`).
        key: object key "a" ... "l".
        instance: instance name, e.g. "a" or "a_2"; must be unique in the spec.
        pos: (3,) initial position of the body origin in the world, metres.
        quat: (4,) initial orientation (w, x, y, z).

    Returns:
        The body name.

    Geoms take friction and contact parameters from the spec defaults, condim 6 (rolling friction) for
    objects that roll; mass and inertia are explicit (see :func:`mass_properties`).
    """
    if key not in OBJECTS:
        raise InputError(f"unknown object {key!r}; objects are {', '.join(OBJECTS)}")
    obj = OBJECTS[key]
    name = object_body_name(instance)
    if spec.body(name) is not None:
        raise InputError(f"an object instance named {instance!r} already exists")
    q = np.asarray(quat, dtype=float)
    body = spec.worldbody.add_body(name=name, pos=np.asarray(pos, dtype=float), quat=q / np.linalg.norm(q))
    body.add_freejoint(name=name)
    for i, p in enumerate(obj.parts):
        geom = body.add_geom(
            name=f"{name}_{i}",
            type=_GEOM_TYPES[p.kind],
            pos=list(p.pos),
            quat=list(p.quat),
            group=GROUP_OBJECT,
            rgba=list(obj.rgba),
        )
        if p.kind == "mesh":
            mesh_name = f"objmesh_{key}_{i}"  # shared by all instances of the object
            if spec.mesh(mesh_name) is None:
                spec.add_mesh(name=mesh_name, uservert=np.asarray(p.vertices).ravel().tolist())
            geom.meshname = mesh_name
        else:
            geom.size = list(p.size) + [0.0] * (3 - len(p.size))
        if obj.rolls:
            geom.condim = 6
    mass, com, inertia = mass_properties(key)
    body.explicitinertial = True
    body.mass = mass
    body.ipos = com.tolist()
    body.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    return name
