"""``pipeline.realign`` / ``realign_detection`` / ``detect(realign_if=...)``: one target, one realignment.

Ground truth: ray-cast scenes whose faces are known (``synthetic.face_normals``).
"""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.contour import Contour, _edge_normals
from graspalign.pipeline import DetectConfig, detect, realign, realign_detection
from graspalign.realign import new_side_counts, realign_target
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
# The module (``graspalign.realign`` the attribute is the package's function of that name).
REALIGN = importlib.import_module("graspalign.realign")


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


# ------------------------------------------------------------------------- which edge windows are searched
def test_a_flat_top_with_nothing_beside_it_is_answered_without_tracing_its_contour(monkeypatch) -> None:
    """A box seen from straight above shows no side face: no target pixel off the top plane could hold a
    plane, so the realignment is None without segmenting the top surface or searching its edges."""
    import graspalign.pipeline as P

    scene, pose = SCENES["flat_box"]
    depth = render(scene, KINECT, pose, noise=DepthNoise(), rng=5).depth
    monkeypatch.setattr(P, "segment_surface", lambda *a, **k: pytest.fail("the top surface was segmented"))
    monkeypatch.setattr(REALIGN, "realign", lambda *a, **k: pytest.fail("an edge window was searched"))
    assert realign(depth, KINECT) is None


def _flat_with_a_slope(seed: tuple[int, int], start_px: int, tilt_deg: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free depth: the plane z = 0.6 m facing the camera, and right of column ``seed_u + start_px`` a
    face sloping away about the y axis by ``tilt_deg`` (continuous at the crease). Component: all of it."""
    xr = (np.arange(KINECT.width) - KINECT.cx) / KINECT.fx
    x0 = 0.6 * xr[seed[0] + start_px]
    k = math.tan(math.radians(tilt_deg))
    z = np.full((KINECT.height, KINECT.width), 0.6)
    cols = np.arange(KINECT.width) >= seed[0] + start_px
    z[:, cols] = (0.6 - k * x0) / (1.0 - k * xr[cols])
    comp = np.zeros(z.shape, bool)
    comp[seed[1] - 60:seed[1] + 61, seed[0] - 60:seed[0] + 121] = True
    return z.astype(np.float32), comp


def _square(centre: tuple[int, int], half: float) -> Contour:
    cu, cv = centre
    v = np.array([[cu - half, cv - half], [cu + half, cv - half], [cu + half, cv + half], [cu - half, cv + half]])
    assert 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]) > 0
    return Contour(v, v.astype(np.int32), _edge_normals(v), np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1))


@pytest.mark.parametrize("half", [16.0, 45.0])
def test_edge_windows_are_searched_only_where_they_see_new_surface(monkeypatch, half: float) -> None:
    """A faced plane with a 30 degree face starting 40 px right of the seed (outside the seed's 59 px
    window). A small top's edge points fall within a pixel of the seed: re-drawing the seed window finds
    nothing new and is not done. A large top's right edge point sits 30 px right of the seed, its window
    reaches the sloped face: it alone is searched (the other three see only the faced plane) and it finds
    that face."""
    seed = (300, 240)
    z, comp = _flat_with_a_slope(seed, 40)
    searched = []
    real = realign_at_seed

    def spy(z_: np.ndarray, cam: Camera, px: tuple[int, int], *a: object, **k: object) -> object:
        searched.append(px)
        return real(z_, cam, px, *a, **k)

    monkeypatch.setattr(REALIGN, "realign", spy)
    r = realign_target(z, KINECT, seed, comp, lambda: _square(seed, half), DetectConfig().planes)
    if half == 16.0:
        assert searched == [] and r is None
    else:
        assert searched == [(seed[0] + 30, seed[1])]
        assert r is not None and r.tilt_deg == pytest.approx(30.0, abs=0.5)


def test_new_side_counts_are_window_sums_of_the_off_plane_pixels() -> None:
    """Brute force: per pixel, the count of component pixels off the found plane, outside the seen window,
    in the (2r + 1)^2 window around it."""
    from graspalign.planes import find_planes

    seed = (300, 240)
    z, comp = _flat_with_a_slope(seed, 40)
    comp[250:255, 330:338] = False  # a notch in the component
    z[245, 350] = 0.0  # a dropout
    cfg = DetectConfig().planes
    found = find_planes(z, KINECT, seed, cfg, mask=comp, pixels=False)
    assert len(found.planes) == 1  # the faced plane
    box, r, seen = (200, 150, 440, 330), 6, (280, 230, 320, 250)
    got = new_side_counts(z, KINECT, comp, found, box, seen, r)
    x0, y0 = box[:2]
    us, vs = np.meshgrid(np.arange(KINECT.width), np.arange(KINECT.height))
    pts = np.stack([(us - KINECT.cx) / KINECT.fx * z, (vs - KINECT.cy) / KINECT.fy * z, z], axis=-1)
    side = comp & (z > 0) & (np.abs(found.planes[0].distance(pts.reshape(-1, 3)).reshape(z.shape)) >= found.threshold)
    side[seen[1]:seen[3], seen[0]:seen[2]] = False
    assert side.sum() > 1000
    for v, u in [(240, 300), (240, 345), (151, 201), (329, 439), (200, 360), (300, 420)]:
        want = int(side[max(0, v - r):v + r + 1, max(0, u - r):u + r + 1].sum())
        assert got[v - y0, u - x0] == want, (u, v)
