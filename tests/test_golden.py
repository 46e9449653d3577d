"""The golden runs (``tests/golden/recipe.py``): every output bit for bit as recorded in ``tests/golden/*.json``.

A refactor must leave every run identical; a change of results regenerates the files
(``python -m tests.golden.regenerate``) in a commit that says why. The compiled kernels and the numpy paths
are bit-identical by design, so the same records hold for both: the runs are compared here with the
kernels as imported, and once more in a fresh interpreter with ``GRASPALIGN_NO_C=1``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from golden.recipe import RUNS, Run, execute, first_difference, golden_file, real_data_missing

from graspalign import _native

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def recorded() -> dict[Path, dict]:
    return {p: json.loads(p.read_text()) for p in {golden_file(r) for r in RUNS}}


def test_the_recipe_covers_the_listed_cases() -> None:
    entries = {r.entry for r in RUNS}
    assert entries == {"detect", "realign_detection", "realign", "loop"}
    assert 60 <= sum(not r.real for r in RUNS) <= 110
    assert any(r.config.downsample < 1 for r in RUNS) and any(not r.config.silhouette_fallback for r in RUNS)
    assert any(dict(r.options).get("roi") for r in RUNS) and any(dict(r.options).get("mask") for r in RUNS)


@pytest.mark.parametrize("run", RUNS, ids=[r.name for r in RUNS])
def test_golden_run_is_bit_identical(run: Run, recorded: dict[Path, dict]) -> None:
    why = real_data_missing(run)
    if why:
        pytest.skip(why)
    records = recorded[golden_file(run)]
    assert run.name in records, f"{run.name} is not recorded: python -m tests.golden.regenerate"
    expected = records[run.name]
    got = json.loads(json.dumps(execute(run)))  # the recorded form: lists, Python floats
    diff = first_difference(expected, got)
    assert diff is None, f"{run.name}: {diff}"


def test_golden_runs_are_bit_identical_without_the_kernels() -> None:
    if _native.disabled():
        pytest.skip("GRASPALIGN_NO_C is set: the comparison above already ran the numpy paths")
    env = dict(os.environ, GRASPALIGN_NO_C="1")
    proc = subprocess.run(
        [sys.executable, "-m", "tests.golden.regenerate", "--check"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    ran = sum(real_data_missing(r) is None for r in RUNS)
    assert f"{ran}/{ran} golden runs bit-identical" in proc.stdout, proc.stdout[-4000:]
