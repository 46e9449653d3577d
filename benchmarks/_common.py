"""Shared helpers of the benchmark scripts: single-thread setup, timing statistics, the machine
description, plain-text tables and the benchmark frames (synthetic Kinect scenes and real gqcnn frames).

Import this module before numpy (the scripts do) so that the thread limits reach the BLAS/OpenMP pools.
Frames: camera optical frame (x right, y down, z forward), metres; depth images float32 ``(H, W)``.
"""

from __future__ import annotations

import os

THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)
# Medians are quoted for ONE core: the pools read these when numpy/cv2/open3d load their native code.
for _var in THREAD_VARS:
    os.environ[_var] = "1"

import datetime  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, TypeVar  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from graspalign.camera import Camera, load_camera  # noqa: E402
from graspalign.synthetic import (  # noqa: E402
    Box,
    Cylinder,
    DepthNoise,
    Prism,
    Rendering,
    Scene,
    Shape,
    demo_scenes,
    regular_polygon,
    render,
    rot,
    top_down_pose,
    top_z,
)

REPO = Path(__file__).resolve().parents[1]
REAL_DIR = REPO.parent / "shared" / "data" / "real" / "gqcnn-primesense"
REAL_ROI = (110, 80, 590, 350)  # (x0, y0, x1, y1) px: the bin of the gqcnn PrimeSense frames
KINECT = Camera.from_fov(640, 480, 57.0)
CAMERA_HEIGHT = 0.65  # m, top-down camera above the table, as in demo_scenes
T = TypeVar("T")


def single_thread() -> None:
    """Limit OpenCV to one thread (the numpy/BLAS limits are set when this module is imported)."""
    cv2.setNumThreads(1)


# ------------------------------------------------------------------------------------------------ timing
def summarize(samples_ms: Sequence[float]) -> dict[str, float]:
    """Statistics of wall times in milliseconds.

    Returns:
        ``n``, ``median``, ``p95`` (linear interpolation), ``mean``, ``min`` (ms) and ``fps`` =
        1000 / median (the rate if only this part ran), NaN entries for an empty sample.
    """
    a = np.asarray(samples_ms, dtype=np.float64)
    if a.size == 0:
        nan = float("nan")
        return {"n": 0, "median": nan, "p95": nan, "mean": nan, "min": nan, "fps": nan}
    med = float(np.median(a))
    return {
        "n": int(a.size),
        "median": med,
        "p95": float(np.percentile(a, 95)),
        "mean": float(a.mean()),
        "min": float(a.min()),
        "fps": 1000.0 / med if med > 0 else float("inf"),
    }


def timed(fn: Callable[[], T]) -> tuple[T, float]:
    """``(fn(), wall ms)``. The garbage collector runs before and is off during the call, so that a
    collection triggered by earlier allocations does not land in this sample."""
    gc.collect()
    gc.disable()
    try:
        t0 = time.perf_counter_ns()
        r = fn()
        return r, (time.perf_counter_ns() - t0) * 1e-6
    finally:
        gc.enable()


def time_calls(fn: Callable[[], object], repeats: int, warmup: int = 1) -> np.ndarray:
    """Wall times ``(repeats,)`` in ms of ``fn()`` (see :func:`timed`), after ``warmup`` untimed calls."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    for _ in range(warmup):
        fn()
    return np.array([timed(fn)[1] for _ in range(repeats)])


def loglog_exponent(x: Sequence[float], y: Sequence[float]) -> float:
    """Slope ``b`` of the least-squares fit ``log y = a + b log x`` (``y ~ x^b``); needs >= 2 points."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    if lx.size < 2:
        raise ValueError("a log-log fit needs at least two points")
    return float(np.polyfit(lx, ly, 1)[0])


# ----------------------------------------------------------------------------------------------- machine
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _versions() -> dict[str, str | None]:
    import scipy

    import graspalign

    v: dict[str, str | None] = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "scipy": scipy.__version__,
        "graspalign": graspalign.__version__,
    }
    try:
        from importlib.metadata import version

        v["open3d"] = version("open3d")  # metadata only: importing open3d costs a second and 300 MB
    except Exception:
        v["open3d"] = None
    return v


def _git_head() -> str | None:
    try:
        r = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None


def speed_probe(repeats: int = 15) -> float:
    """Median ms of a fixed reference workload like detect's (numpy passes over a 640x480 float32 image, a
    sort, small-array calls and a Python loop). On a shared machine whose speed drifts, the probe taken
    next to a measurement says how fast the machine was then: compare runs by their probes too."""
    rng = np.random.default_rng(0)
    img = rng.random((480, 640), dtype=np.float32)
    small = rng.random((12, 5, 130), dtype=np.float32)

    def work() -> float:
        b = img * np.float32(1.5) + np.float32(0.25)
        np.sort(b[::8, ::8].ravel())
        acc = 0.0
        for _ in range(200):
            acc += float((small > 0.5).sum())
        for i in range(2000):
            acc += i * 0.5
        return acc

    work()
    return float(np.median(time_calls(work, repeats, warmup=0)))


