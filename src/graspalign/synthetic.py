"""Exact ray-cast depth images of simple scenes: ground truth for tests, the demo and benchmarks.

World frame: z up, metres; the table top is the plane ``z = table_height`` (0 by default). Camera poses
are 4x4 ``T_world_cam`` matrices of the OpenCV optical frame (x right, y down, z forward), so a point
``p_cam`` maps to ``R @ p_cam + t`` in the world.

Every shape is convex and ray cast in closed form (half-space slabs for boxes and prisms, the quadric
plus two caps for cylinders), vectorised over the pixels of the shape's projected bounding box. Depth is
the optical-frame z of the first hit (not the ray length): the camera ray of pixel ``(u, v)`` is
``((u - cx) / fx, (v - cy) / fy, 1)``, so its ray parameter *is* the depth.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .camera import Camera
from .errors import InputError

__all__ = [
    "Box",
    "Cylinder",
    "DepthNoise",
    "Prism",
    "Rendering",
    "Scene",
    "Shape",
    "box_top_corners",
    "demo_scenes",
    "face_normals",
    "kinect_axial_sigma",
    "look_at_pose",
    "regular_polygon",
    "render",
    "rot",
    "shape_vertices",
    "to_camera",
    "to_world",
    "top_down_pose",
    "top_z",
]

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
LABEL_TABLE = -1
LABEL_NONE = -2


# ----------------------------------------------------------------------------------------------- rotations
def rot(axis: Literal["x", "y", "z"], angle_deg: float) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` about a world/shape axis by ``angle_deg`` degrees (right-handed)."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    if axis == "z":
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    raise InputError(f"rotation axis must be 'x', 'y' or 'z', got {axis!r}")


def _as_rotation(r: object) -> tuple[tuple[float, float, float], ...]:
    m = np.asarray(r, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise InputError(f"rotation must be a finite 3x3 matrix, got shape {m.shape}")
    if not np.allclose(m.T @ m, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
        raise InputError("rotation must be orthonormal with determinant +1")
    return tuple((float(row[0]), float(row[1]), float(row[2])) for row in m)


def _as_vec3(v: object, name: str) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be 3 finite numbers, got {v!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


# ------------------------------------------------------------------------------------------------- shapes
@dataclass(frozen=True)
class _Posed:
    """Pose mix-in: ``centre`` (3,) world position of the shape frame origin; ``rotation`` (3, 3)
    world-from-shape."""

    @property
    def R(self) -> np.ndarray:
        """World-from-shape rotation ``(3, 3)``."""
        return np.array(self.rotation)  # type: ignore[attr-defined]

    @property
    def c(self) -> np.ndarray:
        """Shape frame origin ``(3,)`` in the world, metres."""
        return np.array(self.centre)  # type: ignore[attr-defined]

    @property
    def center(self) -> tuple[float, float, float]:
        """Deprecated spelling of :attr:`centre`."""
        warnings.warn(f"{type(self).__name__}.center is deprecated: use centre", DeprecationWarning, stacklevel=2)
        return self.centre  # type: ignore[attr-defined]  # every subclass has the field


@dataclass(frozen=True)
class Box(_Posed):
    """Cuboid of edge lengths ``size = (sx, sy, sz)`` metres along the shape axes, centred on ``centre``."""

    size: tuple[float, float, float]
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[tuple[float, float, float], ...] = _IDENTITY

    def __post_init__(self) -> None:
        size = _as_vec3(self.size, "box size")
        if min(size) <= 0:
            raise InputError(f"box size must be positive, got {size}")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "centre", _as_vec3(self.centre, "box centre"))
        object.__setattr__(self, "rotation", _as_rotation(self.rotation))

    @classmethod
    def on_table(
        cls, size: Sequence[float], x: float = 0.0, y: float = 0.0, yaw_deg: float = 0.0, z0: float = 0.0
    ) -> Box:
        """Upright box standing on the plane ``z = z0``, rotated ``yaw_deg`` degrees about world z."""
        sx, sy, sz = (float(s) for s in size)
        return cls((sx, sy, sz), (x, y, z0 + sz / 2.0), _as_rotation(rot("z", yaw_deg)))

    def _halfspaces(self) -> tuple[np.ndarray, np.ndarray]:
        h = np.asarray(self.size) / 2.0
        n = np.vstack([np.eye(3), -np.eye(3)])
        return n, np.concatenate([h, h])


@dataclass(frozen=True)
class Cylinder(_Posed):
    """Solid circular cylinder of ``radius`` and ``height`` (metres) along the shape z axis, centred on
    ``centre`` (the axis midpoint)."""

    radius: float
    height: float
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[tuple[float, float, float], ...] = _IDENTITY

    def __post_init__(self) -> None:
        if not (self.radius > 0 and self.height > 0):
            raise InputError(f"cylinder radius and height must be positive, got {self.radius}, {self.height}")
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "height", float(self.height))
        object.__setattr__(self, "centre", _as_vec3(self.centre, "cylinder centre"))
        object.__setattr__(self, "rotation", _as_rotation(self.rotation))

    @classmethod
    def upright(cls, radius: float, height: float, x: float = 0.0, y: float = 0.0, z0: float = 0.0) -> Cylinder:
        """Cylinder standing on its base on the plane ``z = z0``."""
        return cls(radius, height, (x, y, z0 + height / 2.0))

    @classmethod
    def lying(
        cls, radius: float, length: float, x: float = 0.0, y: float = 0.0, yaw_deg: float = 0.0, z0: float = 0.0
    ) -> Cylinder:
        """Cylinder lying on its side on ``z = z0``; its axis is world x rotated ``yaw_deg`` about z."""
        return cls(radius, length, (x, y, z0 + radius), rot("z", yaw_deg) @ rot("y", 90.0))


def regular_polygon(n: int, circumradius: float, phase_deg: float = 90.0) -> np.ndarray:
    """Vertices ``(n, 2)`` counter-clockwise of a regular n-gon centred on the origin (first at ``phase``)."""
    a = np.radians(phase_deg) + 2.0 * np.pi * np.arange(n) / n
    return circumradius * np.stack([np.cos(a), np.sin(a)], axis=1)


@dataclass(frozen=True)
class Prism(_Posed):
    """Right prism: the convex ``polygon`` ``(N, 2)`` (shape xy, metres, either winding) extruded over
    shape ``z`` in ``[-height/2, height/2]``. ``centre`` is the world position of the shape frame origin
    (the polygon's coordinates are relative to it, so it need not be the centroid)."""

    polygon: tuple[tuple[float, float], ...]
    height: float
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[tuple[float, float, float], ...] = _IDENTITY

    def __post_init__(self) -> None:
        p = np.asarray(self.polygon, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3 or not np.all(np.isfinite(p)):
            raise InputError(f"prism polygon must be (N>=3, 2) finite numbers, got shape {p.shape}")
        e = np.roll(p, -1, axis=0) - p
        cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if np.all(cross <= 0):
            p, cross = p[::-1].copy(), -cross[::-1]
        if not np.all(cross > 1e-15):
            raise InputError("prism polygon must be strictly convex (no repeated or collinear vertices)")
        if not self.height > 0:
            raise InputError(f"prism height must be positive, got {self.height}")
        object.__setattr__(self, "polygon", tuple((float(a), float(b)) for a, b in p))
        object.__setattr__(self, "height", float(self.height))
        object.__setattr__(self, "centre", _as_vec3(self.centre, "prism centre"))
        object.__setattr__(self, "rotation", _as_rotation(self.rotation))

    @classmethod
    def upright(
        cls,
        polygon: np.ndarray | Sequence[Sequence[float]],
        height: float,
        x: float = 0.0,
        y: float = 0.0,
        yaw_deg: float = 0.0,
        z0: float = 0.0,
    ) -> Prism:
        """Prism standing on a polygon face on ``z = z0``, polygon in world xy rotated by ``yaw_deg``."""
        return cls(
            tuple(map(tuple, np.asarray(polygon, float))),
            height,
            (x, y, z0 + height / 2.0),
            _as_rotation(rot("z", yaw_deg)),
        )

    @classmethod
    def lying(
        cls,
        polygon: np.ndarray | Sequence[Sequence[float]],
        length: float,
        x: float = 0.0,
        y: float = 0.0,
        yaw_deg: float = 0.0,
        z0: float = 0.0,
    ) -> Prism:
        """Prism lying with its axis horizontal (along world x rotated ``yaw_deg`` about z).

        The polygon's ``(a, b)`` coordinates map to world ``(y, z)`` directions before the yaw: ``b`` is
        up, and the polygon's lowest point rests on ``z = z0`` (so an edge with the minimal ``b`` is the
        face lying on the table). A wedge is a right triangle, e.g. ``[(0, 0), (0.08, 0), (0, 0.04)]``.
        """
        p = np.asarray(polygon, float)
        # shape x -> world y, shape y -> world z, shape z (axis) -> world x.
        r = rot("z", yaw_deg) @ np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return cls(tuple(map(tuple, p)), length, (x, y, z0 - float(p[:, 1].min())), r)

    def _halfspaces(self) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(self.polygon)  # counter-clockwise
        e = np.roll(p, -1, axis=0) - p
        n2 = np.stack([e[:, 1], -e[:, 0]], axis=1)
        n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
        b = np.einsum("ij,ij->i", n2, p)
        n = np.concatenate([np.hstack([n2, np.zeros((len(p), 1))]), [[0, 0, 1.0], [0, 0, -1.0]]])
        return n, np.concatenate([b, [self.height / 2.0, self.height / 2.0]])


Shape = Box | Cylinder | Prism


# ------------------------------------------------------------------------------------------ ground truth
def shape_vertices(shape: Shape) -> np.ndarray:
    """World vertices ``(V, 3)``: the 8 box corners, the 2N prism corners, or for a cylinder the 8
    corners of its bounding box (an enclosing hull, used for projection culling)."""
    if isinstance(shape, Box):
        h = np.asarray(shape.size) / 2.0
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    elif isinstance(shape, Prism):
        p = np.asarray(shape.polygon)
        hz = shape.height / 2.0
        local = np.vstack([np.hstack([p, np.full((len(p), 1), -hz)]), np.hstack([p, np.full((len(p), 1), hz)])])
    elif isinstance(shape, Cylinder):
        h = np.array([shape.radius, shape.radius, shape.height / 2.0])
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    else:
        raise InputError(f"unknown shape type {type(shape).__name__}")
    return local @ shape.R.T + shape.c


def top_z(shape: Shape) -> float:
    """Highest world z of the shape, metres (exact, also for tilted cylinders)."""
    if isinstance(shape, Cylinder):
        a = shape.R[:, 2]  # axis in the world
        return float(shape.c[2] + abs(a[2]) * shape.height / 2.0 + shape.radius * math.sqrt(max(0.0, 1.0 - a[2] ** 2)))
    return float(shape_vertices(shape)[:, 2].max())


def face_normals(shape: Box | Prism) -> np.ndarray:
    """Outward world face normals ``(F, 3)``: boxes ``+x, +y, +z, -x, -y, -z`` of the shape frame;
    prisms one per polygon edge (edge ``i`` from vertex ``i`` to ``i + 1``, counter-clockwise), then top
    (``+z``) and bottom (``-z``)."""
    if isinstance(shape, Cylinder):
        raise InputError("a cylinder has no flat side faces; use its axis shape.R[:, 2]")
    n, _ = shape._halfspaces()
    return n @ shape.R.T


def box_top_corners(box: Box) -> np.ndarray:
    """World xy ``(4, 2)`` of the corners of the box face whose outward normal points most upwards,
    in counter-clockwise order seen from above."""
    n = face_normals(box)
    k = int(np.argmax(n[:, 2]))
    axis, sign = k % 3, (1.0 if k < 3 else -1.0)
    v = shape_vertices(box)
    local = (v - box.c) @ box.R  # back to the shape frame
    sel = v[np.isclose(local[:, axis], sign * box.size[axis] / 2.0)][:, :2]
    c = sel.mean(axis=0)
    return sel[np.argsort(np.arctan2(sel[:, 1] - c[1], sel[:, 0] - c[0]))]


# ---------------------------------------------------------------------------------------------- transforms
def _check_pose(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"T_world_cam must be a finite 4x4 matrix, got shape {T.shape}")
    return T


def to_camera(points_world: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Points ``(..., 3)`` world -> optical frame of the camera with pose ``T_world_cam``."""
    T = _check_pose(T_world_cam)
    return (np.asarray(points_world, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]


def to_world(points_cam: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Points ``(..., 3)`` optical frame -> world."""
    T = _check_pose(T_world_cam)
    return np.asarray(points_cam, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def top_down_pose(
    height: float,
    x: float = 0.0,
    y: float = 0.0,
    tilt_deg: float = 0.0,
    tilt_axis: Literal["x", "y"] = "x",
    pivot: Literal["target", "camera"] = "target",
) -> np.ndarray:
    """``T_world_cam`` (4, 4) of a camera looking straight down from ``(x, y, height)``.

    Untilted: optical z = -world z, optical x = world x, optical y = -world y (image up is world +y).
    A tilt rotates the camera by ``tilt_deg`` degrees about the world ``tilt_axis``; with
    ``pivot="target"`` the rotation is about the point ``(x, y, 0)`` so the camera keeps looking at it
    from distance ``height``; with ``pivot="camera"`` it turns in place at ``(x, y, height)``.
    """
    if tilt_axis not in ("x", "y"):
        raise InputError(f"tilt_axis must be 'x' or 'y', got {tilt_axis!r}")
    r0 = np.diag([1.0, -1.0, -1.0])
    rt = rot(tilt_axis, tilt_deg)
    target = np.array([x, y, 0.0])
    if pivot == "target":
        return _pose(rt @ r0, target + rt @ np.array([0.0, 0.0, height]))
    if pivot == "camera":
        return _pose(rt @ r0, np.array([x, y, height]))
    raise InputError(f"pivot must be 'target' or 'camera', got {pivot!r}")


def look_at_pose(
    eye: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray,
    up_hint: Sequence[float] | np.ndarray = (0.0, 1.0, 0.0),
) -> np.ndarray:
    """``T_world_cam`` (4, 4) of a camera at ``eye`` whose optical axis points at ``target``.

    ``up_hint`` (world) is the direction that appears upwards in the image (optical -y); the default
    world +y matches :func:`top_down_pose`. When it is parallel to the view direction, world +z (or +y
    for vertical views) is used instead.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    nz = np.linalg.norm(z)
    if not nz > 0:
        raise InputError("look_at_pose: eye and target coincide")
    z /= nz
    for up in (np.asarray(up_hint, dtype=np.float64), np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])):
        y = -(up - (up @ z) * z)
        ny = np.linalg.norm(y)
        if ny > 1e-6 * max(1.0, float(np.linalg.norm(up))):
            break
    y /= ny
    return _pose(np.stack([np.cross(y, z), y, z], axis=1), eye)


# -------------------------------------------------------------------------------------------------- scene
@dataclass(frozen=True)
class Scene:
    """Shapes on a table.

    Attributes:
        shapes: the objects; a pixel's label is the index of the shape it sees.
        table: whether to render the table plane ``z = table_height``.
        table_height: world z of the table top, metres.
        table_size: ``(sx, sy)`` metres of a finite table rectangle centred on ``table_centre``;
            ``None`` = infinite plane.
        table_centre: world ``(x, y)`` of the finite table's centre.
    """

    shapes: tuple[Shape, ...] = ()
    table: bool = True
    table_height: float = 0.0
    table_size: tuple[float, float] | None = None
    table_centre: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        shapes = tuple(self.shapes)
        for s in shapes:
            if not isinstance(s, (Box, Cylinder, Prism)):
                raise InputError(f"scene shapes must be Box, Cylinder or Prism, got {type(s).__name__}")
        object.__setattr__(self, "shapes", shapes)
        if self.table_size is not None:
            sx, sy = (float(v) for v in self.table_size)
            if not (sx > 0 and sy > 0):
                raise InputError(f"table_size must be positive, got {self.table_size}")
            object.__setattr__(self, "table_size", (sx, sy))

    @property
    def table_center(self) -> tuple[float, float]:
        """Deprecated spelling of :attr:`table_centre`."""
        warnings.warn("Scene.table_center is deprecated: use table_centre", DeprecationWarning, stacklevel=2)
        return self.table_centre


# -------------------------------------------------------------------------------------------------- noise
def kinect_axial_sigma(z: np.ndarray) -> np.ndarray:
    """Kinect v1 axial noise std (metres) at depth ``z`` metres: 0.0012 + 0.0019 (z - 0.4)^2
    (Nguyen, Izadi and Lovell, 3DIMPVT 2012)."""
    z = np.asarray(z, dtype=np.float64)
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


@dataclass(frozen=True)
class DepthNoise:
    """A structured-light depth sensor model, applied in this order:

    1. Gaussian axial noise of std ``scale * sigma(z)`` metres (default :func:`kinect_axial_sigma`);
    2. quantisation to multiples of ``quantization`` metres (0 = off);
    3. pixels measured outside ``[min_range, max_range]`` become invalid (0);
    4. ``edge_dropout``: pixels within ``edge_width`` px (along rows and columns) of a nearer surface
       that is more than ``edge_threshold`` metres closer are invalid, like the shadows of a Kinect
       (both sides here, a real Kinect shadows the side away from its projector);
    5. a random fraction ``dropout`` of pixels is invalid.
    """

    sigma: Callable[[np.ndarray], np.ndarray] | None = None
    scale: float = 1.0
    quantization: float = 0.001
    dropout: float = 0.01
    edge_dropout: bool = True
    edge_threshold: float = 0.02
    edge_width: int = 2
    min_range: float = 0.4
    max_range: float = 4.0

    def __post_init__(self) -> None:
        if not (
            self.scale >= 0
            and self.quantization >= 0
            and 0 <= self.dropout <= 1
            and self.edge_threshold > 0
            and self.edge_width >= 1
            and 0 <= self.min_range < self.max_range
        ):
            raise InputError(f"invalid DepthNoise parameters: {self}")

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy float32 depth ``(H, W)`` from the exact depth ``(H, W)`` metres (0 = no hit).

        The random draws do not depend on the image content, so a seed fixes the output."""
        z = np.asarray(depth, dtype=np.float64)
        valid = z > 0
        sig = (self.sigma or kinect_axial_sigma)(z) * self.scale
        out = z + sig * rng.standard_normal(z.shape)
        if self.quantization > 0:
            out = np.round(out / self.quantization) * self.quantization
        valid &= (out >= self.min_range) & (out <= self.max_range)
        if self.edge_dropout:
            valid &= ~_shadowed(z, self.edge_threshold, self.edge_width)
        valid &= rng.random(z.shape) >= self.dropout
        return np.where(valid, out, 0.0).astype(np.float32)


def _shadowed(z: np.ndarray, threshold: float, width: int) -> np.ndarray:
    """Pixels ``(H, W)`` bool with a surface nearer by more than ``threshold`` within ``width`` px along a
    row or column. No-hit pixels (0) count as infinitely far."""
    far = np.where(z > 0, z, np.inf)
    out = np.zeros(z.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        for k in range(1, width + 1):
            out[:, k:] |= far[:, k:] - far[:, :-k] > threshold
            out[:, :-k] |= far[:, :-k] - far[:, k:] > threshold
            out[k:, :] |= far[k:, :] - far[:-k, :] > threshold
            out[:-k, :] |= far[:-k, :] - far[k:, :] > threshold
    return out


# ------------------------------------------------------------------------------------------------ render
@dataclass(frozen=True)
class Rendering:
    """A rendered view.

    Attributes:
        depth: float32 ``(H, W)`` metres along the optical axis (optical-frame z), 0 = invalid/no hit.
        labels: int16 ``(H, W)`` index into ``scene.shapes`` of the surface hit, -1 table, -2 nothing
            (noise-free ground truth: a dropped-out pixel keeps its label).
        normals: float32 ``(H, W, 3)`` world-frame unit surface normals facing the camera, 0 where nothing.
        T_world_cam: ``(4, 4)`` camera pose.
        camera: the intrinsics used.
        exact_depth: float32 ``(H, W)`` noise-free depth (equal to ``depth`` when rendered without noise).
    """

    depth: np.ndarray
    labels: np.ndarray
    normals: np.ndarray
    T_world_cam: np.ndarray
    camera: Camera | None = None
    exact_depth: np.ndarray | None = field(default=None, repr=False)


def _bbox_pixels(vertices_world: np.ndarray, camera: Camera, T: np.ndarray) -> tuple[int, int, int, int] | None:
    """Pixel rectangle ``(u0, u1, v0, v1)`` (half-open) containing the projection of the convex hull of
    the vertices, ``None`` if it misses the image; the whole image if a vertex is behind the camera."""
    pc = to_camera(vertices_world, T)
    if np.any(pc[:, 2] <= 1e-9):
        if np.all(pc[:, 2] <= 0):
            return None
        return 0, camera.width, 0, camera.height
    uv = camera.project(pc)
    u0 = max(0, math.floor(uv[:, 0].min()) - 1)
    u1 = min(camera.width, math.ceil(uv[:, 0].max()) + 2)
    v0 = max(0, math.floor(uv[:, 1].min()) - 1)
    v1 = min(camera.height, math.ceil(uv[:, 1].max()) + 2)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, u1, v0, v1


def _intersect_convex(
    n: np.ndarray, b: np.ndarray, o: np.ndarray, d: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Entry parameter and entry face index of rays ``o + t d`` (shape frame) into ``{x : n x <= b}``.

    ``d`` are the three direction component arrays. Returns ``t`` (inf for a miss or a ray starting
    inside) and ``face`` int arrays of the rays' shape."""
    shape = d[0].shape
    t_in = np.full(shape, -np.inf)
    t_out = np.full(shape, np.inf)
    face = np.zeros(shape, dtype=np.int64)
    miss = np.zeros(shape, dtype=bool)
    num = b - n @ o  # >= 0 where the origin is inside face i's half-space
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(len(b)):
            nd = n[i, 0] * d[0] + n[i, 1] * d[1] + n[i, 2] * d[2]
            t = num[i] / nd
            entering = nd < 0
            upd = entering & (t > t_in)
            t_in = np.where(upd, t, t_in)
            face[upd] = i
            t_out = np.where(nd > 0, np.minimum(t_out, t), t_out)
            if num[i] < 0:
                miss |= nd == 0  # parallel to a plane it lies outside of
    hit = ~miss & (t_in <= t_out) & (t_in > 0)
    return np.where(hit, t_in, np.inf), face


def _intersect_cylinder(
    radius: float, half_h: float, o: np.ndarray, d: tuple[np.ndarray, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Entry parameter (inf = miss) and whether the entry is through the side, for rays ``o + t d`` in
    the cylinder frame (axis z)."""
    dx, dy, dz = d
    a = dx * dx + dy * dy
    bq = 2.0 * (o[0] * dx + o[1] * dy)
    c = o[0] ** 2 + o[1] ** 2 - radius**2
    disc = bq * bq - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        # Stable roots: q = -(b + sign(b) sqrt(disc)) / 2, t = q / a and c / q.
        q = -0.5 * (bq + np.where(bq >= 0, sq, -sq))
        r1, r2 = q / a, c / q
        s_in = np.minimum(r1, r2)
        s_out = np.maximum(r1, r2)
        parallel = a <= 1e-18
        s_in = np.where(parallel, -np.inf if c <= 0 else np.inf, s_in)
        s_out = np.where(parallel, np.inf if c <= 0 else -np.inf, s_out)
        s_miss = ~parallel & (disc < 0)
        z1 = (-half_h - o[2]) / dz
        z2 = (half_h - o[2]) / dz
        z_in = np.minimum(z1, z2)
        z_out = np.maximum(z1, z2)
        flat = dz == 0
        inside_z = abs(o[2]) <= half_h
        z_in = np.where(flat, -np.inf if inside_z else np.inf, z_in)
        z_out = np.where(flat, np.inf if inside_z else -np.inf, z_out)
    t_in = np.maximum(s_in, z_in)
    t_out = np.minimum(s_out, z_out)
    hit = ~s_miss & (t_in <= t_out) & (t_in > 0)
    return np.where(hit, t_in, np.inf), s_in >= z_in


def _as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(0 if rng is None else rng)


def render(
    scene: Scene,
    camera: Camera,
    T_world_cam: np.ndarray,
    *,
    noise: DepthNoise | None = None,
    rng: np.random.Generator | int | None = None,
) -> Rendering:
    """Ray cast ``scene`` from a camera with intrinsics ``camera`` and pose ``T_world_cam`` (4, 4).

    Args:
        noise: sensor model applied to the exact depth; ``None`` = exact depth.
        rng: generator or seed for the noise; ``None`` = seed 0 (deterministic).

    Returns:
        The :class:`Rendering`; depth is the exact optical z of the first surface hit (float64 maths,
        rounded to float32). A camera inside a shape does not see that shape.
    """
    T = _check_pose(T_world_cam)
    Rwc, o = T[:3, :3], T[:3, 3]
    H, W = camera.height, camera.width
    xs, ys = camera.rays()
    depth = np.full((H, W), np.inf)
    labels = np.full((H, W), LABEL_NONE, dtype=np.int16)
    normals = np.zeros((H, W, 3), dtype=np.float32)

    if scene.table:
        # World ray direction z-component per pixel; t = (h - o_z) / d_z.
        dz = Rwc[2, 0] * xs[None, :] + Rwc[2, 1] * ys[:, None] + Rwc[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (scene.table_height - o[2]) / dz
        hit = np.isfinite(t) & (t > 0)
        if scene.table_size is not None:
            dx = Rwc[0, 0] * xs[None, :] + Rwc[0, 1] * ys[:, None] + Rwc[0, 2]
            dy = Rwc[1, 0] * xs[None, :] + Rwc[1, 1] * ys[:, None] + Rwc[1, 2]
            with np.errstate(invalid="ignore"):
                px = o[0] + t * dx - scene.table_centre[0]
                py = o[1] + t * dy - scene.table_centre[1]
                hit &= (np.abs(px) <= scene.table_size[0] / 2) & (np.abs(py) <= scene.table_size[1] / 2)
        # Whole-image np.where is several times faster than boolean-mask assignment here.
        depth = np.where(hit, t, np.inf)
        labels = np.where(hit, LABEL_TABLE, LABEL_NONE).astype(np.int16)
        normals[..., 2] = np.where(hit, 1.0 if o[2] >= scene.table_height else -1.0, 0.0)

    for idx, shape in enumerate(scene.shapes):
        box = _bbox_pixels(shape_vertices(shape), camera, T)
        if box is None:
            continue
        u0, u1, v0, v1 = box
        Rs = shape.R
        M = Rs.T @ Rwc  # shape-from-optical rotation
        xu, yv = xs[None, u0:u1], ys[v0:v1, None]
        d = tuple(M[k, 0] * xu + M[k, 1] * yv + M[k, 2] for k in range(3))
        os_ = Rs.T @ (o - shape.c)
        if isinstance(shape, Cylinder):
            t, side = _intersect_cylinder(shape.radius, shape.height / 2.0, os_, d)
        else:
            n, b = shape._halfspaces()
            t, face = _intersect_convex(n, b, os_, d)
        sub = depth[v0:v1, u0:u1]
        closer = t < sub
        if not closer.any():
            continue
        sub[closer] = t[closer]
        labels[v0:v1, u0:u1][closer] = idx
        if isinstance(shape, Cylinder):
            tt = t[closer]
            px = os_[0] + tt * d[0][closer]
            py = os_[1] + tt * d[1][closer]
            cap = np.where(d[2][closer] < 0, 1.0, -1.0)
            s = side[closer]
            nl = np.stack(
                [np.where(s, px / shape.radius, 0.0), np.where(s, py / shape.radius, 0.0), np.where(s, 0.0, cap)],
                axis=1,
            )
            normals[v0:v1, u0:u1][closer] = nl @ Rs.T
        else:
            normals[v0:v1, u0:u1][closer] = (n @ Rs.T)[face[closer]]

    exact = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    out = exact if noise is None else noise.apply(exact, _as_rng(rng))
    return Rendering(out, labels, normals, T.copy(), camera, exact)


# --------------------------------------------------------------------------------------------- demo scenes
def demo_scenes(camera: Camera) -> dict[str, tuple[Scene, np.ndarray]]:
    """Named scenes for the demo, each with a top-down camera pose 0.65 m above the table.

    ``camera`` sets how far apart the clutter may spread (it is kept inside the view).

    * ``box``: 60 x 40 x 50 mm box, yaw 20 deg.
    * ``cylinder``: r = 25 mm, h = 80 mm, upright.
    * ``clutter``: six mixed shapes a few cm apart.
    * ``wide_box``: 150 x 120 x 40 mm box, wider than an 85 mm gripper opening in both directions.
    * ``lying_prism``: equilateral triangular prism (60 mm sides, 100 mm long) on a rectangular face: a ridge.
    * ``tilted_box``: 120 x 60 x 30 mm box leaning at 30 deg on a 60 x 80 x 40 mm support box.
    """
    h = 0.65
    pose = top_down_pose(h)
    # Half-width of the table area seen at the table, with a margin, bounds the clutter spread.
    half = min(camera.width / camera.fx, camera.height / camera.fy) * h / 2.0
    s = min(1.0, half / 0.2)
    tri = np.array([[-0.03, 0.0], [0.03, 0.0], [0.0, 0.03 * math.sqrt(3.0)]])

    th, L, Wd, Tk = math.radians(30.0), 0.12, 0.06, 0.03
    ax_x = np.array([math.cos(th), 0.0, math.sin(th)])  # plate length axis, rising towards +x
    ax_z = np.array([-math.sin(th), 0.0, math.cos(th)])
    centre = np.array([-0.04, 0.0, 0.0]) + (L / 2) * ax_x + (Tk / 2) * ax_z  # low bottom edge at x=-0.04
    hs = 0.04
    edge_x = -0.04 + (hs / math.sin(th)) * math.cos(th)  # where the plate's bottom face is at height hs
    plate = Box((L, Wd, Tk), _as_vec3(centre, "plate centre"), _as_rotation(rot("y", -30.0)))
    support = Box((0.06, 0.08, hs), (edge_x + 0.03, 0.0, hs / 2))

    clutter = (
        Box.on_table((0.06, 0.04, 0.05), -0.08 * s, 0.06 * s, 20.0),
        Cylinder.upright(0.025, 0.08, 0.07 * s, 0.07 * s),
        Prism.upright(regular_polygon(6, 0.03), 0.04, 0.0, -0.01 * s, 10.0),
        Box.on_table((0.05, 0.05, 0.03), -0.09 * s, -0.07 * s, -35.0),
        Prism.lying(tri, 0.09, 0.09 * s, -0.07 * s, 70.0),
        Cylinder.lying(0.02, 0.10, 0.0, 0.12 * s, 5.0),
    )
    return {
        "box": (Scene((Box.on_table((0.06, 0.04, 0.05), yaw_deg=20.0),)), pose),
        "cylinder": (Scene((Cylinder.upright(0.025, 0.08),)), pose),
        "clutter": (Scene(clutter), pose),
        "wide_box": (Scene((Box.on_table((0.15, 0.12, 0.04), yaw_deg=10.0),)), pose),
        "lying_prism": (Scene((Prism.lying(tri, 0.10, yaw_deg=15.0),)), pose),
        "tilted_box": (Scene((plate, support)), pose),
    }
