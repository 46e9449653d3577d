"""The ``graspalign`` command: grasp detection and camera realignment on depth image files, and a demo.

Machine output (JSON, schema ``graspalign/detection-v1``) goes to stdout or to ``--out DIR``; a one-line
human summary per input goes to stderr. Bad input is reported as ONE stderr line
``graspalign: error: <file>: <problem>`` and gives exit code 2 at the end of the run; the other inputs
of the same call are still processed and written. Genuine bugs are not caught: they raise.

Inputs are never overwritten: where ``DIR/<stem>.png`` (the overlay) or ``DIR/<stem>.json`` would be one of
the call's input files (the depth images, ``--intrinsics``, ``--gripper``, ``--mask``; compared as files,
so symlinks and hard links count), ``DIR/<stem>.overlay.png`` or ``DIR/<stem>.detection.json`` is written
instead; if that too is an input or another output, the call is refused with exit 2 before anything is
written. Only regular files are read (a named pipe or ``/dev/zero`` is refused before it is opened).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal, NoReturn, TextIO

import numpy as np

from . import __version__, _native
from .camera import Camera, load_camera
from .errors import InputError
from .gripper import PRESETS, Gripper, load_gripper
from .results import Detection

if TYPE_CHECKING:  # the pipeline is imported lazily: `graspalign --help` stays fast
    from .pipeline import DetectConfig
    from .push import Push

__all__ = [
    "CLI_OBJECTS",
    "DEFAULT_FOV_DEG",
    "DemoRow",
    "build_parser",
    "format_table",
    "main",
    "run_demo",
]

DEFAULT_FOV_DEG = 57.0  # Kinect v1 horizontal field of view, used when no intrinsics are given
# A person or script reading the command's top-k wants choices on several objects of a heap; the API's default
# (one object) serves the closed loop, which takes the best grasp only and pays 4-8 ms per further object.
CLI_OBJECTS = 3
DEMO_SEED = 0
# The table in the gqcnn PrimeSense frames (640x480): it spans the whole width; the two robot fingers
# rise into the view below row ~355 and the top rows see the far table edge at a grazing angle.
REAL_ROI = (40, 20, 600, 350)
REAL_DATA = Path("shared/data/real/gqcnn-primesense")  # relative to the parent of the repository / cwd

Mode = Literal["detect", "realign"]

_EPILOG = """\
examples:
  graspalign detect scene.npy --intrinsics cam.json          JSON on stdout, summary on stderr
  graspalign detect depth.png --depth-scale 0.0001 --fov 58  16-bit PNG in 0.1 mm units
  graspalign detect a.npy b.npz --out results --overlay      results/a.json, results/a.png, ...
  graspalign detect *.npy --roi 40,20,600,350 --top-k 3      JSON Lines on stdout, one per input
  graspalign detect scene.npy --no-timing > a.json           byte-identical JSON on every run
  graspalign realign scene.npy --gripper franka-hand         where to move the camera
  graspalign demo --out out                                  synthetic + real scenes, a table
  graspalign detect rec.bag --topic /camera/depth/image_rect_raw --every 5 --out res
                                                             a recording: res/rec-000000.json, res/index.jsonl

intrinsics: --intrinsics FILE (Open3D, gqcnn .intr or plain fx/fy/cx/cy JSON), --fov DEG, the 'K'
stored in an .npz, or else a Kinect-like --fov 57 (said so in the summary).
outputs never replace an input: 'graspalign detect frames/d.png --out frames --overlay' writes
frames/d.json and frames/d.overlay.png (and <stem>.detection.json where <stem>.json is an input).
exit codes: 0 success, 2 bad input (one line 'graspalign: error: <file>: <problem>' per problem).
"""


# ------------------------------------------------------------------------------------------------ parsing
class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are ONE line ``graspalign: error: ...`` (no usage block), exit 2."""

    def error(self, message: str) -> NoReturn:
        msg = message[len("argument ") :] if message.startswith("argument ") else message
        self.exit(2, f"graspalign: error: {msg} (see '{self.prog} --help')\n")


def _positive_int(s: str) -> int:
    try:
        n = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {n}")
    return n


def _positive_float(s: str) -> float:
    try:
        x = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {s}")
    return x


def _fov(s: str) -> float:
    x = _positive_float(s)
    if x >= 180.0:
        raise argparse.ArgumentTypeError(f"field of view must be in (0, 180) degrees, got {s}")
    return x