def compiled_kernels() -> dict[str, bool]:
    """Which optional compiled kernels run (built by setup.py, not switched off by ``GRASPALIGN_NO_C=1``)."""
    from graspalign import _native

    return _native.status()


def machine_info() -> dict[str, Any]:
    """The machine and software the numbers were measured on (CPU model, cores, load, versions, date)."""
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        "cpu_model": _cpu_model(),
        "logical_cores": os.cpu_count(),
        "cores_available": affinity,
        "load_average_1_5_15": load,
        "platform": platform.platform(),
        "versions": _versions(),
        "compiled_kernels": compiled_kernels(),
        "threads": {k: os.environ.get(k) for k in THREAD_VARS} | {"cv2": cv2.getNumThreads()},
        "git_head": _git_head(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "argv": sys.argv,
    }


# ------------------------------------------------------------------------------------------------ output
def _cell(v: object) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        return f"{v:.3g}" if abs(v) >= 1000 or abs(v) < 0.01 else f"{v:.2f}"
    return str(v)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[object]], title: str | None = None) -> str:
    """A Markdown table (pastes into the README); floats with 2 decimals or 3 significant digits."""
    cells = [[_cell(v) for v in r] for r in rows]
    w = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    line = lambda r: "| " + " | ".join(c.rjust(w[i]) if i else c.ljust(w[i]) for i, c in enumerate(r)) + " |"  # noqa: E731
    out = [line(list(headers)), "|" + "|".join("-" * (x + 2) for x in w) + "|", *(line(r) for r in cells)]
    return (f"\n{title}\n" if title else "") + "\n".join(out)


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: Path, obj: object) -> Path:
    """Write ``obj`` (numpy scalars/arrays allowed; NaN as null-like NaN) as indented JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, default=_json_default, allow_nan=True) + "\n")
    return path


# ------------------------------------------------------------------------------------------------ frames
@dataclass(frozen=True)
class Frame:
    """One benchmark input.

    Attributes:
        name: scene name; ``group`` is ``"single"``, ``"setup2"``, ``"setup3"`` or ``"real"``.
        depth: float32 ``(H, W)`` metres, 0 invalid.
        camera: intrinsics matching ``depth``.
        roi: ``(x0, y0, x1, y1)`` pixel workspace or ``None``.
        rendering: the ray-cast ground truth of a synthetic frame (labels, normals, pose), else ``None``.
        scene: the synthetic scene, else ``None``.
    """

    name: str
    group: str
    depth: np.ndarray
    camera: Camera
    roi: tuple[int, int, int, int] | None = None
    rendering: Rendering | None = None
    scene: Scene | None = None


def dense_scene(seed: int = 0, n: int = 10, spread: float = 0.07) -> Scene:
    """Setup-3-like dense clutter: ``n`` mixed shapes whose centres lie within ``+-spread`` m of the
    origin, plus a 30 mm tall hexagonal prism at the origin, so that they overlap in the view; about a
    third rest on top of an earlier shape (stacked) and some lean (tilted boxes interpenetrating the table
    or a neighbour, which a ray cast allows).

    Deterministic in ``seed``.
    """
    rng = np.random.default_rng(seed)
    tri = np.array([[-0.025, 0.0], [0.025, 0.0], [0.0, 0.04]])
    shapes: list[Shape] = []
    for i in range(n):
        x, y = (float(c) for c in rng.uniform(-spread, spread, 2))
        yaw = float(rng.uniform(0.0, 180.0))
        z0 = 0.0
        if shapes and rng.random() < 0.35:  # stack on a previous object, off-centre so it overhangs
            base = shapes[int(rng.integers(len(shapes)))]
            x = float(base.centre[0] + rng.uniform(-0.02, 0.02))
            y = float(base.centre[1] + rng.uniform(-0.02, 0.02))
            z0 = top_z(base)
        kind = i % 5
        if kind == 0:
            size = (
                float(rng.uniform(0.03, 0.08)),
                float(rng.uniform(0.03, 0.06)),
                float(rng.uniform(0.02, 0.05)),
            )
            s: Shape = Box.on_table(size, x, y, yaw, z0)
        elif kind == 1:
            s = Cylinder.lying(float(rng.uniform(0.015, 0.03)), float(rng.uniform(0.06, 0.12)), x, y, yaw, z0)
        elif kind == 2:
            s = Prism.lying(tri, float(rng.uniform(0.06, 0.1)), x, y, yaw, z0)
        elif kind == 3:
            s = Cylinder.upright(float(rng.uniform(0.015, 0.03)), float(rng.uniform(0.04, 0.09)), x, y, z0)
        else:
            size = (float(rng.uniform(0.05, 0.1)), float(rng.uniform(0.03, 0.05)), 0.02)
            lean = float(rng.uniform(15.0, 35.0))
            s = Box(size, (x, y, z0 + 0.02), rot("z", yaw) @ rot("y", lean))
        shapes.append(s)
    shapes.append(Prism.upright(regular_polygon(6, 0.025), 0.03, 0.0, 0.0, 0.0, z0=0.0))
    return Scene(tuple(shapes))


def synthetic_frames(camera: Camera = KINECT, noise_seed: int = 0) -> list[Frame]:
    """Kinect-noise frames of single-object scenes (the demo's ``box``, ``cylinder``, ``wide_box``,
    ``lying_prism``, ``tilted_box`` and a box seen by a 30-degree tilted camera), setup 2 (the demo's
    ``clutter``: six objects a few cm apart) and setup 3 (:func:`dense_scene`), all 0.65 m above the table.
    """
    demos = demo_scenes(camera)
    noise = DepthNoise()
    specs: list[tuple[str, str, Scene, np.ndarray]] = [
        (name, "single", *demos[name]) for name in ("box", "cylinder", "wide_box", "lying_prism", "tilted_box")
    ]
    specs.append(
        (
            "box_tilted_view",
            "single",
            demos["box"][0],
            top_down_pose(CAMERA_HEIGHT, tilt_deg=30.0, tilt_axis="x"),
        )
    )
    specs.append(("setup2_clutter", "setup2", *demos["clutter"]))
    specs.append(("setup3_dense", "setup3", dense_scene(0), top_down_pose(CAMERA_HEIGHT)))
    frames = []
    for k, (name, group, scene, pose) in enumerate(specs):
        r = render(scene, camera, pose, noise=noise, rng=noise_seed * 1000 + k)
        frames.append(Frame(name, group, r.depth, camera, None, r, scene))
    return frames


def segmask_objects(depth: np.ndarray, segmask: np.ndarray, jump: float = 0.01, min_px: int = 40) -> np.ndarray:
    """Ground-truth object labels of a gqcnn frame: int ``(H, W)`` (0: none), the hand-made bool ``segmask`` cut
    where neighbouring ``depth`` values (m, 0 invalid) differ by more than ``jump`` (m), touching objects of a
    heap apart; 4-connected parts under ``min_px`` pixels are dropped. Shared by ``bench_workspace.py`` and
    ``tests/test_real_workspace.py``."""
    cut = ~(depth > 0)
    dv, dh = np.abs(np.diff(depth, axis=0)) > jump, np.abs(np.diff(depth, axis=1)) > jump
    cut[:-1] |= dv
    cut[1:] |= dv
    cut[:, :-1] |= dh
    cut[:, 1:] |= dh
    n, lab, stats, _ = cv2.connectedComponentsWithStats((segmask & ~cut).view(np.uint8), connectivity=4)
    keep = np.zeros(n, np.int32)
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= min_px)
    big = big[big > 0]
    keep[big] = np.arange(1, len(big) + 1)
    return keep[lab]


def real_frames(root: Path = REAL_DIR) -> tuple[list[Frame], str | None]:
    """The gqcnn PrimeSense 640x480 frames (``single_object/depth_*.npy``, ``clutter/depth_*.npy``) with
    ROI :data:`REAL_ROI`, loaded outside any timing; ``([], reason)`` when the data is absent."""
    intr = root / "primesense.intr"
    if not intr.is_file():
        return [], f"real frames skipped: {root} not found"
    from graspalign.depth_io import load_depth

    cam = load_camera(intr)
    frames = []
    for sub in ("single_object", "clutter"):
        for p in sorted((root / sub).glob("depth_*.npy")):
            d = load_depth(p).depth
            frames.append(Frame(f"real_{sub}_{p.stem.split('_')[-1]}", "real", d, cam, REAL_ROI))
    return frames, None if frames else f"real frames skipped: no depth_*.npy under {root}"


@dataclass(frozen=True)
class TargetView:
    """What realignment starts from on one frame.

    Attributes:
        depth: validated float32 ``(H, W)`` depth (``prepare_depth``; no hole filling).
        seed_px: ``(u, v)`` of the z_min seed that detection selects.
        component: bool ``(H, W)`` above-support region of the target (the realignment's surface mask).
    """

    depth: np.ndarray
    seed_px: tuple[int, int]
    component: np.ndarray


def select(frame: Frame) -> TargetView | None:
    """Target selection of :func:`graspalign.pipeline.detect` through the public ``target`` functions
    (support plane, height map, nearest object), or ``None`` when nothing stands above the support."""
    from graspalign.pipeline import DetectConfig, prepare_depth
    from graspalign.target import fit_support_plane, select_target, workspace_mask

    cfg = DetectConfig().target
    z = prepare_depth(frame.depth, frame.camera)
    allowed = workspace_mask(z.shape, frame.roi)
    plane = fit_support_plane(z, frame.camera, allowed, cfg)
    sel = select_target(z, frame.camera, plane, allowed, cfg)
    if sel is None:
        return None
    return TargetView(z, (int(sel.seed_px[0]), int(sel.seed_px[1])), sel.component)
