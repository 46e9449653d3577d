"""A lying object whose top is narrower than its body (a ridge on a block: padlock, figure): the top only
offers minimum-depth pinches, so the grasp is taken on the whole silhouette, reaching below the top.

Ground truth from the scene the test builds: a 50 mm wide, 20 mm tall block on the table at z = 0 with a
20 mm wide, 6 mm tall ridge along its top, rendered with the Kinect noise model from the 0.5 m centred view.
"""

from __future__ import annotations

import pytest

from graspalign import grasp_search
from graspalign.pipeline import detect
from graspalign.synthetic import Box, top_down_pose


def _ridge_block() -> list[Box]:
    body = Box((0.10, 0.05, 0.020), centre=(0.0, 0.0, 0.010))
    ridge = Box((0.10, 0.020, 0.006), centre=(0.0, 0.0, 0.023))
    return [body, ridge]


@pytest.mark.parametrize("seed", [0, 1])
def test_grasp_reaches_below_a_narrow_top(seed, render_scene, kinect, gripper, world_grasp):
    """The best grasp spans the 50 mm body with the fingertips below the ridge (z < 20 mm), not a pinch of
    the 6 mm ridge."""
    T = top_down_pose(0.5)
    det = detect(render_scene(_ridge_block(), pose=T, seed=seed).depth, kinect, gripper)
    assert det.grasps
    wg = world_grasp(det.grasps[0], T)
    assert wg.position[2] < 0.015, f"fingertips {wg.position[2] * 1e3:.1f} mm up"
    assert det.grasps[0].width == pytest.approx(0.05, abs=0.008)


def test_without_the_silhouette_the_narrow_top_gives_a_pinch(monkeypatch, render_scene, kinect, gripper, world_grasp):
    """The same scene with the shallow-top search off: the grasp pinches the ridge, fingertips near the body's
    top (the case the search exists for)."""
    monkeypatch.setattr(grasp_search, "SHALLOW_PINCH", -1.0)
    T = top_down_pose(0.5)
    det = detect(render_scene(_ridge_block(), pose=T, seed=0).depth, kinect, gripper)
    assert det.grasps
    wg = world_grasp(det.grasps[0], T)
    assert wg.position[2] > 0.017
    assert det.grasps[0].width < 0.042
