"""Evaluation protocol, summary, runners, resume and report, with a fast stand-in for the physics trial.

The stand-in task functions are module-level so that spawned worker processes can import them; their
outcome is a fixed function of the task seed, which gives the ground truth the summaries must match.
Real physics runs are in tests/sim/test_evaluation_run.py.
"""

from __future__ import annotations

import json
import os
import random
from pathlib import Path

import cv2
import pytest

from graspalign.errors import InputError
from graspalign.evaluation import EvalConfig, evaluate, make_tasks, summarize, task_seed, wilson_interval
from graspalign.evaluation.cli import main as cli_main
from graspalign.evaluation.protocol import Task, TaskResult
from graspalign.evaluation.report import write_report
from graspalign.evaluation.runner import load_journal
from graspalign.evaluation.summary import Z95, write_json

# ------------------------------------------------------------------------------------------ stand-in trials
CALLS: list[str] = []  # task ids run in this process (inline backend)


def fake_outcome(seed: int, key: str) -> tuple[bool, str, int]:
    """Success, reason and reorientations of one object attempt, from the task seed alone."""
    v = (seed >> 7) + ord(key)
    ok = v % 3 != 0
    return ok, "ok" if ok else ("no_grasp", "slipped")[v % 2], v % 2


def fake_task(cfg: EvalConfig, task: Task) -> TaskResult:
    CALLS.append(task.task_id)
    recs = []
    for i, key in enumerate(task.objects):
        ok, reason, reor = fake_outcome(task.seed, key)
        recs.append(
            {
                "task": task.task_id,
                "task_index": task.index,
                "trial": task.trial,
                "attempt": i,
                "setup": task.setup,
                "seed": task.seed,
                "object": key,
                "success": ok,
                "reason": reason,
                "reorientations": reor,
                "timing_s": {"total": 0.01},
                "render_backend": "fake",
            }
        )
    return TaskResult(task.task_id, tuple(recs))


def raising_task(cfg: EvalConfig, task: Task) -> TaskResult:
    if task.task_id == "s1-b-t0001":
        raise ValueError("injected failure")
    return fake_task(cfg, task)


def dying_task(cfg: EvalConfig, task: Task) -> TaskResult:
    if task.task_id == "s1-b-t0001":
        os._exit(3)  # a worker that dies (as on a segfault), not an exception
    return fake_task(cfg, task)


def _expected(cfg: EvalConfig) -> dict[str, tuple[int, int]]:
    """Per object (successes, attempts) straight from the stand-in's rule."""
    out: dict[str, list[int]] = {}
    for t in make_tasks(cfg):
        for k in t.objects:
            s = out.setdefault(k, [0, 0])
            s[0] += fake_outcome(t.seed, k)[0]
            s[1] += 1
    return {k: (a, b) for k, (a, b) in out.items()}


def _lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


CFG1 = EvalConfig(setup=1, objects="a-c", trials=3, seed=7)


# ------------------------------------------------------------------------------------------------- Wilson
@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (9, 10, 0.596, 0.982),
        (0, 10, 0.0, 0.278),
        (10, 10, 0.722, 1.0),
        (7, 10, 0.397, 0.892),
        (1, 2, 0.095, 0.905),
    ],
)
def test_wilson_interval_matches_published_values(k: int, n: int, lo: float, hi: float) -> None:
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=6e-4)


@pytest.mark.parametrize(("k", "n"), [(3, 10), (9, 10), (17, 60)])
def test_wilson_bounds_solve_the_score_equation(k: int, n: int) -> None:
    # By definition each bound p satisfies n (k/n - p)^2 = z^2 p (1 - p).
    for p in wilson_interval(k, n):
        assert n * (k / n - p) ** 2 == pytest.approx(Z95**2 * p * (1 - p), rel=1e-9)


def test_wilson_without_attempts_is_uninformative_and_bad_counts_raise() -> None:
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


# ------------------------------------------------------------------------------------------ tasks, seeds
def test_setup1_runs_each_object_alone_trials_times() -> None:
    tasks = make_tasks(CFG1)
    assert len(tasks) == 9
    assert [t.objects for t in tasks[:3]] == [("a",), ("b",), ("c",)]  # trial-major: objects interleaved
    for k in "abc":
        assert sorted(t.trial for t in tasks if t.objects == (k,)) == [0, 1, 2]
    assert len({t.task_id for t in tasks}) == 9
    assert [t.keep_images for t in tasks] == [True] * 6 + [False] * 3


