"""Overlay pictures, checked with hand-built detections whose pixels follow from the camera geometry."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.errors import InputError
from graspalign.gripper import Gripper
from graspalign.overlay import (
    ARROW_COLOR,
    BEST_COLOR,
    CONTOUR_COLOR,
    REASON_COLORS,
    colorize_depth,
    finger_footprints,
    overlay_scale,
    render_overlay,
    save_overlay,
)
from graspalign.results import Detection, Grasp, Plane, Realignment, Rejection, Target

CAM = Camera.from_fov(640, 480, 57)
GRIP = Gripper()
Z_TABLE, Z_TOP = 0.65, 0.60


def scene_depth(cam: Camera = CAM) -> np.ndarray:
    """A table at 0.65 m with a 40 x 40 mm (at the top) square block at 0.60 m in the image centre."""
    d = np.full((cam.height, cam.width), Z_TABLE, np.float32)
    half = round(0.02 * cam.fx / Z_TOP)
    cu, cv_ = round(cam.cx), round(cam.cy)
    d[cv_ - half : cv_ + half, cu - half : cu + half] = Z_TOP
    return d


def grasp(yaw_deg: float = 0.0, opening: float = 0.056, score: float = 0.9) -> Grasp:
    """A top-down grasp at the block's centre, 20 mm below its top, closing at ``yaw_deg`` in the image."""
    a = math.radians(yaw_deg)
    closing = np.array([math.cos(a), math.sin(a), 0.0])
    approach = np.array([0.0, 0.0, 1.0])
    jaw = np.cross(approach, closing)
    rot = np.stack([closing, jaw, approach], axis=1)
    pos = np.array([0.0, 0.0, Z_TOP + 0.02])
    contacts = np.stack([pos - 0.02 * closing, pos + 0.02 * closing])
    return Grasp(pos, rot, 0.04, opening, 0.02, score, tuple(CAM.project(pos)), contacts)


def target() -> Target:
    return Target((round(CAM.cx), round(CAM.cy)), np.array([0.0, 0.0, Z_TOP]), 1600, 0.05)


def test_scale_upsizes_small_images_to_about_640_pixels():
    assert overlay_scale(640, 480) == 1
    assert overlay_scale(1280, 720) == 1
    assert overlay_scale(320, 240) == 2
    assert overlay_scale(160, 120) == 4
    small = Camera.from_fov(160, 120, 57)
    img = render_overlay(scene_depth(small), Detection(160, 120, None, ()), small)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8


def test_colour_map_is_black_where_invalid_and_brighter_where_nearer():
    d = scene_depth()
    d[0:10, 0:10] = 0.0
    d[0:10, 20:30] = np.nan
    img = colorize_depth(d)
    assert img.shape == (480, 640, 3)
    assert not img[0:10, 0:10].any() and not img[0:10, 20:30].any()
    near = img[240, 320].astype(int).sum()
    far = img[400, 100].astype(int).sum()
    assert near > far > 0


def test_best_grasp_fingers_are_filled_at_their_projected_footprints():
    det = Detection(640, 480, target(), (grasp(30.0),))
    img = render_overlay(scene_depth(), det, CAM, GRIP)
    base = colorize_depth(scene_depth())
    g = det.best
    # Finger centres: half the opening plus half the finger thickness out along the closing axis.
    for side in (-1.0, 1.0):
        p = g.position + side * (g.opening / 2 + GRIP.finger_thickness / 2) * g.closing_axis
        u, v = CAM.project(p)
        assert tuple(img[round(v), round(u)]) == BEST_COLOR
        assert tuple(base[round(v), round(u)]) != BEST_COLOR
    # A footprint is finger_thickness x finger_width: its projected area matches the metric rectangle.
    feet = CAM.project(finger_footprints(g, GRIP))
    expected_px = GRIP.finger_thickness * GRIP.finger_width * (CAM.fx / g.position[2]) ** 2
    for f in feet:
        assert abs(cv2.contourArea(f.astype(np.float32)) - expected_px) < 0.02 * expected_px
    # Far from every drawing (not in the header/legend boxes), the picture is the plain colour map.
    assert np.array_equal(img[300:400, 500:600], base[300:400, 500:600])