def _roi(s: str) -> tuple[int, int, int, int]:
    parts = s.replace(" ", "").split(",")
    try:
        x0, y0, x1, y1 = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected four integers x0,y0,x1,y1 (pixels), got {s!r}") from None
    if x0 < 0 or y0 < 0 or x1 <= x0 or y1 <= y0:
        raise argparse.ArgumentTypeError(f"ROI {s!r} is empty or negative: need 0 <= x0 < x1, 0 <= y0 < y1")
    return x0, y0, x1, y1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``graspalign`` (subcommands ``detect``, ``realign``, ``demo``)."""
    fmt = argparse.RawDescriptionHelpFormatter
    p = _Parser(
        prog="graspalign",
        formatter_class=fmt,
        epilog=_EPILOG,
        description="Model-free parallel-jaw grasp detection from depth images, with RANSAC "
        "plane-based camera realignment (Vogt et al., CIRP ICME 2022).",
    )
    built = [k.lstrip("_") for k, on in _native.status().items() if on]
    kernels = "compiled kernels: " + (", ".join(built) if built else "none, numpy paths")
    p.add_argument("--version", action="version", version=f"graspalign {__version__} ({kernels})")
    sub = p.add_subparsers(
        dest="command", required=True, metavar="{detect,realign,demo,evaluate,evaluate-report}", parser_class=_Parser
    )

    common = _Parser(add_help=False)
    common.add_argument(
        "depth",
        nargs="+",
        metavar="DEPTH",
        help="depth image(s): .npy/.npz (float metres or integer units), 16-bit .png/.tif; or "
        "recordings: ROS 2 bag folder, .mcap, .db3, ROS 1 or RealSense .bag",
    )
    cam = common.add_mutually_exclusive_group()
    cam.add_argument("--intrinsics", metavar="FILE", help="camera intrinsics JSON (Open3D, gqcnn .intr, plain)")
    cam.add_argument(
        "--fov",
        metavar="DEG",
        type=_fov,
        help=f"horizontal field of view in degrees, centred principal point (default "
        f"{DEFAULT_FOV_DEG:g} when no intrinsics are known)",
    )
    common.add_argument(
        "--depth-scale",
        metavar="S",
        type=_positive_float,
        default=0.001,
        help="metres per unit of integer depth (16-bit PNG/TIFF, integer .npy); default 0.001",
    )
    common.add_argument(
        "--gripper",
        metavar="FILE|PRESET",
        default="robotiq-2f85",
        help=f"gripper JSON file or preset ({', '.join(PRESETS)}); default robotiq-2f85",
    )
    common.add_argument(
        "--roi", metavar="x0,y0,x1,y1", type=_roi, help="workspace rectangle in pixels, inclusive-exclusive"
    )
    common.add_argument("--mask", metavar="FILE", help="workspace mask (.png or .npy, non-zero = allowed)")
    common.add_argument("--top-k", metavar="N", type=_positive_int, default=5, help="grasps returned (default 5)")
    common.add_argument(
        "--objects",
        metavar="N",
        type=_positive_int,
        default=CLI_OBJECTS,
        help=f"in a heap, grasps from up to N objects: the best object's best grasp first, then each further "
        f"object's best, by height (default {CLI_OBJECTS}; 1 = the best object's only, the API's default)",
    )
    common.add_argument("--out", metavar="DIR", help="write DIR/<stem>.json per input instead of stdout")
    common.add_argument(
        "--overlay",
        action="store_true",
        help="also write DIR/<stem>.png (needs --out; DIR/<stem>.overlay.png where DIR/<stem>.png is an input file)",
    )
    common.add_argument(
        "--no-timing",
        action="store_true",
        help="leave 'timing_ms' out of the JSON (and the time out of the overlay): the same "
        "input then gives byte-identical output (for diffs, caches and regression tests)",
    )
    common.add_argument(
        "--push",
        action="store_true",
        help="detect: when no grasp is found, also plan a push of the target along the support "
        "(graspalign.push): 'push' in the JSON (camera frame), an arrow on the overlay",
    )
    common.add_argument("-q", "--quiet", action="store_true", help="no per-input summary on stderr")
    common.add_argument(
        "--robot",
        choices=("none", "ur5e"),
        default="none",
        help="mark each grasp (and the realignment) reachable or not by this arm, with the reason",
    )
    common.add_argument(
        "--base-from-camera",
        metavar="FILE",
        help="the camera's pose in the arm's base frame: 4x4 JSON or gqcnn .tf (with --robot)",
    )
    from .recording_cli import add_recording_arguments  # light: rosbags is imported only to read

    add_recording_arguments(common, _positive_int)

    sub.add_parser(
        "detect",
        parents=[common],
        formatter_class=fmt,
        epilog=_EPILOG,
        help="find grasps (and a realignment when there is none)",
        description="Detect parallel-jaw grasps on the nearest object; when none is found, also "
        "compute where to move the camera (realignment).",
    )
    sub.add_parser(
        "realign",
        parents=[common],
        formatter_class=fmt,
        epilog=_EPILOG,
        help="compute the camera realignment only",
        description="Fit planes around the nearest object's top point and compute the camera "
        "pose facing the best tilted one (paper Section 3.2); grasps are not "
        "searched.",
    )
    demo = sub.add_parser(
        "demo",
        formatter_class=fmt,
        epilog=_EPILOG,
        help="run the demo scenes",
        description="Render the synthetic demo scenes with Kinect noise (fixed seed), run "
        "detect on each and on the real PrimeSense frames when present, write "
        "JSON + overlay PNG per scene and print a table.",
    )
    demo.add_argument("--out", metavar="DIR", default="out", help="output directory (default: out)")
    demo.add_argument("--no-sim", action="store_true", help="skip the simulated setup-2 run")
    from .evaluation.cli import add_evaluate_parser, add_evaluate_report_parser  # light: no mujoco import

    add_evaluate_parser(sub)
    add_evaluate_report_parser(sub)
    return p


# ---------------------------------------------------------------------------------------------- reporting
def _error(msg: str, stream: TextIO | None = None) -> None:
    """Print one ``graspalign: error:`` line (newlines in the message are folded)."""
    print(f"graspalign: error: {' '.join(msg.split())}", file=stream or sys.stderr)


def _prefixed(src: str, exc: Exception) -> str:
    """``<file>: <problem>``, not repeating the file when the message already starts with it."""
    msg = str(exc)
    if msg.startswith((src, str(Path(src)))):
        return msg
    return f"{src}: {msg}"


def _describe(det: Detection, mode: Mode) -> str:
    """The human summary of one result (without the source)."""
    if det.target is None:
        return "no object above the support plane, 0 grasps"
    t = det.target
    h = f", {t.height * 1e3:.0f} mm high" if math.isfinite(t.height) else ""
    parts = [f"target ({t.pixel[0]}, {t.pixel[1]}){h}"]
    if mode == "detect":
        n = len(det.grasps)
        parts.append(f"{n} grasp{'s' if n != 1 else ''}")
        if det.best is not None:
            parts.append(f"best width {det.best.width * 1e3:.1f} mm score {det.best.score:.2f}")
    r = det.realignment
    if det.best is None:
        edge = " (a raised edge, from the side)" if r is not None and r.raised_edge else ""
        parts.append(f"realign tilt {r.tilt_deg:.1f} deg{edge}" if r is not None else "no plane to realign to")
    elif r is not None and r.slab_first:
        parts.append(f"a leaning slab first: realign tilt {r.tilt_deg:.1f} deg")
    return ", ".join(parts)


# ------------------------------------------------------------------------------------------------- running
@dataclass(frozen=True)
class _Options:
    """The validated options shared by every input of one call."""

    mode: Mode
    camera: Camera | None
    intrinsics: str | None
    fov: float | None
    depth_scale: float
    gripper: Gripper
    roi: tuple[int, int, int, int] | None
    mask: str | None
    top_k: int
    objects: int
    out: Path | None
    overlay: bool
    quiet: bool
    no_timing: bool = False
    base_from_camera: np.ndarray | None = None  # (4, 4) with --robot ur5e
    push: bool = False


def _detect_config(opts: _Options) -> DetectConfig:
    """The detection parameters of the command line: the API's defaults with ``--top-k`` grasps from up to
    ``--objects`` objects of a heap (:class:`graspalign.heaps.HeapConfig`)."""
    from .heaps import HeapConfig
    from .pipeline import DetectConfig

    return DetectConfig(top_k=opts.top_k, heap=HeapConfig(objects=opts.objects))


def _push_of(depth: np.ndarray, cam: Camera, det: Detection, opts: _Options, mask: np.ndarray | None) -> Push | None:
    """``--push``: the push of the detection's target when it offers no grasp (:func:`push.plan_target_push`)."""
    if not (opts.push and opts.mode == "detect"):
        return None
    from .push import plan_target_push

    return plan_target_push(depth, cam, opts.gripper, det, roi=opts.roi, mask=mask)


