"""The golden runs' inputs and the canonical form of their outputs.

Inputs: scenes of :mod:`graspalign.synthetic` rendered with fixed noise seeds (single objects, tilted views,
flat tops that need the edge-window realignment, seeded random clutter, a smaller camera) and the real
gqcnn PrimeSense / PhoXi frames in ``../shared`` when present; each run is one entry point
(``detect``, ``realign_detection``, ``realign``, ``grasp_loop``) with one configuration (downsample,
ROI, mask, seed pixel, silhouette fallback off, unknown-as-top off, no hole filling, the paper's plane
clustering, forced realignment).

Outputs: every field of the results except timing, floats as Python floats (``json`` writes their
``repr``, which reads back to the same bits); the rejected placements and the surface mask as digests
(their counts written out), to keep the files small.
"""

from __future__ import annotations

import hashlib
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from graspalign.camera import Camera, load_camera
from graspalign.pipeline import DetectConfig, LoopResult, detect, grasp_loop, realign, realign_detection
from graspalign.planes import PlaneConfig
from graspalign.results import Detection, Grasp, Plane, Realignment
from graspalign.synthetic import (
    Box,
    Cylinder,
    DepthNoise,
    Prism,
    Scene,
    demo_scenes,
    regular_polygon,
    render,
    top_down_pose,
)

HERE = Path(__file__).resolve().parent
SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
PRIMESENSE = SHARED / "gqcnn-primesense"
PHOXI = SHARED / "gqcnn-phoxi"
PRIMESENSE_ROI = (110, 80, 590, 350)  # the table area of the PrimeSense frames (x0, y0, x1, y1)

KINECT = Camera.from_fov(640, 480, 57.0)
SMALL = Camera.from_fov(320, 240, 57.0)


# ------------------------------------------------------------------------------------------------ scenes
def _random_clutter(seed: int) -> Scene:
    """Four to six boxes, cylinders and prisms at seeded positions and sizes within 0.12 m of the centre."""
    rng = np.random.default_rng(seed)
    shapes: list[Box | Cylinder | Prism] = []
    for _ in range(int(rng.integers(4, 7))):
        x, y = (float(a) for a in rng.uniform(-0.12, 0.12, 2))
        yaw = float(rng.uniform(0.0, 180.0))
        kind = int(rng.integers(0, 4))
        if kind == 0:
            size = tuple(float(a) for a in rng.uniform([0.03, 0.02, 0.02], [0.07, 0.05, 0.07]))
            shapes.append(Box.on_table(size, x, y, yaw))
        elif kind == 1:
            shapes.append(Cylinder.upright(float(rng.uniform(0.015, 0.035)), float(rng.uniform(0.03, 0.09)), x, y))
        elif kind == 2:
            shapes.append(Cylinder.lying(float(rng.uniform(0.012, 0.025)), float(rng.uniform(0.06, 0.11)), x, y, yaw))
        else:
            n = int(rng.integers(3, 7))
            shapes.append(
                Prism.upright(
                    regular_polygon(n, float(rng.uniform(0.02, 0.035))), float(rng.uniform(0.03, 0.07)), x, y, yaw
                )
            )
    return Scene(tuple(shapes))


def _scene(name: str, camera: Camera) -> tuple[Scene, np.ndarray]:
    """Scene and camera pose ``T_world_cam`` by name: a demo scene, ``<demo>@tilt<axis><deg>``, a flat-top
    case or ``random<seed>``."""
    if name.startswith("random"):
        return _random_clutter(int(name[6:])), top_down_pose(0.65)
    trapezoid = np.array([[-0.06, 0.0], [0.06, 0.0], [0.04, 0.03], [-0.04, 0.03]])
    flat = {
        # Flat tops seen from straight above, the seed window sees no other face: the edge-window search.
        "big_box": Scene((Box.on_table((0.14, 0.11, 0.05), yaw_deg=25.0),)),  # no face beside the top at all
        "tall_box_offset": Scene((Box.on_table((0.10, 0.10, 0.12), 0.08, 0.0, 0.0),)),
        "hex_top": Scene((Prism.lying(regular_polygon(6, 0.05, phase_deg=0.0), 0.12, yaw_deg=20.0),)),
        "octagon_top": Scene((Prism.lying(regular_polygon(8, 0.05, phase_deg=22.5), 0.12, yaw_deg=-10.0),)),
        "trapezoid_top": Scene((Prism.lying(trapezoid, 0.14, yaw_deg=30.0),)),
        "trapezoid_offset": Scene((Prism.lying(trapezoid, 0.12, 0.06, 0.04, yaw_deg=100.0),)),
    }
    if name in flat:
        return flat[name], top_down_pose(0.6)
    base, _, view = name.partition("@")
    scene, pose = demo_scenes(camera)[base]
    if view:  # "tiltx20": the camera turned about the world axis around the point below it
        pose = top_down_pose(0.65, tilt_deg=float(view[5:]), tilt_axis="x" if view[4] == "x" else "y")
    return scene, pose


