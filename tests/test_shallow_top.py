"""A lying object whose top is narrower than its body (a ridge on a block: padlock, figure): the top only
offers minimum-depth pinches, so the grasp is taken on the whole silhouette, reaching below the top.

Ground truth from the scene the test builds: a 50 mm wide, 20 mm tall block on the table at z = 0 with a
20 mm wide, 6 mm tall ridge along its top, rendered with the Kinect noise model from the 0.5 m centred view.
"""

from __future__ import annotations

import numpy as np
import pytest

from graspalign import grasp_search
from graspalign.config import DetectConfig
from graspalign.pipeline import detect
from graspalign.results import Grasp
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


def _grasp(depth: float, score: float) -> Grasp:
    return Grasp(np.zeros(3), np.eye(3), 0.03, 0.05, depth, score, (0.0, 0.0), np.zeros((2, 3)))


def test_pinches_rank_after_every_deeper_grasp(gripper):
    """rank_grasps: by score, but a grasp reaching less than min_depth + SHALLOW_PINCH (9 mm for the default
    gripper) comes after every deeper one, whatever its score; off, by score alone."""
    pinch = gripper.min_depth + grasp_search.SHALLOW_PINCH
    gs = [_grasp(0.005, 0.95), _grasp(0.030, 0.60), _grasp(pinch - 1e-4, 0.90), _grasp(pinch, 0.50), _grasp(0.040, 0.7)]
    ranked = grasp_search.rank_grasps(gs, gripper, DetectConfig())
    assert [(g.depth, g.score) for g in ranked] == [
        (0.040, 0.7),
        (0.030, 0.60),
        (pinch, 0.50),
        (0.005, 0.95),
        (pinch - 1e-4, 0.90),
    ]
    by_score = grasp_search.rank_grasps(gs, gripper, DetectConfig(deep_first=False))
    assert [g.score for g in by_score] == sorted((g.score for g in gs), reverse=True)


def _block_beside_lower_block(gap: float) -> list[Box]:
    """A 60 x 30 x 40 mm block and, ``gap`` beside its long side, a wider block 32 mm tall: a finger over the
    lower block reaches only 8 mm down the target's side, so grasps across the 30 mm are pinches there while
    grasps along the 60 mm reach 38 mm down its free ends."""
    target = Box((0.06, 0.03, 0.040), centre=(0.0, 0.0, 0.020))
    lower = Box((0.08, 0.05, 0.032), centre=(0.0, 0.015 + gap + 0.025, 0.016))
    return [target, lower]


@pytest.mark.parametrize("gap", [0.004, 0.008])
def test_detect_returns_deeper_grasps_before_pinches(gap, render_scene, kinect, gripper):
    """No pinch comes before a deeper grasp, and within each kind the scores fall; ranked by score alone
    (deep_first off) the same views put a higher-scoring pinch before a deeper grasp."""
    pinch = gripper.min_depth + grasp_search.SHALLOW_PINCH
    T = top_down_pose(0.5)
    mixed = 0
    for seed in (0, 1):
        z = render_scene(_block_beside_lower_block(gap), pose=T, seed=seed).depth
        det = detect(z, kinect, gripper, config=DetectConfig(top_k=6))
        assert det.grasps and det.grasps[0].depth > 0.03
        tiers = [g.depth < pinch for g in det.grasps]
        assert tiers == sorted(tiers), [round(g.depth, 4) for g in det.grasps]
        for tier in (False, True):
            scores = [g.score for g in det.grasps if (g.depth < pinch) == tier]
            assert scores == sorted(scores, reverse=True)
        plain = detect(z, kinect, gripper, config=DetectConfig(top_k=6, deep_first=False))
        flags = [g.depth < pinch for g in plain.grasps]
        mixed += flags != sorted(flags)
    assert mixed >= 1, "the scene no longer ranks a pinch above a deeper grasp by score: it tests nothing"
