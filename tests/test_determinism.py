"""Determinism: the same inputs and seed give byte-identical JSON.

* ``graspalign detect/realign --no-timing``: stdout and ``--out`` files (JSON and overlay PNG) are identical
  across runs in one process and in a fresh interpreter with another hash seed; without the flag the
  documents differ at most in ``timing_ms``.
* ``graspalign evaluate`` with sensor faults (noise x2, 10 % dropout, focal error, hand-eye pose error):
  ``summary.json`` is identical in-process and with two worker processes, the faults are recorded in
  ``config.json``, and a fault-free configuration writes exactly the fields it wrote before the fault flags
  existed (so older evaluation directories still resume). Worker-count determinism without faults is in
  ``tests/sim/test_evaluation_run.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspalign.camera import Camera
from graspalign.cli import build_parser, main
from graspalign.synthetic import DepthNoise, demo_scenes, render

KINECT = Camera.from_fov(640, 480, 57.0)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Kinect-noise renderings of the demo's clutter (grasps) and lying prism (a realignment), as .npy."""
    d = tmp_path_factory.mktemp("scenes")
    out = {}
    for i, name in enumerate(("clutter", "lying_prism")):
        scene, pose = demo_scenes(KINECT)[name]
        np.save(d / f"{name}.npy", render(scene, KINECT, pose, noise=DepthNoise(), rng=np.random.default_rng(i)).depth)
        out[name] = d / f"{name}.npy"
    return out


