"""Pushes in physics: the planned push slides a lid off the bar it covers so that the detector's next grasp
lifts the bar; a push whose descent meets something does nothing; and the clutter-removal loop's pushes
(rounds that are neither grasp attempts nor failures, the direction of a futile push not tried again).

Ground truth from the scenes built here: a 100 x 25 x 25 mm bar on the table (z = 0) at the origin under a
200 x 150 x 40 mm lid resting on it, seen straight down from 0.7 m (exact depth)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")

from _tabletop import box_object, tabletop  # the shared box scenes (tests/sim/_tabletop.py)

from graspalign.gripper import Gripper
from graspalign.pipeline import detect
from graspalign.push import plan_push
from graspalign.sim import clutter_trial
from graspalign.sim import hand as hand_mod
from graspalign.sim.kinect import KINECT_V1, KinectNoise
from graspalign.sim.pushing import PushOutcome, execute_push
from graspalign.sim.scenes import object_pose, settle
from graspalign.sim.trial import _top_down

T0 = _top_down(0.0, 0.0, 0.7)


@pytest.fixture()
def lid_on_bar():  # type: ignore[no-untyped-def]
    g = Gripper()
    bar = (box_object("bar", (0.10, 0.025, 0.025), 0.3), (0.0, 0.0, 0.0125), (1.0, 0.0, 0.0, 0.0))
    lid = (box_object("lid", (0.20, 0.15, 0.04), 0.4), (0.0, 0.0, 0.025 + 0.02 + 0.002), (1.0, 0.0, 0.0, 0.0))
    with tabletop(g, (bar, lid)) as (model, data, h, sensor):
        yield g, model, data, h, sensor


def test_a_push_uncovers_the_bar_and_the_next_grasp_lifts_it(lid_on_bar) -> None:  # type: ignore[no-untyped-def]
    g, model, data, h, sensor = lid_on_bar
    assert object_pose(model, data, "lid")[0][2] > 0.04  # the lid lies on the bar
    before = detect(sensor.render(data, T0), KINECT_V1, g)
    assert not before.grasps  # the lid is wider than the gripper every way and covers the bar
    plan = plan_push(sensor.render(data, T0), KINECT_V1, g, target_mask=before.surface_mask)
    assert plan is not None
    lid0, bar0 = object_pose(model, data, "lid")[0], object_pose(model, data, "bar")[0]
    out = execute_push(model, data, h, T0 @ plan.pose(), plan.travel)
    assert out.reason == "ok" and out.travelled == pytest.approx(plan.travel, abs=0.01)
    assert "obj_lid" in out.contacts
    settle(model, data, max_time=1.0)
    lid1, bar1 = object_pose(model, data, "lid")[0], object_pose(model, data, "bar")[0]
    assert np.linalg.norm(lid1[:2] - lid0[:2]) > 0.10 and lid1[2] < 0.025  # slid off, lying on the table
    after = detect(sensor.render(data, T0), KINECT_V1, g)
    assert after.grasps
    Tg = T0 @ after.grasps[0].pose()
    assert np.linalg.norm(Tg[:2, 3] - bar1[:2]) < 0.03  # the grasp is on the bar
    lift = hand_mod.execute_grasp(model, data, h, Tg, after.grasps[0].opening, "obj_bar")
    assert lift.success, lift.reason
    assert np.linalg.norm(bar1[:2] - bar0[:2]) < 0.06


def test_a_push_that_meets_something_coming_down_moves_nothing(lid_on_bar) -> None:  # type: ignore[no-untyped-def]
    _, model, data, h, _ = lid_on_bar
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # closing along +x, approach down
    T[:3, 3] = (0.0, 0.0, 0.03)  # inside the lid
    lid0 = object_pose(model, data, "lid")[0]
    out = execute_push(model, data, h, T, 0.10)
    assert out.reason == "blocked_descent" and out.travelled == 0.0
    settle(model, data, max_time=0.5)
    assert np.linalg.norm(object_pose(model, data, "lid")[0] - lid0) < 0.005
    with pytest.raises(Exception, match="travel"):
        execute_push(model, data, h, T, 0.0)


def test_clutter_rounds_push_when_no_grasp_is_offered(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 2 cm gripper finds no grasp on blocks at least 30 mm across; with two pushes allowed the trial
    pushes twice (a push that moved nothing is not repeated in the same direction), then ends on "no_grasp".
    Pushes are neither grasp attempts nor failures in the summary."""
    from graspalign.evaluation.clutter import ClutterConfig, summarize_clutter

    pushes: list[np.ndarray] = []

    def futile(model, data, handles, T, travel, **kw):  # type: ignore[no-untyped-def]
        pushes.append(np.asarray(T)[:3, 0].copy())
        return PushOutcome("ok", float(travel), (), 0.0, 0.0)

    monkeypatch.setattr(clutter_trial, "execute_push", futile)
    tiny = Gripper(max_opening=0.02, clearance=0.004, name="tiny")
    cfg = clutter_trial.ClutterRunConfig(
        scene="pile",
        objects="a,b,l",
        n_objects=3,
        seed=4,
        backend="raycast",
        noise=KinectNoise.off(),
        gripper=tiny,
        max_pushes=2,
    )
    recs = [r.record for r in clutter_trial.run_clutter(cfg)]
    assert [r["outcome"] for r in recs] == ["pushed", "pushed", "no_grasp"]
    assert not any(r["executed"] for r in recs) and recs[-1]["trial_end"] == "no_grasp"
    assert len(pushes) == 2
    assert math.degrees(math.acos(float(np.clip(pushes[0] @ pushes[1], -1, 1)))) > 30.0
    for r in recs[:2]:
        assert r["push"]["moved"] == [] and abs(r["push"]["direction_world"][2]) < 0.05
        assert 0.0 < r["push"]["height"] < r["push"]["target_height"]
    assert recs[1]["remaining_before"] == recs[0]["remaining_before"]
    for i, r in enumerate(recs):
        r.update(task="t0", task_index=0, attempt=i)
    s = summarize_clutter(ClutterConfig(scene="pile", objects="a,b,l", trials=1, max_pushes=2, gripper=tiny), recs)
    assert s["pushes"] == {"total": 2, "moved_something": 0, "pushed_out": 0}
    assert s["gsr"]["attempts"] == 0 and s["failures"] == {"no_grasp": 1}
    assert s["rounds"]["pushed"] == 2
