"""``graspalign detect RECORDING``: the command's shell around :mod:`graspalign.recording`.

Per processed frame ``DIR/<stem>-<index>.json`` (the detection schema plus a ``recording`` object: topic,
message index, stamp and log time in ns, frame id), ``DIR/index.jsonl`` and optionally overlays and a
ROS 2 result bag (:func:`run_recording`). Without ``--out`` the documents go to stdout as JSON Lines. Bad
input ends the recording with ONE stderr line naming the file and the reason; what was written before
stays (index lines are flushed per frame, the result bag is closed properly).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import InputError
from .fileio import check_not_input, same_file

if TYPE_CHECKING:
    import argparse

    from .cli import _Options

__all__ = ["add_recording_arguments", "run_recording"]

INDEX_NAME = "index.jsonl"


def _seconds(s: str) -> float:
    import argparse

    try:
        x = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {s!r}") from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"must be a non-negative number of seconds, got {s}")
    return x


def add_recording_arguments(parser: argparse.ArgumentParser, positive_int: Any) -> None:
    """The options that apply to recordings (ROS bags, MCAP, RealSense .bag) given as inputs."""
    g = parser.add_argument_group("recordings (ROS 2 bag folder, .mcap, .db3, ROS 1 or RealSense .bag)")
    g.add_argument("--topic", metavar="T", help="depth topic (default: the only depth image topic)")
    g.add_argument("--info-topic", metavar="I", help="CameraInfo topic (default: the one beside --topic)")
    g.add_argument("--every", metavar="N", type=positive_int, default=1, help="process every N-th frame")
    g.add_argument("--start", metavar="S", type=_seconds, help="skip the first S seconds")
    g.add_argument("--duration", metavar="D", type=_seconds, help="process D seconds from --start")
    g.add_argument(
        "--write-bag",
        metavar="DIR",
        help="also write the results as a ROS 2 bag: PoseArray on /graspalign/grasps, PoseStamped "
        "on /graspalign/realignment",
    )


@contextmanager
def _warnings_as_lines(src: str) -> Iterator[None]:
    """RecordingWarnings as one ``graspalign: warning:`` line each on stderr."""
    from .recording import RecordingWarning

    def show(message: Warning | str, category: type[Warning], *_: object, **__: object) -> None:
        print(f"graspalign: warning: {src}: {' '.join(str(message).split())}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.simplefilter("always", RecordingWarning)
        old, warnings.showwarning = warnings.showwarning, show  # type: ignore[assignment]
        try:
            yield
        finally:
            warnings.showwarning = old


def _write_json_fast(path: Path, doc: dict[str, Any]) -> None:
    """Write a JSON document on one line, atomically (temporary file + rename) but without fsync: a stream
    of hundreds of files per second must not wait for the disk (a crash loses at most the last files, never
    leaves half of one), and the one-line form uses json's C encoder (``indent`` would not: 1.5 ms/frame)."""
    text = json.dumps(doc, allow_nan=False, ensure_ascii=False) + "\n"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _index_line(index: int, stamp: int, file: str | None, det: Any, error: str | None = None) -> str:
    best = det.best if det is not None else None
    r = det.realignment if det is not None else None
    row: dict[str, Any] = {
        "index": index,
        "stamp_ns": stamp,
        "file": file,
        "grasps": None if det is None else len(det.grasps),
        "best_score": None if best is None else round(best.score, 6),
        "realign_tilt_deg": None if r is None else round(float(r.tilt_deg), 4),
    }
    if error is not None:
        row["error"] = error
    return json.dumps(row, allow_nan=False)


