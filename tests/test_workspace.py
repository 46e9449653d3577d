"""The automatic workspace (no ROI, no mask): ray-cast scenes whose ground truth the test builds.

Failure classes: a robot's fingers entering the view from the image border, floating above the table (the
eye-in-hand camera sees them; they are the highest thing in view); a bin whose walls and rim stand above its
floor at the image border. In each scene the test first shows that without the automatic workspace the
target is the wrong thing, then that with it the best grasp closes across the object.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.pipeline import DetectConfig, detect, prepare_depth
from graspalign.results import Grasp
from graspalign.synthetic import Box, DepthNoise, Prism, Scene, regular_polygon, render, top_down_pose
from graspalign.workspace import find_workspace

KINECT = Camera.from_fov(640, 480, 57)
OFF = DetectConfig(auto_workspace=False)


def _label_at(r, px) -> int:
    return int(r.labels[round(px[1]), round(px[0])])


def _closing_across(g: Grasp, pose: np.ndarray, box: Box, side_axis: int) -> float:
    """Angle (deg) between the grasp's closing axis in the world and the box's shape axis ``side_axis``."""
    closing = pose[:3, :3] @ g.rotation[:, 0]
    return math.degrees(math.acos(min(1.0, abs(float(closing @ box.R[:, side_axis])))))


# ------------------------------------------------------------------------------------ robot at the border
OBJ = Box.on_table((0.04, 0.07, 0.05), 0.02, 0.03, 20.0)
# Two finger-like parts 140 mm above the table, entering the view through the image's bottom edge.
FINGERS = (Box((0.05, 0.25, 0.04), (-0.12, -0.30, 0.16)), Box((0.05, 0.25, 0.04), (0.12, -0.30, 0.16)))
TILTED = top_down_pose(0.7, tilt_deg=12.0)


@pytest.fixture(scope="module")
def finger_scene():
    return render(Scene((OBJ, *FINGERS)), KINECT, TILTED, noise=DepthNoise(), rng=0)


def test_scene_fingers_enter_through_the_border_and_win_without_the_workspace(finger_scene):
    r = finger_scene
    h = r.labels.shape[0]
    assert set(np.unique(r.labels[h - 1])) >= {1, 2}  # both fingers cross the bottom row
    det = detect(r.depth, KINECT, config=OFF)
    assert det.target is not None and _label_at(r, det.target.pixel) in (1, 2)


def test_robot_fingers_at_the_border_are_never_the_target(finger_scene):
    r = finger_scene
    det = detect(r.depth, KINECT)
    assert det.workspace is not None and det.workspace["source"] == "auto"
    assert det.workspace["excluded_regions"] >= 2
    assert det.target is not None and _label_at(r, det.target.pixel) == 0
    assert det.grasps and all(_label_at(r, g.pixel) == 0 for g in det.grasps)
    assert _closing_across(det.best, TILTED, OBJ, 0) < 10.0  # across the 40 mm side
    assert det.best.width == pytest.approx(0.04, abs=0.004)
    # Every finger pixel is outside the workspace; the object and the table around it inside.
    assert not det.workspace_mask[(r.labels == 1) | (r.labels == 2)].any()
    assert det.workspace_mask[r.labels == 0].all()


def test_explicit_roi_and_mask_win_over_the_automatic_workspace(finger_scene):
    r = finger_scene
    roi = (0, 300, 640, 480)  # around the fingers only
    det = detect(r.depth, KINECT, roi=roi)
    ref = detect(r.depth, KINECT, roi=roi, config=OFF)
    assert det.workspace == {"source": "roi", "roi": list(roi)}
    assert det.target is not None and _label_at(r, det.target.pixel) in (1, 2)
    assert det.target.pixel == ref.target.pixel and len(det.grasps) == len(ref.grasps)
    mask = np.zeros(r.depth.shape, bool)
    mask[300:, :] = True
    dm = detect(r.depth, KINECT, mask=mask)
    assert dm.workspace["source"] == "mask" and _label_at(r, dm.target.pixel) in (1, 2)


def test_an_object_cut_by_the_frame_is_kept_when_nothing_else_stands_on_the_support():
    # A close-up: the only object runs out of the image on the right.
    box = Box.on_table((0.30, 0.05, 0.04), 0.12, 0.0, 0.0)
    r = render(Scene((box,)), KINECT, top_down_pose(0.5), noise=DepthNoise(), rng=1)
    assert (r.labels[:, -1] == 0).any()
    det = detect(r.depth, KINECT)
    assert det.workspace["border_regions_kept"] is True
    assert det.target is not None and _label_at(r, det.target.pixel) == 0


# ------------------------------------------------------------------------------------------------- a bin
BIN_W, BIN_L, BIN_H, WALL_T = 0.44, 0.32, 0.12, 0.012
WALLS = (
    Box((BIN_W + 2 * WALL_T, WALL_T, BIN_H), (0.0, BIN_L / 2 + WALL_T / 2, BIN_H / 2)),
    Box((BIN_W + 2 * WALL_T, WALL_T, BIN_H), (0.0, -BIN_L / 2 - WALL_T / 2, BIN_H / 2)),
    Box((WALL_T, BIN_L, BIN_H), (BIN_W / 2 + WALL_T / 2, 0.0, BIN_H / 2)),
    Box((WALL_T, BIN_L, BIN_H), (-BIN_W / 2 - WALL_T / 2, 0.0, BIN_H / 2)),
)
# Inner faces: world point and inward normal, in the order of WALLS.
INNER = (
    (np.array([0.0, BIN_L / 2, 0.0]), np.array([0.0, -1.0, 0.0])),
    (np.array([0.0, -BIN_L / 2, 0.0]), np.array([0.0, 1.0, 0.0])),
    (np.array([BIN_W / 2, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])),
    (np.array([-BIN_W / 2, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])),
)
IN_BIN = Box.on_table((0.045, 0.07, 0.04), 0.05, -0.02, 30.0)
BIN_POSE = top_down_pose(0.62)


@pytest.fixture(scope="module")
def bin_scene():
    return render(Scene((IN_BIN, *WALLS)), KINECT, BIN_POSE, noise=DepthNoise(), rng=2)


def test_scene_bin_walls_win_without_the_workspace(bin_scene):
    r = bin_scene
    assert all((r.labels == k).any() for k in range(1, 5))
    det = detect(r.depth, KINECT, config=OFF)
    assert det.target is not None and _label_at(r, det.target.pixel) >= 1


def test_bin_walls_are_fitted_and_bound_the_workspace(bin_scene):
    r = bin_scene
    z = prepare_depth(r.depth, KINECT)
    ws = find_workspace(z, KINECT)
    # The floor is the support: its normal is world up, seen from the camera.
    up_cam = BIN_POSE[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert float(ws.support.normal @ up_cam) > math.cos(math.radians(2.0))
    assert sorted(w.side for w in ws.walls) == ["bottom", "left", "right", "top"]
    R, t = BIN_POSE[:3, :3], BIN_POSE[:3, 3]
    for wall in ws.walls:
        # Match each fitted wall to the inner face it lies on: normal within 5 deg, offset within 1 cm.
        n_world = R @ wall.normal
        errs = []
        for p, n in INNER:
            p_cam = R.T @ (p - t)
            errs.append((math.degrees(math.acos(min(1.0, float(n_world @ n)))), abs(wall.normal @ p_cam + wall.offset)))
        ang, dist = min(errs)
        assert ang < 5.0 and dist < 0.01, (wall.side, errs)
    # No wall or rim pixel is allowed; the floor more than 4 cm from every wall is.
    assert not ws.mask[r.labels >= 1].any()
    xs, ys = KINECT.rays()
    pts = np.stack([xs[None, :] * r.exact_depth, ys[:, None] * r.exact_depth, r.exact_depth], -1)
    world = pts @ R.T + t
    inner = (np.abs(world[..., 0]) < BIN_W / 2 - 0.04) & (np.abs(world[..., 1]) < BIN_L / 2 - 0.04) & (r.labels == -1)
    assert ws.mask[inner].mean() > 0.99


def test_bin_best_grasp_is_on_the_object_inside(bin_scene):
    r = bin_scene
    det = detect(r.depth, KINECT)
    assert len(det.workspace["walls"]) == 4
    assert det.grasps and _label_at(r, det.target.pixel) == 0
    assert all(_label_at(r, g.pixel) == 0 for g in det.grasps)
    assert _closing_across(det.best, BIN_POSE, IN_BIN, 0) < 10.0 and det.best.width == pytest.approx(0.045, abs=0.004)


def test_a_table_without_walls_finds_no_wall(finger_scene):
    z = prepare_depth(finger_scene.depth, KINECT)
    assert find_workspace(z, KINECT).walls == ()


@pytest.mark.parametrize("height", [0.008, 0.016])
@pytest.mark.parametrize("y", [0.30, -0.30])
def test_a_low_strip_along_the_border_is_no_wall(height, y):
    # A board a few mm high along the image's top or bottom edge (a strip of the support read too high
    # looks the same): its points lie near a line, which steep planes fit as well as flat ones. It rises
    # less than a rim, so it is no wall; it is a region at the border, so it is no target either.
    strip = Box((1.0, 0.12, height), (0.0, y, height / 2))
    r = render(Scene((OBJ, strip)), KINECT, top_down_pose(0.7), noise=DepthNoise(), rng=0)
    h = r.labels.shape[0]
    assert (r.labels[0 if y > 0 else h - 1] == 1).all()  # the strip runs along the whole edge
    ws = find_workspace(prepare_depth(r.depth, KINECT), KINECT)
    assert ws.walls == ()
    assert ws.excluded_regions >= 1  # what of it stands above the support's noise
    det = detect(r.depth, KINECT)
    assert _label_at(r, det.target.pixel) == 0
    assert det.grasps and all(_label_at(r, g.pixel) == 0 for g in det.grasps)


def test_a_rim_high_board_along_the_border_is_a_wall():
    # The same board 30 mm high rises as a tray's rim does: its face is fitted as a wall.
    strip = Box((1.0, 0.12, 0.03), (0.0, 0.30, 0.015))
    r = render(Scene((OBJ, strip)), KINECT, top_down_pose(0.7), noise=DepthNoise(), rng=0)
    ws = find_workspace(prepare_depth(r.depth, KINECT), KINECT)
    assert [w.side for w in ws.walls] == ["top"]


# --------------------------------------------------------------------- a bin standing wholly inside the view
# A bin on a larger table, all of it in view (the simulated setup 3): a 10 mm floor slab raised above the
# table, walls 80 mm above the floor, rim and walls away from the image border.
IN_W, IN_L, IN_H, IN_T, IN_FLOOR = 0.30, 0.22, 0.08, 0.008, 0.010


def _box_bin(x0: float = 0.0) -> tuple[Box, ...]:
    h = IN_H + IN_FLOOR
    return (
        Box((IN_W + 2 * IN_T, IN_L + 2 * IN_T, IN_FLOOR), (x0, 0.0, IN_FLOOR / 2)),
        Box((IN_W + 2 * IN_T, IN_T, h), (x0, IN_L / 2 + IN_T / 2, h / 2)),
        Box((IN_W + 2 * IN_T, IN_T, h), (x0, -IN_L / 2 - IN_T / 2, h / 2)),
        Box((IN_T, IN_L, h), (x0 + IN_W / 2 + IN_T / 2, 0.0, h / 2)),
        Box((IN_T, IN_L, h), (x0 - IN_W / 2 - IN_T / 2, 0.0, h / 2)),
    )


def _round_bin(radius: float = 0.13, n: int = 20) -> tuple[Box, ...]:
    """A round bin: a disc-like floor slab and ``n`` wall segments on a circle (a polygonal tube)."""
    h = IN_H + IN_FLOOR
    seg = 2 * radius * math.tan(math.pi / n) + 0.004  # a little overlap closes the corners
    walls = tuple(
        Box.on_table(
            (IN_T, seg, h), (radius + IN_T / 2) * math.cos(a), (radius + IN_T / 2) * math.sin(a), math.degrees(a)
        )
        for a in (2 * math.pi * k / n for k in range(n))
    )
    floor = Prism.upright(regular_polygon(n, (radius + IN_T) / math.cos(math.pi / n), 180.0 / n), IN_FLOOR)
    return (floor, *walls)


# Objects on the floor, lower than the rim: a box and a lying-flat block.
IN_OBJ = (
    Box.on_table((0.045, 0.07, 0.035), 0.04, -0.02, 25.0, z0=IN_FLOOR),
    Box.on_table((0.05, 0.03, 0.02), -0.07, 0.04, -10.0, z0=IN_FLOOR),
)


@pytest.mark.parametrize("kind", ["box", "round"])
def test_a_bin_wholly_inside_the_view_is_found_and_its_floor_is_the_support(kind):
    walls = _box_bin() if kind == "box" else _round_bin()
    pose = top_down_pose(0.70)
    r = render(Scene((*IN_OBJ, *walls)), KINECT, pose, noise=DepthNoise(), rng=3)
    n_obj = len(IN_OBJ)
    rim = r.labels >= n_obj + 1  # the wall segments (label n_obj is the floor slab)
    # The bin touches no image border: the walls along the sides find nothing there.
    assert not rim[:3].any() and not rim[-3:].any() and not rim[:, :3].any() and not rim[:, -3:].any()
    # Without the automatic workspace the rim is the highest thing in view and wins.
    off = detect(r.depth, KINECT, config=OFF)
    assert off.target is not None and _label_at(r, off.target.pixel) >= n_obj + 1
    z = prepare_depth(r.depth, KINECT)
    ws = find_workspace(z, KINECT)
    assert ws.container is not None
    # The support is the floor: world up, 10 mm above the table.
    up_cam = pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert float(ws.support.normal @ up_cam) > math.cos(math.radians(2.0))
    assert ws.container.floor_height == pytest.approx(IN_FLOOR, abs=0.003)
    floor_pt = pose[:3, :3].T @ (np.array([0.0, 0.0, IN_FLOOR]) - pose[:3, 3])
    assert abs(float(ws.support.normal @ floor_pt + ws.support.offset)) < 0.003
    # No wall, rim or table pixel is allowed; the floor and the objects well inside the walls are.
    assert not ws.mask[rim].any()
    assert not ws.mask[r.labels == -1].any()
    xs, ys = KINECT.rays()
    pts = np.stack([xs[None, :] * r.exact_depth, ys[:, None] * r.exact_depth, r.exact_depth], -1)
    world = pts @ pose[:3, :3].T + pose[:3, 3]
    if kind == "box":
        deep = (np.abs(world[..., 0]) < IN_W / 2 - 0.03) & (np.abs(world[..., 1]) < IN_L / 2 - 0.03)
    else:
        deep = np.hypot(world[..., 0], world[..., 1]) < 0.13 - 0.03
    deep &= r.labels <= n_obj
    assert ws.mask[deep].mean() > 0.98
    # The best grasp lies on an object inside and closes across its narrow side.
    det = detect(r.depth, KINECT)
    assert det.workspace["container"]["floor_height"] == pytest.approx(IN_FLOOR, abs=0.003)
    assert det.grasps and _label_at(r, det.best.pixel) in range(n_obj)
    k = _label_at(r, det.best.pixel)
    narrow = int(np.argmin(IN_OBJ[k].size[:2]))
    assert _closing_across(det.best, pose, IN_OBJ[k], narrow) < 10.0
    assert det.best.width == pytest.approx(IN_OBJ[k].size[narrow], abs=0.005)


def test_a_large_flat_object_on_a_table_is_no_container():
    # A wide low tray-less box: its outline is its own top, not a rim above a floor.
    slab = Box.on_table((0.30, 0.22, 0.03), 0.0, 0.0, 5.0)
    top = Box.on_table((0.05, 0.04, 0.03), 0.02, 0.0, 0.0, z0=0.03)
    r = render(Scene((slab, top)), KINECT, top_down_pose(0.7), noise=DepthNoise(), rng=4)
    ws = find_workspace(prepare_depth(r.depth, KINECT), KINECT)
    assert ws.container is None
