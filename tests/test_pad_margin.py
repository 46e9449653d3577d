"""The pad footprints are checked grown by ``CollisionConfig.pad_margin``: no accepted grasp puts a pad within
a pixel of a neighbour's edge.

Ground truth from the scenes the tests build: a 40 mm tall box (the target: the highest object) with a 20 mm
box beside it at a seeded place, seen straight down from 0.5 m (0.85 mm pixels), noise-free and with the
Kinect model; each accepted grasp's pads (fingertip to the neighbour's top) are tested against the
neighbour's exact footprint.
"""

from __future__ import annotations

import numpy as np
import pytest

from graspalign.collision import CollisionConfig
from graspalign.pipeline import DetectConfig, detect
from graspalign.synthetic import Box, box_top_corners, top_down_pose

NEIGHBOUR_H = 0.02


def _scenes(n: int, seed: int) -> list[tuple[Box, Box]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        target = Box.on_table((0.03, 0.10, 0.04), yaw_deg=rng.uniform(0, 180))
        ang, r = rng.uniform(0, 2 * np.pi), rng.uniform(0.03, 0.06)
        neighbour = Box.on_table(
            (0.03, 0.03, NEIGHBOUR_H), x=r * np.cos(ang), y=r * np.sin(ang), yaw_deg=rng.uniform(0, 90)
        )
        out.append((target, neighbour))
    return out


def _closest(scenes, noise, config, render_scene, kinect, gripper, world_grasp, pad_collides, within):
    """Scenes in which some accepted grasp has a pad closer than ``within`` (m) to the neighbour."""
    T = top_down_pose(0.5)
    near = 0
    for k, (target, neighbour) in enumerate(scenes):
        depth = render_scene([target, neighbour], pose=T, noise=noise, seed=k).depth
        det = detect(depth, kinect, gripper, config=config)
        corners = box_top_corners(neighbour)
        near += any(pad_collides(world_grasp(g, T), gripper, corners, NEIGHBOUR_H, tol=-within) for g in det.grasps)
    return near


@pytest.mark.parametrize("noise", [False, True], ids=["exact", "kinect"])
def test_no_pad_within_a_millimetre_of_a_neighbour(noise, render_scene, kinect, gripper, world_grasp, pad_collides):
    """With the default 1 mm margin, no accepted grasp of 80 scenes brings a pad within 1 mm of the
    neighbour; with the margin off, some come within 0.5 mm: a corner between the pixels the check read (in
    physics, the pad clips the neighbour on the way down)."""
    scenes = _scenes(80, 0)
    args = (render_scene, kinect, gripper, world_grasp, pad_collides)
    assert _closest(scenes, noise, DetectConfig(), *args, within=0.001) == 0
    bare = DetectConfig(collision=CollisionConfig(pad_margin=0.0))
    assert _closest(scenes, noise, bare, *args, within=0.0005) >= 1