def _camera_for(shape: tuple[int, int], K: np.ndarray | None, opts: _Options) -> tuple[Camera, str | None]:
    """The camera of one image and a note when it was assumed; raises InputError on a size mismatch."""
    h, w = shape
    if opts.camera is not None:
        c = opts.camera
        if (c.width, c.height) != (w, h):
            raise InputError(f"depth image is {w}x{h} but the intrinsics {opts.intrinsics} are {c.width}x{c.height}")
        return c, None
    if opts.fov is not None:
        return Camera.from_fov(w, h, opts.fov), None
    if K is not None:
        if abs(K[0, 1]) > 1e-9:
            raise InputError(f"'K' has skew {K[0, 1]}; only pinhole matrices without skew are supported")
        return Camera(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2]), None
    return Camera.from_fov(w, h, DEFAULT_FOV_DEG), f"no intrinsics: assumed --fov {DEFAULT_FOV_DEG:g}"


def _unique_stems(paths: Sequence[str]) -> list[str]:
    """``<stem>`` per input, with ``-2``, ``-3``, ... appended to repeats so no output overwrites another."""
    seen: set[str] = set()
    out = []
    for p in paths:
        stem = Path(p).stem or "depth"
        name, k = stem, 2
        while name in seen:
            name, k = f"{stem}-{k}", k + 1
        seen.add(name)
        out.append(name)
    return out


