"""``report.md`` of clutter-removal evaluations: GSR and DR per cell, the failure taxonomy with the overlay of
every failed round's last view, and a montage of one whole trial (each round's start view and grasp view).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .clutter import FAILURE_CLASSES, round_class

__all__ = ["picture_trial", "plot_trial_montage", "write_clutter_report"]

_VIEW = re.compile(r"^(\d{5})_(.+)_r(\d{2})_v(\d+)\.png$")
MAX_FAILED_SHOWN = 60


def _records(d: Path) -> list[dict[str, Any]]:
    p = d / "trials.jsonl"
    out = []
    if p.exists():
        for line in p.read_text(encoding="utf-8").splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
    return sorted(out, key=lambda r: (r["task_index"], r["attempt"]))


def _views(d: Path) -> dict[tuple[str, int], dict[int, Path]]:
    out: dict[tuple[str, int], dict[int, Path]] = {}
    if (d / "views").is_dir():
        for f in sorted((d / "views").glob("*.png")):
            m = _VIEW.match(f.name)
            if m:
                out.setdefault((m.group(2), int(m.group(3))), {})[int(m.group(4))] = f
    return out


def _ci(st: dict[str, Any], num: str, den: str) -> str:
    if not st[den]:
        return "—"
    lo, hi = st["ci95"]
    return f"{st[num]}/{st[den]} **{100 * st['rate']:.1f} %** ({100 * lo:.1f}–{100 * hi:.1f})"


def _round_time(d: Path) -> str:
    try:
        t = json.loads((d / "timing.json").read_text(encoding="utf-8"))
        return f"{t['per_attempt']['total']['median']:.2f}"
    except (OSError, ValueError, KeyError):
        return "—"


def picture_trial(cfg: Any, trial: int, path: str | os.PathLike[str]) -> Path | None:
    """The montage (:func:`plot_trial_montage`) of trial ``trial`` of the clutter-removal evaluation ``cfg``
    (a :class:`graspalign.evaluation.clutter.ClutterConfig`), run alone with every round's views kept: the
    same scene as that trial of a whole evaluation (task seeds depend on the trial number only)."""
    import tempfile
    from dataclasses import replace

    from .clutter import execute_clutter_task, make_clutter_tasks
    from .runner import store_result

    task = replace(make_clutter_tasks(replace(cfg, trials=trial + 1))[trial], index=0, keep_images=True)
    res = execute_clutter_task(cfg, task)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / f"{cfg.scene}-{cfg.object_set_name}"  # the montage's title names its folder
        d.mkdir()
        with (d / "trials.jsonl").open("w", encoding="utf-8") as f:
            store_result(d, f, res)
        return plot_trial_montage(d, path)


def plot_trial_montage(run_dir: Path, path: str | os.PathLike[str]) -> Path | None:
    """One whole trial: per round its start view and the view its grasp came from, titled with the outcome.

    Uses the first trial whose every round kept its views; returns ``None`` when there is none.
    """
    recs = _records(run_dir)
    views = _views(run_dir)
    by_task: dict[str, list[dict[str, Any]]] = {}
    for r in recs:
        by_task.setdefault(r["task"], []).append(r)
    chosen = None
    for task, rs in by_task.items():
        if all(len(views.get((task, int(r["attempt"])), {})) == len(r.get("views") or []) for r in rs) and any(
            r.get("views") for r in rs
        ):
            chosen = (task, rs)
            if len(rs) >= 3:
                break
    if chosen is None:
        return None
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task, rs = chosen
    rs = [r for r in rs if r.get("views")]
    fig, axes = plt.subplots(len(rs), 2, figsize=(6.0, 3.0 * len(rs)), dpi=80, squeeze=False)
    for ax, r in zip(axes, rs, strict=True):
        vs = views[(task, int(r["attempt"]))]
        gv = r.get("grasp_view")
        last = max(vs)
        for a, (v, label) in zip(ax, ((0, "start view"), (gv if gv is not None else last, "grasp view")), strict=True):
            a.axis("off")
            img = cv2.imread(str(vs[v]), cv2.IMREAD_COLOR)
            if img is None:
                continue
            # The workspace fills the middle of the start view; the other views are centred on their target.
            h, w = img.shape[:2]
            side = int(min(h, w) * (0.6 if v == 0 else 0.8))
            img = img[(h - side) // 2 : (h + side) // 2, (w - side) // 2 : (w + side) // 2]
            a.imshow(img[:, :, ::-1])
            what = "lifted " + ", ".join(r["lifted"]) if r.get("success") else round_class(r)
            a.set_title(f"round {r['round'] + 1}, {label} (v{v}): {what}", fontsize=8)
    fig.suptitle(
        f"{run_dir.name} · {task}: {rs[0].get('placed')} objects placed, ended '{rs[-1].get('trial_end')}'", fontsize=9
    )
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.3 / fig.get_figheight()))  # room for the title
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out


def write_clutter_report(dirs: Sequence[Path], summaries: Sequence[dict[str, Any]], out_dir: Path) -> Path:
    """Write ``report.md`` (and ``trial_montage.png`` when a trial kept all its views) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md = [
        "# graspalign clutter-removal report",
        "",
        "The clutter-removal benchmark (VGN, Breyer et al. CoRL 2020; used by GIGA, Edge Grasp Network, "
        "OrbitGrasp) in MuJoCo: per trial one pile or packed scene, cleared grasp by grasp until the workspace is "
        "empty, two consecutive rounds fail, or detection offers no grasp. GSR = rounds that lifted an object / "
        "executed grasps; DR = objects removed / objects placed. Wilson 95 % intervals in parentheses.",
        "",
        "| Evaluation | scene | objects | N | K | trials | GSR | DR | rounds | median s/round |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d, s in zip(dirs, summaries, strict=True):
        md.append(
            f"| `{d.name}` | {s['scene']} | {s['object_set']} | {s['objects_per_scene']} | {s['max_reorientations']} "
            f"| {s['tasks']['completed']}/{s['tasks']['total']} | {_ci(s['gsr'], 'successes', 'attempts')} | "
            f"{_ci(s['dr'], 'removed', 'placed')} | {s['rounds']['total']} | {_round_time(d)} |"
        )
    md += [
        "",
        "Objects left at the trials' ends that no parallel-jaw grasp can take in their final pose (wider than the "
        "opening along every closing axis whose two contacts a fingertip reaches above the table, "
        "`graspalign.sim.graspable`), and the DR over the other placed objects (the DR above stays the "
        "benchmark's):",
        "",
        "| Evaluation | left at end | of them ungraspable | DR over graspable-at-end objects |",
        "|---|---|---|---|",
    ]
    for d, s in zip(dirs, summaries, strict=True):
        left, drg = s.get("left_at_end"), s.get("dr_graspable_at_end")
        if left is None or drg is None:
            md.append(f"| `{d.name}` | n/a | n/a | n/a |")
            continue
        kinds = ", ".join(f"{k} {n}" for k, n in left["ungraspable_objects"].items())
        md.append(
            f"| `{d.name}` | {left['objects']} | {left['ungraspable']}{f' ({kinds})' if kinds else ''} | "
            f"{_ci(drg, 'removed', 'placed')} |"
        )
    md += [
        "",
        "## Failure taxonomy",
        "",
        "Failed rounds by class (`no_grasp` ends its trial and is not a grasp "
        "attempt); `wrong object`: successful rounds that lifted another object than the one targeted.",
        "",
        "| Evaluation | " + " | ".join(FAILURE_CLASSES) + " | wrong object |",
        "|---" * (len(FAILURE_CLASSES) + 2) + "|",
    ]
    for d, s in zip(dirs, summaries, strict=True):
        md.append(
            f"| `{d.name}` | "
            + " | ".join(str(s["failures"].get(k, 0)) for k in FAILURE_CLASSES)
            + f" | {s.get('wrong_object', 0)} |"
        )
    md += ["", "What the failed rounds' approaches touched (`target`, `neighbour:<object>`, `table`):", ""]
    for d, s in zip(dirs, summaries, strict=True):
        hits = ", ".join(f"{k} {v}" for k, v in s.get("collision_hits", {}).items()) or "nothing"
        ends = ", ".join(f"{k} {v}" for k, v in s.get("trial_ends", {}).items())
        pushes = (s.get("pushes") or {}).get("total", 0)
        pushed = (
            f"; {pushes} pushes ({s['pushes']['moved_something']} moved something, "
            f"{s['pushes'].get('pushed_out', 0)} objects pushed out of the workspace)"
            if pushes
            else ""
        )
        md.append(f"- `{d.name}`: {hits}; trials ended: {ends}{pushed}")
    for d in dirs:
        recs = [r for r in _records(d) if not r.get("success") and r.get("outcome") not in ("empty", "pushed")]
        if not recs:
            continue
        views = _views(d)
        rel = os.path.relpath(d, out_dir)
        md += ["", f"### Failed rounds of `{d.name}`", ""]
        for r in recs[:MAX_FAILED_SHOWN]:
            vs = views.get((r["task"], int(r["attempt"])), {})
            g = r.get("grasp") or {}
            desc = (
                f"{r['task']} round {r.get('round', 0) + 1}: **{round_class(r)}** ({r.get('reason')}), "
                f"target {r.get('object')}, {r.get('reorientations', 0)} realignments, grasp from view "
                f"{r.get('grasp_view')} of {len(r.get('views') or [])}"
            )
            if r.get("hit"):
                desc += ", hit " + ", ".join(r["hit"])
            if r.get("toppled"):
                desc += ", toppled " + ", ".join(r["toppled"])
            if g:
                desc += f", width {1000 * g.get('width', 0):.0f} mm, depth {1000 * g.get('depth', 0):.0f} mm"
            md.append(f"- {desc}")
            gv = r.get("grasp_view")
            if gv is not None and gv in vs and gv != max(vs):
                md.append(f"  ![grasp view]({rel}/views/{vs[gv].name}) ![last view]({rel}/views/{vs[max(vs)].name})")
            elif vs:
                md.append(f"  ![last view]({rel}/views/{vs[max(vs)].name})")
        if len(recs) > MAX_FAILED_SHOWN:
            md.append(f"- ... and {len(recs) - MAX_FAILED_SHOWN} more in `trials.jsonl`")
    for d in dirs:
        name = "trial_montage.png" if len(dirs) == 1 else f"trial_montage_{d.name}.png"
        if plot_trial_montage(d, out_dir / name) is not None:
            md += ["", f"## One whole trial of `{d.name}`", "", f"![trial]({name})"]
            break
    path = out_dir / "report.md"
    path.write_text("\n".join(md) + "\n", encoding="utf-8")
    return path
