"""A slab leaning on a bar, in physics: taken first (``DetectConfig.slab_first``) both objects are lifted; the
bar taken first, the slab falls flat and no grasp is left.

Ground truth from the scene built here: a 200 x 140 x 40 mm box (0.3 kg) released tilted 25 deg with its low
edge on the table (z = 0) and its underside on a 40 x 260 x 50 mm bar (0.4 kg) that sticks out on both sides
of it, settled; the Kinect v1 model seen straight down from 0.7 m (exact depth).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")

import mujoco
from _tabletop import box_object, tabletop  # the shared box scenes (tests/sim/_tabletop.py)

from graspalign.config import DetectConfig
from graspalign.gripper import Gripper
from graspalign.loop import grasp_loop
from graspalign.pipeline import detect
from graspalign.sim import hand as hand_mod
from graspalign.sim.kinect import KINECT_V1, DepthSensor
from graspalign.sim.scenes import object_pose, remove_object, settle
from graspalign.sim.trial import _top_down

T0 = _top_down(0.0, 0.0, 0.7)
TILT = 25.0
BOX = (0.20, 0.14, 0.04)
BAR = (0.04, 0.26, 0.05)


def _tilt(v: np.ndarray, deg: float) -> np.ndarray:
    """``v`` rotated ``deg`` about the world y axis so that +x rises."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([c * v[0] - s * v[2], v[1], s * v[0] + c * v[2]])


@pytest.fixture()
def slab_on_bar():  # type: ignore[no-untyped-def]
    g = Gripper()
    # The box's low bottom edge at x = -0.10 on the table; its underside meets the bar's near top edge.
    x0 = -0.10
    run = BAR[2] / math.tan(math.radians(TILT))
    bar = (box_object("bar", BAR, 0.4), (x0 + run + BAR[0] / 2, 0.0, BAR[2] / 2), (1.0, 0.0, 0.0, 0.0))
    low = _tilt(np.array([-BOX[0] / 2, 0.0, -BOX[2] / 2]), TILT)
    half = math.radians(TILT) / 2
    quat = (math.cos(half), 0.0, -math.sin(half), 0.0)  # +x end up
    slab = (box_object("slab", BOX, 0.3), (x0 - float(low[0]), 0.0, 0.001 - float(low[2])), quat)
    with tabletop(g, (bar, slab), settle_s=1.5) as (model, data, h, sensor):
        yield g, model, data, h, sensor


def _rotation(model: mujoco.MjModel, data: mujoco.MjData, instance: str) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, object_pose(model, data, instance)[1])
    return m.reshape(3, 3)


def _slab_tilt(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Degrees between the slab's thin axis and the vertical."""
    R = _rotation(model, data, "slab")
    return math.degrees(math.acos(min(1.0, abs(float(R[2, 2])))))


def _loop(sensor: DepthSensor, data: mujoco.MjData, g: Gripper, cfg: DetectConfig):  # type: ignore[no-untyped-def]
    return grasp_loop(
        lambda pose: sensor.render(data, T0 @ pose), KINECT_V1, g, max_reorientations=1, standoff=0.5, config=cfg
    )


def test_the_leaning_slab_is_taken_before_the_bar_it_leans_on(slab_on_bar) -> None:  # type: ignore[no-untyped-def]
    g, model, data, h, sensor = slab_on_bar
    assert _slab_tilt(model, data) > 15.0  # still leaning on the bar after settling
    first = detect(sensor.render(data, T0), KINECT_V1, g)
    assert first.grasps  # the bar offers grasps where it sticks out
    assert first.realignment is not None and first.realignment.slab_first
    res = _loop(sensor, data, g, DetectConfig())
    assert res.reorientations == 1 and res.grasp is not None and res.grasp_view == len(res.views) - 1
    Tg = T0 @ res.grasp_pose
    slab_R = _rotation(model, data, "slab")
    assert abs(float(Tg[:3, 0] @ slab_R[:, 2])) > 0.95  # closing across the slab's thickness
    assert res.grasp.width == pytest.approx(BOX[2], abs=0.008)
    bar0 = object_pose(model, data, "bar")[0]
    lift = hand_mod.execute_grasp(model, data, h, Tg, res.grasp.opening, "obj_slab")
    assert lift.success, lift.reason
    # The slab taken away (as the clutter protocol removes a lifted object), the bar is next and lifted too.
    remove_object(model, data, "slab")
    hand_mod.park_hand(model, data, h)
    settle(model, data, max_time=1.0)
    bar = object_pose(model, data, "bar")[0]
    assert np.linalg.norm(bar - bar0) < 0.02
    nxt = _loop(sensor, data, g, DetectConfig())
    assert nxt.grasp is not None
    lift = hand_mod.execute_grasp(model, data, h, T0 @ nxt.grasp_pose, nxt.grasp.opening, "obj_bar")
    assert lift.success, lift.reason


def test_the_bar_taken_first_drops_the_slab_flat(slab_on_bar) -> None:  # type: ignore[no-untyped-def]
    g, model, data, h, sensor = slab_on_bar
    res = _loop(sensor, data, g, replace(DetectConfig(), slab_first=False))
    assert res.reorientations == 0 and res.grasp is not None
    Tg = T0 @ res.grasp_pose
    bar = object_pose(model, data, "bar")[0]
    assert np.linalg.norm(Tg[:2, 3] - bar[:2]) < 0.15 and abs(Tg[0, 3] - bar[0]) < 0.03  # on the bar
    lift = hand_mod.execute_grasp(model, data, h, Tg, res.grasp.opening, "obj_bar")
    assert lift.success, lift.reason
    remove_object(model, data, "bar")
    hand_mod.park_hand(model, data, h)
    settle(model, data, max_time=1.0)
    assert _slab_tilt(model, data) < 5.0  # fallen flat
    after = _loop(sensor, data, g, DetectConfig())
    assert after.grasp is None  # 200 x 140 mm lying flat: wider than the 85 mm gripper every way
