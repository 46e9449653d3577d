"""Rewrite the golden outputs from the recipe: ``python -m tests.golden.regenerate`` (from the repository root).

Use it only in a commit whose message says why the results changed. Real-frame runs whose shared data is
absent keep their recorded outputs. ``--check`` compares instead of writing (exit status 1 and the first
differing field of every differing run), which ``tests/test_golden.py`` runs with ``GRASPALIGN_NO_C=1``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make ``tests.golden`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.golden.recipe import RUNS, execute, first_difference, golden_file, real_data_missing


def load(path: Path) -> dict[str, Any]:
    """The recorded outputs of one golden file by run name (empty when the file does not exist)."""
    return json.loads(path.read_text()) if path.is_file() else {}


def dump(records: dict[str, Any]) -> str:
    """One run per line, floats as ``repr`` (exact round trip)."""
    lines = [f"{json.dumps(k)}: {json.dumps(v, separators=(',', ':'))}" for k, v in records.items()]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def check() -> int:
    """Compare every run that can run here with its recorded output; 0 when all are bit-identical."""
    recorded: dict[Path, dict[str, Any]] = {}
    bad = ran = 0
    for run in RUNS:
        if real_data_missing(run):
            continue
        path = golden_file(run)
        if path not in recorded:
            recorded[path] = load(path)
        ran += 1
        if run.name not in recorded[path]:
            print(f"{run.name}: not recorded")
            bad += 1
            continue
        got = json.loads(json.dumps(execute(run)))
        diff = first_difference(recorded[path][run.name], got)
        if diff:
            print(f"{run.name}: {diff}")
            bad += 1
    print(f"{ran - bad}/{ran} golden runs bit-identical")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    if "--check" in (sys.argv[1:] if argv is None else argv):
        return check()
    files: dict[Path, dict[str, Any]] = {}
    kept = 0
    for run in RUNS:
        path = golden_file(run)
        if path not in files:
            files[path] = {}
        if real_data_missing(run):
            old = load(path)
            if run.name in old:
                files[path][run.name] = old[run.name]
                kept += 1
            continue
        files[path][run.name] = execute(run)
    for path, records in files.items():
        path.write_text(dump(records))
        print(f"{path.name}: {len(records)} runs")
    if kept:
        print(f"{kept} real-frame runs kept from the old files (shared data absent)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
