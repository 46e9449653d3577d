"""Run an evaluation's tasks in this process, in local worker processes or on a Ray cluster, with resume.

Files written to the output directory:

- ``config.json``: the :class:`EvalConfig`; ``resume`` refuses a directory made with another one.
- ``trials.jsonl``: one record per object attempt, appended, flushed and fsync'ed per completed task, so a
  SIGKILL loses at most the tasks in flight. Each record carries ``task`` (the id), ``task_index``,
  ``attempt`` and ``task_records`` (its task's record count): a task is complete when all its records are
  there. ``resume`` keeps the complete tasks, drops a truncated last line and any partial task (rewriting
  the file atomically) and runs the rest.
- ``views/``: PNG overlays of the views of the first ``keep_images`` tasks.
- ``summary.json`` (deterministic, see :mod:`.summary`), ``timing.json`` (wall clock), ``report.md`` + plots.

A task that raises becomes error records with its traceback. A worker process that dies takes the whole
``ProcessPoolExecutor`` down; the tasks that were in flight are then re-run one at a time in a fresh
one-worker pool, so only the task that kills its worker again is recorded as an error, and the run goes on.
On Ray, ``max_retries`` re-runs a task whose worker was lost; one that still fails becomes an error record.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from ..errors import InputError
from .protocol import EvalConfig, Task, TaskFn, TaskResult, error_result, execute_task, make_tasks
from .summary import summarize, timing_summary, write_json

__all__ = ["BACKENDS", "CONFIG_SCHEMA", "evaluate", "load_journal", "run_tasks"]

BACKENDS = ("process", "inline", "ray")
CONFIG_SCHEMA = "graspalign/evaluation-config-v1"
RAY_MAX_RETRIES = 3
_FORWARD_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "MUJOCO_EGL_DEVICE_ID")  # rendering choices of the parent
_NOT_COMPARED = ("keep_images",)  # config fields that may change on resume: they affect no result


# --------------------------------------------------------------------------------------------------------
# Executing tasks


def _guarded(task_fn: TaskFn, cfg: EvalConfig, task: Task) -> TaskResult:
    """``task_fn`` with any exception turned into the task's error records (runs inside the worker)."""
    try:
        return task_fn(cfg, task)
    except Exception:
        return error_result(cfg, task, traceback.format_exc())


def _init_worker(env: dict[str, str]) -> None:
    """Worker start: the parent's rendering environment, and one OpenCV thread per process (the workers
    already use every core)."""
    os.environ.update(env)
    import cv2

    cv2.setNumThreads(1)


def _worker_env() -> dict[str, str]:
    return {k: os.environ[k] for k in _FORWARD_ENV if k in os.environ}


def _new_pool(workers: int) -> ProcessPoolExecutor:
    # spawn: a fresh interpreter per worker; forking a parent that holds MuJoCo/EGL state is unsafe.
    return ProcessPoolExecutor(
        workers, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(_worker_env(),)
    )


def _died(cfg: EvalConfig, task: Task, exc: BaseException) -> TaskResult:
    return error_result(cfg, task, f"worker process died while running {task.task_id}: {type(exc).__name__}: {exc}")


def _run_isolated(cfg: EvalConfig, tasks: Sequence[Task], task_fn: TaskFn) -> Iterator[TaskResult]:
    """One task at a time in a one-worker pool: a task whose worker dies here is the culprit."""
    pool = _new_pool(1)
    try:
        for t in tasks:
            try:
                yield pool.submit(_guarded, task_fn, cfg, t).result()
            except BrokenProcessPool as exc:
                yield _died(cfg, t, exc)
                pool.shutdown(wait=True, cancel_futures=True)
                pool = _new_pool(1)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_process(cfg: EvalConfig, tasks: Sequence[Task], workers: int, task_fn: TaskFn) -> Iterator[TaskResult]:
    pending = deque(tasks)
    inflight: dict[Future, Task] = {}
    pool = _new_pool(workers)
    try:
        while pending or inflight:
            # At most 2 tasks per worker queued: bounds the tasks re-run in isolation after a crash.
            while pending and len(inflight) < 2 * workers:
                try:
                    fut = pool.submit(_guarded, task_fn, cfg, pending[0])
                except BrokenProcessPool:  # broke since the last wait: its futures will say which tasks
                    if not inflight:
                        pool.shutdown(wait=True, cancel_futures=True)
                        pool = _new_pool(workers)
                        continue
                    break
                inflight[fut] = pending.popleft()
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            suspects: list[Task] = []
            for fut in sorted(done, key=lambda f: inflight[f].index):
                t = inflight.pop(fut)
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    suspects.append(t)
                except Exception:  # e.g. a result that cannot be pickled
                    yield error_result(cfg, t, traceback.format_exc())
            if suspects:
                # The pool is broken: every task still in flight failed with it too.
                suspects += inflight.values()
                inflight.clear()
                pool.shutdown(wait=True, cancel_futures=True)
                yield from _run_isolated(cfg, sorted(suspects, key=lambda t: t.index), task_fn)
                pool = _new_pool(workers)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _ray_call(task_fn: TaskFn, cfg: EvalConfig, task: Task, env: dict[str, str]) -> TaskResult:
    os.environ.update(env)
    return _guarded(task_fn, cfg, task)


