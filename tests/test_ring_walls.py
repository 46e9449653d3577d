"""T-beams on a hole's edges (``DetectConfig.ring_walls``): a ring lying flat is pinched by its wall.

Ground truth the test builds: a ring (outer radius 35 mm, inner 27 mm, 16 mm high, a tape roll's size) on
the table under a top-down camera at 0.5 m, ray-cast as a cylinder whose hole shows the table. The outer
outline alone only offers closing lines across the whole ring, whose centre lies over the hole; the polygon
run around the hole gives T-beams across the 8 mm wall, one finger in the hole.
"""

from __future__ import annotations

import numpy as np
import pytest

from graspalign.config import DetectConfig
from graspalign.contour import extract_contour
from graspalign.pipeline import detect
from graspalign.synthetic import Cylinder, Scene, render, to_world, top_down_pose

RO, RI, H = 0.035, 0.027, 0.016
T = top_down_pose(0.5)


@pytest.fixture(scope="module")
def ring(kinect):
    z = render(Scene((Cylinder.upright(RO, H),)), kinect, T).depth.copy()
    v, u = np.nonzero(z > 0)
    rays = np.column_stack([(u - kinect.cx) / kinect.fx, (v - kinect.cy) / kinect.fy, np.ones(len(u))])
    top = to_world(rays * z[v, u][:, None], T)  # the seen points (the cylinder's top or the table)
    hole = (np.hypot(top[:, 0], top[:, 1]) < RI) & (top[:, 2] > H / 2)
    z[v[hole], u[hole]] = 0.5  # the table: a plane 0.5 m from the camera, square to its axis
    return z


def _on_the_wall(g, gripper) -> None:
    p = to_world(g.position, T)
    c = to_world(g.position - g.depth * g.approach, T)  # the grasp centre on the top
    r = float(np.hypot(p[0], p[1]))
    assert RI - 0.002 < r < RO + 0.002  # centred on the wall
    radial = np.array([p[0], p[1], 0.0]) / r
    axis = (T[:3, :3] @ g.closing_axis) * np.array([1.0, 1.0, 0.0])
    assert abs(float(axis @ radial)) / np.linalg.norm(axis) > 0.95  # closing across the wall
    assert g.width == pytest.approx(RO - RI, abs=0.003)
    assert 0.0 < p[2] < H - gripper.min_depth + 1e-3 and c[2] == pytest.approx(H, abs=0.003)


def test_a_ring_lying_flat_is_pinched_by_its_wall(ring, kinect, gripper):
    det = detect(ring, kinect, gripper)
    assert det.grasps
    for g in det.grasps:
        _on_the_wall(g, gripper)


def test_without_ring_walls_no_grasp_pinches_the_wall(ring, kinect, gripper):
    det = detect(ring, kinect, gripper, config=DetectConfig(ring_walls=False))
    assert all(g.width > 2 * RI for g in det.grasps)  # at most closing lines across the whole ring


def test_the_cut_runs_the_polygon_around_a_hole_a_finger_fits_in():
    m = np.zeros((120, 120), bool)
    yy, xx = np.mgrid[:120, :120]
    d = np.hypot(xx - 60, yy - 60)
    m[(d <= 40) & (d >= 30)] = True  # a ring, hole radius 30 px
    plain = extract_contour(m)
    ring = extract_contour(m, hole_min_px=np.pi * 20**2)
    small = extract_contour(m, hole_min_px=np.pi * 31**2)  # the hole is smaller than asked for: no cut
    assert plain is not None and ring is not None and small is not None
    assert len(ring.boundary) > 1.5 * len(plain.boundary)  # around the outside and the hole
    inner = np.hypot(ring.boundary[:, 0] - 60, ring.boundary[:, 1] - 60) < 32
    assert inner.sum() > 100
    np.testing.assert_array_equal(small.boundary, plain.boundary)