def test_other_grasps_are_outlined_thinner_than_the_best():
    best, other = grasp(0.0), grasp(90.0, score=0.5)
    img = render_overlay(scene_depth(), Detection(640, 480, target(), (best, other)), CAM, GRIP)
    p = other.position + (other.opening / 2 + GRIP.finger_thickness / 2) * other.closing_axis
    u, v = CAM.project(p)
    assert tuple(img[round(v), round(u)]) != BEST_COLOR  # outline only: the centre is not filled
    assert not np.array_equal(img, render_overlay(scene_depth(), Detection(640, 480, target(), (best,)), CAM))


def test_rejections_are_faint_ticks_in_the_colour_of_their_reason():
    rej = (Rejection((100.0, 100.0), 0.0, "collision"), Rejection((540.0, 100.0), math.pi / 2, "too_wide"))
    img = render_overlay(scene_depth(), Detection(640, 480, target(), (), rejections=rej), CAM)
    base = colorize_depth(scene_depth()).astype(float)
    for (u, v), reason in (((100, 100), "collision"), ((540, 100), "too_wide")):
        want = 0.55 * np.array(REASON_COLORS[reason]) + 0.45 * base[v, u]
        assert np.abs(img[v, u] - want).max() <= 2
    # Ticks are short: 10 px away along the closing direction nothing is drawn.
    assert np.array_equal(img[100, 115], base[100, 115].astype(np.uint8))


def test_contour_and_seed_are_drawn():
    sq = np.array([[300.0, 220.0], [340.0, 220.0], [340.0, 260.0], [300.0, 260.0]])
    img = render_overlay(scene_depth(), Detection(640, 480, target(), (), contour=sq), CAM)
    assert tuple(img[220, 320]) == CONTOUR_COLOR
    assert tuple(img[240, 300]) == CONTOUR_COLOR
    u, v = target().pixel
    assert tuple(img[v, u + 3]) == CONTOUR_COLOR  # the seed's cross


def test_realignment_arrow_ends_at_the_plane_point_along_the_new_axis():
    tilt = math.radians(40.0)
    normal = np.array([math.sin(tilt), 0.0, -math.cos(tilt)])  # towards the camera, tilted towards +x
    point = np.array([0.0, 0.0, Z_TOP])
    pose = np.eye(4)
    pose[:3, 2] = -normal
    pose[:3, 0] = [math.cos(tilt), 0.0, math.sin(tilt)]
    pose[:3, 3] = point + 0.3 * normal
    r = Realignment(Plane(normal, point, 500), pose, 40.0)
    img = render_overlay(scene_depth(), Detection(640, 480, target(), (), r), CAM)
    tail = CAM.project(point + 0.08 * normal)
    head = CAM.project(point)
    mid = (tail + 0.5 * (head - tail)).round().astype(int)
    assert tuple(img[mid[1], mid[0]]) == ARROW_COLOR
    assert tail[0] > head[0] + 20  # the new camera sits on the +x side


@pytest.mark.parametrize(
    "det",
    [
        Detection(640, 480, None, ()),
        Detection(640, 480, target(), (), None, (), None),
    ],
)
def test_overlay_without_target_grasps_or_contour_is_the_colour_map_plus_text(det):
    img = render_overlay(scene_depth(), det)
    base = colorize_depth(scene_depth())
    assert img.shape == base.shape
    assert np.array_equal(img[100:380, 100:280], base[100:380, 100:280])
    assert not np.array_equal(img[0:20, 0:200], base[0:20, 0:200])  # the header


def test_mismatching_sizes_raise_input_error():
    with pytest.raises(InputError, match="does not match"):
        render_overlay(scene_depth(), Detection(320, 240, None, ()))
    with pytest.raises(InputError, match="camera"):
        render_overlay(scene_depth(), Detection(640, 480, None, ()), Camera.from_fov(320, 240, 57))


def test_save_overlay_writes_a_png_of_the_rendered_picture(tmp_path):
    det = Detection(640, 480, target(), (grasp(),))
    path = save_overlay(tmp_path / "o" / "x.png", scene_depth(), det, CAM, GRIP)
    back = cv2.imread(str(path))
    assert np.array_equal(back, render_overlay(scene_depth(), det, CAM, GRIP))