@cache
def synthetic_depth(name: str, seed: int | None, small: bool = False) -> tuple[np.ndarray, Camera]:
    """The rendering of scene ``name`` (read-only), Kinect-like noise with ``seed`` (``None``: exact)."""
    camera = SMALL if small else KINECT
    scene, pose = _scene(name, camera)
    noise = None if seed is None else DepthNoise()
    depth = render(scene, camera, pose, noise=noise, rng=seed).depth
    depth.flags.writeable = False
    return depth, camera


@cache
def real_frame(source: str, index: int) -> tuple[np.ndarray, Camera, np.ndarray]:
    """Depth, camera and segmentation mask of a shared real frame: ``single``, ``clutter`` (PrimeSense) or
    ``phoxi``."""
    if source == "phoxi":
        d, cam_file = PHOXI, PHOXI / "phoxi.intr"
    else:
        d, cam_file = (
            PRIMESENSE / ("single_object" if source == "single" else "clutter"),
            PRIMESENSE / "primesense.intr",
        )
    depth = np.load(d / f"depth_{index}.npy")
    seg = cv2.imread(str(d / f"segmask_{index}.png"), cv2.IMREAD_UNCHANGED)
    seg = (seg if seg.ndim == 2 else seg[..., 0]) > 0
    return depth, load_camera(cam_file), seg


# -------------------------------------------------------------------------------------------------- runs
@dataclass(frozen=True)
class Run:
    """One golden run.

    Attributes:
        name: unique, ``<input>/<entry>[-<variant>]``.
        scene: synthetic scene name, or ``real:<source>:<index>``.
        seed: noise seed of the rendering (``None``: exact depth).
        entry: ``detect``, ``realign_detection``, ``realign`` or ``loop``.
        config: :class:`DetectConfig` of the run.
        options: ``roi``, ``mask`` (``"circle"`` or ``"segmask"``), ``seed_px``, ``small`` (320x240 camera),
            ``always_realign`` (detect's ``realign_if`` is always true).
    """

    name: str
    scene: str
    seed: int | None
    entry: str = "detect"
    config: DetectConfig = field(default_factory=DetectConfig)
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def real(self) -> bool:
        return self.scene.startswith("real:")


_D = DetectConfig()
DOWNSAMPLE = replace(_D, downsample=0.5)
NO_SILHOUETTE = replace(_D, silhouette_fallback=False)
NO_UNKNOWN_TOP = replace(_D, unknown_inside_top=False)
NO_FILL = replace(_D, fill_holes_px=0)
PAPER_PLANES = replace(_D, planes=PlaneConfig(method="paper"))
NO_REALIGN = replace(_D, realign_on_failure=False)
TOP1 = replace(_D, top_k=1, candidate_batch=8)


