"""Success rates with Wilson 95 % intervals, failure and reorientation counts of an evaluation.

:func:`summarize` is a pure function of the configuration and the per-attempt records; it sorts the
records by (task index, attempt) and leaves out every wall-clock time, so ``summary.json`` is
byte-identical for the same seed whatever the worker count, backend or number of resumes.
:func:`timing_summary` collects those wall times for ``timing.json`` (not deterministic).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections import Counter
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .protocol import EvalConfig

__all__ = ["SCHEMA", "Z95", "rate_stats", "summarize", "timing_summary", "wilson_interval", "write_json"]

SCHEMA = "graspalign/evaluation-v1"
Z95 = 1.959963984540054  # standard normal 97.5 % quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default 95 %).

    Unlike the normal approximation it stays inside [0, 1] and is not degenerate at 0/n or n/n: 9/10 gives
    (0.596, 0.982), 0/10 (0, 0.278), 10/10 (0.722, 1). ``n == 0`` gives the uninformative (0, 1).

    Raises:
        ValueError: ``successes`` outside ``[0, n]``.
    """
    if not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # Exact bounds at the extremes, where rounding would otherwise leave e.g. 1 - 1e-17.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def rate_stats(successes: int, attempts: int) -> dict[str, Any]:
    """``{"successes", "attempts", "rate", "ci95": [lo, hi]}``; rate ``None`` without attempts."""
    lo, hi = wilson_interval(successes, attempts)
    return {
        "successes": int(successes),
        "attempts": int(attempts),
        "rate": round(successes / attempts, 6) if attempts else None,
        "ci95": [round(lo, 6), round(hi, 6)],
    }


def _sorted_records(records: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return sorted(records, key=lambda r: (r["task_index"], r["attempt"]))


def _int_keyed(counter: Counter) -> dict[str, int]:
    return {str(k): int(counter[k]) for k in sorted(counter)}


def summarize(cfg: EvalConfig, records: Iterable[Mapping[str, Any]], total_tasks: int | None = None) -> dict[str, Any]:
    """The ``summary.json`` document of an evaluation.

    Args:
        cfg: the evaluation's configuration.
        records: per-attempt records (``trials.jsonl`` lines), any order.
        total_tasks: tasks in the protocol (default: ``len(make_tasks(cfg))``).
    Returns:
        A JSON-able dict: schema, configuration, ``tasks`` {total, completed}, ``overall`` and ``per_object``
        rate stats, ``failures`` {reason: count} (``"error"`` = harness failure, counted as a failed attempt),
        ``reorientations`` {count: attempts}, ``successes_by_reorientations``, ``failures_per_run``
        {number of failed objects in a run: runs} and the sorted ``render_backends`` used.
    """
    from .protocol import make_tasks

    if getattr(cfg, "protocol", None) == "clutter-removal":
        from .clutter import summarize_clutter

        return summarize_clutter(cfg, records, total_tasks)  # type: ignore[arg-type]
    recs = _sorted_records(records)
    total = len(make_tasks(cfg)) if total_tasks is None else total_tasks
    per_obj: dict[str, list[int]] = {k: [0, 0] for k in dict.fromkeys(cfg.objects)}
    failures: Counter = Counter()
    reor: Counter = Counter()
    reor_ok: Counter = Counter()
    run_fail: Counter = Counter()
    backends: set[str] = set()
    for r in recs:
        ok = bool(r["success"])
        s = per_obj.setdefault(r["object"], [0, 0])
        s[0] += ok
        s[1] += 1
        n_reor = int(r.get("reorientations") or 0)
        reor[n_reor] += 1
        reor_ok[n_reor] += ok
        run_fail[r["task"]] += not ok
        if not ok:
            failures[str(r["reason"])] += 1
        if r.get("render_backend"):
            backends.add(str(r["render_backend"]))
    succ = sum(s for s, _ in per_obj.values())
    att = sum(n for _, n in per_obj.values())
    return {
        "schema": SCHEMA,
        "setup": cfg.setup,
        "objects": list(cfg.objects),
        "trials": cfg.trials,
        "max_reorientations": cfg.max_reorientations,
        "seed": cfg.seed,
        "noise": cfg.noise,
        **({"faults": cfg.faults()} if cfg.faults() else {}),
        "gripper": cfg.gripper.to_dict(),
        "tasks": {"total": int(total), "completed": len({r["task"] for r in recs})},
        "overall": rate_stats(succ, att),
        "per_object": {k: rate_stats(s, n) for k, (s, n) in per_obj.items()},
        "failures": {k: int(failures[k]) for k in sorted(failures)},
        "reorientations": _int_keyed(reor),
        "successes_by_reorientations": {str(k): int(reor_ok[k]) for k in sorted(reor)},
        "failures_per_run": _int_keyed(Counter(run_fail.values())),
        "render_backends": sorted(backends),
        **_reachability(cfg, recs),
    }


def _reachability(cfg: Any, recs: list[Mapping[str, Any]]) -> dict[str, Any]:
    """With an arm: attempts' counts of unreachable realignment views and grasps and of arm collisions."""
    if getattr(cfg, "robot", "none") == "none":
        return {}
    keys = (
        "views_unreachable",
        "realignments_unreachable",
        "realignments_substituted",
        "grasps_unreachable",
        "arm_collisions",
    )
    tot = {k: sum(int((r.get("arm") or {}).get(k, 0)) for r in recs) for k in keys}
    why: Counter = Counter()
    for r in recs:
        why.update((r.get("arm") or {}).get("reasons", {}))
    return {"robot": cfg.robot, "reachability": {**tot, "reasons": dict(sorted(why.items()))}}


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    return {
        "n": len(values),
        "mean": round(float(a.mean()), 4),
        "median": round(float(np.median(a)), 4),
        "max": round(float(a.max()), 4),
    }


def timing_summary(records: Iterable[Mapping[str, Any]], **extra: Any) -> dict[str, Any]:
    """Wall-clock statistics for ``timing.json`` (seconds; NOT deterministic: machine and load dependent).

    Per timing key of the records' ``timing_s`` (render, detect, physics, total per attempt; scene_build per
    run): n, mean, median, max. ``extra`` (e.g. wall_s, workers, tasks_per_s of this invocation) is merged in.
    """
    by_key: dict[str, list[float]] = {}
    for r in _sorted_records(records):
        for k, v in (r.get("timing_s") or {}).items():
            by_key.setdefault(k, []).append(float(v))
    return {
        "note": "wall-clock seconds; not deterministic",
        **extra,
        "per_attempt": {k: _stats(v) for k, v in sorted(by_key.items())},
    }


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON with a trailing newline, atomically (temp file + rename)."""
    p = Path(path)
    text = json.dumps(obj, indent=2, ensure_ascii=False) + "\n"
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p