def test_setups_2_and_3_put_all_objects_into_each_run() -> None:
    for setup in (2, 3):
        tasks = make_tasks(EvalConfig(setup=setup, objects="a-f", trials=4))
        assert len(tasks) == 4
        assert all(t.objects == tuple("abcdef") for t in tasks)


def test_task_seeds_are_deterministic_distinct_and_independent_of_other_objects() -> None:
    seeds = [t.seed for t in make_tasks(CFG1)]
    assert seeds == [t.seed for t in make_tasks(EvalConfig(setup=1, objects="a-c", trials=3, seed=7))]
    assert len(set(seeds)) == len(seeds)
    # Object a's trial 2 has the same seed whatever else the evaluation runs ...
    wide = {t.task_id: t.seed for t in make_tasks(EvalConfig(setup=1, objects="a-f", trials=5, seed=7))}
    assert wide["s1-a-t0002"] == task_seed(7, 1, ("a",), 2) == make_tasks(CFG1)[6].seed
    # ... and differs with the master seed and the setup.
    assert task_seed(8, 1, ("a",), 2) != task_seed(7, 1, ("a",), 2) != task_seed(7, 2, ("a",), 2)
    assert all(0 <= s < 2**63 for s in seeds)


def test_bad_configurations_raise_input_error() -> None:
    for kw in (
        {"setup": 4},
        {"trials": 0},
        {"objects": "z"},
        {"objects": "a,a"},
        {"seed": -1},
        {"render_backend": "vulkan"},
    ):
        args = {"setup": 1, "objects": "a", "trials": 1, **kw}
        with pytest.raises(InputError):
            EvalConfig(**args)


@pytest.mark.parametrize(
    ("kw", "problem"),
    [
        ({"holes": 1.0}, r"holes is the fraction of the image lost in holes, in \[0, 1\), got 1.0"),
        ({"holes": -0.01}, "holes is the fraction"),
        ({"holes": float("nan")}, "holes must be a finite number"),
        ({"holes": True}, "holes must be a finite number"),
        ({"holes": 0.05, "hole_radius_px": 0.0}, "hole_radius_px is a blob radius in pixels and must be > 0"),
        ({"holes": 0.05, "hole_radius_px": -2.0}, "hole_radius_px is a blob radius"),
        ({"hole_radius_px": 12.0}, "it needs holes > 0"),
        ({"holes": 0.05, "noise": False}, "need noise on"),
    ],
)
def test_bad_hole_faults_raise_input_error_naming_the_field(kw: dict, problem: str) -> None:
    with pytest.raises(InputError, match=problem):
        EvalConfig(setup=1, objects="a", trials=1, **kw)


def test_holes_are_recorded_only_when_set_so_older_evaluations_resume(tmp_path: Path) -> None:
    # config.json keys of evaluations made before the holes fault (here with the dropout fault of that time).
    old_keys = [
        "setup",
        "objects",
        "trials",
        "max_reorientations",
        "seed",
        "gripper",
        "noise",
        "render_backend",
        "keep_images",
        "dropout",
    ]
    old = EvalConfig(setup=1, objects="a-c", trials=3, seed=7, dropout=0.1)
    assert list(old.to_dict()) == old_keys and old.faults() == {"dropout": 0.1}
    assert old == EvalConfig(setup=1, objects="a-c", trials=3, seed=7, dropout=0.1, holes=0.0, hole_radius_px=6.0)
    evaluate(old, tmp_path, backend="inline", task_fn=fake_task, progress=False, report=False)
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert not [k for k in cfg if "hole" in k]
    same = EvalConfig(setup=1, objects="a-c", trials=3, seed=7, dropout=0.1, holes=0.0)
    evaluate(same, tmp_path, backend="inline", task_fn=fake_task, progress=False, report=False, resume=True)
    holes = EvalConfig(setup=1, objects="a-c", trials=3, seed=7, dropout=0.1, holes=0.05)
    with pytest.raises(InputError, match=r"\(holes differ\)"):
        evaluate(holes, tmp_path, backend="inline", task_fn=fake_task, progress=False, report=False, resume=True)
    # Set, they are recorded (the radius only when not the default) and read back.
    assert holes.faults() == {"dropout": 0.1, "holes": 0.05} and "hole_radius_px" not in holes.to_dict()
    big = EvalConfig(setup=1, objects="a", trials=1, holes=0.05, hole_radius_px=12)
    assert big.faults() == {"holes": 0.05, "hole_radius_px": 12.0}
    assert EvalConfig.from_dict(json.loads(json.dumps(big.to_dict()))) == big


