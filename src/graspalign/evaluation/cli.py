"""The ``graspalign evaluate`` and ``graspalign evaluate-report`` subcommands.

``graspalign.cli`` adds them with :func:`add_evaluate_parser` / :func:`add_evaluate_report_parser` and calls
``args.handler(args)``; ``python -m graspalign.evaluation.cli evaluate ...`` runs them stand-alone.
Exit codes: 0 done, 1 done but some trials ended in harness errors, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..errors import InputError

__all__ = ["add_evaluate_parser", "add_evaluate_report_parser", "main", "run_evaluate", "run_evaluate_report"]

_EVAL_EPILOG = """examples:
  graspalign evaluate --setup 1 --objects a-f --trials 10 --out results/s1-af
  graspalign evaluate --setup 3 --objects a-f --trials 10 --workers 2 --out results/s3-af
  graspalign evaluate --setup 1 --objects g-l --trials 10 --out results/s1-gl --resume
  graspalign evaluate --setup 2 --objects a-f --trials 10 --backend ray --ray-address auto --out results/s2-af
  graspalign evaluate-report results/s1-af results/s2-af results/s3-af results/s1-gl
  graspalign evaluate --setup 1 --objects a-f --trials 10 --noise-scale 4 --dropout 0.1 --out results/faults
  graspalign evaluate --setup 1 --objects a-f --trials 10 --holes 0.05 --hole-radius 12 --out results/holes
  graspalign evaluate --setup 2 --objects a-f --trials 10 --pose-error-deg 2 --pose-error-mm 5 --out results/pose
  graspalign evaluate --protocol clutter-removal --scene pile --objects household --trials 20 --out results/pile-hh
  graspalign evaluate --protocol clutter-removal --scene packed --objects path/to/urdf_folder --objects-per-scene 5 \
      --trials 100 --seed 0 --max-reorientations 1 --workers 2 --out results/packed