@dataclass(frozen=True)
class _Outputs:
    """The files one input's results go to (``overlay`` None without ``--overlay``)."""

    json: Path
    overlay: Path | None


def _option_files(opts: _Options, gripper_spec: str) -> list[str]:
    """The input files of the call besides the depth images (intrinsics, gripper JSON, mask)."""
    files = [f for f in (opts.intrinsics, opts.mask) if f is not None]
    if gripper_spec not in PRESETS:
        files.append(gripper_spec)
    return files


def _plan_outputs(
    sources: Sequence[str], stems: Sequence[str], opts: _Options, option_files: Sequence[str]
) -> list[_Outputs]:
    """``DIR/<stem>.json`` and ``DIR/<stem>.png`` per input, renamed ``<stem>.detection.json`` and
    ``<stem>.overlay.png`` where the plain name is one of the call's input files (compared by
    :func:`~graspalign.fileio.file_key`: symlinks and hard links count).

    Raises:
        InputError: an output would still be an input or another output (nothing has been written yet).
    """
    from .fileio import file_key

    assert opts.out is not None
    inputs = {file_key(f): f for f in (*sources, *option_files)}
    taken: dict[tuple[object, ...], Path] = {}

    def pick(plain: Path, alt: Path) -> Path:
        clashes = []
        for path in (plain, alt):
            key = file_key(path)
            if key in inputs:
                clashes.append(f"an input file (the input {inputs[key]})")
            elif key in taken:
                clashes.append(f"another output ({taken[key]})")
            else:
                taken[key] = path
                return path
        raise InputError(
            f"{plain}: would overwrite {clashes[0]}, and {alt} would overwrite {clashes[1]}; rename the "
            "input or choose another --out (nothing was written)"
        )

    plan = []
    for stem in stems:
        js = pick(opts.out / f"{stem}.json", opts.out / f"{stem}.detection.json")
        png = pick(opts.out / f"{stem}.png", opts.out / f"{stem}.overlay.png") if opts.overlay else None
        plan.append(_Outputs(js, png))
    return plan


