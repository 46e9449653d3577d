"""Heaps: the next-highest objects when the z_min object offers no grasp, and alternatives on other objects.

Ground truth: ray-cast scenes the test builds (each pixel's shape label, the shapes' sizes and poses).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.heaps import HeapConfig, interleave, object_segments
from graspalign.pipeline import DetectConfig, detect, prepare_depth
from graspalign.results import Grasp
from graspalign.synthetic import Box, Cylinder, DepthNoise, Scene, render, top_down_pose
from graspalign.target import TargetConfig, fit_support_plane

KINECT = Camera.from_fov(640, 480, 57)
POSE = top_down_pose(0.65)
PAPER = DetectConfig(heap=HeapConfig(rescue=False, objects=1))
HEAP = DetectConfig(heap=HeapConfig(objects=3))


def _label(r, g: Grasp) -> int:
    return int(r.labels[round(g.pixel[1]), round(g.pixel[0])])


def _closing_world(g: Grasp) -> np.ndarray:
    return POSE[:3, :3] @ g.rotation[:, 0]


def _solid_chord(r, g: Grasp) -> float:
    """The length (m) of solid matter along the grasp's closing axis through its centre at its contacts'
    height, from the exact ray-cast depth: what the fingers close on, whichever parts it belongs to."""
    R, t = POSE[:3, :3], POSE[:3, 3]
    xs, ys = KINECT.rays()
    z = r.exact_depth
    world_z = (np.stack([xs[None, :] * z, ys[:, None] * z, z], -1) @ R.T + t)[..., 2]
    p = R @ g.position + t
    c = _closing_world(g)
    hc = float(min((R @ q + t)[2] for q in g.contacts))
    ends = []
    for sign in (1.0, -1.0):
        s = 0.0
        while s < 0.12:
            q = p + sign * (s + 0.001) * c
            u, v = KINECT.project(((q - t) @ R)[None, :])[0]
            if not (0 <= round(v) < z.shape[0] and 0 <= round(u) < z.shape[1]):
                break
            if world_z[round(v), round(u)] < hc - 0.002:
                break
            s += 0.001
        ends.append(s)
    return ends[0] + ends[1]


# A box wider than the gripper every way (150 x 120 mm, the highest) with graspable parts 15 mm beside it.
WIDE = Box.on_table((0.15, 0.12, 0.08), 0.0, 0.0, 10.0)
BESIDE = (
    Box.on_table((0.04, 0.05, 0.05), 0.11, 0.0, 10.0),
    Box.on_table((0.05, 0.04, 0.045), -0.02, 0.09, 10.0),
    Cylinder(0.02, 0.06, (-0.12, -0.02, 0.03)),
)


@pytest.fixture(scope="module")
def wide_scene():
    return render(Scene((WIDE, *BESIDE)), KINECT, POSE, noise=DepthNoise(), rng=3)


def test_paper_protocol_gives_up_on_the_wide_z_min_box(wide_scene):
    det = detect(wide_scene.depth, KINECT, config=PAPER)
    assert int(wide_scene.labels[det.target.pixel[1], det.target.pixel[0]]) == 0
    assert det.grasps == ()


def test_heap_grasps_the_next_highest_objects_instead_of_realigning(wide_scene):
    r = wide_scene
    det = detect(r.depth, KINECT, config=HEAP)
    assert det.realignment is None and det.grasps
    labels = [_label(r, g) for g in det.grasps]
    assert 0 not in labels and len(set(labels)) == 3
    # The z_min box offers none: the highest neighbour (the scene's tops) comes first, each one's best grasp
    # before any second best.
    tops = [s.size[2] if isinstance(s, Box) else s.centre[2] + s.height / 2 for s in BESIDE]
    assert tops[labels[0] - 1] == max(tops[lab - 1] for lab in labels)
    assert len(set(labels[:3])) == 3
    for g, lab in zip(det.grasps, labels, strict=True):
        shape = BESIDE[lab - 1]
        if isinstance(shape, Box):
            c = _closing_world(g)
            dots = [abs(float(c @ shape.R[:, k])) for k in range(2)]
            k = int(np.argmax(dots))
            assert dots[k] > math.cos(math.radians(12.0))
            assert g.width == pytest.approx(shape.size[k], abs=0.005)
        else:
            assert g.width == pytest.approx(2 * shape.radius, abs=0.006)
        assert g.width == pytest.approx(_solid_chord(r, g), abs=0.006)


def test_heap_falls_back_to_the_realignment_when_no_object_offers_a_grasp():
    tilted = top_down_pose(0.65, tilt_deg=30.0)  # the box's side in view: a plane to realign to
    lone = render(Scene((WIDE,)), KINECT, tilted, noise=DepthNoise(), rng=4)
    det = detect(lone.depth, KINECT, config=HEAP)
    ref = detect(lone.depth, KINECT, config=PAPER)
    assert det.grasps == () and det.realignment is not None and ref.realignment is not None
    np.testing.assert_allclose(det.realignment.camera_pose, ref.realignment.camera_pose)


# A pile of small touching parts of different heights.
PILE = (
    Box.on_table((0.045, 0.03, 0.07), 0.0, 0.0, 0.0),
    Box.on_table((0.045, 0.03, 0.05), 0.0, 0.03, 0.0),
    Box.on_table((0.03, 0.05, 0.06), 0.0375, 0.015, 0.0),
    Box.on_table((0.03, 0.05, 0.04), -0.0375, 0.015, 0.0),
    Box.on_table((0.06, 0.03, 0.03), 0.0, -0.03, 0.0),
)


@pytest.fixture(scope="module")
def pile_scene():
    return render(Scene(PILE), KINECT, POSE, noise=DepthNoise(), rng=5)


def test_pile_depth_edges_separate_touching_parts(pile_scene):
    r = pile_scene
    z = prepare_depth(r.depth, KINECT)
    tc = TargetConfig()
    plane = fit_support_plane(z, KINECT, None, tc)
    seg = object_segments(z, KINECT, plane, None, tc, HeapConfig().edge_threshold)
    for k in range(len(PILE)):
        top = r.labels == k
        labs, counts = np.unique(seg[top], return_counts=True)
        best = labs[np.argmax(counts)]
        assert best > 0 and counts.max() > 0.6 * top.sum()  # one segment holds most of the part's top ...
        assert np.isin(r.labels[seg == best], [k]).mean() > 0.95  # ... and little of any other part


def test_pile_top_five_grasps_lie_on_three_distinct_parts(pile_scene):
    r = pile_scene
    det = detect(r.depth, KINECT, config=HEAP)
    labels = [_label(r, g) for g in det.grasps]
    assert len(det.grasps) == 5 and all(lab >= 0 for lab in labels)
    assert len(set(labels)) >= 3
    assert labels[0] == 0  # the highest part first
    for g in det.grasps:
        # The fingers close on what is solid at the grasp depth (in a pile, a part and its touching neighbour
        # can be one grasp): the width matches that chord of the ray-cast scene.
        assert g.width == pytest.approx(_solid_chord(r, g), abs=0.006)


def _g(score: float, tag: float) -> Grasp:
    return Grasp(np.array([tag, 0.0, 0.5]), np.eye(3), 0.03, 0.05, 0.02, score, (0.0, 0.0), np.zeros((2, 3)))


def test_interleave_takes_each_objects_best_before_any_second_best():
    a = (_g(0.5, 1), _g(0.9, 2), _g(0.7, 3))  # object 1 (highest)
    b = (_g(0.95, 4),)
    c = (_g(0.2, 5), _g(0.3, 6))
    out = interleave([a, b, c], 5)
    assert [g.position[0] for g in out] == [2, 4, 6, 3, 5]
    assert interleave([], 5) == () and len(interleave([a], 2)) == 2


def test_stop_after_ends_the_candidate_evaluation_early():
    # An upright cylinder alone (many placements around its circle), placements evaluated 8 at a time until
    # enough grasps are accepted: top_k + 3 by default (all returned with top_k = 20), one with stop_after=1.
    can = Cylinder.upright(0.025, 0.06)
    lone = render(Scene((can,)), KINECT, POSE, noise=DepthNoise(), rng=6)
    base = replace(PAPER, candidate_batch=8, top_k=20)
    full = detect(lone.depth, KINECT, config=base)
    one = detect(lone.depth, KINECT, config=replace(base, stop_after=1))
    assert 1 <= len(one.grasps) <= 8 < len(full.grasps)

    def evaluated(d):
        return len(d.grasps) + sum(r.reason not in ("no_antipodal", "too_wide") for r in d.rejections)

    assert evaluated(one) <= 8 < evaluated(full)
    # The grasps found first still close across the cylinder.
    assert one.grasps[0].width == pytest.approx(2 * can.radius, abs=0.005)
