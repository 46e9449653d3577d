"""Target selection (paper 3, Fig. 1b): the support plane, the nearest object, the workspace ROI/mask.

"Which object" is checked with the renderer's ground-truth labels at the target pixel (index into the
scene's shapes, -1 = table); planes against the world z axis seen from the camera pose the test sets.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from graspalign.pipeline import detect
from graspalign.synthetic import Box, Cylinder, to_camera, top_down_pose

REAL_TILT_DEG = 12.7  # the gqcnn primesense frames look 12.7 deg off vertical


def target_label(det, rendering) -> int:
    assert det.target is not None, "no target selected"
    u, v = det.target.pixel
    return int(rendering.labels[v, u])


def table_normal_in_camera(T_world_cam: np.ndarray) -> np.ndarray:
    """World +z (up, towards a camera above the table) in the camera optical frame, ``(3,)``."""
    return np.asarray(T_world_cam)[:3, :3].T @ np.array([0.0, 0.0, 1.0])


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("tilt", [0.0, REAL_TILT_DEG])
def test_empty_table_gives_no_target_and_no_grasp(tilt, seed, render_scene, kinect, gripper):
    r = render_scene([], pose=top_down_pose(0.65, tilt_deg=tilt), seed=seed)
    det = detect(r.depth, kinect, gripper)
    assert det.target is None
    assert det.grasps == ()
    assert det.realignment is None


@pytest.mark.parametrize("tilt", [0.0, REAL_TILT_DEG, 25.0])
def test_support_normal_is_the_table_normal(tilt, render_scene, kinect, gripper, angle):
    T = top_down_pose(0.65, tilt_deg=tilt)
    r = render_scene([Box.on_table((0.06, 0.04, 0.05))], pose=T, seed=3)
    det = detect(r.depth, kinect, gripper)
    assert det.support_normal is not None
    assert angle(det.support_normal, table_normal_in_camera(T)) < 0.5


@pytest.mark.parametrize("far", [(0.15, 0.08), (-0.14, -0.10), (0.0, 0.13)])
def test_taller_object_wins_even_when_farther_from_the_image_centre(far, render_scene, kinect, gripper, world_grasp):
    """A 120 mm high, 12 mm radius cylinder off to the side and a low 100 x 80 x 30 mm box in the middle:
    the target is the cylinder, and so is the grasp."""
    cyl = Cylinder.upright(0.012, 0.12, *far)
    low = Box.on_table((0.10, 0.08, 0.03))
    r = render_scene([low, cyl], seed=1)
    det = detect(r.depth, kinect, gripper)
    assert target_label(det, r) == 1
    assert det.target.height == pytest.approx(0.12, abs=0.005)
    assert det.best is not None
    assert np.linalg.norm(world_grasp(det.best, r.T_world_cam).position[:2] - cyl.c[:2]) < 0.005


@pytest.mark.parametrize("height", [0.02, 0.04])
@pytest.mark.parametrize("seed", [0, 1])
def test_tilted_table_near_edge_closer_than_object_does_not_become_target(
    height, seed, render_scene, kinect, gripper, world_grasp
):
    """Camera tilted 12.7 deg: the table's near image edge is closer to the camera than the top of a
    low box in the middle. The raw z_min is the table; the target must still be the box."""
    T = top_down_pose(0.65, tilt_deg=REAL_TILT_DEG)
    box = Box.on_table((0.06, 0.04, height))
    r = render_scene([box], pose=T, seed=seed)
    table_min = r.exact_depth[r.labels == -1].min()
    assert table_min < r.exact_depth[r.labels == 0].min(), "scene must put the table edge nearest"
    det = detect(r.depth, kinect, gripper)
    assert target_label(det, r) == 0
    assert det.target.height == pytest.approx(height, abs=0.004)
    assert det.best is not None
    wg = world_grasp(det.best, T)
    assert np.linalg.norm(wg.position[:2] - box.c[:2]) < 0.005
    assert 0.0 <= wg.position[2] < height


TWO = [Box.on_table((0.05, 0.04, 0.03), x=-0.10), Box.on_table((0.05, 0.04, 0.06), x=0.10)]  # low, high


def _pixel_of(point_world: np.ndarray, kinect, T: np.ndarray) -> np.ndarray:
    return kinect.project(to_camera(point_world, T))


def test_without_workspace_the_higher_of_two_boxes_is_the_target(render_scene, kinect, gripper):
    r = render_scene(TWO, seed=0)
    assert target_label(detect(r.depth, kinect, gripper), r) == 1


@pytest.mark.parametrize("seed", [0, 1])
def test_roi_around_the_lower_box_makes_it_the_target(seed, render_scene, kinect, gripper, world_grasp):
    r = render_scene(TWO, seed=seed)
    u, v = np.rint(_pixel_of(np.array([-0.10, 0.0, 0.03]), kinect, r.T_world_cam)).astype(int)
    roi = (u - 60, v - 60, u + 60, v + 60)
    det = detect(r.depth, kinect, gripper, roi=roi)
    assert target_label(det, r) == 0
    assert det.best is not None
    assert np.linalg.norm(world_grasp(det.best, r.T_world_cam).position[:2] - TWO[0].c[:2]) < 0.005
    x0, y0, x1, y1 = roi
    assert x0 <= det.best.pixel[0] < x1 and y0 <= det.best.pixel[1] < y1


@pytest.mark.parametrize("seed", [0, 1])
def test_mask_excluding_the_higher_box_makes_the_lower_one_the_target(seed, render_scene, kinect, gripper):
    r = render_scene(TWO, seed=seed)
    mask = np.zeros((kinect.height, kinect.width), dtype=np.uint8)
    mask[:, : kinect.width // 2] = 255  # the left half holds the lower box (world -x is image left)
    assert r.labels[mask > 0].max() == 0
    det = detect(r.depth, kinect, gripper, mask=mask)
    assert target_label(det, r) == 0
    assert det.best is not None
    assert r.labels[round(det.best.pixel[1]), round(det.best.pixel[0])] == 0


@pytest.mark.parametrize("threads", [1, 2])
def test_labelling_the_box_of_the_above_pixels_is_labelling_the_image(threads: int) -> None:
    """select_target opens and labels only the box around the pixels above the support (an even origin,
    a 2-pixel margin): the opened mask, the labels and the component stats (offset) are those of the
    whole image, with OpenCV's sequential and parallel labelling."""
    k3 = np.ones((3, 3), np.uint8)
    rng = np.random.default_rng(threads)
    old = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        for _ in range(300):
            h, w = int(rng.integers(8, 250)), int(rng.integers(8, 330))
            m = np.zeros((h, w), np.uint8)
            y0, x0 = int(rng.integers(0, h - 4)), int(rng.integers(0, w - 4))
            y1, x1 = int(rng.integers(y0 + 3, h + 1)), int(rng.integers(x0 + 3, w + 1))
            m[y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0)) < rng.uniform(0.2, 0.8)
            m[rng.random((h, w)) < rng.choice([0.0, 0.002])] = 1  # speckle anywhere
            whole = cv2.morphologyEx(m, cv2.MORPH_OPEN, k3)
            n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(whole, 8, cv2.CV_32S, cv2.CCL_BBDT)
            bx, by, bw, bh = cv2.boundingRect(m)
            ox, oy = max(0, bx - 2) & ~1, max(0, by - 2) & ~1
            sub = cv2.morphologyEx(m[oy : by + bh + 2, ox : bx + bw + 2], cv2.MORPH_OPEN, k3)
            n2, labels2, stats2, _ = cv2.connectedComponentsWithStatsWithAlgorithm(sub, 8, cv2.CV_32S, cv2.CCL_BBDT)
            assert n2 == n and int(sub.sum()) == int(whole.sum())
            np.testing.assert_array_equal(labels[oy : oy + sub.shape[0], ox : ox + sub.shape[1]], labels2)
            stats2[:, 0] += ox
            stats2[:, 1] += oy
            np.testing.assert_array_equal(stats2[1:], stats[1:])
    finally:
        cv2.setNumThreads(old)