writes DIR/trials.jsonl (one record per object attempt; clutter-removal: per round),
summary.json (deterministic for a seed), timing.json (wall clock), report.md with its plots, views/*.png
"""


def _nonneg_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v


def _pos_int(s: str) -> int:
    v = _nonneg_int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def _float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {s}")
    return v


def _nonneg_float(s: str) -> float:
    v = _float(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {v:g}")
    return v


def _probability(s: str) -> float:
    v = _float(s)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1] (e.g. 0.05 for 5 %), got {v:g}")
    return v


def _add_fault_arguments(p: argparse.ArgumentParser) -> None:
    """The sensor-fault study (recorded in config.json; defaults: no fault, results as without the flags)."""
    g = p.add_argument_group("sensor faults", "simulate a worse sensor or a miscalibrated camera (defaults: none)")
    g.add_argument(
        "--noise-scale",
        type=_nonneg_float,
        default=1.0,
        metavar="X",
        help="multiply the Kinect v1 axial depth noise by X (0 = none); default 1",
    )
    g.add_argument(
        "--dropout",
        type=_probability,
        default=None,
        metavar="P",
        help="probability of an invalid (dropped) pixel, e.g. 0.05; default: the Kinect model's 0.005",
    )
    g.add_argument(
        "--holes",
        type=_probability,
        default=0.0,
        metavar="F",
        help="fraction of the image lost in blob-shaped holes (clustered dropout), e.g. 0.05, below 1; default 0",
    )
    g.add_argument(
        "--hole-radius",
        type=_nonneg_float,
        default=6.0,
        metavar="PX",
        help="mean radius of the --holes blobs in pixels (> 0); default 6",
    )
    g.add_argument(
        "--focal-error",
        type=_float,
        default=0.0,
        metavar="E",
        help="relative error of the focal length the detector is told, e.g. 0.05 or -0.05; default 0",
    )
    g.add_argument(
        "--pose-error-deg",
        type=_nonneg_float,
        default=0.0,
        metavar="A",
        help="hand-eye error: camera rotated by A degrees about a random axis (per run); default 0",
    )
    g.add_argument(
        "--pose-error-mm",
        type=_nonneg_float,
        default=0.0,
        metavar="D",
        help="hand-eye error: camera shifted by D mm in a random direction (per run); default 0",
    )


def add_evaluate_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``evaluate`` to an ``argparse`` subparsers object; returns the new parser (handler set)."""
    p = subparsers.add_parser(
        "evaluate",
        help="run the paper's simulated pick evaluation (setups 1-3) or the clutter-removal benchmark",
        description="Run the paper's evaluation protocol (Section 4) in the MuJoCo simulation: setup 1 "
        "runs every object alone TRIALS times; setups 2 and 3 run TRIALS scenes with all objects. "
        "With --protocol clutter-removal: TRIALS pile or packed scenes of --objects-per-scene objects drawn from "
        "--objects, each cleared grasp by grasp (grasp success rate and declutter rate).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_EVAL_EPILOG,
    )
    p.add_argument(
        "--protocol",
        choices=("paper", "clutter-removal"),
        default="paper",
        help="the paper's setups 1-3 (default) or the clutter-removal benchmark (VGN's pile/packed scenes)",
    )
    p.add_argument(
        "--setup",
        type=int,
        choices=(1, 2, 3),
        default=None,
        help="paper protocol (required there): 1 isolated objects, 2 a group a few cm apart, 3 a dense bin",
    )
    p.add_argument(
        "--scene",
        choices=("pile", "packed"),
        default=None,
        help="clutter-removal (required there): objects dropped as a pile or placed upright, packed",
    )
    p.add_argument(
        "--objects-per-scene",
        type=_pos_int,
        default=5,
        metavar="N",
        help="clutter-removal: objects drawn per scene; default 5",
    )
    p.add_argument(
        "--max-pushes",
        type=_nonneg_int,
        default=0,
        metavar="P",
        help="clutter-removal: pushes allowed per trial when detection offers no grasp (0: grasps only, the "
        "benchmark's rule); default 0",
    )
    p.add_argument(
        "--objects",
        required=True,
        metavar="KEYS|DIR|household",
        help="object keys: a-f, g-l, a,c,e or all; clutter-removal also: household, or a folder of "
        "URDF objects (NAME.urdf, NAME_visual.obj, NAME_collision.obj)",
    )
    p.add_argument(
        "--trials",
        type=_pos_int,
        required=True,
        metavar="N",
        help="setup 1: runs per object; setups 2/3: runs of the whole scene (paper: 10)",
    )
    p.add_argument(
        "--max-reorientations",
        type=_nonneg_int,
        default=1,
        metavar="K",
        help="realignments allowed per attempt (paper: 1; 0 = single view); default 1",
    )
    p.add_argument(
        "--robot",
        choices=("none", "ur5e"),
        default="none",
        help="none: a free hand and camera (default); ur5e: the arm carries them (reachability, arm collisions)",
    )
    p.add_argument(
        "--workspace",
        choices=("given", "auto"),
        default="given",
        help="given: the simulator masks the table/bin area it built (default); auto: the detector finds it",
    )
    p.add_argument(
        "--gripper",
        default="robotiq-2f85",
        metavar="FILE|PRESET",
        help="gripper JSON file or preset; default robotiq-2f85",
    )
    p.add_argument("--seed", type=_nonneg_int, default=0, metavar="S", help="master seed; default 0")
    p.add_argument(
        "--workers",
        type=_pos_int,
        default=None,
        metavar="W",
        help="worker processes (default: all cores); with --backend ray and no cluster: local CPUs",
    )
    p.add_argument(
        "--backend",
        choices=("process", "inline", "ray"),
        default="process",
        help="local worker processes (default), this process (debugging; a crash ends the run) or Ray tasks",
    )
    p.add_argument(
        "--ray-address",
        metavar="ADDR",
        default=None,
        help="Ray cluster to join (default: $RAY_ADDRESS, else start a local instance)",
    )
    p.add_argument("--noise", choices=("on", "off"), default="on", help="Kinect v1 noise model; default on")
    p.add_argument(
        "--render",
        choices=("auto", "egl", "osmesa", "raycast"),
        default="auto",
        help="depth rendering backend; default auto",
    )
    p.add_argument(
        "--keep-images",
        type=_nonneg_int,
        default=None,
        metavar="N",
        help="keep the views of the first N runs for the montage; default 6 (clutter-removal: 2 trials, and the "
        "last view of every failed round)",
    )
    _add_fault_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--resume", action="store_true", help="continue the evaluation in DIR")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run_evaluate)
    return p


def add_evaluate_report_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``evaluate-report`` (combine several evaluation directories into one report)."""
    p = subparsers.add_parser(
        "evaluate-report",
        help="combine evaluation directories into one report.md",
        description="Write report.md and plots combining several `graspalign evaluate` directories.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_EVAL_EPILOG,
    )
    p.add_argument("dirs", nargs="+", metavar="DIR", help="evaluation directories (with summary.json)")
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="report directory (default: DIR for one directory, else their common parent)",
    )
    p.set_defaults(handler=run_evaluate_report)
    return p


def _evaluate(config: Callable[[], Any], args: argparse.Namespace) -> tuple[Any, dict[str, Any]] | int:
    """``(cfg, summary)`` of a run of ``config()`` (an EvalConfig or a ClutterConfig: :func:`~.runner.evaluate`
    dispatches on its protocol), or the exit code after one line on stderr (2: bad input, 130: interrupted)."""
    from .runner import evaluate

    try:
        cfg = config()
        summary = evaluate(
            cfg,
            args.out,
            workers=args.workers,
            backend=args.backend,
            resume=args.resume,
            ray_address=args.ray_address,
            progress=not args.quiet,
        )
    except InputError as exc:
        print(f"graspalign evaluate: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"graspalign evaluate: interrupted; continue with --resume --out {args.out}", file=sys.stderr)
        return 130
    return cfg, summary


def run_evaluate(args: argparse.Namespace) -> int:
    """Execute ``evaluate``; prints a short summary to stderr. Returns the exit code."""
    from ..gripper import load_gripper
    from .protocol import EvalConfig

    if args.protocol == "clutter-removal":
        return _run_clutter(args)
    if args.setup is None:
        print("graspalign evaluate: error: --setup is required (or --protocol clutter-removal)", file=sys.stderr)
        return 2
    if args.max_pushes:
        print("graspalign evaluate: error: --max-pushes belongs to --protocol clutter-removal", file=sys.stderr)
        return 2

    def config() -> EvalConfig:
        return EvalConfig(
            setup=args.setup,
            objects=args.objects,
            trials=args.trials,
            max_reorientations=args.max_reorientations,
            seed=args.seed,
            gripper=load_gripper(args.gripper),
            noise=args.noise == "on",
            render_backend=args.render,
            keep_images=6 if args.keep_images is None else args.keep_images,
            noise_scale=args.noise_scale,
            dropout=args.dropout,
            holes=args.holes,
            hole_radius_px=args.hole_radius,
            focal_error=args.focal_error,
            pose_error_deg=args.pose_error_deg,
            pose_error_mm=args.pose_error_mm,
            robot=args.robot,
            workspace=args.workspace,
        )

    ran = _evaluate(config, args)
    if isinstance(ran, int):
        return ran
    cfg, summary = ran
    o = summary["overall"]
    per = ", ".join(f"{k} {v['successes']}/{v['attempts']}" for k, v in summary["per_object"].items())
    rate = "n/a" if o["rate"] is None else f"{100 * o['rate']:.0f} %"
    print(
        f"setup {cfg.setup}: {o['successes']}/{o['attempts']} grasped ({rate}, 95 % CI "
        f"{100 * o['ci95'][0]:.0f}-{100 * o['ci95'][1]:.0f} %); {per}",
        file=sys.stderr,
    )
    print(f"wrote {Path(args.out) / 'summary.json'} and report.md", file=sys.stderr)
    errors = summary["failures"].get("error", 0)
    if errors:
        print(
            f"graspalign evaluate: {errors} attempt(s) ended in harness errors; see 'error' in trials.jsonl",
            file=sys.stderr,
        )
        return 1
    return 0


def _run_clutter(args: argparse.Namespace) -> int:
    from ..gripper import load_gripper
    from .clutter import ClutterConfig

    faults = {
        "--noise-scale": args.noise_scale != 1.0,
        "--dropout": args.dropout is not None,
        "--holes": args.holes != 0.0,
        "--hole-radius": args.hole_radius != 6.0,
        "--focal-error": args.focal_error != 0.0,
        "--pose-error-deg": args.pose_error_deg != 0.0,
        "--pose-error-mm": args.pose_error_mm != 0.0,
        "--setup": args.setup is not None,
    }
    bad = [k for k, v in faults.items() if v]
    if bad:
        print(
            f"graspalign evaluate: error: {', '.join(bad)} belong to the paper's protocol, not clutter-removal",
            file=sys.stderr,
        )
        return 2
    if args.scene is None:
        print("graspalign evaluate: error: --protocol clutter-removal needs --scene pile|packed", file=sys.stderr)
        return 2

    def config() -> ClutterConfig:
        return ClutterConfig(
            scene=args.scene,
            objects=args.objects,
            trials=args.trials,
            objects_per_scene=args.objects_per_scene,
            max_reorientations=args.max_reorientations,
            max_pushes=args.max_pushes,
            seed=args.seed,
            gripper=load_gripper(args.gripper),
            noise=args.noise == "on",
            render_backend=args.render,
            keep_images=2 if args.keep_images is None else args.keep_images,
        )

    ran = _evaluate(config, args)
    if isinstance(ran, int):
        return ran
    cfg, summary = ran
    g, d = summary["gsr"], summary["dr"]

    def pct(st: dict[str, Any]) -> str:
        return (
            "n/a"
            if st["rate"] is None
            else f"{100 * st['rate']:.1f} % (95 % CI {100 * st['ci95'][0]:.1f}-{100 * st['ci95'][1]:.1f})"
        )

    print(
        f"clutter removal, {cfg.scene} of {cfg.object_set_name}: GSR {g['successes']}/{g['attempts']} {pct(g)}, "
        f"DR {d['removed']}/{d['placed']} {pct(d)}; failures "
        + (", ".join(f"{k} {v}" for k, v in summary["failures"].items()) or "none"),
        file=sys.stderr,
    )
    print(f"wrote {Path(args.out) / 'summary.json'} and report.md", file=sys.stderr)
    if summary["failures"].get("error", 0):
        print("graspalign evaluate: some trials ended in harness errors; see 'error' in trials.jsonl", file=sys.stderr)
        return 1
    return 0


def run_evaluate_report(args: argparse.Namespace) -> int:
    """Execute ``evaluate-report``. Returns the exit code."""
    from .report import write_report

    out = args.out or (
        args.dirs[0] if len(args.dirs) == 1 else os.path.commonpath([os.path.abspath(d) for d in args.dirs])
    )
    try:
        path = write_report(args.dirs, out)
    except InputError as exc:
        print(f"graspalign evaluate-report: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry: ``python -m graspalign.evaluation.cli {evaluate,evaluate-report} ...``."""
    parser = argparse.ArgumentParser(prog="python -m graspalign.evaluation.cli")
    sub = parser.add_subparsers(dest="command", required=True)
    add_evaluate_parser(sub)
    add_evaluate_report_parser(sub)
    args = parser.parse_args(argv)
    return int(args.handler(args))


if __name__ == "__main__":
    sys.exit(main())