def test_hole_faults_reach_the_simulated_kinect() -> None:
    pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")
    from graspalign.evaluation.protocol import run_config
    from graspalign.sim.kinect import KinectNoise

    cfg = EvalConfig(setup=1, objects="a", trials=1, holes=0.05, hole_radius_px=12.0, dropout=0.02)
    rc = run_config(cfg, make_tasks(cfg)[0])
    assert rc.noise == KinectNoise(holes=0.05, hole_radius=12.0, dropout=0.02)
    plain = EvalConfig(setup=1, objects="a", trials=1)
    assert run_config(plain, make_tasks(plain)[0]).noise == KinectNoise()  # holes off: the model as before


# ------------------------------------------------------------------------------------------------ summary
def test_summary_counts_match_records_and_ignore_their_order() -> None:
    recs = [r for t in make_tasks(CFG1) for r in fake_task(CFG1, t).records]
    s = summarize(CFG1, recs)
    exp = _expected(CFG1)
    for k, (succ, att) in exp.items():
        st = s["per_object"][k]
        assert (st["successes"], st["attempts"]) == (succ, att)
        assert st["ci95"] == pytest.approx(wilson_interval(succ, att), abs=1e-6)
    tot_s, tot_n = sum(v[0] for v in exp.values()), sum(v[1] for v in exp.values())
    assert (s["overall"]["successes"], s["overall"]["attempts"]) == (tot_s, tot_n)
    assert sum(s["failures"].values()) == tot_n - tot_s
    assert sum(s["reorientations"].values()) == tot_n
    shuffled = recs[:]
    random.Random(3).shuffle(shuffled)
    assert json.dumps(summarize(CFG1, shuffled)) == json.dumps(s)


# ------------------------------------------------------------------------------------------------ runners
def test_summary_is_byte_identical_inline_and_with_two_worker_processes(tmp_path: Path) -> None:
    evaluate(CFG1, tmp_path / "inline", backend="inline", task_fn=fake_task, progress=False, report=False)
    evaluate(CFG1, tmp_path / "w2", backend="process", workers=2, task_fn=fake_task, progress=False, report=False)
    a, b = (tmp_path / d / "summary.json" for d in ("inline", "w2"))
    assert a.read_bytes() == b.read_bytes()
    ids = sorted(r["task"] for r in _lines(tmp_path / "w2" / "trials.jsonl"))
    assert ids == sorted(t.task_id for t in make_tasks(CFG1))


def test_a_raising_trial_becomes_an_error_record_with_traceback_and_the_run_goes_on(tmp_path: Path) -> None:
    s = evaluate(CFG1, tmp_path, backend="inline", task_fn=raising_task, progress=False, report=False)
    recs = _lines(tmp_path / "trials.jsonl")
    assert len(recs) == 9
    (err,) = [r for r in recs if r["reason"] == "error"]
    assert err["task"] == "s1-b-t0001" and err["object"] == "b" and err["success"] is False
    assert "Traceback" in err["error"] and "ValueError: injected failure" in err["error"]
    assert s["failures"]["error"] == 1
    succ, att = _expected(CFG1)["b"]
    assert s["per_object"]["b"]["attempts"] == att
    assert s["per_object"]["b"]["successes"] == succ - fake_outcome(make_tasks(CFG1)[4].seed, "b")[0]


def test_a_worker_that_dies_costs_only_its_task(tmp_path: Path) -> None:
    evaluate(CFG1, tmp_path, backend="process", workers=2, task_fn=dying_task, progress=False, report=False)
    recs = {r["task"]: r for r in _lines(tmp_path / "trials.jsonl")}
    assert sorted(recs) == sorted(t.task_id for t in make_tasks(CFG1))  # none lost, none duplicated
    assert recs["s1-b-t0001"]["reason"] == "error"
    assert "worker process died" in recs["s1-b-t0001"]["error"]
    for t in make_tasks(CFG1):
        if t.task_id != "s1-b-t0001":
            assert recs[t.task_id]["success"] == fake_outcome(t.seed, t.objects[0])[0]