@pytest.mark.parametrize("lying_on", ["table", "cans"])
def test_a_flat_object_across_the_workspace_is_not_the_support(kinect, lying_on):
    """A box of 26 x 22 cm lying flat fills most of a 30 x 30 cm workspace mask (as in a heap of everyday
    objects): its top holds more of the mask's pixels than the table around it. The support is the lowest
    large plane (``TargetConfig.lowest_support``), so the box is the target, 30 mm (or, lying on two 40 mm cans,
    70 mm) above the table; with its top as the support nothing would stand above it."""
    from graspalign.config import DetectConfig
    from graspalign.synthetic import Scene, render
    from graspalign.target import TargetConfig

    T = top_down_pose(0.7)
    lift = 0.0 if lying_on == "table" else 0.04
    shapes = [Box.on_table((0.26, 0.22, 0.03), yaw_deg=10.0, z0=lift)]
    if lift:
        shapes += [Cylinder.upright(0.03, lift, x=x, y=0.02) for x in (-0.07, 0.07)]
    scene = Scene(tuple(shapes))
    depth = render(scene, kinect, T).depth
    corners = np.array([[x, y, 0.0] for x, y in ((-0.15, -0.15), (0.15, -0.15), (0.15, 0.15), (-0.15, 0.15))])
    uv = kinect.project(to_camera(corners, T))
    mask = np.zeros(depth.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(uv).astype(np.int32), 1)
    mask = mask.astype(bool)
    top = 0.03 + lift
    det = detect(depth, kinect, mask=mask)
    assert det.target is not None
    assert det.target.height == pytest.approx(top, abs=0.004)
    off = detect(depth, kinect, mask=mask, config=DetectConfig(target=TargetConfig(lowest_support=False)))
    assert off.target is None or off.target.height < top - 0.02
