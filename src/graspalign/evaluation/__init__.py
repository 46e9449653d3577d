"""The paper's evaluation protocol (Section 4) and the clutter-removal benchmark in simulation: tasks,
runners, summary, report.

``evaluate(EvalConfig(setup=1, objects="a-f", trials=10), "results/s1-af")`` runs it and returns the
summary; ``write_report([...dirs], out)`` combines several runs into tables like the paper's.
``evaluate(ClutterConfig(scene="pile", objects="household", trials=20), "results/pile")`` runs the
clutter-removal protocol. Needs the ``[sim]`` extra (MuJoCo); the Ray backend needs ``[ray]``.
"""

from __future__ import annotations

from .clutter import ClutterConfig
from .protocol import EvalConfig, Task, TaskResult, execute_task, make_tasks, task_seed
from .report import PAPER_RATES, load_summary, write_report
from .runner import evaluate, load_journal, run_tasks
from .summary import summarize, wilson_interval

__all__ = [
    "PAPER_RATES",
    "ClutterConfig",
    "EvalConfig",
    "Task",
    "TaskResult",
    "evaluate",
    "execute_task",
    "load_journal",
    "load_summary",
    "make_tasks",
    "run_tasks",
    "summarize",
    "task_seed",
    "wilson_interval",
    "write_report",
]