# ------------------------------------------------------------------------------------------------- resume
def test_resume_runs_only_missing_tasks_and_drops_a_truncated_line(tmp_path: Path) -> None:
    full, part = tmp_path / "full", tmp_path / "part"
    evaluate(CFG1, full, backend="inline", task_fn=fake_task, progress=False, report=False)
    lines = (full / "trials.jsonl").read_text().splitlines(keepends=True)
    part.mkdir()
    (part / "config.json").write_bytes((full / "config.json").read_bytes())
    (part / "trials.jsonl").write_text("".join(lines[:4]) + lines[4][: len(lines[4]) // 2])  # killed mid-write
    CALLS.clear()
    evaluate(CFG1, part, backend="inline", task_fn=fake_task, progress=False, report=False, resume=True)
    done_before = {json.loads(x)["task"] for x in lines[:4]}
    assert sorted(CALLS) == sorted(t.task_id for t in make_tasks(CFG1) if t.task_id not in done_before)
    ids = [r["task"] for r in _lines(part / "trials.jsonl")]
    assert sorted(ids) == sorted(t.task_id for t in make_tasks(CFG1))
    assert (part / "summary.json").read_bytes() == (full / "summary.json").read_bytes()


def test_resume_reruns_a_task_whose_records_were_cut_short(tmp_path: Path) -> None:
    cfg = EvalConfig(setup=2, objects="a-c", trials=2, seed=1)
    d = tmp_path / "s2"
    evaluate(cfg, d, backend="inline", task_fn=fake_task, progress=False, report=False)
    ref = (d / "summary.json").read_bytes()
    lines = (d / "trials.jsonl").read_text().splitlines(keepends=True)
    assert len(lines) == 6
    (d / "trials.jsonl").write_text("".join(lines[:4]))  # task 1 has 1 of its 3 records
    CALLS.clear()
    evaluate(cfg, d, backend="inline", task_fn=fake_task, progress=False, report=False, resume=True)
    assert CALLS == [json.loads(lines[3])["task"]]
    assert len(_lines(d / "trials.jsonl")) == 6
    assert (d / "summary.json").read_bytes() == ref


def test_existing_evaluation_needs_resume_and_the_same_configuration(tmp_path: Path) -> None:
    evaluate(CFG1, tmp_path, backend="inline", task_fn=fake_task, progress=False, report=False)
    with pytest.raises(InputError, match="--resume"):
        evaluate(CFG1, tmp_path, backend="inline", task_fn=fake_task, progress=False, report=False)
    other = EvalConfig(setup=1, objects="a-c", trials=3, seed=8)
    with pytest.raises(InputError, match="seed"):
        evaluate(other, tmp_path, backend="inline", task_fn=fake_task, progress=False, report=False, resume=True)


def test_load_journal_rejects_a_corrupt_middle_line(tmp_path: Path) -> None:
    p = tmp_path / "trials.jsonl"
    p.write_text('{"task": "x", "task_records": 1}\nnot json\n{"task": "y", "task_records": 1}\n')
    with pytest.raises(InputError, match=":2:"):
        load_journal(p)


# ------------------------------------------------------------------------------------------------- report
def _fake_summary(d: Path, setup: int, objects: str, trials: int = 10) -> None:
    cfg = EvalConfig(setup=setup, objects=objects, trials=trials, seed=setup)
    d.mkdir(parents=True)
    write_json(d / "summary.json", summarize(cfg, [r for t in make_tasks(cfg) for r in fake_task(cfg, t).records]))


def test_report_combines_directories_into_the_papers_tables(tmp_path: Path) -> None:
    for name, setup, objs in (("s1af", 1, "a-f"), ("s2af", 2, "a-f"), ("s3af", 3, "a-f"), ("s1gl", 1, "g-l")):
        _fake_summary(tmp_path / name, setup, objs)
    md = write_report([tmp_path / n for n in ("s1af", "s2af", "s3af", "s1gl")], tmp_path / "rep").read_text()
    # The paper's rows (Table 1, Table 2), totals over all six objects.
    assert "| Setup 1 (paper) | 90 % | 60 % | 100 % | 90 % | 100 % | 100 % | 90 % |" in md
    assert "| Setup 2 (paper) | 90 % | 70 % | 70 % | 80 % | 100 % | 100 % | 85 % |" in md
    assert "| Setup 3 (paper) | 60 % | 50 % | 70 % | 50 % | 50 % | 70 % | 58 % |" in md
    assert "| Setup 1 (paper) | 60 % | 30 % | 60 % | 70 % | 50 % | 40 % | 52 % |" in md
    # Our row: counts from the stand-in's rule, rate, Wilson interval in percent.
    exp = _expected(EvalConfig(setup=2, objects="a-f", trials=10, seed=2))
    cells = []
    for k in "abcdef":
        s, n = exp[k]
        lo, hi = wilson_interval(s, n)
        cells.append(f"{s}/{n} {round(100 * s / n)} % ({100 * lo:.0f}–{100 * hi:.0f})")
    assert "| Setup 2 (ours) | " + " | ".join(cells) + " |" in md
    img = cv2.imread(str(tmp_path / "rep" / "success_rates.png"))
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 400


def test_report_refuses_one_cell_from_two_directories(tmp_path: Path) -> None:
    _fake_summary(tmp_path / "x", 1, "a,b", 2)
    _fake_summary(tmp_path / "y", 1, "b,c", 2)
    with pytest.raises(InputError, match="object b"):
        write_report([tmp_path / "x", tmp_path / "y"], tmp_path / "rep")


# ---------------------------------------------------------------------------------------------------- CLI
def test_cli_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["evaluate", "--setup", "1", "--objects", "z", "--trials", "1", "--out", str(tmp_path)]) == 2
    assert "unknown object" in capsys.readouterr().err
    assert cli_main(["evaluate-report", str(tmp_path / "missing")]) == 2
    with pytest.raises(SystemExit) as exc:
        cli_main(["evaluate", "--setup", "5", "--objects", "a", "--trials", "1", "--out", str(tmp_path)])
    assert exc.value.code == 2


def test_hole_flags_reach_config_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from graspalign.evaluation import runner

    real = runner.evaluate
    monkeypatch.setattr(runner, "evaluate", lambda cfg, out, **kw: real(cfg, out, **kw, task_fn=fake_task))
    argv = ["evaluate", "--setup", "1", "--objects", "a,b", "--trials", "2", "--backend", "inline", "-q"]
    rc = cli_main([*argv, "--holes", "0.05", "--hole-radius", "12", "--keep-images", "0", "--out", str(tmp_path)])
    assert rc == 0, capsys.readouterr().err
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert (cfg["holes"], cfg["hole_radius_px"]) == (0.05, 12.0)
    assert json.loads((tmp_path / "summary.json").read_text())["faults"] == {"holes": 0.05, "hole_radius_px": 12.0}


def once_dying_task(cfg: EvalConfig, task: Task) -> TaskResult:
    """Kills its worker process the first time it runs task s1-b-t0001 (marker file), then behaves."""
    marker = Path(os.environ["GRASPALIGN_TEST_MARKER"])
    if task.task_id == "s1-b-t0001" and not marker.exists():
        marker.touch()
        os._exit(3)  # the Ray worker is lost mid-task
    return fake_task(cfg, task)


def test_ray_retries_a_task_whose_worker_was_lost(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray", reason="Ray is not installed (optional extra graspalign[ray])")
    marker = tmp_path / "died-once"
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        # Workers must import this module (the task function is pickled by reference).
        runtime_env={
            "env_vars": {
                "GRASPALIGN_TEST_MARKER": str(marker),
                "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]),
            }
        },
    )
    try:
        s = evaluate(CFG1, tmp_path / "ray", backend="ray", task_fn=once_dying_task, progress=False, report=False)
    finally:
        ray.shutdown()
    assert marker.exists()  # the worker really died once
    recs = {r["task"]: r for r in _lines(tmp_path / "ray" / "trials.jsonl")}
    assert sorted(recs) == sorted(t.task_id for t in make_tasks(CFG1))  # none lost, none duplicated
    assert "error" not in s["failures"]  # the retry produced the real outcome
    for t in make_tasks(CFG1):
        assert recs[t.task_id]["success"] == fake_outcome(t.seed, t.objects[0])[0]
