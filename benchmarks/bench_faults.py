"""Sensor-fault study: grasp success in the MuJoCo simulation against depth noise, pixel dropout,
clustered dropout (holes), focal-length error and hand-eye (camera pose) error.

For each condition it runs the paper's protocol through :func:`graspalign.evaluation.evaluate` with the
same master seed, so every condition sees the same scenes and object poses (paired comparison); only the
fault differs. Setups (paper Section 4): 1 = each object alone, 2 = objects a-f a few cm apart.

Conditions (``--conditions``, default all):

* ``baseline``: the Kinect v1 model (axial noise x1, 0.5 % dropout, projector shadows, 1 mm steps);
* ``noise_x0``, ``noise_x2``, ``noise_x4``: axial noise times 0, 2, 4;
* ``dropout_0``, ``dropout_5``, ``dropout_10``, ``dropout_20``: invalid-pixel probability 0-20 % (and
  ``dropout_40``, beyond the issue's range);
* ``holes_2``, ``holes_5``, ``holes_10``: 2, 5 and 10 % of the image lost in blob-shaped holes of 6 px mean
  radius (clustered dropout, which the hole filling cannot bridge), ``holes_5_r12``: 5 % in 12 px blobs,
  ``holes_30_r12``, ``holes_30_r24``: 30 % in 12 and 24 px blobs, where success falls;
* ``focal_-5``, ``focal_+5``: the detector is told focal lengths 5 % too small / too large;
* ``pose_2deg``, ``pose_5mm``, ``pose_both``: the camera sits 2 deg (random axis) and/or 5 mm (random
  direction) away from where the robot believes, per run; ``pose_0.5deg``, ``pose_1deg`` and ``pose_10mm``
  locate where success falls;
* ``pose_2deg_clear30`` ... ``pose_10mm_clear45``: mitigation, the same pose errors with the gripper approaching
  30 or 45 mm wider than the object (default clearance 16 mm).

Usage::

    .venv/bin/python benchmarks/bench_faults.py --trials 10 --workers 2    # ~10 min on 2 idle cores

writes ``OUT/<setup>/<condition>/`` (evaluation directories: trials.jsonl, summary.json; re-running the
script resumes them), ``OUT/faults.json`` (summaries, failure reasons, machine), ``OUT/faults.png`` (success
rate per condition with Wilson 95 % intervals) and the Markdown table ``--md`` (default
``benchmarks/faults.md``). OUT defaults to ``out/faults``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads

from graspalign.evaluation import EvalConfig, evaluate
from graspalign.gripper import Gripper

SETUP_OBJECTS = {1: "a-f", 2: "a-f"}


@dataclass(frozen=True)
class Condition:
    """One sensor-fault setting.

    Attributes:
        key: short name (directory and ``--conditions`` name).
        label: what the table shows.
        group: the fault family, for the plot's separators.
        faults: :class:`EvalConfig` keyword arguments (noise_scale, dropout, holes, hole_radius_px, focal_error,
            pose_error_deg, pose_error_mm, and for the mitigation rows a ``gripper``).
    """

    key: str
    label: str
    group: str
    faults: dict[str, Any]


CONDITIONS: tuple[Condition, ...] = (
    Condition("baseline", "Kinect model (noise x1, dropout 0.5 %)", "baseline", {}),
    Condition("noise_x0", "noise x0", "noise", {"noise_scale": 0.0}),
    Condition("noise_x2", "noise x2", "noise", {"noise_scale": 2.0}),
    Condition("noise_x4", "noise x4", "noise", {"noise_scale": 4.0}),
    Condition("dropout_0", "dropout 0 %", "dropout", {"dropout": 0.0}),
    Condition("dropout_5", "dropout 5 %", "dropout", {"dropout": 0.05}),
    Condition("dropout_10", "dropout 10 %", "dropout", {"dropout": 0.10}),
    Condition("dropout_20", "dropout 20 %", "dropout", {"dropout": 0.20}),
    Condition("dropout_40", "dropout 40 %", "dropout", {"dropout": 0.40}),
    Condition("holes_2", "holes 2 %, 6 px blobs", "holes", {"holes": 0.02}),
    Condition("holes_5", "holes 5 %, 6 px blobs", "holes", {"holes": 0.05}),
    Condition("holes_10", "holes 10 %, 6 px blobs", "holes", {"holes": 0.10}),
    Condition("holes_5_r12", "holes 5 %, 12 px blobs", "holes", {"holes": 0.05, "hole_radius_px": 12.0}),
    Condition("holes_30_r12", "holes 30 %, 12 px blobs", "holes", {"holes": 0.30, "hole_radius_px": 12.0}),
    Condition("holes_30_r24", "holes 30 %, 24 px blobs", "holes", {"holes": 0.30, "hole_radius_px": 24.0}),
    Condition("focal_-5", "focal length -5 %", "focal", {"focal_error": -0.05}),
    Condition("focal_+5", "focal length +5 %", "focal", {"focal_error": 0.05}),
    Condition("pose_0.5deg", "camera pose 0.5 deg", "pose", {"pose_error_deg": 0.5}),
    Condition("pose_1deg", "camera pose 1 deg", "pose", {"pose_error_deg": 1.0}),
    Condition("pose_2deg", "camera pose 2 deg", "pose", {"pose_error_deg": 2.0}),
    Condition("pose_5mm", "camera pose 5 mm", "pose", {"pose_error_mm": 5.0}),
    Condition("pose_10mm", "camera pose 10 mm", "pose", {"pose_error_mm": 10.0}),
    Condition("pose_both", "camera pose 2 deg + 5 mm", "pose", {"pose_error_deg": 2.0, "pose_error_mm": 5.0}),
    # Mitigation: approach with more of the spare stroke (opening = width + clearance <= 85 mm).
    *(
        Condition(
            f"pose_{err}_clear{cl}",
            f"{label}, clearance {cl} mm",
            "mitigation",
            {**kw, "gripper": Gripper(clearance=cl / 1000)},
        )
        for err, label, kw in (
            ("2deg", "pose 2 deg", {"pose_error_deg": 2.0}),
            ("10mm", "pose 10 mm", {"pose_error_mm": 10.0}),
        )
        for cl in (30, 45)
    ),
)
BY_KEY = {c.key: c for c in CONDITIONS}


def run_condition(
    cond: Condition, setup: int, trials: int, seed: int, workers: int, out: Path, render: str
) -> dict[str, Any]:
    """Evaluate one (condition, setup), resuming its directory; returns the summary plus record statistics
    (failure reasons, reorientations, how far detection got) and the wall time."""
    cfg = EvalConfig(
        setup=setup,
        objects=SETUP_OBJECTS[setup],
        trials=trials,
        seed=seed,
        keep_images=0,
        render_backend=render,
        **cond.faults,
    )
    d = out / f"setup{setup}" / cond.key
    t0 = time.perf_counter()
    summary = evaluate(cfg, d, workers=workers, backend="process", resume=True, progress=False, report=False)
    wall = time.perf_counter() - t0
    recs = [json.loads(x) for x in (d / "trials.jsonl").read_text().splitlines()]
    no_grasp_views = Counter()
    for r in recs:
        if r["reason"] == "no_grasp":  # which view the pipeline gave up on: target found, no grasp, plane?
            last = r["views"][-1] if r["views"] else {}
            no_grasp_views["realignment" if last.get("realignment_tilt_deg") is not None else "no plane"] += 1
    return {
        "condition": cond.key,
        "setup": setup,
        "faults": {k: v.to_dict() if isinstance(v, Gripper) else v for k, v in cond.faults.items()},
        "summary": summary,
        "reasons": dict(sorted(Counter(r["reason"] for r in recs if not r["success"]).items())),
        "no_grasp_last_view": dict(no_grasp_views),
        "mean_reorientations": round(sum(int(r["reorientations"]) for r in recs) / max(1, len(recs)), 3),
        "wall_s": round(wall, 1),
        "attempt_s": round(
            sum(t.get("total", 0.0) + t.get("scene_build", 0.0) for t in (r["timing_s"] for r in recs)), 1
        ),
        "dir": str(d),
    }


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _cell(res: dict[str, Any] | None) -> tuple[str, str]:
    if res is None:
        return "-", "-"
    o = res["summary"]["overall"]
    lo, hi = o["ci95"]
    return f"{o['successes']}/{o['attempts']} ({_pct(o['rate'])})", f"{100 * lo:.0f}-{100 * hi:.0f} %"


def _reasons(res: dict[str, Any] | None) -> str:
    if res is None or not res["reasons"]:
        return "-"
    return ", ".join(f"{k} {v}" for k, v in sorted(res["reasons"].items(), key=lambda kv: (-kv[1], kv[0])))


def sharp_drops(results: dict[tuple[int, str], dict[str, Any]], setups: list[int]) -> list[str]:
    """Fault conditions (not the mitigation rows) that lose at least 5 percentage points against the baseline
    or whose Wilson interval lies wholly below the baseline's, with their failure reasons."""
    lines = []
    for s in setups:
        base = results.get((s, "baseline"))
        if base is None:
            continue
        bo = base["summary"]["overall"]
        b = bo["rate"] or 0.0
        for c in CONDITIONS[1:]:
            r = results.get((s, c.key))
            if r is None or c.group == "mitigation":
                continue
            o = r["summary"]["overall"]
            if o["rate"] is None:
                continue
            if o["ci95"][1] < bo["ci95"][0] or b - o["rate"] >= 0.05:
                lines.append(
                    f"* setup {s}, {c.label}: {_pct(o['rate'])} vs {_pct(b)} baseline; failures: {_reasons(r)}"
                )
    return lines or ["* none: every condition stays within 5 points of its baseline"]


