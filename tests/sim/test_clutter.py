"""Clutter scenes, the clutter-removal trial loop and its stop rules, and closed-loop physics that must succeed
(the detector's own grasps lift objects) or must fail (a 2 cm gripper clears nothing)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")

from graspalign.gripper import Gripper
from graspalign.pipeline import LoopResult
from graspalign.sim import clutter_trial
from graspalign.sim.clutter_scenes import WORKSPACE_HALF, build_clutter_scene
from graspalign.sim.clutter_trial import ClutterRunConfig, run_clutter
from graspalign.sim.hand import GraspOutcome
from graspalign.sim.household import HOUSEHOLD_KINDS, make_household
from graspalign.sim.kinect import KinectNoise
from graspalign.sim.object_sets import resolve_object_set
from graspalign.sim.objects import quat_to_matrix
from graspalign.sim.scenes import object_pose, objects_on_table
from graspalign.sim.trial import RunConfig, run_scene

VGN = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "objects" / "vgn"
BLOCKS = "a,b,l"  # cube, bar, brick: every face at least 30 mm across


def _cfg(**kw: object) -> ClutterRunConfig:
    base: dict = {
        "scene": "pile",
        "objects": BLOCKS,
        "n_objects": 3,
        "seed": 4,
        "backend": "raycast",
        "noise": KinectNoise.off(),
    }
    return ClutterRunConfig(**{**base, **kw})


def test_pile_scene_settles_inside_the_workspace_with_the_box_gone() -> None:
    rng = np.random.default_rng(0)
    items = resolve_object_set(BLOCKS).draw(rng, 4)
    scene = build_clutter_scene("pile", items, rng)
    m, d = scene.model, scene.data
    assert 1 <= len(scene.placed) <= 4
    assert sorted(objects_on_table(m, d)) == sorted(scene.placed)  # the rest were taken out
    assert d.mocap_pos[m.body("dropbox").mocapid[0], 2] < -1  # the drop box is gone
    for inst in scene.placed:
        pos, _ = object_pose(m, d, inst)
        assert abs(pos[0]) <= WORKSPACE_HALF and abs(pos[1]) <= WORKSPACE_HALF
        assert 0.0 < pos[2] < 0.2  # fell down onto the table or the pile


def test_packed_scene_stands_objects_upright_without_overlap() -> None:
    rng = np.random.default_rng(1)
    items = ["a", "l", "a"]
    scene = build_clutter_scene("packed", items, rng)
    m, d = scene.model, scene.data
    assert len(scene.placed) >= 2
    for inst in scene.placed:
        _, q = object_pose(m, d, inst)
        up = quat_to_matrix(q)[:, 2]
        assert up[2] > 0.999  # upright: body z still world z, only yawed
    for i in range(d.ncon):  # no two objects interpenetrate
        c = d.contact[i]
        b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
        if b1 in scene.bodies.values() and b2 in scene.bodies.values():
            assert c.dist > -0.002


def test_household_shapes_have_their_drawn_sizes_and_mass() -> None:
    rng = np.random.default_rng(3)
    for kind in HOUSEHOLD_KINDS:
        o = make_household(kind, rng)
        ext = o.vertices.max(axis=0) - o.vertices.min(axis=0)
        assert 0.05 <= o.mass <= 1.0, kind
        if kind == "flat_box":  # wider than the 85 mm gripper both ways when lying flat
            assert ext[0] > 0.085 and ext[1] > 0.085
        if kind == "can":
            assert ext[2] >= 0.11 and ext[0] <= 0.076
        if kind == "tool":  # the heavy head pulls the COM far towards +x
            assert o.com[0] > 0.2 * ext[0] / 2


def test_setup1_box_is_grasped_by_the_detectors_own_grasp_in_physics() -> None:
    for seed in (1, 2):
        (att,) = run_scene(RunConfig(setup=1, objects=("a",), seed=seed, backend="raycast"))
        assert att.record["success"], att.record["reason"]
        assert att.record["grasp"]["lift_height"] > 0.05


def test_small_pile_is_cleared_grasp_by_grasp_and_lifted_objects_leave_the_scene() -> None:
    rounds = run_clutter(_cfg())
    recs = [r.record for r in rounds]
    placed = recs[0]["placed"]
    assert placed >= 2
    ok = [r for r in recs if r["success"]]
    assert ok, [(r["outcome"], r["reason"]) for r in recs]  # the detector's grasps lift objects in physics
    assert recs[-1]["removed_total"] == sum(len(r["lifted"]) for r in ok)
    for a, b in itertools.pairwise(recs):
        # what was lifted in a round is gone in the next one; the count drops by what was lifted or left
        assert b["remaining_before"] == a["remaining_before"] - len(a["lifted"]) - len(a["left_workspace"])
    if recs[-1]["trial_end"] == "cleared":
        assert recs[-1]["remaining_after_trial"] == 0


def test_two_cm_gripper_clears_nothing() -> None:
    tiny = Gripper(max_opening=0.02, clearance=0.004, name="tiny")
    rounds = run_clutter(_cfg(gripper=tiny, seed=5))
    recs = [r.record for r in rounds]
    assert recs[0]["placed"] >= 1 and recs[0]["outcome"] != "empty"
    assert recs[-1]["removed_total"] == 0
    assert not any(r["success"] for r in recs)
    assert recs[-1]["trial_end"] in ("no_grasp", "failures")


def test_two_consecutive_failures_end_the_trial(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []

    def fail(model, data, handles, T, opening, target, **kw):  # type: ignore[no-untyped-def]
        calls.append(target)
        return GraspOutcome(False, "empty_grasp", 0.0, (), 0.0, 0.0, 0.0)

    monkeypatch.setattr(clutter_trial.hand_mod, "execute_grasp", fail)
    recs = [r.record for r in run_clutter(_cfg())]
    assert len(calls) == 2 and len(recs) == 2
    assert [r["outcome"] for r in recs] == ["missed", "missed"]
    assert recs[-1]["trial_end"] == "failures" and recs[-1]["removed_total"] == 0
    assert recs[1]["remaining_before"] == recs[0]["remaining_before"]  # a failed round removes nothing


def test_a_failed_round_is_not_repeated_by_the_next(monkeypatch: pytest.MonkeyPatch) -> None:
    """A scripted hand that fails without touching anything leaves the scene as it was: the next round is
    given the failed grasp pose to avoid and executes another grasp (centre 15 mm or more away, or closing
    axis 30 deg or more off); with ``avoid_failed=False`` it executes the same pose again."""
    real = clutter_trial.grasp_loop
    given: list[list[np.ndarray]] = []
    executed: list[np.ndarray] = []

    def loop(view, camera, gripper, **kw):  # type: ignore[no-untyped-def]
        given.append([np.array(p) for p in kw["avoid"]])
        return real(view, camera, gripper, **kw)

    def fail(model, data, handles, T, opening, target, **kw):  # type: ignore[no-untyped-def]
        executed.append(np.array(T))
        return GraspOutcome(False, "empty_grasp", 0.0, (), 0.0, 0.0, 0.0)

    monkeypatch.setattr(clutter_trial, "grasp_loop", loop)
    monkeypatch.setattr(clutter_trial.hand_mod, "execute_grasp", fail)
    recs = [r.record for r in run_clutter(_cfg(max_reorientations=0))]
    assert [r["outcome"] for r in recs] == ["missed", "missed"]
    assert len(given) == 2 and given[0] == [] and len(given[1]) == 1
    a, b = executed
    moved = np.linalg.norm(b[:3, 3] - a[:3, 3])
    turned = np.degrees(np.arccos(min(1.0, abs(float(a[:3, 0] @ b[:3, 0])))))
    assert moved >= 0.015 or turned >= 30.0
    executed.clear()
    given.clear()
    run_clutter(_cfg(max_reorientations=0, avoid_failed=False))
    assert given[1] == [] and len(executed) == 2
    np.testing.assert_allclose(executed[1], executed[0], atol=1e-9)


@pytest.mark.parametrize("same", [True, False])
def test_a_failure_is_remembered_over_a_success_while_its_place_is_unchanged(
    monkeypatch: pytest.MonkeyPatch, same: bool
) -> None:
    """A scripted hand fails the first grasp without touching anything, then lifts each target (carries it
    10 cm up). The round after the success is given the failed pose to avoid when the start view around it is
    unchanged (``unchanged_around``, scripted here: ``same``), not when it changed; the start view it is judged
    on is the loop's first view (rendered once). ``remember_failures=False`` forgets it at the success."""
    import mujoco

    real = clutter_trial.grasp_loop
    given: list[list[np.ndarray]] = []
    first_views: list[np.ndarray] = []
    judged: list[tuple[np.ndarray, np.ndarray]] = []
    executed: list[np.ndarray] = []

    def loop(view, camera, gripper, **kw):  # type: ignore[no-untyped-def]
        given.append([np.array(p) for p in kw["avoid"]])
        calls = []

        def seen(pose):  # type: ignore[no-untyped-def]
            d = view(pose)
            if not calls:
                first_views.append(d)
            calls.append(pose)
            return d

        return real(seen, camera, gripper, **kw)

    def judge(pose, before, after, camera, radius):  # type: ignore[no-untyped-def]
        judged.append((np.array(pose), after))
        assert radius == pytest.approx(Gripper().max_opening / 2 + Gripper().finger_width)
        return same

    def hand(model, data, handles, T, opening, target, **kw):  # type: ignore[no-untyped-def]
        executed.append(np.array(T))
        if len(executed) == 1:
            return GraspOutcome(False, "empty_grasp", 0.0, (), 0.0, 0.0, 0.0)
        data.qpos[model.jnt_qposadr[model.body_jntadr[int(target)]] + 2] += 0.10
        mujoco.mj_forward(model, data)
        return GraspOutcome(True, "ok", 0.1, (), 0.0, 0.0, 0.0)

    monkeypatch.setattr(clutter_trial, "grasp_loop", loop)
    monkeypatch.setattr(clutter_trial, "unchanged_around", judge)
    monkeypatch.setattr(clutter_trial.hand_mod, "execute_grasp", hand)
    monkeypatch.setattr(
        clutter_trial,
        "_held",
        lambda model, data, h, bodies, z0: [i for i, b in bodies.items() if data.xipos[b, 2] - z0[i] >= 0.05],
    )
    recs = [r.record for r in run_clutter(_cfg(max_reorientations=0))]
    assert [r["outcome"] for r in recs[:2]] == ["missed", "success"] and len(recs) >= 3
    assert len(given[1]) == 1  # the failure, right after it
    failed_pose = given[1][0]
    assert len(judged) >= 1
    np.testing.assert_array_equal(judged[0][0], failed_pose)
    assert judged[0][1] is first_views[2]  # judged on the third round's start view, the one its loop saw
    if same:
        assert len(given[2]) == 1
        np.testing.assert_array_equal(given[2][0], failed_pose)
    else:
        assert given[2] == []
    given.clear()
    judged.clear()
    executed.clear()
    run_clutter(_cfg(max_reorientations=0, remember_failures=False))
    assert len(given[1]) == 1 and given[2] == [] and judged == []