def _stdout(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    rc = main(argv)
    out = capsys.readouterr().out
    assert rc == 0
    return out


@pytest.mark.parametrize("mode", ["detect", "realign"])
def test_no_timing_output_is_byte_identical_across_runs(
    scenes: dict[str, Path], capsys: pytest.CaptureFixture[str], mode: str
) -> None:
    argv = [mode, "-q", "--no-timing", str(scenes["clutter"]), str(scenes["lying_prism"])]
    first, second = _stdout(argv, capsys), _stdout(argv, capsys)
    assert first == second
    docs = [json.loads(line) for line in first.splitlines()]
    assert len(docs) == 2 and all("timing_ms" not in d for d in docs)
    # Not vacuous: grasps on the clutter (detect), a realignment facing one of the prism's slanted sides.
    assert docs[0]["grasps"] if mode == "detect" else docs[1]["realignment"] is not None


def test_without_no_timing_documents_differ_only_in_timing(
    scenes: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    quiet = json.loads(_stdout(["detect", "-q", "--no-timing", str(scenes["clutter"])], capsys))
    timed = json.loads(_stdout(["detect", "-q", str(scenes["clutter"])], capsys))
    assert timed["timing_ms"]["total"] > 0
    del timed["timing_ms"]
    assert timed == quiet
    assert list(quiet) == ["schema", "source", "image", "target", "grasps", "realignment", "workspace"]


def test_no_timing_out_files_and_overlays_are_byte_identical(
    scenes: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        _stdout(["detect", "-q", "--no-timing", str(scenes["clutter"]), "--out", str(out), "--overlay"], capsys)
        runs.append({p.name: p.read_bytes() for p in sorted(out.iterdir())})
    assert sorted(runs[0]) == ["clutter.json", "clutter.png"]
    assert runs[0] == runs[1]


def test_no_timing_output_is_identical_in_a_fresh_interpreter_with_another_hash_seed(
    scenes: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["detect", "-q", "--no-timing", str(scenes["clutter"])]
    here = _stdout(argv, capsys)
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    r = subprocess.run(
        [sys.executable, "-m", "graspalign.cli", *argv], capture_output=True, text=True, env=env, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout == here


def test_no_timing_is_documented_in_help() -> None:
    sub = build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    for mode in ("detect", "realign"):
        text = sub[mode].format_help()
        assert "--no-timing" in text and "byte-identical" in " ".join(text.split())


# ------------------------------------------------------------------------------------------ evaluation
FAULTS = {"noise_scale": 2.0, "dropout": 0.1, "focal_error": -0.05, "pose_error_deg": 2.0, "pose_error_mm": 5.0}


def test_fault_free_configuration_writes_the_fields_it_wrote_before_the_fault_flags() -> None:
    from graspalign.evaluation import EvalConfig

    explicit = EvalConfig(
        setup=2,
        objects="a-f",
        trials=3,
        noise_scale=1.0,
        dropout=None,
        holes=0.0,
        hole_radius_px=6.0,
        focal_error=0.0,
        pose_error_deg=0.0,
        pose_error_mm=0.0,
    )
    keys = [
        "setup",
        "objects",
        "trials",
        "max_reorientations",
        "seed",
        "gripper",
        "noise",
        "render_backend",
        "keep_images",
    ]  # config.json of evaluations made before the fault flags (commit aa8e11d)
    assert list(explicit.to_dict()) == keys
    assert explicit == EvalConfig(setup=2, objects="a-f", trials=3) and explicit.faults() == {}


def test_fault_flags_reach_the_simulated_sensor_and_the_detector() -> None:
    from graspalign.evaluation import EvalConfig, make_tasks
    from graspalign.evaluation.protocol import run_config

    pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")
    cfg = EvalConfig(setup=1, objects="a", trials=1, **FAULTS)
    rc = run_config(cfg, make_tasks(cfg)[0])
    assert (rc.noise.scale, rc.noise.dropout, rc.focal_error) == (2.0, 0.1, -0.05)
    assert (rc.pose_error_deg, rc.pose_error_m) == (2.0, 0.005)  # millimetres at the CLI, metres in the trial
    from graspalign.sim.kinect import KinectNoise

    default = run_config(EvalConfig(setup=1, objects="a", trials=1), make_tasks(cfg)[0])
    assert default.noise == KinectNoise()  # the Kinect model as before the fault flags
    assert (default.focal_error, default.pose_error_deg, default.pose_error_m) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("flags", "problem"),
    [
        (["--dropout", "1.5"], "--dropout"),
        (["--noise-scale", "-1"], "--noise-scale"),
        (["--pose-error-mm", "nan"], "--pose-error-mm"),
        (["--focal-error", "-1"], "focal_error"),
        (["--noise", "off", "--noise-scale", "2"], "noise"),
        (["--holes", "1.5"], "--holes"),
        (["--holes", "1"], "holes"),
        (["--holes", "abc"], "--holes"),
        (["--holes", "0.1", "--hole-radius", "-1"], "--hole-radius"),
        (["--holes", "0.1", "--hole-radius", "0"], "hole_radius_px"),
        (["--hole-radius", "12"], "hole_radius_px"),
        (["--noise", "off", "--holes", "0.1"], "holes"),
    ],
)
def test_invalid_fault_flags_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], problem: str
) -> None:
    rc = main(["evaluate", "--setup", "1", "--objects", "a", "--trials", "1", "--out", str(tmp_path), *flags])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and problem in err[0], err
    assert not (tmp_path / "trials.jsonl").exists()


@pytest.fixture(scope="module")
def fault_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Setup 1, objects a and c, 2 trials, every fault on: in-process and with two worker processes."""
    pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")
    from graspalign.evaluation import EvalConfig, evaluate

    cfg = EvalConfig(setup=1, objects="a,c", trials=2, seed=5, keep_images=0, **FAULTS)
    out = {}
    for name, backend, workers in (("inline", "inline", None), ("two_workers", "process", 2)):
        d = tmp_path_factory.mktemp(name)
        evaluate(cfg, d, backend=backend, workers=workers, progress=False, report=False)
        out[name] = d
    return out


def _records(d: Path) -> list[dict]:
    recs = [json.loads(x) for x in (d / "trials.jsonl").read_text().splitlines()]
    for r in recs:
        r.pop("timing_s")  # wall clock
        for v in r["views"]:
            v.pop("detect_ms")
    return sorted(recs, key=lambda r: (r["task_index"], r["attempt"]))


def test_summary_with_sensor_faults_is_byte_identical_in_process_and_with_two_workers(
    fault_runs: dict[str, Path],
) -> None:
    a, b = fault_runs["inline"], fault_runs["two_workers"]
    assert (a / "summary.json").read_bytes() == (b / "summary.json").read_bytes()
    assert _records(a) == _records(b)
    assert all(r["reason"] != "error" for r in _records(a)), [r.get("error") for r in _records(a)]


def test_sensor_faults_are_recorded_in_config_json(fault_runs: dict[str, Path]) -> None:
    cfg = json.loads((fault_runs["inline"] / "config.json").read_text())
    assert {k: cfg[k] for k in FAULTS} == FAULTS


def test_evaluate_command_fault_flags_reach_config_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("mujoco", reason="the simulation needs the [sim] extra")
    flags = ["--noise-scale", "2", "--dropout", "0.1", "--focal-error", "-0.05", "--pose-error-deg", "2"]
    argv = ["evaluate", "--setup", "1", "--objects", "a", "--trials", "1", "--backend", "inline", "-q"]
    rc = main([*argv, *flags, "--pose-error-mm", "5", "--keep-images", "0", "--out", str(tmp_path)])
    assert rc == 0, capsys.readouterr().err
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert {k: cfg[k] for k in FAULTS} == FAULTS