def _runs() -> list[Run]:
    runs: list[Run] = []

    def add(
        scene: str,
        seed: int | None,
        entry: str = "detect",
        variant: str = "",
        config: DetectConfig = _D,
        **options: Any,
    ) -> None:
        tag = scene if seed is None else f"{scene}~{seed}"
        name = f"{tag}/{entry}" + (f"-{variant}" if variant else "")
        runs.append(Run(name, scene, seed, entry, config, tuple(sorted(options.items()))))

    demos = ("box", "cylinder", "clutter", "wide_box", "lying_prism", "tilted_box")
    for name in demos:  # single objects and the demo clutter, two noise seeds and exact depth
        add(name, 0)
        add(name, 1)
        add(name, None)
    for name in ("box", "cylinder", "clutter", "lying_prism"):  # tilted views
        add(f"{name}@tiltx20", 2)
        add(f"{name}@tilty-25", 3)
    for name in ("big_box", "tall_box_offset", "hex_top", "octagon_top", "trapezoid_top", "trapezoid_offset"):
        add(name, 4)  # flat tops: the edge-window search
        add(name, 5, "realign_detection")
        add(name, None, "realign")
    add("trapezoid_top", 4, "detect", "paper", PAPER_PLANES)
    add("trapezoid_top", 4, "detect", "norealign", NO_REALIGN)
    for seed in range(6):  # seeded random clutter
        add(f"random{seed}", seed)
    add("random0", 0, "detect", "top1", TOP1)
    for name in ("clutter", "box", "tilted_box", "wide_box", "random1"):  # downsample
        add(name, 0, "detect", "ds05", DOWNSAMPLE)
    for name in ("cylinder", "lying_prism", "tilted_box", "clutter", "random2"):  # silhouette fallback off
        add(name, 0, "detect", "nosil", NO_SILHOUETTE)
    for name in ("clutter", "tilted_box", "random3"):
        add(name, 0, "detect", "nounknown", NO_UNKNOWN_TOP)
        add(name, 0, "detect", "nofill", NO_FILL)
    add("clutter", 0, "detect", "roi-left", roi=(0, 0, 320, 480))
    add("clutter", 0, "detect", "roi-corner", roi=(330, 250, 640, 480))
    add("clutter", 1, "detect", "mask", mask="circle")
    add("random4", 0, "detect", "roi-mask", roi=(100, 60, 560, 420), mask="circle")
    add("clutter", 0, "detect", "seedpx", seed_px=(250, 300))
    add("clutter", 1, "detect", "seedpx", seed_px=(420, 180))
    add("box", 0, "detect", "always", always_realign=True)
    add("tilted_box", 1, "detect", "always", always_realign=True)
    for name in ("lying_prism", "tilted_box", "box", "clutter"):
        add(name, 0, "realign_detection")
        add(name, 1, "realign")
    add("lying_prism", 0, "realign_detection", "paper", PAPER_PLANES)
    add("tilted_box", 0, "realign", "paper", PAPER_PLANES)
    add("clutter", 0, "detect", "small", small=True)
    add("lying_prism", 0, "detect", "small", small=True)
    add("trapezoid_top", 4, "realign_detection", "small", small=True)
    for name in ("lying_prism", "trapezoid_top", "tilted_box"):  # the closed loop over rendered views
        add(name, 6, "loop")
    # The shared real frames (skipped when absent).
    for i in range(5):
        add(f"real:single:{i}", None, "detect", roi=PRIMESENSE_ROI)
        add(f"real:single:{i}", None, "realign_detection", roi=PRIMESENSE_ROI)
    for i in range(2):
        add(f"real:clutter:{i}", None, "detect", roi=PRIMESENSE_ROI)
        add(f"real:clutter:{i}", None, "detect", "segmask", mask="segmask")
        add(f"real:clutter:{i}", None, "realign_detection", roi=PRIMESENSE_ROI)
        add(f"real:phoxi:{i}", None, "detect")
        add(f"real:phoxi:{i}", None, "detect", "segmask", mask="segmask")
        add(f"real:phoxi:{i}", None, "realign_detection")
    names = [r.name for r in runs]
    assert len(set(names)) == len(names), "golden run names must be unique"
    return runs


RUNS: tuple[Run, ...] = tuple(_runs())


def real_data_missing(run: Run) -> str | None:
    """Why a real run cannot run here, or ``None``."""
    if not run.real:
        return None
    source = run.scene.split(":")[1]
    root = PHOXI if source == "phoxi" else PRIMESENSE
    return None if root.is_dir() else f"shared real frames not found under {root.resolve()}"


def _circle_mask(h: int, w: int) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    return (u - 0.5 * w) ** 2 + (v - 0.5 * h) ** 2 <= (0.42 * min(h, w)) ** 2


def execute(run: Run) -> Any:
    """The canonical output of ``run`` (JSON-ready)."""
    opts = dict(run.options)
    if run.real:
        _, source, index = run.scene.split(":")
        depth, camera, seg = real_frame(source, int(index))
    else:
        depth, camera = synthetic_depth(run.scene, run.seed, bool(opts.get("small")))
        seg = None
    mask = None
    if opts.get("mask") == "circle":
        mask = _circle_mask(camera.height, camera.width)
    elif opts.get("mask") == "segmask":
        mask = seg
    roi = opts.get("roi")
    cfg = run.config
    if run.entry == "detect":
        realign_if = (lambda g: True) if opts.get("always_realign") else None
        return detection_record(
            detect(depth, camera, roi=roi, mask=mask, config=cfg, seed_px=opts.get("seed_px"), realign_if=realign_if)
        )
    if run.entry == "realign_detection":
        return detection_record(realign_detection(depth, camera, roi=roi, mask=mask, config=cfg))
    if run.entry == "realign":
        return realignment_record(realign(depth, camera, roi=roi, mask=mask, config=cfg))
    if run.entry == "loop":
        return loop_record(grasp_loop(_viewer(run.scene, run.seed or 0, camera), camera, config=cfg))
    raise ValueError(f"unknown entry {run.entry!r}")


def _viewer(name: str, seed: int, camera: Camera) -> Callable[[np.ndarray], np.ndarray]:
    """``view(pose)`` for :func:`grasp_loop`: the scene rendered from the initial pose times ``pose``, the
    k-th view with noise seed ``seed + k``."""
    scene, pose0 = _scene(name, camera)
    calls = [0]

    def view(pose: np.ndarray) -> np.ndarray:
        k = calls[0]
        calls[0] += 1
        return render(scene, camera, pose0 @ pose, noise=DepthNoise(), rng=seed + k).depth

    return view


