"""``pipeline.realign`` / ``realign_detection`` / ``detect(realign_if=...)``: one target, one realignment.

Ground truth: ray-cast scenes whose faces are known (``synthetic.face_normals``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.pipeline import detect, realign, realign_detection
from graspalign.realign import realign as realign_at_seed
from graspalign.synthetic import (
    Box,
    DepthNoise,
    Prism,
    Scene,
    face_normals,
    regular_polygon,
    render,
    rot,
    to_camera,
    top_down_pose,
)

KINECT = Camera.from_fov(640, 480, 57)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))


def _plate(x: float = 0.0, theta_deg: float = 30.0) -> Box:
    """A 100 x 60 x 30 mm plate leaning ``theta_deg`` about world y, centred at ``x``, floating 1 cm up
    (its height above the table is all the target selection looks at)."""
    return Box((0.10, 0.06, 0.03), (x, 0.0, 0.045), rot("y", -theta_deg))


def _same(a, b) -> None:
    assert (a is None) == (b is None)
    if a is not None:
        np.testing.assert_array_equal(a.plane.normal, b.plane.normal)
        np.testing.assert_array_equal(a.plane.point, b.plane.point)
        np.testing.assert_array_equal(a.camera_pose, b.camera_pose)


SCENES = {
    # A lying hexagonal prism with a 50 mm flat top facing the camera: the seed window sees only the top;
    # the re-search at the top's edges finds the faces sloping away at 60 degrees.
    "hex_prism": (Scene((Prism.lying(regular_polygon(6, 0.05, phase_deg=0.0), 0.12, yaw_deg=20.0),)),
                  top_down_pose(0.6)),
    "flat_box": (Scene((Box.on_table((0.06, 0.04, 0.05), yaw_deg=20.0),)), top_down_pose(0.6)),
    "leaning_plate": (Scene((_plate(),)), top_down_pose(0.6)),
}


@pytest.mark.parametrize("name", sorted(SCENES))
def test_realign_equals_realign_detection(name: str) -> None:
    scene, pose = SCENES[name]
    depth = render(scene, KINECT, pose, noise=DepthNoise(), rng=5).depth
    full = realign_detection(depth, KINECT)
    _same(realign(depth, KINECT), full.realignment)
    assert full.target is not None and full.surface_mask is not None  # the full variant reports the surface


def test_flat_topped_prism_is_realigned_through_the_edge_search_onto_a_true_face() -> None:
    scene, pose = SCENES["hex_prism"]
    depth = render(scene, KINECT, pose, noise=DepthNoise(), rng=5).depth
    det = realign_detection(depth, KINECT)
    z = np.where(depth > 0, depth, 0).astype(np.float32)
    assert realign_at_seed(z, KINECT, det.target.pixel) is None  # the seed alone sees only the top
    r = realign(depth, KINECT)
    assert r is not None
    normals = face_normals(scene.shapes[0]) @ pose[:3, :3]  # outward, camera frame
    sloped = [n for n in normals if 50.0 < _angle(n, np.array([0.0, 0.0, -1.0])) < 70.0]
    assert len(sloped) == 2
    assert min(_angle(r.plane.normal, n) for n in sloped) < 3.0
    assert r.tilt_deg == pytest.approx(60.0, abs=3.0)


def test_realign_if_is_called_with_the_best_grasp_and_decides() -> None:
    scene = Scene((Box.on_table((0.06, 0.04, 0.05), yaw_deg=20.0),))
    depth = render(scene, KINECT, top_down_pose(0.6), noise=DepthNoise(), rng=1).depth
    seen = []
    det = detect(depth, KINECT, realign_if=lambda g: seen.append(g) or True)
    assert det.best is not None and seen == [det.best]
    # The flat top facing the camera has no neighbouring face: asked for, the realignment is None, and
    # computing it did not change the grasps.
    assert det.realignment is None
    plain = detect(depth, KINECT).grasps
    assert [g.to_json() for g in det.grasps] == [g.to_json() for g in plain]
    plate = render(Scene((_plate(),)), KINECT, top_down_pose(0.6), noise=DepthNoise(), rng=1).depth
    asked = detect(plate, KINECT, realign_if=lambda g: True)
    assert asked.realignment is not None
    _same(asked.realignment, realign_detection(plate, KINECT).realignment)
    assert detect(plate, KINECT, realign_if=lambda g: False).realignment is None


def test_realign_if_realigns_on_the_seeded_target_not_the_highest_object() -> None:
    # A tall box (the highest object) beside the leaning plate; detect seeded on the plate realigns on the
    # plate's faces, which the old loop (a second front end selecting the highest object) did not.
    tall = Box.on_table((0.05, 0.05, 0.12), x=-0.12)
    plate = _plate(x=0.08)
    scene, pose = Scene((tall, plate)), top_down_pose(0.6)
    r = render(scene, KINECT, pose, noise=DepthNoise(), rng=2)
    centre = KINECT.project(to_camera(np.array([0.08, 0.0, 0.06]), pose))
    seed = (round(float(centre[0])), round(float(centre[1])))
    assert r.labels[seed[1], seed[0]] == 1  # index into scene.shapes: the plate
    det = detect(r.depth, KINECT, seed_px=seed, realign_if=lambda g: True)
    assert det.target is not None and r.labels[det.target.pixel[1], det.target.pixel[0]] == 1
    assert det.realignment is not None
    plate_normals = face_normals(plate) @ pose[:3, :3]
    assert min(_angle(-det.realignment.plane.normal, n) for n in plate_normals) < 3.0
    highest = realign_detection(r.depth, KINECT)
    assert r.labels[highest.target.pixel[1], highest.target.pixel[0]] == 0  # unseeded: the tall box
