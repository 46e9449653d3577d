"""A small real evaluation end to end in the MuJoCo simulation: worker counts, SIGKILL + resume, Ray.

Setup 1 with objects a and c, 2 trials each: 4 physics runs of about 0.2-1 s.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest

pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")

from graspalign.evaluation import EvalConfig, evaluate, make_tasks

CFG = EvalConfig(setup=1, objects="a,c", trials=2, seed=3)
TASK_IDS = sorted(t.task_id for t in make_tasks(CFG))


def _records(d: Path) -> list[dict]:
    return [json.loads(x) for x in (d / "trials.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """The same evaluation with 1 and with 2 worker processes."""
    out = {}
    for w in (1, 2):
        d = tmp_path_factory.mktemp(f"w{w}")
        evaluate(CFG, d, workers=w, backend="process", progress=False)
        out[w] = d
    return out


def test_summary_is_byte_identical_with_one_and_two_workers(runs: dict[int, Path]) -> None:
    assert (runs[1] / "summary.json").read_bytes() == (runs[2] / "summary.json").read_bytes()


def test_every_object_attempt_is_one_record_and_the_summary_counts_them(runs: dict[int, Path]) -> None:
    recs = _records(runs[2])
    assert sorted(r["task"] for r in recs) == TASK_IDS
    assert sorted(r["object"] for r in recs) == ["a", "a", "c", "c"]
    assert all(r["reason"] != "error" for r in recs), [r.get("error") for r in recs]
    summary = json.loads((runs[2] / "summary.json").read_text())
    for k in "ac":
        mine = [r for r in recs if r["object"] == k]
        assert summary["per_object"][k]["successes"] == sum(r["success"] for r in mine)
        assert summary["per_object"][k]["attempts"] == 2
    # Same seeds, same physics: the two runs agree record by record (wall times aside).
    by_task = {r["task"]: r for r in _records(runs[1])}
    for r in recs:
        assert (r["success"], r["reason"], r["grasp"]) == (
            by_task[r["task"]]["success"],
            by_task[r["task"]]["reason"],
            by_task[r["task"]]["grasp"],
        )


def test_report_has_table_1_and_the_plots(runs: dict[int, Path]) -> None:
    d = runs[1]
    md = (d / "report.md").read_text()
    assert "| Setup | a | b | c | d | e | f | total |" in md
    assert "| Setup 1 (paper) | 90 % | 60 % | 100 % | 90 % | 100 % | 100 % | 95 % |" in md  # a, c: (90+100)/2
    n_ok = sum(r["success"] for r in _records(d) if r["object"] == "a")
    assert f"| Setup 1 (ours) | {n_ok}/2 " in md
    for png in ("success_rates.png", "views_montage.png"):
        img = cv2.imread(str(d / png))
        assert img is not None and min(img.shape[:2]) > 200, png
    # keep_images=6 > 4 tasks: every task's views were kept (overview + at least one close view each)
    views = sorted(p.name for p in (d / "views").glob("*.png"))
    assert {v.split("_")[1] for v in views} == set(TASK_IDS)
    assert len(views) >= 8


def test_sigkill_mid_run_then_resume_matches_an_uninterrupted_run(runs: dict[int, Path], tmp_path: Path) -> None:
    d = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "graspalign.evaluation.cli",
        "evaluate",
        "--setup",
        "1",
        "--objects",
        "a,c",
        "--trials",
        "2",
        "--seed",
        "3",
        "--backend",
        "inline",
        "-q",
        "--out",
        str(d),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    journal = d / "trials.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if journal.exists() and journal.stat().st_size > 0:
            break
        time.sleep(0.005)
    assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
    os.killpg(proc.pid, signal.SIGKILL)  # the group we started: the runner and anything it spawned
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    n_before = len(journal.read_bytes().splitlines())
    assert 1 <= n_before < 4  # killed mid-run
    assert not (d / "summary.json").exists()

    evaluate(CFG, d, backend="inline", resume=True, progress=False)
    assert sorted(r["task"] for r in _records(d)) == TASK_IDS  # nothing lost, nothing run twice
    assert (d / "summary.json").read_bytes() == (runs[1] / "summary.json").read_bytes()


def test_ray_backend_gives_the_same_summary_as_the_local_runner(runs: dict[int, Path], tmp_path: Path) -> None:
    ray = pytest.importorskip("ray", reason="Ray is not installed (optional extra graspalign[ray])")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        evaluate(CFG, tmp_path, backend="ray", progress=False, report=False)
    finally:
        ray.shutdown()
    assert (tmp_path / "summary.json").read_bytes() == (runs[1] / "summary.json").read_bytes()
