"""Thin-walled objects: a tray whose walls are narrower than the speckle opening of the target selection.

Failure class (the clutter-removal pile's last objects: a dish, a tape roll lying flat): the walls stand
15 mm above the table but are 3-6 mm thick, about two pixels of the subsampled selection image at 0.7 m, so
the opening removes them and the view reads "no object above the support" while the object stands there.
The scene is ray-cast; its ground truth (the tray's footprint and axes) is built here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.pipeline import DetectConfig, detect, prepare_depth
from graspalign.synthetic import Box, DepthNoise, Scene, render, top_down_pose
from graspalign.target import TargetConfig, fit_support_plane, select_target

KINECT = Camera.from_fov(640, 480, 57)
SIDE, HEIGHT, FLOOR, YAW = 0.05, 0.015, 0.003, 20.0
OFF = DetectConfig(target=TargetConfig(thin_walls=False))


def tray(wall: float) -> tuple[Box, ...]:
    """A square tray on the table: a 3 mm floor plate (below the target's 6 mm minimum height) and four walls
    ``wall`` thick, ``HEIGHT`` tall, ``SIDE`` wide outside, turned ``YAW`` deg about the table normal."""
    c, s = math.cos(math.radians(YAW)), math.sin(math.radians(YAW))
    parts = [Box.on_table((SIDE, SIDE, FLOOR), 0.0, 0.0, YAW)]
    for dx, dy, sx, sy in ((1, 0, wall, SIDE), (-1, 0, wall, SIDE), (0, 1, SIDE, wall), (0, -1, SIDE, wall)):
        ox, oy = dx * (SIDE - wall) / 2, dy * (SIDE - wall) / 2
        parts.append(Box.on_table((sx, sy, HEIGHT), c * ox - s * oy, s * ox + c * oy, YAW))
    return tuple(parts)


@pytest.mark.parametrize("wall", [0.003, 0.005])
def test_a_thin_walled_tray_is_a_target_and_grasped_across(wall):
    pose = top_down_pose(0.7)
    r = render(Scene(tray(wall)), KINECT, pose, noise=DepthNoise(), rng=1)
    # Without the second look the tray vanishes under the opening: no target at all.
    assert detect(r.depth, KINECT, config=OFF).target is None
    z = prepare_depth(r.depth, KINECT)
    plane = fit_support_plane(z, KINECT, None, TargetConfig())
    assert select_target(z, KINECT, plane, None, TargetConfig()) is None  # a heap's further objects: as before
    sel = select_target(z, KINECT, plane, None, TargetConfig(), thin_walls=True)
    assert sel is not None
    walls = r.labels >= 1  # labels 1-4: the walls (0: the floor plate)
    assert np.count_nonzero(sel.component & walls) >= 0.8 * np.count_nonzero(walls)
    assert not (sel.component & (r.labels < 0)).any()  # nothing of the table
    det = detect(r.depth, KINECT)
    assert det.grasps
    g = det.best
    assert r.labels[round(g.pixel[1]), round(g.pixel[0])] >= 0  # over the tray
    # Across the tray, from wall to wall: the closing axis along one of its sides, the width its outside.
    closing = pose[:3, :3] @ g.rotation[:, 0]
    ang = math.degrees(math.atan2(closing[1], closing[0])) % 90.0
    assert min(abs(ang - YAW), 90.0 - abs(ang - YAW)) < 8.0, ang
    assert g.width == pytest.approx(SIDE, abs=0.004)


def test_a_speck_on_an_empty_table_stays_no_target():
    # The second look takes what the opening removed only when it is an object's size: sensor noise on an
    # empty table, and a 4 x 4 mm speck standing 10 mm high, remain "no object".
    speck = Box.on_table((0.004, 0.004, 0.010), 0.05, 0.02, 0.0)
    for scene in (Scene(()), Scene((speck,))):
        r = render(scene, KINECT, top_down_pose(0.7), noise=DepthNoise(), rng=2)
        assert detect(r.depth, KINECT).target is None
