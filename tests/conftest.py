"""Shared fixtures for the grasp-detection tests: the Kinect v1 camera, ray-cast scene rendering, and
world-frame views of grasps and finger pads, so that every expectation can be stated in the world frame
of the scene the test builds (z up, table top at z = 0, metres).

The helpers are exposed as fixtures that return functions (pytest's "factory as fixture" pattern), because
conftest modules are not meant to be imported.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.gripper import Gripper
from graspalign.results import Grasp
from graspalign.synthetic import DepthNoise, Rendering, Scene, Shape, render, to_world, top_down_pose

KINECT = Camera.from_fov(640, 480, 57)
CAMERA_HEIGHT = 0.65  # m above the table, as in the demo scenes
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class WorldGrasp:
    """A grasp expressed in the world frame (z up, metres).

    Attributes:
        position: ``(3,)`` midway between the fingertips at the grasp depth.
        closing, jaw, approach: ``(3,)`` unit axes (rotation columns mapped to the world).
        contacts: ``(2, 3)`` contact points.
        grasp: the original camera-frame grasp.
    """

    position: np.ndarray
    closing: np.ndarray
    jaw: np.ndarray
    approach: np.ndarray
    contacts: np.ndarray
    grasp: Grasp


def grasp_in_world(grasp: Grasp, T_world_cam: np.ndarray) -> WorldGrasp:
    """Map a camera-frame grasp to the world with the camera pose ``T_world_cam`` ``(4, 4)``."""
    r = np.asarray(T_world_cam)[:3, :3] @ grasp.rotation
    return WorldGrasp(
        position=to_world(grasp.position, T_world_cam),
        closing=r[:, 0],
        jaw=r[:, 1],
        approach=r[:, 2],
        contacts=to_world(grasp.contacts, T_world_cam),
        grasp=grasp,
    )


def pad_corners(wg: WorldGrasp, gripper: Gripper) -> np.ndarray:
    """World corners ``(2, 4, 3)`` of the two finger pads' cross-sections at the fingertip level.

    Pad centres sit at ``position +- (opening / 2 + finger_thickness / 2)`` along the closing axis; each pad
    extends ``finger_thickness`` along the closing axis and ``finger_width`` along the jaw axis.
    """
    off = wg.grasp.opening / 2.0 + gripper.finger_thickness / 2.0
    t, w = gripper.finger_thickness / 2.0, gripper.finger_width / 2.0
    local = np.array([[-t, -w], [t, -w], [t, w], [-t, w]])
    out = []
    for side in (-1.0, 1.0):
        c = wg.position + side * off * wg.closing
        out.append(c + local[:, :1] * wg.closing + local[:, 1:] * wg.jaw)
    return np.asarray(out)


def _convex_hull_2d(p: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull ``(K, 2)`` of ``(N, 2)`` points (monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in p})
    if len(pts) < 3:
        return np.asarray(pts)

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        h: list[tuple[float, float]] = []
        for q in seq:
            while (
                len(h) >= 2
                and ((h[-1][0] - h[-2][0]) * (q[1] - h[-2][1]) - (h[-1][1] - h[-2][1]) * (q[0] - h[-2][0])) <= 0
            ):
                h.pop()
            h.append(q)
        return h

    lower, upper = half(pts), half(pts[::-1])
    return np.asarray(lower[:-1] + upper[:-1])


def convex_polygons_overlap(a: np.ndarray, b: np.ndarray, tol: float = 0.0) -> bool:
    """Whether two convex polygons ``(N, 2)`` and ``(M, 2)`` (any winding) overlap by more than ``tol``
    metres (separating-axis test over both polygons' edge normals)."""
    for poly in (a, b):
        e = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([e[:, 1], -e[:, 0]], axis=1)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-15)
        pa, pb = a @ normals.T, b @ normals.T  # (N, E), (M, E)
        gap = np.maximum(pb.min(axis=0) - pa.max(axis=0), pa.min(axis=0) - pb.max(axis=0))
        if np.any(gap >= -tol):
            return False
    return True