def _process(src: str, outputs: _Outputs | None, opts: _Options, jsonl: bool, protect: Sequence[str]) -> bool:
    """Run one input and write its outputs (``outputs`` None: JSON on stdout); returns False (after one error
    line) on bad input. ``protect``: the option files, never to be written over (as is ``src``)."""
    from .depth_io import load_depth, load_mask
    from .fileio import atomic_write_json
    from .pipeline import detect, realign_detection

    try:
        img = load_depth(src, depth_scale=opts.depth_scale)
        cam, note = _camera_for(img.depth.shape, img.K, opts)
        mask = load_mask(opts.mask, img.depth.shape) if opts.mask is not None else None
        cfg = _detect_config(opts)
        if opts.mode == "detect":
            det = detect(img.depth, cam, opts.gripper, roi=opts.roi, mask=mask, config=cfg)
        else:
            det = realign_detection(img.depth, cam, opts.roi, mask, cfg)
        push = _push_of(img.depth, cam, det, opts, mask)
    except InputError as exc:
        _error(_prefixed(src, exc))
        return False
    doc = det.to_dict(source=src)
    if opts.push and opts.mode == "detect":
        doc["push"] = push.to_json() if push is not None else None
    if opts.base_from_camera is not None:
        from .robot import annotate

        annotate(doc, det.grasps, det.realignment, img.depth, cam, opts.base_from_camera, opts.gripper)
    if opts.no_timing:  # wall-clock times are the only part of the document that varies between runs
        del doc["timing_ms"]
    written: list[str] = []
    if outputs is not None:
        json_path = outputs.json
        keep = (src, *protect)  # checked again at the write (a file may have appeared since the plan)
        try:
            written.append(str(atomic_write_json(json_path, doc, protect=keep)))
            if outputs.overlay is not None:
                from .overlay import save_overlay

                shown = replace(det, timing_ms={}) if opts.no_timing else det  # no "... ms" caption either
                png = save_overlay(
                    outputs.overlay, img.depth, shown, cam, opts.gripper, roi=opts.roi, protect=keep, push=push
                )
                written.append(str(png))
        except InputError as exc:
            _error(str(exc))
            return False
        except OSError as exc:
            _error(f"{exc.filename or json_path}: cannot write ({exc.strerror or exc})")
            return False
    else:
        text = json.dumps(doc, allow_nan=False) if jsonl else json.dumps(doc, indent=2, allow_nan=False)
        sys.stdout.write(text + "\n")
        sys.stdout.flush()  # JSON Lines consumers see each result as soon as it is ready
    if not opts.quiet:
        extra = f" [{note}]" if note else ""
        to = f" -> {', '.join(written)}" if written else ""
        print(
            f"{src}: {_describe(det, opts.mode)}, {det.timing_ms.get('total', 0.0):.0f} ms{extra}{to}", file=sys.stderr
        )
    return True


def _options(args: argparse.Namespace) -> _Options:
    """Validate the options shared by all inputs (loads the intrinsics and the gripper once)."""
    if args.overlay and args.out is None:
        raise InputError("--overlay: needs --out DIR (the overlay is written as DIR/<stem>.png)")
    if args.push and args.command != "detect":
        raise InputError("--push: only with detect (a push is planned when no grasp is found)")
    if args.mask is not None:
        from .fileio import check_regular

        try:
            check_regular(args.mask, "mask")  # a pipe or a device is refused before any input is read
        except InputError as exc:
            raise InputError(f"{exc} (--mask)") from None
    camera = load_camera(args.intrinsics) if args.intrinsics is not None else None
    gripper = load_gripper(args.gripper)
    out = Path(args.out) if args.out is not None else None
    if (args.robot == "ur5e") != (args.base_from_camera is not None):
        raise InputError("--robot ur5e and --base-from-camera FILE go together")
    base = None
    if args.base_from_camera is not None:
        from .robot import load_transform

        base = load_transform(args.base_from_camera)
    return _Options(
        args.command,
        camera,
        args.intrinsics,
        args.fov,
        args.depth_scale,
        gripper,
        args.roi,
        args.mask,
        args.top_k,
        args.objects,
        out,
        args.overlay,
        args.quiet,
        args.no_timing,
        base,
        bool(args.push),
    )