def _run_ray(
    cfg: EvalConfig, tasks: Sequence[Task], workers: int | None, task_fn: TaskFn, address: str | None
) -> Iterator[TaskResult]:
    try:
        import ray
    except ImportError:
        raise InputError("the ray backend needs Ray: pip install 'graspalign[ray]'") from None
    started = False
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS") or None
        # No address: start a local instance with `workers` CPUs (default: all).
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
        )
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=RAY_MAX_RETRIES)(_ray_call)
        env = _worker_env()
        refs = {remote.remote(task_fn, cfg, t, env): t for t in tasks}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                t = refs.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # worker lost more than max_retries times, or similar
                    yield error_result(
                        cfg,
                        t,
                        f"ray task failed after {RAY_MAX_RETRIES} retries: {type(exc).__name__}: {exc}",
                    )
    finally:
        if started:
            ray.shutdown()


def run_tasks(
    cfg: EvalConfig,
    tasks: Sequence[Task],
    *,
    workers: int | None = None,
    backend: str = "process",
    ray_address: str | None = None,
    task_fn: TaskFn = execute_task,
) -> Iterator[TaskResult]:
    """Execute ``tasks`` and yield their results as they complete (order depends on the backend).

    Args:
        cfg: the evaluation.
        tasks: the tasks to run.
        workers: processes (``process``; default: all cores) or local Ray CPUs (``ray`` without a cluster).
        backend: ``process`` (ProcessPoolExecutor, spawn), ``inline`` (this process; a crash ends the run)
            or ``ray``.
        ray_address: Ray cluster to join (default: ``RAY_ADDRESS``, else a new local instance).
        task_fn: the per-task function (module-level, picklable); tests inject failures through it.
    Raises:
        InputError: unknown backend, ``workers < 1``, or Ray missing.
    """
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers is not None and workers < 1:
        raise InputError(f"workers must be >= 1, got {workers}")
    if not tasks:
        return
    if backend == "inline":
        for t in tasks:
            yield _guarded(task_fn, cfg, t)
    elif backend == "process":
        yield from _run_process(cfg, tasks, min(workers or os.cpu_count() or 1, len(tasks)), task_fn)
    else:
        yield from _run_ray(cfg, tasks, workers, task_fn, ray_address)


# --------------------------------------------------------------------------------------------------------
# The journal


