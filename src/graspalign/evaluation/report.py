"""``report.md`` and plots of one or several evaluation directories, beside the paper's numbers.

Tables are shaped like the paper's (Vogt et al. 2022, Section 4): Table 1, objects a-f, one row pair
(ours, paper) per setup 1-3; Table 2, objects g-l in setup 1. Each of our cells reads
``successes/attempts rate (Wilson 95 % interval)``. Several directories (e.g. ``s1-af``, ``s2-af``,
``s3-af``, ``s1-gl``) combine into one report; each (setup, object) cell must come from one directory.
Plots (matplotlib, Agg): ``success_rates.png``, success per object and setup with Wilson error bars and
the paper's values as markers, and ``views_montage.png``, the first kept views with their outcomes.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .summary import SCHEMA, rate_stats

__all__ = ["PAPER_RATES", "PAPER_TRIALS", "load_summary", "plot_montage", "plot_success", "write_report"]

# Paper Table 1 (a-f, setups 1-3) and Table 2 (g-l, setup 1): success rates of 10 trials per cell.
PAPER_RATES: dict[int, dict[str, float]] = {
    1: {
        "a": 0.9,
        "b": 0.6,
        "c": 1.0,
        "d": 0.9,
        "e": 1.0,
        "f": 1.0,
        "g": 0.6,
        "h": 0.3,
        "i": 0.6,
        "j": 0.7,
        "k": 0.5,
        "l": 0.4,
    },
    2: {"a": 0.9, "b": 0.7, "c": 0.7, "d": 0.8, "e": 1.0, "f": 1.0},
    3: {"a": 0.6, "b": 0.5, "c": 0.7, "d": 0.5, "e": 0.5, "f": 0.7},
}
PAPER_TRIALS = 10
TABLE1 = tuple("abcdef")
TABLE2 = tuple("ghijkl")
MONTAGE_TILES = 12
_VIEW_LABELS = {0: "overview", 1: "centred"}  # grasp_loop's views: overview, centred, realigned 1, ...
_VIEW_NAME = re.compile(r"^(\d{5})_(.+)_(\d{2})([a-z]+)_v(\d+)\.png$")


@dataclass(frozen=True)
class _Run:
    """One evaluation directory."""

    path: Path
    summary: dict[str, Any]
    timing: dict[str, Any] | None


def load_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """``summary.json`` of an evaluation directory (or the file itself).

    Raises:
        InputError: missing, unreadable or not an evaluation summary.
    """
    p = Path(path)
    p = p / "summary.json" if p.is_dir() else p
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{p}: cannot read an evaluation summary ({exc})") from None
    from .clutter import CLUTTER_SCHEMA

    if not isinstance(d, dict) or d.get("schema") not in (SCHEMA, CLUTTER_SCHEMA):
        raise InputError(f"{p}: not a {SCHEMA} summary")
    return d


def _load(dirs: Sequence[str | os.PathLike[str]]) -> list[_Run]:
    runs = []
    for d in dirs:
        p = Path(d)
        p = p.parent if p.name == "summary.json" else p
        t = p / "timing.json"
        try:
            timing = json.loads(t.read_text(encoding="utf-8")) if t.exists() else None
        except ValueError:
            timing = None
        runs.append(_Run(p, load_summary(p), timing))
    if not runs:
        raise InputError("a report needs at least one evaluation directory")
    return runs


def _cells(runs: list[_Run]) -> dict[tuple[int, str], dict[str, Any]]:
    """(setup, object) -> rate stats; one directory per cell."""
    cells: dict[tuple[int, str], dict[str, Any]] = {}
    origin: dict[tuple[int, str], Path] = {}
    for r in runs:
        for obj, st in r.summary["per_object"].items():
            key = (int(r.summary["setup"]), obj)
            if key in cells:
                raise InputError(f"setup {key[0]} object {obj} appears in both {origin[key]} and {r.path}")
            cells[key], origin[key] = st, r.path
    return cells


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.0f} %"


def _cell(st: dict[str, Any] | None) -> str:
    if st is None or not st["attempts"]:
        return "—"
    lo, hi = st["ci95"]
    return f"{st['successes']}/{st['attempts']} {_pct(st['rate'])} ({100 * lo:.0f}–{100 * hi:.0f})"


def _table(cells: dict[tuple[int, str], dict[str, Any]], objects: tuple[str, ...], setups: list[int]) -> list[str]:
    lines = ["| Setup | " + " | ".join(objects) + " | total |", "|---" * (len(objects) + 2) + "|"]
    for s in setups:
        ours = [cells.get((s, o)) for o in objects]
        ran = [o for o, st in zip(objects, ours, strict=True) if st is not None and st["attempts"]]
        tot = rate_stats(sum(cells[(s, o)]["successes"] for o in ran), sum(cells[(s, o)]["attempts"] for o in ran))
        lines.append(f"| Setup {s} (ours) | " + " | ".join(_cell(st) for st in ours) + f" | {_cell(tot)} |")
        paper = PAPER_RATES.get(s, {})
        if any(o in paper for o in objects):
            # The paper's total over the same objects as ours (equal trials per cell: the mean rate).
            same = [paper[o] for o in ran if o in paper]
            ptot = sum(same) / len(same) if same else None
            lines.append(
                f"| Setup {s} (paper) | " + " | ".join(_pct(paper.get(o)) for o in objects) + f" | {_pct(ptot)} |"
            )
    return lines


def _counts_table(runs: list[_Run], field: str, label: str) -> list[str]:
    """Rows: evaluations; columns: the keys of ``summary[field]`` (``label`` names them)."""
    keys = sorted({k for r in runs for k in r.summary.get(field, {})}, key=lambda k: (len(k), k))
    if not keys:
        return ["None."]
    lines = [f"| Evaluation \\ {label} | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for r in runs:
        lines.append(f"| {_name(r)} | " + " | ".join(str(r.summary.get(field, {}).get(k, 0)) for k in keys) + " |")
    return lines


def _name(r: _Run) -> str:
    objs = r.summary["objects"]
    return f"Setup {r.summary['setup']}, {','.join(objs)} (`{r.path.name}`)"


def plot_success(cells: dict[tuple[int, str], dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Bar chart: success rate per object (x) and setup (bars) with Wilson 95 % error bars and the paper's
    rates as black diamonds. Writes a PNG to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = sorted({o for _, o in cells})
    setups = sorted({s for s, _ in cells})
    width = 0.8 / len(setups)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(objects) + 2), 4.2), dpi=110)
    paper_label = "paper (Vogt et al. 2022)"
    for j, s in enumerate(setups):
        xs, ys, lo, hi, px, py = [], [], [], [], [], []
        for i, o in enumerate(objects):
            st = cells.get((s, o))
            x = i + (j - (len(setups) - 1) / 2) * width
            if st is not None and st["attempts"]:
                xs.append(x)
                ys.append(100 * st["rate"])
                lo.append(100 * (st["rate"] - st["ci95"][0]))
                hi.append(100 * (st["ci95"][1] - st["rate"]))
            if o in PAPER_RATES.get(s, {}):
                px.append(x)
                py.append(100 * PAPER_RATES[s][o])
        ax.bar(
            xs,
            ys,
            width * 0.92,
            yerr=[lo, hi],
            capsize=3,
            label=f"setup {s} (ours)",
            color=f"C{s - 1}",
            error_kw={"elinewidth": 1, "ecolor": "0.25"},
        )
        if px:
            ax.plot(px, py, "D", color="black", markersize=5, label=paper_label)
            paper_label = "_nolegend_"
    ax.set_xticks(range(len(objects)), objects)
    ax.set_xlabel("object")
    ax.set_ylabel("grasp success (%)")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="lower left", fontsize=8, ncol=min(4, len(setups) + 1))
    ax.set_title("Grasp success per object; error bars: Wilson 95 % interval")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out


def _outcomes(run_dir: Path) -> dict[tuple[str, int], dict[str, Any]]:
    out: dict[tuple[str, int], dict[str, Any]] = {}
    p = run_dir / "trials.jsonl"
    if p.exists():
        for line in p.read_text(encoding="utf-8").splitlines():
            try:
                r = json.loads(line)
                out[(r["task"], int(r["attempt"]))] = r
            except (ValueError, KeyError, TypeError):
                continue
    return out


def _crop(img: np.ndarray, centre: Sequence[float], frac: float = 0.5) -> np.ndarray:
    """The ``frac``-sized window of ``img`` around pixel ``centre`` (u, v), shifted to stay inside."""
    h, w = img.shape[:2]
    ch, cw = int(h * frac), int(w * frac)
    u0 = int(np.clip(round(centre[0]) - cw // 2, 0, w - cw))
    v0 = int(np.clip(round(centre[1]) - ch // 2, 0, h - ch))
    return img[v0 : v0 + ch, u0 : u0 + cw]


def plot_montage(run_dirs: Sequence[Path], path: str | os.PathLike[str], tiles: int = MONTAGE_TILES) -> Path | None:
    """Grid of the first kept views (``views/*.png``) of the runs, each titled with its task, object, view
    number and outcome. Returns ``None`` (and writes nothing) when no run kept any view."""
    chosen: list[tuple[Path, re.Match[str]]] = []
    per_run = max(4, tiles // max(1, len(run_dirs)))
    for d in run_dirs:
        files = sorted((d / "views").glob("*.png")) if (d / "views").is_dir() else []
        chosen += [(f, m) for f in files if (m := _VIEW_NAME.match(f.name))][:per_run]
    chosen = chosen[:tiles]
    if not chosen:
        return None
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(4, len(chosen))
    rows = -(-len(chosen) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.3 * rows), dpi=110, squeeze=False)
    outcomes = {d: _outcomes(d) for d in run_dirs}
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (f, m) in zip(axes.ravel(), chosen, strict=False):
        img = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if img is None:
            continue
        rec = outcomes[f.parent.parent].get((m.group(2), int(m.group(3))), {})
        v = int(m.group(5))
        views = rec.get("views") or []
        if v >= 1 and v < len(views) and views[v].get("target_pixel"):
            img = _crop(img, views[v]["target_pixel"])  # close-ups: the object is small in a 640 px view
        ax.imshow(img[:, :, ::-1])
        result = "success" if rec.get("success") else rec.get("reason", "?")
        ax.set_title(
            f"{m.group(2)} · {m.group(4)} · {_VIEW_LABELS.get(v, f'realigned {v - 1}')}: {result}",
            fontsize=8,
        )
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out)
    plt.close(fig)
    return out


def _timing_lines(runs: list[_Run]) -> list[str]:
    lines = [
        "Wall-clock seconds per attempt (median; from `timing.json`, machine dependent):",
        "",
        "| Evaluation | backend | workers | runs/s | render | detect | physics | total |",
        "|---|---|---|---|---|---|---|---|",
    ]
    any_t = False
    for r in runs:
        t = r.timing
        if not t:
            continue
        any_t = True
        pa = t.get("per_attempt", {})
        keys = ("render", "detect", "physics", "total")
        med = [f"{pa[k]['median']:.3f}" if k in pa else "—" for k in keys]
        rate = (t.get("invocation") or {}).get("tasks_per_s")
        lines.append(
            f"| {_name(r)} | {t.get('backend', '?')} | {t.get('workers', '?')} | "
            f"{rate if rate is not None else '—'} | " + " | ".join(med) + " |"
        )
    return lines if any_t else ["No timing recorded."]


def write_report(dirs: Sequence[str | os.PathLike[str]], out_dir: str | os.PathLike[str]) -> Path:
    """Write ``report.md``, ``success_rates.png`` and (when views were kept) ``views_montage.png``.

    Args:
        dirs: evaluation directories (each with ``summary.json``), e.g. one per setup.
        out_dir: where the report goes (created).
    Returns:
        The path of ``report.md``.
    Raises:
        InputError: a directory without a valid summary, or one (setup, object) cell in two directories.
    """
    runs = _load(dirs)
    clutter = [r.summary.get("protocol") == "clutter-removal" for r in runs]
    if any(clutter):
        if not all(clutter):
            raise InputError("a report combines either the paper's protocol or clutter-removal evaluations, not both")
        from .clutter_report import write_clutter_report

        return write_clutter_report([r.path for r in runs], [r.summary for r in runs], Path(out_dir))
    cells = _cells(runs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    setups = sorted({s for s, _ in cells})
    md = [
        "# graspalign evaluation report",
        "",
        "Simulated pick trials of the paper's protocol (Vogt, Ludwig & Schilp, CIRP ICME 2022, Section 4) in "
        "MuJoCo. Our cells: successes/attempts, rate and Wilson 95 % interval in percent. The paper ran "
        f"{PAPER_TRIALS} trials per cell in CoppeliaSim and judged objects g-l by hand from the computed "
        "grasps; totals here pool the objects we ran (the paper's total is its mean over the same objects). "
        "Harness errors (`error` failures) count as failed attempts.",
        "",
        "## Evaluations",
        "",
        "| Evaluation | setup | objects | trials | max reorientations | seed | noise | gripper | runs done |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        s = r.summary
        md.append(
            f"| `{r.path.name}` | {s['setup']} | {','.join(s['objects'])} | {s['trials']} | "
            f"{s['max_reorientations']} | {s['seed']} | {'on' if s['noise'] else 'off'} | "
            f"{s['gripper'].get('name', '?')} | {s['tasks']['completed']}/{s['tasks']['total']} |"
        )
    for title, objs in (
        ("Table 1: objects a-f (paper Table 1)", TABLE1),
        ("Table 2: objects g-l (paper Table 2)", TABLE2),
    ):
        rows = [s for s in setups if any((s, o) in cells for o in objs)]
        if rows:
            md += ["", f"## {title}", "", *_table(cells, objs, rows)]
    others = sorted({o for _, o in cells} - set(TABLE1) - set(TABLE2))
    if others:
        md += ["", "## Other objects", "", *_table(cells, tuple(others), setups)]
    md += [
        "",
        "## Failures",
        "",
        "Failed attempts by reason:",
        "",
        *_counts_table(runs, "failures", "reason"),
        "",
        "## Reorientations",
        "",
        "Attempts by number of realignments:",
        "",
        *_counts_table(runs, "reorientations", "realignments"),
        "",
        "Successful attempts by number of realignments:",
        "",
        *_counts_table(runs, "successes_by_reorientations", "realignments"),
        "",
        "## Failed objects per run",
        "",
        "Runs by how many of their objects failed (paper, setup 2: 3 runs with none, 5 with one, 3 with two; "
        "setup 3: two or more in every run):",
        "",
        *_counts_table(runs, "failures_per_run", "failed objects"),
        "",
        "## Timing",
        "",
        *_timing_lines(runs),
    ]
    plot_success(cells, out / "success_rates.png")
    md += ["", "## Plots", "", "![Success per object and setup](success_rates.png)"]
    if plot_montage([r.path for r in runs], out / "views_montage.png") is not None:
        md += ["", "First views of the first runs (detection overlays):", "", "![Views](views_montage.png)"]
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n", encoding="utf-8")
    return path