def run_recording(
    src: str, stem: str, opts: _Options, args: argparse.Namespace, n_recordings: int = 1, protect: Sequence[str] = ()
) -> bool:
    """Detect on every selected frame of the recording ``src``; returns False after one error line.

    No output is written over ``src`` (or a file inside a bag folder) or the option files in ``protect``:
    such a path is refused with one error line (exit 2) before it is written.

    Writes, with ``--out DIR``: ``DIR/<stem>-<index:06d>.json`` per frame, ``DIR/<stem>-<index>.png`` with
    ``--overlay``, and ``DIR/index.jsonl`` (``DIR/<stem>.index.jsonl`` when several recordings share
    ``DIR``): one line per frame with index, stamp_ns, file, grasps, best_score, realign_tilt_deg. With
    ``--write-bag B``: a ROS 2 bag ``B`` (``B/<stem>`` for several recordings). A frame without any valid
    depth pixel is listed in the index with an ``error`` and no file, and does not stop the run.
    """
    from .cli import _detect_config, _error, _prefixed, _push_of
    from .depth_io import load_mask
    from .pipeline import detect, realign_detection
    from .recording import ResultBagWriter, iter_recording

    if opts.fov is not None:
        _error(
            f"{src}: --fov is not used with recordings (their CameraInfo gives the intrinsics; "
            "--intrinsics FILE overrides it)"
        )
        return False
    cfg = _detect_config(opts)
    out = opts.out
    index_path = None if out is None else out / (INDEX_NAME if n_recordings == 1 else f"{stem}.{INDEX_NAME}")
    n = n_grasped = n_blank = 0
    t0 = time.perf_counter()
    topic = "?"
    inputs = (
        [src, *protect, *(str(f) for f in Path(src).iterdir() if f.is_file())]
        if Path(src).is_dir()
        else [src, *protect]
    )
    with _warnings_as_lines(src), ExitStack() as stack:
        try:
            frames = iter_recording(
                src, args.topic, args.info_topic, args.every, args.start, args.duration, camera=opts.camera
            )
            stack.callback(frames.close)
            # The first frame opens the recording and checks topic, encoding and intrinsics before any
            # output file is created.
            first = next(frames, None)
            bag = None
            if args.write_bag is not None:
                dest = Path(args.write_bag) if n_recordings == 1 else Path(args.write_bag) / stem
                if dest.exists() and same_file(dest, src):
                    raise InputError(f"{dest}: --write-bag names the input recording; choose another path")
                bag = stack.enter_context(ResultBagWriter(dest))
            index = None
            if index_path is not None:
                check_not_input(index_path, inputs)
                index = stack.enter_context(index_path.open("w", encoding="utf-8"))
            bar = stack.enter_context(_progress(src, opts.quiet))
            mask = None
            for fr in itertools.chain([first] if first is not None else [], frames):
                topic = fr.topic
                if mask is None and opts.mask is not None:
                    mask = load_mask(opts.mask, fr.depth.shape)
                try:
                    if opts.mode == "detect":
                        det = detect(fr.depth, fr.camera, opts.gripper, roi=opts.roi, mask=mask, config=cfg)
                    else:
                        det = realign_detection(fr.depth, fr.camera, opts.roi, mask, cfg)
                    push = _push_of(fr.depth, fr.camera, det, opts, mask)
                except InputError as exc:  # e.g. a blank frame while the sensor starts: listed, not fatal
                    n_blank += 1
                    if index is not None:
                        index.write(_index_line(fr.index, fr.stamp_ns, None, None, str(exc)) + "\n")
                        index.flush()
                    bar.update(1)
                    continue
                doc = det.to_dict(source=src)
                doc = {
                    "schema": doc.pop("schema"),
                    "source": doc.pop("source"),
                    "recording": {
                        "topic": fr.topic,
                        "index": fr.index,
                        "stamp_ns": fr.stamp_ns,
                        "log_time_ns": fr.log_time_ns,
                        "frame_id": fr.frame_id,
                    },
                    **doc,
                }
                if opts.push:
                    doc["push"] = push.to_json() if push is not None else None
                if opts.no_timing:
                    del doc["timing_ms"]
                name = f"{stem}-{fr.index:06d}"
                if out is not None:
                    assert index is not None  # opened with out
                    check_not_input(out / f"{name}.json", inputs)
                    _write_json_fast(out / f"{name}.json", doc)
                    if opts.overlay:
                        from .overlay import save_overlay

                        check_not_input(out / f"{name}.png", inputs)
                        shown = replace(det, timing_ms={}) if opts.no_timing else det
                        save_overlay(
                            out / f"{name}.png", fr.depth, shown, fr.camera, opts.gripper, roi=opts.roi, push=push
                        )
                    index.write(_index_line(fr.index, fr.stamp_ns, f"{name}.json", det) + "\n")
                    index.flush()
                else:
                    sys.stdout.write(json.dumps(doc, allow_nan=False) + "\n")
                    sys.stdout.flush()
                if bag is not None:
                    bag.write(fr, det)
                n += 1
                n_grasped += bool(det.grasps)
                bar.update(1)
        except InputError as exc:
            _error(_prefixed(src, exc))
            return False
        except OSError as exc:
            _error(f"{exc.filename or out}: cannot write ({exc.strerror or exc})")
            return False
    if not opts.quiet:
        dt = time.perf_counter() - t0
        rate = f", {n / dt:.0f} frames/s" if n and dt > 0 else ""
        to = f" -> {out}/" if out is not None else ""
        blank = f", {n_blank} without valid depth skipped" if n_blank else ""
        print(f"{src}: {n} frames of {topic}, {n_grasped} with grasps{blank}{rate}{to}", file=sys.stderr)
    return True


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def _progress(src: str, quiet: bool) -> Any:
    """A tqdm bar on stderr (only on a terminal); a no-op when tqdm is missing or ``--quiet``."""
    if quiet:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:
        return _NoBar()
    return tqdm(desc=Path(src).name, unit="frame", file=sys.stderr, disable=None, leave=False)