def load_journal(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Records of the complete tasks in ``trials.jsonl`` (file order); rewrites the file when it held more.

    A last line without its newline or that is not valid JSON (a write cut short by a kill) is dropped, as
    are the records of a task with fewer than ``task_records`` records. A missing file gives ``[]``.

    Raises:
        InputError: a line other than the last is not a JSON object (the file is not a journal).
    """
    p = Path(path)
    if not p.exists():
        return []
    raw = p.read_bytes()
    lines = raw.split(b"\n")
    tail = lines.pop()  # b"" after a final newline, else the unterminated (cut) last line
    records: list[dict[str, Any]] = []
    for n, line in enumerate(lines, 1):
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or "task" not in rec:
                raise ValueError("not a trial record")
        except ValueError as exc:
            if n == len(lines) and not tail:
                break  # a cut last line that happened to end in a newline byte is still a cut line
            raise InputError(f"{p}:{n}: not a trial record ({exc})") from None
        records.append(rec)
    counts: dict[str, int] = {}
    for r in records:
        counts[r["task"]] = counts.get(r["task"], 0) + 1
    kept = [r for r in records if counts[r["task"]] == r.get("task_records")]
    if tail or len(kept) != len(lines):
        _rewrite(p, kept)
    return kept


def _rewrite(path: Path, records: list[dict[str, Any]]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", encoding="utf-8") as f:
        f.writelines(json.dumps(r) + "\n" for r in records)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def store_result(out: Path, f: Any, result: TaskResult) -> list[dict[str, Any]]:
    """Write one task's views to ``out/views`` and then append its records to the open journal ``f``
    (flushed and fsync'ed): a kill between the two re-runs the task and rewrites its views. Returns the
    records as written."""
    if result.images:
        views = out / "views"
        views.mkdir(exist_ok=True)
        for name, png in result.images:
            (views / name).write_bytes(png)
    recs = [{**r, "task_records": len(result.records)} for r in result.records]
    f.write("".join(json.dumps(r) + "\n" for r in recs))
    f.flush()
    os.fsync(f.fileno())
    return recs


def _check_config(path: Path, cfg: EvalConfig) -> None:
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read the configuration to resume ({exc})") from None
    new = {"schema": CONFIG_SCHEMA, **cfg.to_dict()}
    diff = sorted(k for k in set(old) | set(new) if k not in _NOT_COMPARED and old.get(k) != new.get(k))
    if diff:
        raise InputError(
            f"{path.parent}: cannot resume with a different configuration ({', '.join(diff)} differ); use another --out"
        )


# --------------------------------------------------------------------------------------------------------
# The evaluation


def evaluate(
    cfg: EvalConfig,
    out_dir: str | os.PathLike[str],
    *,
    workers: int | None = None,
    backend: str = "process",
    resume: bool = False,
    ray_address: str | None = None,
    progress: bool = True,
    report: bool = True,
    task_fn: TaskFn = execute_task,
) -> dict[str, Any]:
    """Run (or finish) the evaluation ``cfg`` into ``out_dir`` and return its summary.

    Args:
        cfg: setup, objects, trials, ...
        out_dir: output directory (created).
        workers, backend, ray_address, task_fn: see :func:`run_tasks`.
        resume: continue the evaluation already in ``out_dir`` (same configuration), running only the
            tasks without complete records. Without it, a directory that already holds trials is refused.
        progress: a tqdm bar on stderr (runs, successes so far, runs per second).
        report: also write ``report.md`` and the plots for this directory.
    Returns:
        The ``summary.json`` document (see :func:`graspalign.evaluation.summary.summarize`).
    Raises:
        InputError: bad backend/workers, an existing evaluation without ``resume``, or a configuration
            differing from the one being resumed.
    """
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    journal, cfg_path = out / "trials.jsonl", out / "config.json"
    tasks = make_tasks(cfg)
    has_trials = journal.exists() and journal.stat().st_size > 0
    if resume and cfg_path.exists():
        _check_config(cfg_path, cfg)
        records = load_journal(journal)
    elif has_trials and resume:
        raise InputError(f"{out}: trials.jsonl without config.json; cannot tell which evaluation it belongs to")
    elif has_trials:
        raise InputError(f"{out} already holds an evaluation; pass --resume to continue it or use another --out")
    else:
        records = []
    write_json(cfg_path, {"schema": CONFIG_SCHEMA, **cfg.to_dict()})
    known = {t.task_id for t in tasks}
    stray = sorted({r["task"] for r in records} - known)
    if stray:
        raise InputError(f"{journal}: records of tasks not in this protocol ({', '.join(stray[:3])}, ...)")
    done = {r["task"] for r in records}
    todo = [t for t in tasks if t.task_id not in done]

    from tqdm import tqdm  # type: ignore[import-untyped]

    succ, att = sum(bool(r["success"]) for r in records), len(records)
    t0 = time.perf_counter()
    with (
        journal.open("a", encoding="utf-8") as f,
        tqdm(
            total=len(tasks),
            initial=len(done),
            unit="trial" if getattr(cfg, "protocol", None) == "clutter-removal" else "run",
            file=sys.stderr,
            disable=not progress,
            desc=getattr(cfg, "label", None) or f"setup {cfg.setup}",
            dynamic_ncols=True,
        ) as bar,
    ):
        for res in run_tasks(cfg, todo, workers=workers, backend=backend, ray_address=ray_address, task_fn=task_fn):
            new = store_result(out, f, res)
            records += new
            succ += sum(bool(r["success"]) for r in new)
            att += len(new)
            bar.set_postfix_str(f"ok {succ}/{att} ({100.0 * succ / max(att, 1):.0f} %)", refresh=False)
            bar.update(1)
    wall = time.perf_counter() - t0
    summary = summarize(cfg, records, len(tasks))
    write_json(out / "summary.json", summary)
    n_workers = 1 if backend == "inline" else (workers or os.cpu_count() or 1)
    write_json(
        out / "timing.json",
        timing_summary(
            records,
            backend=backend,
            workers=n_workers,
            invocation={
                "tasks_run": len(todo),
                "wall_s": round(wall, 3),
                "tasks_per_s": round(len(todo) / wall, 4) if todo and wall > 0 else None,
            },
        ),
    )
    if report:
        from .report import write_report

        write_report([out], out)
    return summary