def pad_hits_box(wg: WorldGrasp, gripper: Gripper, box_top_xy: np.ndarray, box_top_z: float, tol: float = 0.0) -> bool:
    """Whether either finger pad, from its fingertip up to ``box_top_z``, intersects an upright box whose
    top face has world corners ``box_top_xy`` ``(4, 2)`` (the box volume lies below ``box_top_z``).

    The pad is swept from its fingertip corners along ``-approach`` until it reaches ``box_top_z``; the part
    below the top projects onto the table as the convex hull of those corners, tested against the box's
    footprint. A fingertip above the top cannot touch the box.
    """
    for corners in pad_corners(wg, gripper):
        below = corners[:, 2] < box_top_z - tol
        if not below.any():
            continue
        up = -wg.approach
        s = np.where(below, (box_top_z - corners[:, 2]) / max(up[2], 1e-9), 0.0)
        raised = corners + s[:, None] * up
        hull = _convex_hull_2d(np.vstack([corners[:, :2], raised[:, :2]]))
        if convex_polygons_overlap(hull, np.asarray(box_top_xy, float), tol):
            return True
    return False


def angle_deg(a: np.ndarray, b: np.ndarray, *, undirected: bool = False) -> float:
    """Angle between two 3-vectors in degrees; ``undirected`` treats ``a`` and ``-a`` as the same axis."""
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    if undirected:
        c = abs(c)
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def check_grasp_conventions(g: Grasp, gripper: Gripper) -> None:
    """Assert the documented grasp conventions that hold for any grasp, independent of the scene.

    Rotation orthonormal with det +1; ``position`` midway between the contacts, which are ``width`` apart
    along the closing axis; ``width <= opening <= max_opening``; depth in ``[min_depth, finger_depth]``.
    """
    r = g.rotation
    assert r.shape == (3, 3)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-6)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-6)
    assert g.contacts.shape == (2, 3)
    np.testing.assert_allclose(g.contacts.mean(axis=0), g.position, atol=1e-6)
    d = g.contacts[1] - g.contacts[0]
    assert np.linalg.norm(d) == pytest.approx(g.width, abs=1e-6)
    assert angle_deg(d, r[:, 0], undirected=True) < 0.5
    assert 0.0 < g.width <= g.opening <= gripper.max_opening + 1e-9
    assert gripper.min_depth - 1e-9 <= g.depth <= gripper.finger_depth + 1e-9
    assert 0.0 <= g.score <= 1.0


RenderFn = Callable[..., Rendering]


def _render_scene(
    shapes: Sequence[Shape],
    *,
    pose: np.ndarray | None = None,
    camera: Camera = KINECT,
    noise: DepthNoise | bool | None = True,
    seed: int = 0,
) -> Rendering:
    """Render ``shapes`` on an infinite table at z = 0.

    Args:
        pose: ``T_world_cam`` ``(4, 4)``; default: straight down from ``CAMERA_HEIGHT`` above the origin.
        noise: ``True`` for the default Kinect model, ``False``/``None`` for exact depth, or a DepthNoise.
        seed: noise seed.
    """
    T = top_down_pose(CAMERA_HEIGHT) if pose is None else pose
    model = DepthNoise() if noise is True else (noise or None)
    return render(Scene(tuple(shapes)), camera, T, noise=model, rng=np.random.default_rng(seed))


@pytest.fixture(scope="session")
def kinect() -> Camera:
    """Kinect v1: 640x480, 57 deg horizontal field of view, square pixels."""
    return KINECT


@pytest.fixture(scope="session")
def gripper() -> Gripper:
    """The default gripper (Robotiq 2F-85 geometry)."""
    return Gripper()


@pytest.fixture(scope="session")
def render_scene() -> RenderFn:
    """``render_scene(shapes, *, pose=None, camera=KINECT, noise=True, seed=0) -> Rendering``."""
    return _render_scene


@pytest.fixture(scope="session")
def world_grasp() -> Callable[[Grasp, np.ndarray], WorldGrasp]:
    """``world_grasp(grasp, T_world_cam) -> WorldGrasp``."""
    return grasp_in_world


@pytest.fixture(scope="session")
def grasp_conventions() -> Callable[[Grasp, Gripper], None]:
    """``grasp_conventions(grasp, gripper)``: assert the scene-independent grasp conventions."""
    return check_grasp_conventions


@pytest.fixture(scope="session")
def pad_collides() -> Callable[..., bool]:
    """``pad_collides(world_grasp, gripper, box_top_xy, box_top_z, tol=0.0) -> bool``."""
    return pad_hits_box


@pytest.fixture(scope="session")
def angle() -> Callable[..., float]:
    """``angle(a, b, *, undirected=False) -> degrees`` between two 3-vectors."""
    return angle_deg


@pytest.fixture(scope="session")
def finger_pads() -> Callable[[WorldGrasp, Gripper], np.ndarray]:
    """``finger_pads(world_grasp, gripper) -> (2, 4, 3)`` world corners of the pads at the fingertips."""
    return pad_corners