def test_no_grasp_after_the_realignments_ends_the_trial(monkeypatch: pytest.MonkeyPatch) -> None:
    real = clutter_trial.grasp_loop
    seen = []

    def nothing(view, camera, gripper, **kw):  # type: ignore[no-untyped-def]
        res = real(view, camera, gripper, **kw)
        seen.append(kw["max_reorientations"])
        return LoopResult(None, None, res.views, res.reorientations)

    monkeypatch.setattr(clutter_trial, "grasp_loop", nothing)
    recs = [r.record for r in run_clutter(_cfg(max_reorientations=2))]
    assert seen == [2] and len(recs) == 1
    r = recs[0]
    assert r["outcome"] == "no_grasp" and not r["executed"] and r["trial_end"] == "no_grasp"
    assert r["removed_total"] == 0 and r["remaining_after_trial"] == r["placed"]


def test_empty_workspace_ends_the_trial_as_cleared(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every executed grasp lifts its target (a scripted hand that carries it 10 cm up): the loop must stop
    exactly when nothing is left, with every placed object removed."""

    def lift(model, data, handles, T, opening, target, **kw):  # type: ignore[no-untyped-def]
        import mujoco

        body = int(target)
        jnt = model.body_jntadr[body]
        adr = model.jnt_qposadr[jnt]
        data.qpos[adr + 2] += 0.10
        mujoco.mj_forward(model, data)
        return GraspOutcome(True, "ok", 0.1, (), 0.0, 0.0, 0.0)

    monkeypatch.setattr(clutter_trial.hand_mod, "execute_grasp", lift)
    monkeypatch.setattr(
        clutter_trial,
        "_held",
        lambda model, data, h, bodies, z0: [i for i, b in bodies.items() if data.xipos[b, 2] - z0[i] >= 0.05],
    )
    recs = [r.record for r in run_clutter(_cfg())]
    placed = recs[0]["placed"]
    assert recs[-1]["trial_end"] == "cleared"
    assert recs[-1]["removed_total"] + sum(len(r["left_workspace"]) for r in recs) == placed
    assert len(recs) <= placed


@pytest.mark.skipif(not VGN.is_dir(), reason="the benchmark's training objects are not in ../shared")
def test_benchmark_training_objects_load_and_pile_up() -> None:
    oset = resolve_object_set(str(VGN / "pile" / "train"))
    assert oset.kind == "folder" and len(oset.members) == 303
    rng = np.random.default_rng(2)
    items = oset.draw(rng, 3, (0.8, 1.0))
    scene = build_clutter_scene("pile", items, rng)
    assert len(scene.placed) >= 1
    for it in items:
        assert it.mass > 0 and it.parts and it.visual is not None


def test_clutter_summary_counts_gsr_and_dr_from_the_records() -> None:
    from graspalign.evaluation.clutter import ClutterConfig, summarize_clutter

    cfg = ClutterConfig(scene="pile", objects="a-l", trials=3)

    def rec(task: int, rnd: int, **kw: object) -> dict:
        return {
            "task": f"t{task}",
            "task_index": task,
            "attempt": rnd,
            "round": rnd,
            "object_set": "a-l",
            "object": "a",
            "executed": True,
            "success": True,
            "outcome": "success",
            "last": False,
            "placed": 3,
            "hit": [],
            **kw,
        }

    recs = [
        rec(0, 0),
        rec(0, 1),
        rec(0, 2, last=True, removed_total=3, trial_end="cleared"),
        rec(1, 0),
        rec(1, 1, success=False, reason="collision_on_approach", hit=["neighbour:b"], toppled=[]),
        # a slipped target that lands on its side stays "slipped"; a neighbour that tips makes "toppled"
        rec(2, 0, success=False, reason="slipped", toppled=["a"], toppled_target=True),
        rec(
            2,
            1,
            success=False,
            reason="empty_grasp",
            toppled=["c"],
            toppled_target=False,
            last=True,
            removed_total=0,
            trial_end="failures",
            placed=2,
        ),
        rec(
            1,
            2,
            executed=False,
            success=False,
            outcome="no_grasp",
            last=True,
            removed_total=1,
            trial_end="no_grasp",
            placed=4,
        ),
    ]
    s = summarize_clutter(cfg, recs)
    assert (s["gsr"]["successes"], s["gsr"]["attempts"]) == (4, 7)
    assert (s["dr"]["removed"], s["dr"]["placed"]) == (4, 9)
    assert s["failures"] == {"collision": 1, "no_grasp": 1, "slipped": 1, "toppled": 1}
    assert s["collision_hits"] == {"neighbour:b": 1}
    assert s["trial_ends"] == {"cleared": 1, "failures": 1, "no_grasp": 1}
    assert s["per_object_set"]["a-l"]["gsr"]["attempts"] == 7
    assert s["gsr"]["ci95"][0] < 4 / 7 < s["gsr"]["ci95"][1]


def test_clutter_evaluation_writes_rounds_summary_report_and_resumes(tmp_path: Path) -> None:
    from graspalign.evaluation import evaluate
    from graspalign.evaluation.clutter import ClutterConfig

    cfg = ClutterConfig(
        scene="packed", objects=BLOCKS, trials=2, objects_per_scene=2, render_backend="raycast", keep_images=1, seed=1
    )
    a = tmp_path / "a"
    s = evaluate(cfg, a, backend="inline", progress=False)
    recs = [json.loads(x) for x in (a / "trials.jsonl").read_text().splitlines()]
    assert s["protocol"] == "clutter-removal" and s["tasks"]["completed"] == 2
    assert s["gsr"]["attempts"] == sum(r["executed"] for r in recs)
    assert s["dr"]["placed"] == sum(r["placed"] for r in recs if r["last"])
    md = (a / "report.md").read_text()
    assert "Failure taxonomy" in md and "| `a` | packed |" in md
    # a kill after the first trial: the second is re-run, the summary is the same
    first = [line for line in (a / "trials.jsonl").read_text().splitlines() if '"task_index": 0' in line]
    b = tmp_path / "b"
    b.mkdir()
    (b / "trials.jsonl").write_text("\n".join(first) + "\n")
    (b / "config.json").write_text((a / "config.json").read_text())
    evaluate(cfg, b, backend="inline", resume=True, progress=False, report=False)
    assert (b / "summary.json").read_bytes() == (a / "summary.json").read_bytes()


def test_a_view_without_valid_depth_ends_the_round_as_no_grasp(monkeypatch: pytest.MonkeyPatch) -> None:
    from graspalign.errors import InputError

    def blind(view, camera, gripper, **kw):  # type: ignore[no-untyped-def]
        view(np.eye(4))
        raise InputError("depth image has no valid pixel (all zero, NaN, inf or negative)")

    monkeypatch.setattr(clutter_trial, "grasp_loop", blind)
    recs = [r.record for r in run_clutter(_cfg())]
    assert len(recs) == 1
    assert (recs[0]["outcome"], recs[0]["reason"], recs[0]["trial_end"]) == (
        "no_grasp",
        "view_without_depth",
        "no_grasp",
    )
    assert recs[0]["views_rendered"] == 1 and not recs[0]["executed"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--protocol", "clutter-removal", "--objects", "a-l"], "needs --scene"),
        (["--protocol", "clutter-removal", "--scene", "pile", "--setup", "3", "--objects", "a-l"], "--setup"),
        (["--protocol", "clutter-removal", "--scene", "pile", "--objects", "/no/such/folder"], "does not exist"),
        (["--objects", "a-f"], "--setup is required"),
        (["--setup", "1", "--objects", "a", "--max-pushes", "2"], "--max-pushes belongs to --protocol clutter-removal"),
    ],
)
def test_evaluate_cli_rejects_mixed_or_missing_protocol_options(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from graspalign.evaluation.cli import main

    assert main(["evaluate", *argv, "--trials", "1", "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err


def test_picture_trial_montages_the_same_scene_as_the_evaluations_trial(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from graspalign.evaluation import clutter_report
    from graspalign.evaluation.clutter import ClutterConfig, execute_clutter_task, make_clutter_tasks

    cfg = ClutterConfig(scene="packed", objects=BLOCKS, trials=3, objects_per_scene=2, render_backend="raycast", seed=1)
    out = clutter_report.picture_trial(cfg, 1, tmp_path / "m.png")
    assert out is not None and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    seen: list[dict] = []
    real = clutter_report.plot_trial_montage

    def spy(run_dir: Path, path: Path) -> Path | None:
        seen.extend(json.loads(x) for x in (run_dir / "trials.jsonl").read_text().splitlines())
        assert len(list((run_dir / "views").glob("*.png"))) == sum(len(r["views"]) for r in seen)  # every view
        return real(run_dir, path)

    monkeypatch.setattr(clutter_report, "plot_trial_montage", spy)
    clutter_report.picture_trial(cfg, 1, tmp_path / "m2.png")
    # trial 1 of the whole evaluation: the same seed, scene and rounds
    recs = execute_clutter_task(cfg, make_clutter_tasks(cfg)[1]).records
    assert [(r["seed"], r["placed_objects"], r["outcome"]) for r in seen] == [
        (r["seed"], r["placed_objects"], r["outcome"]) for r in recs
    ]
