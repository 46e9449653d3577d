"""Rotation-robust straight-edge contours (paper 3.1, Fig. 2).

Ground truth is a rectangle rasterised directly (a pixel belongs to the mask when its centre lies inside),
so its side lengths in pixels are known exactly, and the top face of a ray-cast box, whose side lengths are
the distances between its projected top corners.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspalign.contour import extract_contour
from graspalign.synthetic import Box, box_top_corners, to_camera

SHAPE = (240, 320)
CENTRES = [(160.0, 120.0), (160.5, 120.5), (160.3, 120.7)]  # on a pixel, between pixels, arbitrary
RECTS = [(60.0, 40.0), (70.0, 35.0)]


def rasterise_rectangle(
    length: float, width: float, angle_deg: float, centre: tuple[float, float], shape: tuple[int, int] = SHAPE
) -> np.ndarray:
    """Bool ``(H, W)`` mask of the pixels whose centres lie in a ``length x width`` pixel rectangle centred
    on ``centre`` ``(u, v)``, its long side at ``angle_deg`` from the image u axis."""
    a = math.radians(angle_deg)
    ex, ey = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    v, u = np.mgrid[: shape[0], : shape[1]]
    d = np.stack([u - centre[0], v - centre[1]], axis=-1)
    return (np.abs(d @ ex) <= length / 2.0) & (np.abs(d @ ey) <= width / 2.0)


def sorted_edge_lengths(mask: np.ndarray) -> np.ndarray:
    c = extract_contour(mask)
    assert c is not None
    assert len(c.vertices) == 4, f"expected 4 straight edges, got lengths {np.round(c.lengths, 2)}"
    return np.sort(c.lengths)


@pytest.mark.parametrize("centre", CENTRES, ids=["on_pixel", "half_pixel", "arbitrary"])
@pytest.mark.parametrize("angle", [0.0, 20.0, 45.0, 9.0, 63.0, 87.0])
@pytest.mark.parametrize("rect", RECTS, ids=lambda r: f"{r[0]:.0f}x{r[1]:.0f}px")
def test_rotated_rectangle_gives_four_edges_of_its_true_lengths(rect, angle, centre):
    lengths = sorted_edge_lengths(rasterise_rectangle(*rect, angle, centre))
    w, h = sorted(rect)
    np.testing.assert_allclose(lengths, [w, w, h, h], atol=1.0)


@pytest.mark.parametrize("rect", RECTS, ids=lambda r: f"{r[0]:.0f}x{r[1]:.0f}px")
def test_rectangle_edge_lengths_agree_across_rotations(rect):
    """Fig. 2: the same rectangle at 0, 20 and 45 deg gives the same edge lengths within a pixel."""
    per_angle = [sorted_edge_lengths(rasterise_rectangle(*rect, a, CENTRES[2])) for a in (0.0, 20.0, 45.0)]
    for other in per_angle[1:]:
        np.testing.assert_allclose(other, per_angle[0], atol=1.0)


@pytest.mark.parametrize("angle", [0.0, 20.0, 45.0])
def test_rectangle_corners_land_on_the_true_corners(angle):
    length, width, centre = 60.0, 40.0, CENTRES[2]
    c = extract_contour(rasterise_rectangle(length, width, angle, centre))
    assert c is not None and len(c.vertices) == 4
    a = math.radians(angle)
    ex, ey = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    true = np.array(
        [
            np.asarray(centre) + sx * length / 2 * ex + sy * width / 2 * ey
            for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))
        ]
    )
    dist = np.linalg.norm(c.vertices[:, None, :] - true[None], axis=2)
    assert dist.min(axis=1).max() <= 1.0, dist.min(axis=1)
    # Outward normals: each edge normal points away from the centre.
    assert np.all(np.einsum("ij,ij->i", c.normals, c.midpoints - np.asarray(centre)) > 0)


@pytest.mark.parametrize("yaw", [0.0, 20.0, 45.0])
def test_rendered_box_top_edges_match_projected_side_lengths(yaw, render_scene, kinect):
    """Noise-free top face of a 60 x 40 x 50 mm box seen from 0.65 m: its four edges are the distances
    between the projected top corners, within a pixel, at every yaw."""
    box = Box.on_table((0.06, 0.04, 0.05), yaw_deg=yaw)
    r = render_scene([box], noise=False)
    top = (r.labels == 0) & (r.normals[..., 2] > 0.99)
    corners = kinect.project(to_camera(np.c_[box_top_corners(box), np.full(4, box.size[2])], r.T_world_cam))
    true = np.sort(np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1))
    np.testing.assert_allclose(sorted_edge_lengths(top), true, atol=1.0)