def _make_dir(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _error(f"{d}: cannot create the output directory ({exc.strerror or exc})")
        return False
    return True


def _run_files(args: argparse.Namespace) -> int:
    try:
        opts = _options(args)
    except InputError as exc:
        _error(str(exc))
        return 2
    protect = _option_files(opts, args.gripper) + ([args.base_from_camera] if args.base_from_camera else [])
    plan: list[_Outputs | None] = [None] * len(args.depth)
    if opts.out is not None:
        try:
            plan = list(_plan_outputs(args.depth, _unique_stems(args.depth), opts, protect))
        except InputError as exc:
            _error(str(exc))
            return 2
        if not _make_dir(opts.out):
            return 2
    jsonl = len(args.depth) > 1
    from .recording import is_recording
    from .recording_cli import run_recording

    n_rec = sum(map(is_recording, args.depth))
    ok = [
        run_recording(src, stem, opts, args, n_rec, protect)
        if is_recording(src)
        else _process(src, outs, opts, jsonl, protect)
        for src, stem, outs in zip(args.depth, _unique_stems(args.depth), plan, strict=True)
    ]
    return 0 if all(ok) else 2


# ---------------------------------------------------------------------------------------------------- demo
@dataclass(frozen=True)
class DemoRow:
    """One line of the demo table.

    Attributes:
        scene: scene name.
        target: ``(u, v)`` seed pixel of the target, or ``None`` when there is none.
        height_mm: target height above the support plane (mm), NaN when unknown.
        grasps: number of grasps returned.
        best_width_mm, score: of the best grasp, ``None`` without a grasp.
        tilt_deg: realignment tilt (degrees), ``None`` without a realignment.
        ms: detection wall time (milliseconds).
    """

    scene: str
    target: tuple[int, int] | None
    height_mm: float
    grasps: int
    best_width_mm: float | None
    score: float | None
    tilt_deg: float | None
    ms: float


def _row(scene: str, det: Detection) -> DemoRow:
    t, b, r = det.target, det.best, det.realignment
    return DemoRow(
        scene,
        None if t is None else (int(t.pixel[0]), int(t.pixel[1])),
        float("nan") if t is None else float(t.height) * 1e3,
        len(det.grasps),
        None if b is None else b.width * 1e3,
        None if b is None else b.score,
        None if r is None else float(r.tilt_deg),
        det.timing_ms.get("total", float("nan")),
    )


def format_table(rows: Sequence[DemoRow]) -> str:
    """A fixed-width text table of demo rows (scene, target, grasps, best width, score, tilt, ms)."""
    head = ("scene", "target (u,v) height", "grasps", "width mm", "score", "tilt deg", "ms")
    cells = [head]
    for r in rows:
        tgt = "-" if r.target is None else f"({r.target[0]},{r.target[1]})"
        if r.target is not None and math.isfinite(r.height_mm):
            tgt += f" {r.height_mm:.0f}mm"
        cells.append(
            (
                r.scene,
                tgt,
                str(r.grasps),
                "-" if r.best_width_mm is None else f"{r.best_width_mm:.1f}",
                "-" if r.score is None else f"{r.score:.2f}",
                "-" if r.tilt_deg is None else f"{r.tilt_deg:.1f}",
                f"{r.ms:.0f}",
            )
        )
    widths = [max(len(c[i]) for c in cells) for i in range(len(head))]
    lines = []
    for k, c in enumerate(cells):
        lines.append(
            "  ".join(x.ljust(w) if i < 2 else x.rjust(w) for i, (x, w) in enumerate(zip(c, widths, strict=True)))
        )
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def find_real_data(cwd: Path | None = None) -> Path | None:
    """The gqcnn PrimeSense frames: ``../shared/data/real/gqcnn-primesense`` relative to ``cwd`` or to the
    repository (the parent of ``src/``), whichever exists first; ``None`` when neither does."""
    repo = Path(__file__).resolve().parents[2]
    for base in (Path.cwd() if cwd is None else cwd, repo):
        d = base.parent / REAL_DATA
        if (d / "primesense.intr").is_file():
            return d
    return None


def _write_case(
    out: Path,
    name: str,
    source: str,
    depth: np.ndarray,
    det: Detection,
    camera: Camera,
    gripper: Gripper,
    roi: tuple[int, int, int, int] | None,
    inputs: Sequence[Path] = (),
) -> None:
    """``out/<name>.json`` and ``.png``; ``inputs`` (the frame and its intrinsics) are never written over."""
    from .fileio import atomic_write_json
    from .overlay import save_overlay

    atomic_write_json(out / f"{name}.json", det.to_dict(source=source), protect=inputs)
    save_overlay(out / f"{name}.png", depth, det, camera, gripper, roi=roi, protect=inputs)


def _demo_synthetic(out: Path, gripper: Gripper, seed: int) -> list[DemoRow]:
    """The named scenes of :func:`graspalign.synthetic.demo_scenes`, Kinect v1 camera and noise."""
    from .pipeline import detect
    from .synthetic import DepthNoise, demo_scenes, render

    cam = Camera.from_fov(640, 480, DEFAULT_FOV_DEG)
    rows = []
    for i, (name, (scene, pose)) in enumerate(demo_scenes(cam).items()):
        depth = render(scene, cam, pose, noise=DepthNoise(), rng=np.random.default_rng([seed, i])).depth
        det = detect(depth, cam, gripper)
        _write_case(out, name, f"synthetic:{name}?seed={seed}", depth, det, cam, gripper, None)
        rows.append(_row(name, det))
    return rows


def _demo_real(root: Path, out: Path, gripper: Gripper) -> tuple[list[DemoRow], int]:
    """The real gqcnn PrimeSense frames (their ``primesense.intr``, the table ROI, no segmask)."""
    from .depth_io import load_depth
    from .pipeline import detect

    cam = load_camera(root / "primesense.intr")
    rows, failed = [], 0
    for f in sorted(root.glob("*/depth_*.npy")):
        name = f"real_{f.parent.name}_{f.stem.removeprefix('depth_')}"
        try:
            depth = load_depth(f).depth
            det = detect(depth, cam, gripper, roi=REAL_ROI)
        except InputError as exc:
            _error(_prefixed(str(f), exc))
            failed += 1
            continue
        try:
            _write_case(out, name, str(f), depth, det, cam, gripper, REAL_ROI, (f, root / "primesense.intr"))
        except InputError as exc:  # --out inside the data directory: a frame is never replaced
            _error(str(exc))
            failed += 1
            continue
        rows.append(_row(name, det))
    return rows, failed


def run_demo(
    out: str | Path = "out",
    *,
    seed: int = DEMO_SEED,
    real: bool = True,
    real_root: str | Path | None = None,
    gripper: Gripper | None = None,
) -> int:
    """Run the demo: detect on every demo scene, write ``out/<scene>.json`` and ``.png``, print the table.

    Parts run in order, each returning table rows: the synthetic scenes (Kinect noise seeded by ``seed``),
    then, with ``real``, the real frames in ``real_root`` (default: found by :func:`find_real_data`). A
    simulation part (``--sim``) is meant to be appended the same way. Returns the exit code (2 if an
    input could not be processed).
    """
    out_dir = Path(out)
    if not _make_dir(out_dir):
        return 2
    grip = gripper or Gripper()
    t0 = time.perf_counter()
    rows = _demo_synthetic(out_dir, grip, seed)
    failed = 0
    if real:
        root = Path(real_root) if real_root is not None else find_real_data()
        if root is None:
            print(f"graspalign demo: real frames not found (../{REAL_DATA}); synthetic scenes only", file=sys.stderr)
        else:
            try:
                real_rows, failed = _demo_real(root, out_dir, grip)
            except InputError as exc:  # e.g. a broken primesense.intr: skip the real part, report it
                _error(str(exc))
                real_rows, failed = [], 1
            rows += real_rows
    # A simulation part (--sim) goes here, e.g. `if sim: rows += _demo_sim(out_dir, grip, seed)`.
    print(format_table(rows))
    print(
        f"graspalign demo: {len(rows)} scenes, JSON + overlay PNG per scene in {out_dir}/ "
        f"({time.perf_counter() - t0:.1f} s)",
        file=sys.stderr,
    )
    return 2 if failed else 0


def _demo_sim(out: str) -> int:
    """The simulated part of the demo: one setup-2 evaluation (objects a-f, 2 runs) with report and plots."""
    from .evaluation.cli import main as evaluate_main

    dest = str(Path(out) / "sim-setup2")
    print(f"\nSimulated evaluation, setup 2 (objects a-f, 2 runs) -> {dest}", file=sys.stderr)
    argv = ["evaluate", "--setup", "2", "--objects", "a-f", "--trials", "2", "--seed", "0", "--out", dest]
    # A second `make demo` continues the first one's evaluation (done: it only writes the report again).
    if (Path(dest) / "config.json").is_file():
        argv.append("--resume")
    return evaluate_main(argv)


# ---------------------------------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``graspalign`` console script; returns the exit code (0 ok, 2 bad input)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors: argparse already printed
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    try:
        if args.command == "demo":
            rc = run_demo(args.out)
            if not args.no_sim:
                rc = max(rc, _demo_sim(args.out))
            return rc
        if args.command == "evaluate":
            from .evaluation.cli import run_evaluate

            return run_evaluate(args)
        if args.command == "evaluate-report":
            from .evaluation.cli import run_evaluate_report

            return run_evaluate_report(args)
        return _run_files(args)
    except KeyboardInterrupt:
        print("graspalign: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `graspalign detect *.npy | head -1`: stop quietly
        # Point stdout at /dev/null so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
