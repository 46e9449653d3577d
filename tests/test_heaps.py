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
    a = (_g(0.9, 2), _g(0.5, 1), _g(0.7, 3))  # object 1 (highest), ranked by its detection (not by score)
    b = (_g(0.95, 4),)
    c = (_g(0.3, 6), _g(0.2, 5))
    out = interleave([a, b, c], 5)
    assert [g.position[0] for g in out] == [2, 4, 6, 1, 5]  # each object's order kept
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


def test_shared_support_flattening_flattens_each_box_as_on_its_own():
    """The support flattening shared by a heap's objects (grasp_search.SupportFlattened): whatever boxes were
    asked for before, every pixel of the box asked for is the plane's depth along its ray when the test put it
    0-5 mm above a tilted plane, and keeps its depth when higher, below the plane or invalid; bit for bit what
    flattening the original depth in that box alone gives."""
    from graspalign.collision import support_as_plane
    from graspalign.grasp_search import SupportFlattened
    from graspalign.target import SupportPlane

    cam = Camera.from_fov(160, 120, 60.0)
    n = np.array([0.15, -0.25, -1.0])
    n /= np.linalg.norm(n)
    offset = float(-n @ np.array([0.0, 0.0, 0.6]))  # through (0, 0, 0.6) m, normal towards the camera
    plane = SupportPlane(n, offset, 1.0)
    tol = 0.005
    rng = np.random.default_rng(3)
    # Heights above the plane away from the limits 0 and tol: below, on the noise band, above (m).
    h = rng.choice([-0.003, -0.001, 0.001, 0.002, 0.004, 0.008, 0.03], size=(cam.height, cam.width))
    uu, vv = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    nr = n[0] * (uu - cam.cx) / cam.fx + n[1] * (vv - cam.cy) / cam.fy + n[2]  # n @ (x/z, y/z, 1)
    z = ((h - offset) / nr).astype(np.float32)  # t (n @ r) + offset = h along each ray
    z[rng.random(z.shape) < 0.05] = 0.0  # invalid
    on_plane = (-offset / nr).astype(np.float32)
    band = (z > 0) & (h > 0) & (h < tol)
    z0 = z.copy()
    flat = SupportFlattened(z, cam, plane, tol)
    boxes = [(20, 10, 90, 70), (60, 40, 150, 110), (30, 20, 80, 60), (0, 0, 160, 30), (100, 0, 160, 120)]
    for x0, y0, x1, y1 in boxes:
        out = flat.flattened((x0, y0, x1, y1))
        b = np.s_[y0:y1, x0:x1]
        assert np.allclose(out[b][band[b]], on_plane[b][band[b]], rtol=0, atol=1e-6)
        assert np.array_equal(out[b][~band[b]], z[b][~band[b]])
        assert np.array_equal(out[b], support_as_plane(z, cam, n, offset, (x0, y0, x1, y1), tol)[b])
    assert flat.flattened((40, 30, 70, 50)) is out  # inside what was flattened: no further work
    assert np.array_equal(z, z0) and flat.matches(z, plane, tol)  # the input is never written