def markdown(
    results: dict[tuple[int, str], dict[str, Any]], setups: list[int], args: argparse.Namespace, machine: dict[str, Any]
) -> str:
    """The results page: overall table, per-object rates, sharp drops, the command and the machine."""
    head = ["condition"]
    for s in setups:
        head += [f"setup {s}", "95 % CI"]
    head += [f"failures setup {s}" for s in setups]
    rows = []
    for c in CONDITIONS:
        if not any((s, c.key) in results for s in setups):
            continue
        row = [c.label]
        for s in setups:
            row += list(_cell(results.get((s, c.key))))
        row += [_reasons(results.get((s, c.key))) for s in setups]
        rows.append(row)
    per_obj = []
    for s in setups:
        objs = None
        lines = []
        for c in CONDITIONS:
            r = results.get((s, c.key))
            if r is None:
                continue
            po = r["summary"]["per_object"]
            objs = objs or list(po)
            lines.append([c.label, *(f"{po[k]['successes']}/{po[k]['attempts']}" for k in objs)])
        if objs:
            per_obj.append(C.format_table(["condition", *objs], lines, title=f"**Setup {s}, per object**"))
    from graspalign.sim.objects import parse_object_keys

    trials = ", ".join(
        f"setup {s}: {args.trials} trials x {len(parse_object_keys(SETUP_OBJECTS[s]))} objects"
        if s == 1
        else f"setup {s}: {args.trials} runs of objects {SETUP_OBJECTS[s]}"
        for s in setups
    )
    cmd = "python " + " ".join(["benchmarks/bench_faults.py", *sys.argv[1:]])
    busy = sum(r["attempt_s"] for r in results.values())
    return "\n".join(
        [
            "# Sensor-fault study",
            "",
            "Grasp success in the MuJoCo simulation (paper protocol, one reorientation allowed) with a faulty "
            "sensor or calibration. Every condition uses the same master seed, so the scenes and object poses "
            "are the same and only the fault differs. Rates with Wilson 95 % intervals; failure reasons from "
            "`trials.jsonl` (`no_target`: nothing selected, `no_grasp`: no grasp after the allowed "
            "reorientation, the others from the physics: `collision_on_approach`, `empty_grasp`, `slipped`, "
            "`not_lifted`). The dropout model drops pixels independently (the detector's 2-pixel hole filling "
            "bridges such holes); the holes model invalidates filled ellipses (mean radius 6, 12 or 24 px, "
            "lognormal, centres uniform over the image) until they cover the given fraction of the image; "
            "the pose error is drawn once per run: a rotation about a random axis through "
            "the camera, so at the 0.5 m standoff 1 deg moves the perceived object by about 9 mm, against the "
            "8 mm per side the default 16 mm clearance leaves the fingers.",
            "",
            f"{trials}; seed {args.seed}; plot: `{Path(args.out) / 'faults.png'}`.",
            "",
            C.format_table(head, rows),
            "",
            *[t + "\n" for t in per_obj],
            "**Where success falls** (>= 5 points lost, or the Wilson intervals disjoint; mitigation rows left out):",
            "",
            *sharp_drops(results, setups),
            "",
            "Reproduce:",
            "",
            "```bash",
            cmd,
            "```",
            "",
            f"Machine: {machine['cpu_model']}, {machine['cores_available']} cores available, load "
            f"{machine['load_average_1_5_15']} at the start; {args.workers} worker processes; "
            f"{busy / 60:.1f} min of simulated attempts (summed over workers, from trials.jsonl); "
            f"graspalign {machine['versions']['graspalign']} (git {str(machine['git_head'])[:10]}, plus the "
            f"working tree), {machine['date']}.",
            "",
        ]
    )


