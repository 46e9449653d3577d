"""Peak memory (max RSS) of one ``graspalign detect`` process on a 1280x720 frame (target < 300 MB).

The frame (the demo ``clutter`` scene ray cast with Kinect noise, ``Camera.from_fov(1280, 720, 57)``) is
written to ``DIR/mem_1280x720.npy``; the child's peak resident set size comes from ``os.wait4`` (the
kernel's ``ru_maxrss`` of exactly that child). When the ``graspalign`` CLI is not ready (``graspalign
detect --help`` fails) a ``python -c`` child that imports graspalign, loads the file and calls
``detect`` is measured instead, and the result says so. Baselines: a bare interpreter and one that only
imports graspalign (numpy, scipy, OpenCV).

Usage::

    .venv/bin/python benchmarks/bench_memory.py [--out DIR] [--width 1280 --height 720]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign.camera import Camera
from graspalign.synthetic import DepthNoise, demo_scenes, render

TARGET_MB = 300.0

_FALLBACK = """\
import sys
from graspalign.camera import Camera
from graspalign.depth_io import load_depth
from graspalign.pipeline import detect
d = load_depth(sys.argv[1]).depth
det = detect(d, Camera.from_fov(d.shape[1], d.shape[0], float(sys.argv[2])))
print(len(det.grasps))
"""


# Runs in a small interpreter between us and the measured process: Linux carries the pre-exec peak RSS of
# the (v)forking parent into the child's ru_maxrss, so a child spawned straight from this benchmark (which
# may hold Open3D, hundreds of MB) would report at least our own peak. Only os and sys are imported here, so
# the floor is this launcher's ~9 MB.
_LAUNCHER = """\
import os, sys
quiet = [(os.POSIX_SPAWN_OPEN, 1, os.devnull, os.O_WRONLY, 0)]  # its stdout must not mix with ours
pid = os.posix_spawn(sys.argv[1], sys.argv[1:], os.environ, file_actions=quiet)
_, status, ru = os.wait4(pid, 0)
print(ru.ru_maxrss, os.waitstatus_to_exitcode(status))
"""


def peak_rss(argv: Sequence[str], timeout_s: float = 300.0) -> tuple[int, int, str]:
    """Run ``argv`` (``argv[0]`` a path to an executable) and return ``(peak RSS in bytes, exit code,
    last 500 chars of its stderr)``.

    The peak is the kernel's ``ru_maxrss`` of that process alone (``os.wait4`` in a small launcher, see
    ``_LAUNCHER``; Linux KiB converted to bytes). Its stdout is discarded. Raises ``TimeoutError`` after
    ``timeout_s``.
    """
    exe = shutil.which(argv[0]) or argv[0]
    with tempfile.TemporaryFile() as err:
        try:
            r = subprocess.run(
                [sys.executable, "-c", _LAUNCHER, exe, *argv[1:]],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=err,
                timeout=timeout_s,
                check=False,
                text=True,
            )
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"{argv[0]} ran longer than {timeout_s} s") from None
        err.seek(0)
        tail = err.read().decode(errors="replace")[-500:]
    last = r.stdout.split()
    return int(last[0]) * 1024, int(last[1]), tail


def cli_command() -> list[str] | None:
    """The ``graspalign`` console script next to this interpreter when ``graspalign detect --help`` works."""
    exe = Path(sys.executable).with_name("graspalign")
    cmd = [str(exe)] if exe.is_file() else ([w] if (w := shutil.which("graspalign")) else None)
    if cmd is None:
        return None
    try:
        r = subprocess.run([*cmd, "detect", "--help"], capture_output=True, timeout=60, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return cmd if r.returncode == 0 else None


def write_frame(out_dir: Path, width: int = 1280, height: int = 720, fov_deg: float = 57.0) -> Path:
    """Ray cast the demo clutter scene at ``width x height`` and save it as float32 metres ``.npy``."""
    cam = Camera.from_fov(width, height, fov_deg)
    scene, pose = demo_scenes(C.KINECT)["clutter"]
    depth = render(scene, cam, pose, noise=DepthNoise(), rng=0).depth
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"mem_{width}x{height}.npy"
    np.save(path, depth)
    return path


def bench_memory(out_dir: Path, width: int = 1280, height: int = 720, fov_deg: float = 57.0) -> dict[str, Any]:
    """Peak RSS (MB = 2^20 bytes) of detection on one frame in a fresh process, and the baselines."""
    frame = write_frame(out_dir, width, height, fov_deg)
    cli = cli_command()
    if cli is not None:
        argv, how = [*cli, "detect", str(frame), "--fov", f"{fov_deg:g}"], "graspalign detect CLI"
    else:
        argv = [sys.executable, "-c", _FALLBACK, str(frame), f"{fov_deg:g}"]
        how = "python -c (import graspalign; load_depth; detect): the CLI is not ready"
    rss, code, err = peak_rss(argv)
    base, _, _ = peak_rss([sys.executable, "-c", "pass"])
    imp, _, _ = peak_rss([sys.executable, "-c", "import graspalign.pipeline"])
    mb = rss / 2**20
    return {
        "frame": str(frame),
        "size": [width, height],
        "command": argv,
        "how": how,
        "exit_code": code,
        "stderr_tail": err if code else "",
        "peak_rss_mb": mb,
        "target_mb": TARGET_MB,
        "within_target": bool(code == 0 and mb < TARGET_MB),
        "baseline_python_mb": base / 2**20,
        "baseline_import_graspalign_mb": imp / 2**20,
    }


def memory_table(res: dict[str, Any]) -> str:
    rows = [
        (
            f"detect {res['size'][0]}x{res['size'][1]} ({res['how']})",
            res["exit_code"],
            res["peak_rss_mb"],
            "ok" if res["within_target"] else "OVER / FAILED",
        ),
        ("python -c pass", 0, res["baseline_python_mb"], ""),
        ("python -c 'import graspalign.pipeline'", 0, res["baseline_import_graspalign_mb"], ""),
    ]
    t = C.format_table(("process", "exit", "peak RSS MB", f"< {res['target_mb']:g} MB"), rows, "peak memory:")
    return t + (f"\nchild stderr: {res['stderr_tail']}" if res["stderr_tail"] else "")


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description="peak RSS of one graspalign detect process")
    p.add_argument("--out", type=Path, default=Path("out/bench"))
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    a = p.parse_args(argv)
    res = bench_memory(a.out, a.width, a.height)
    print(memory_table(res))
    print(f"wrote {C.write_json(a.out / 'memory.json', {'machine': C.machine_info(), 'memory': res})}")
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