# ------------------------------------------------------------------------------------- canonical records
def _floats(a: Any) -> Any:
    """Nested lists of Python floats (exact) of an array or sequence."""
    return np.asarray(a, dtype=np.float64).tolist()


def _digest(values: bytes) -> str:
    return hashlib.sha256(values).hexdigest()[:32]


def grasp_record(g: Grasp) -> dict[str, Any]:
    return {
        "position": _floats(g.position),
        "rotation": _floats(g.rotation),
        "width": float(g.width),
        "opening": float(g.opening),
        "depth": float(g.depth),
        "score": float(g.score),
        "pixel": _floats(g.pixel),
        "contacts": _floats(g.contacts),
    }


def plane_record(p: Plane) -> dict[str, Any]:
    return {"normal": _floats(p.normal), "point": _floats(p.point), "inliers": int(p.inliers), "rms": float(p.rms)}


def realignment_record(r: Realignment | None) -> dict[str, Any] | None:
    if r is None:
        return None
    return {
        "plane": plane_record(r.plane),
        "camera_pose": _floats(r.camera_pose),
        "tilt_deg": float(r.tilt_deg),
        "candidates": [plane_record(p) for p in r.candidates],
    }


def detection_record(d: Detection) -> dict[str, Any]:
    """Every field of a :class:`Detection` except ``timing_ms``."""
    t = d.target
    rej = d.rejections
    rej_bytes = b"".join(
        struct.pack("<3d", float(r.pixel[0]), float(r.pixel[1]), float(r.angle)) + r.reason.encode() + b";" for r in rej
    )
    reasons: dict[str, int] = {}
    for r in rej:
        reasons[r.reason] = reasons.get(r.reason, 0) + 1
    mask = d.surface_mask
    return {
        "image": [int(d.width), int(d.height)],
        "target": None
        if t is None
        else {
            "pixel": [int(t.pixel[0]), int(t.pixel[1])],
            "point": _floats(t.point),
            "surface_pixels": int(t.surface_pixels),
            "height": None if math.isnan(t.height) else float(t.height),
        },
        "grasps": [grasp_record(g) for g in d.grasps],
        "realignment": realignment_record(d.realignment),
        "rejections": {"count": len(rej), "reasons": dict(sorted(reasons.items())), "sha256": _digest(rej_bytes)},
        "contour": None if d.contour is None else _floats(d.contour),
        "surface_mask": None
        if mask is None
        else {"pixels": int(np.count_nonzero(mask)), "sha256": _digest(np.packbits(np.asarray(mask, bool)).tobytes())},
        "support_normal": None if d.support_normal is None else _floats(d.support_normal),
    }


def loop_record(r: LoopResult) -> dict[str, Any]:
    return {
        "grasp": None if r.grasp is None else grasp_record(r.grasp),
        "grasp_pose": None if r.grasp_pose is None else _floats(r.grasp_pose),
        "views": [{"pose": _floats(p), "detection": detection_record(d)} for p, d in r.views],
        "reorientations": int(r.reorientations),
        "grasp_view": r.grasp_view,
    }


# ----------------------------------------------------------------------------------------------- compare
def first_difference(expected: Any, got: Any, path: str = "") -> str | None:
    """The first field where ``got`` differs from ``expected`` (floats by their bits), or ``None``."""
    if isinstance(expected, float) or isinstance(got, float):
        if not (
            isinstance(expected, (float, int))
            and isinstance(got, (float, int))
            and type(expected) is type(got)
            and float(expected).hex() == float(got).hex()
        ):
            return f"{path}: expected {expected!r}, got {got!r}"
        return None
    if isinstance(expected, dict) and isinstance(got, dict):
        for k in expected.keys() | got.keys():
            if k not in got or k not in expected:
                return f"{path}.{k}: {'missing' if k not in got else 'unexpected'}"
        for k in expected:
            diff = first_difference(expected[k], got[k], f"{path}.{k}")
            if diff:
                return diff
        return None
    if isinstance(expected, list) and isinstance(got, list):
        if len(expected) != len(got):
            return f"{path}: expected {len(expected)} items, got {len(got)}"
        for i, (e, g) in enumerate(zip(expected, got, strict=True)):
            diff = first_difference(e, g, f"{path}[{i}]")
            if diff:
                return diff
        return None
    if type(expected) is not type(got) or expected != got:
        return f"{path}: expected {expected!r}, got {got!r}"
    return None


def golden_file(run: Run) -> Path:
    """Where ``run``'s output is recorded: ``real.json`` or ``synthetic.json``."""
    return HERE / ("real.json" if run.real else "synthetic.json")