def plot(results: dict[tuple[int, str], dict[str, Any]], setups: list[int], path: Path) -> Path:
    """Success rate per condition with asymmetric Wilson 95 % error bars, one series per setup."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = [c for c in CONDITIONS if any((s, c.key) in results for s in setups)]
    fig, ax = plt.subplots(figsize=(12.5, 4.8), dpi=120)
    width = 0.24  # horizontal offset between the setups' markers
    for i, s in enumerate(setups):
        xs, ys, lo, hi = [], [], [], []
        for j, c in enumerate(conds):
            r = results.get((s, c.key))
            if r is None or r["summary"]["overall"]["rate"] is None:
                continue
            o = r["summary"]["overall"]
            xs.append(j + (i - (len(setups) - 1) / 2) * width)
            ys.append(100 * o["rate"])
            lo.append(100 * (o["rate"] - o["ci95"][0]))
            hi.append(100 * (o["ci95"][1] - o["rate"]))
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3, label=f"setup {s}")
    for j in range(1, len(conds)):
        if conds[j].group != conds[j - 1].group:
            ax.axvline(j - 0.5, color="0.85", lw=1)
    ax.set_xticks(range(len(conds)))
    ax.set_xticklabels([c.label.replace(" (", "\n(") for c in conds], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("grasp success (%)")
    ax.set_ylim(-2, 102)
    ax.grid(axis="y", color="0.9")
    ax.set_title("Grasp success under sensor faults (Wilson 95 % intervals)")
    ax.legend(loc="lower left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--trials", type=int, default=10, help="setup 1: runs per object; setup 2: runs (default 10)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--setups", default="1,2", help="comma-separated setups (default 1,2)")
    p.add_argument("--conditions", default=",".join(BY_KEY), help="comma-separated condition keys (default all)")
    p.add_argument("--seed", type=int, default=0, help="master seed shared by every condition (default 0)")
    p.add_argument("--render", default="auto", choices=("auto", "egl", "osmesa", "raycast"))
    p.add_argument("--out", default="out/faults", help="output directory (default out/faults)")
    p.add_argument("--md", default=str(Path(__file__).with_name("faults.md")), help="Markdown table path")
    args = p.parse_args(argv)
    setups = [int(s) for s in args.setups.split(",")]
    if any(s not in SETUP_OBJECTS for s in setups):
        p.error(f"--setups: choose from {sorted(SETUP_OBJECTS)}")
    unknown = [k for k in args.conditions.split(",") if k not in BY_KEY]
    if unknown:
        p.error(f"--conditions: unknown {unknown}; choose from {', '.join(BY_KEY)}")
    conds = [BY_KEY[k] for k in args.conditions.split(",")]
    if "baseline" not in {c.key for c in conds}:
        conds.insert(0, BY_KEY["baseline"])  # the reference of every comparison
    out = Path(args.out)
    machine = C.machine_info()
    results: dict[tuple[int, str], dict[str, Any]] = {}
    for s in setups:
        for c in conds:
            r = run_condition(c, s, args.trials, args.seed, args.workers, out, args.render)
            results[(s, c.key)] = r
            o = r["summary"]["overall"]
            print(
                f"setup {s} {c.key:<11} {o['successes']:>3}/{o['attempts']:<3} {_pct(o['rate']):>5}  "
                f"{_reasons(r)}  ({r['wall_s']:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    machine["load_average_end"] = C.machine_info()["load_average_1_5_15"]
    C.write_json(
        out / "faults.json", {"machine": machine, "args": vars(args), "results": [results[k] for k in sorted(results)]}
    )
    plot(results, setups, out / "faults.png")
    md = Path(args.md)
    md.write_text(markdown(results, setups, args, machine), encoding="utf-8")
    print(f"wrote {md}, {out / 'faults.png'}, {out / 'faults.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
