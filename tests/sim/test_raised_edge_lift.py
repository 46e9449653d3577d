"""A flat box lying on a block hidden under its middle, in physics: seen from above it offers no grasp and no
side face; the realignment faces its raised edge from the side (``realign.raised_edge``), and the grasp across
its thickness, the lower finger under the overhang, lifts it; the block is lifted next.

Ground truth from the scene built here: a 200 x 140 x 40 mm box (0.3 kg) released flat on a 100 x 60 x 50 mm
block (0.4 kg) centred under it, settled; the Kinect v1 model seen straight down from 0.7 m (exact depth).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")

from _tabletop import box_object, tabletop  # the shared box scenes (tests/sim/_tabletop.py)

from graspalign.gripper import Gripper
from graspalign.loop import grasp_loop
from graspalign.sim import hand as hand_mod
from graspalign.sim.kinect import KINECT_V1
from graspalign.sim.scenes import object_pose, remove_object, settle
from graspalign.sim.trial import _top_down

T0 = _top_down(0.0, 0.0, 0.7)
SLAB = (0.20, 0.14, 0.04)
BLOCK = (0.10, 0.06, 0.05)
YAW = math.radians(20.0)


def test_a_box_lying_on_a_hidden_block_is_lifted_by_its_raised_edge_then_the_block() -> None:
    g = Gripper()
    quat = (math.cos(YAW / 2), 0.0, 0.0, math.sin(YAW / 2))
    block = (box_object("block", BLOCK, 0.4), (0.0, 0.0, BLOCK[2] / 2), quat)
    slab = (box_object("slab", SLAB, 0.3), (0.0, 0.0, BLOCK[2] + SLAB[2] / 2 + 0.001), quat)
    with tabletop(g, (block, slab), settle_s=1.0) as (model, data, h, sensor):
        top = object_pose(model, data, "slab")[0][2] + SLAB[2] / 2
        assert top == pytest.approx(BLOCK[2] + SLAB[2], abs=0.003)  # still lying on the block

        def loop():  # type: ignore[no-untyped-def]
            return grasp_loop(
                lambda pose: sensor.render(data, T0 @ pose), KINECT_V1, g, max_reorientations=1, standoff=0.5
            )

        res = loop()
        assert res.reorientations == 1 and res.grasp is not None
        assert res.views[0][1].realignment is not None and res.views[0][1].realignment.raised_edge
        Tg = T0 @ res.grasp_pose
        assert abs(float(Tg[2, 0])) > math.cos(math.radians(10.0))  # closing across the thickness
        assert res.grasp.width == pytest.approx(SLAB[2], abs=0.008)
        lift = hand_mod.execute_grasp(model, data, h, Tg, res.grasp.opening, "obj_slab")
        assert lift.success, lift.reason
        remove_object(model, data, "slab")
        hand_mod.park_hand(model, data, h)
        settle(model, data, max_time=1.0)
        nxt = loop()
        assert nxt.grasp is not None
        Tb = T0 @ nxt.grasp_pose
        assert np.linalg.norm(Tb[:2, 3] - object_pose(model, data, "block")[0][:2]) < 0.06
        lift = hand_mod.execute_grasp(model, data, h, Tb, nxt.grasp.opening, "obj_block")
        assert lift.success, lift.reason
