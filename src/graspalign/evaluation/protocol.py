"""The paper's evaluation protocol (Vogt et al. 2022, Section 4) as a list of independent, seeded tasks.

Setup 1 places every object alone on the table: one task per (object, trial), so ``trials`` outcomes per
object. Setups 2 (a group a few cm apart) and 3 (a dense bin) put all the given objects into one scene:
one task per trial, in which every object gets exactly one outcome. The paper ran objects a-f in setups
1-3 and g-l in setup 1, 10 trials each, with one reorientation allowed.

Each task's seed comes from ``numpy.random.SeedSequence`` over (seed, setup, objects, trial) alone, so
a task's result does not depend on which other tasks run, how many workers run them or in which order.
A task executes one :func:`graspalign.sim.trial.run_scene` and returns one JSON record per object
attempt; an exception becomes one ``"reason": "error"`` record per object carrying the traceback.

Sensor faults (``noise_scale``, ``dropout``, ``holes``, ``hole_radius_px``, ``focal_error``, ``pose_error_deg``,
``pose_error_mm``) degrade the simulated sensor or the calibration the detector is given; they never change a
task's seed, so a fault study run with one master seed compares conditions on the same scenes.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..gripper import Gripper

if TYPE_CHECKING:
    from .clutter import ClutterConfig

__all__ = [
    "FAULT_DEFAULTS",
    "RENDER_BACKENDS",
    "EvalConfig",
    "Task",
    "TaskFn",
    "TaskResult",
    "error_result",
    "execute_task",
    "make_tasks",
    "run_config",
    "task_seed",
]

RENDER_BACKENDS = (
    "auto",
    "egl",
    "osmesa",
    "raycast",
)  # sim.kinect.BACKENDS plus "auto"; not imported: no mujoco
# Sensor-fault fields of EvalConfig and their no-fault defaults. At these values a field is left out of
# to_dict(), so configurations (and resume checks) of evaluations made before the fields existed are unchanged.
FAULT_DEFAULTS: dict[str, float | None] = {
    "noise_scale": 1.0,
    "dropout": None,
    "holes": 0.0,
    "hole_radius_px": 6.0,
    "focal_error": 0.0,
    "pose_error_deg": 0.0,
    "pose_error_mm": 0.0,
}


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation: a setup, its objects and the number of trials.

    Attributes:
        setup: 1 (isolated objects), 2 (a group a few cm apart) or 3 (a dense bin).
        objects: object keys (``"a-f"``-style strings are parsed); setup 1 needs distinct keys, setups 2/3
            may repeat a key to put several copies into the scene.
        trials: setup 1: runs per object; setups 2/3: runs of the whole scene (paper: 10).
        max_reorientations: realignments allowed per attempt (paper: 1; 0 = single-view baseline).
        seed: master seed (>= 0) from which every task's seed is derived.
        gripper: finger geometry shared by the detector and the simulated hand.
        noise: simulate the Kinect v1 noise model (``False``: clean depth, for ablations).
        render_backend: depth rendering backend of the simulator ("auto", "egl", "osmesa", "raycast").
        keep_images: tasks with index below this keep their views for the report's montage (bounds memory
            and disk; the images do not influence any result).
        noise_scale: sensor fault: multiplies the Kinect model's axial noise (0 = none, 1 = the model, 4 = four
            times); needs ``noise``.
        dropout: sensor fault: probability that a pixel reads invalid, in [0, 1]; ``None`` keeps the Kinect
            model's 0.005. Needs ``noise``.
        holes: sensor fault: fraction of the image, in [0, 1), lost in blob-shaped invalid regions (clustered
            dropout that the 2-pixel hole filling cannot bridge; see :class:`graspalign.sim.kinect.KinectNoise`);
            0 = none. Needs ``noise``.
        hole_radius_px: mean radius of the ``holes`` blobs in pixels (> 0; default 6); needs ``holes`` > 0.
        focal_error: sensor fault: relative error of the focal lengths the detector is told (0.05: it believes
            fx, fy 5 % larger than the sensor's), in (-1, 1].
        pose_error_deg, pose_error_mm: hand-eye calibration fault: the camera really sits rotated by this angle
            (degrees, about a random axis) and shifted by this distance (millimetres, random direction) from
            where the robot believes, drawn once per run from its seed; grasps execute in the believed frame.
        robot: "none" (a free hand and camera, every pose reachable) or "ur5e" (the arm of
            :mod:`graspalign.sim.arm` carries the camera and the hand; unreachable views and grasps are skipped).
        workspace: "given" (the simulator's workspace polygon as the detector's mask) or "auto" (no mask: the
            detector finds the table or bin itself, :mod:`graspalign.workspace`).
    """

    setup: int
    objects: tuple[str, ...]
    trials: int
    max_reorientations: int = 1
    seed: int = 0
    gripper: Gripper = field(default_factory=Gripper)
    noise: bool = True
    render_backend: str = "auto"
    keep_images: int = 6
    noise_scale: float = 1.0
    dropout: float | None = None
    holes: float = 0.0
    hole_radius_px: float = 6.0
    focal_error: float = 0.0
    pose_error_deg: float = 0.0
    pose_error_mm: float = 0.0
    robot: str = "none"
    workspace: str = "given"

    def __post_init__(self) -> None:
        from ..sim.objects import parse_object_keys  # lazy: mujoco

        objs = parse_object_keys(self.objects) if isinstance(self.objects, str) else tuple(self.objects)
        if not objs:
            raise InputError("an evaluation needs at least one object")
        parse_object_keys(",".join(objs))  # validates every key
        object.__setattr__(self, "objects", objs)
        for name in ("setup", "trials", "max_reorientations", "seed", "keep_images"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)):
                raise InputError(f"evaluation {name} must be an integer, got {val!r}")
            object.__setattr__(self, name, int(val))
        if self.robot not in ("none", "ur5e"):
            raise InputError(f"robot must be 'none' or 'ur5e', got {self.robot!r}")
        if self.setup not in (1, 2, 3):
            raise InputError(f"setup must be 1, 2 or 3, got {self.setup}")
        if self.trials < 1:
            raise InputError(f"trials must be >= 1, got {self.trials}")
        if self.max_reorientations < 0 or self.seed < 0 or self.keep_images < 0:
            raise InputError("max_reorientations, seed and keep_images must be >= 0")
        if self.setup == 1 and len(set(objs)) != len(objs):
            raise InputError(f"setup 1 runs each object alone; repeated keys in {','.join(objs)!r} make no sense")
        if not isinstance(self.gripper, Gripper):
            raise InputError(f"gripper must be a Gripper, got {type(self.gripper).__name__}")
        if self.render_backend not in RENDER_BACKENDS:
            raise InputError(f"render backend must be one of {', '.join(RENDER_BACKENDS)}, got {self.render_backend!r}")
        object.__setattr__(self, "noise", bool(self.noise))
        self._check_faults()
        if self.workspace not in ("given", "auto"):
            raise InputError(f"workspace must be 'given' or 'auto', got {self.workspace!r}")

    def _check_faults(self) -> None:
        for name in FAULT_DEFAULTS:
            val = getattr(self, name)
            if val is None and name == "dropout":
                continue
            if (
                isinstance(val, bool)
                or not isinstance(val, (int, float, np.integer, np.floating))
                or not math.isfinite(float(val))
            ):
                raise InputError(f"evaluation {name} must be a finite number, got {val!r}")
            object.__setattr__(self, name, float(val))
        if self.noise_scale < 0:
            raise InputError(f"noise_scale must be >= 0 (a multiple of the Kinect noise), got {self.noise_scale}")
        if self.dropout is not None and not 0.0 <= self.dropout <= 1.0:
            raise InputError(f"dropout is a probability in [0, 1], got {self.dropout}")
        if not 0.0 <= self.holes < 1.0:
            raise InputError(f"holes is the fraction of the image lost in holes, in [0, 1), got {self.holes}")
        if self.hole_radius_px <= 0:
            raise InputError(f"hole_radius_px is a blob radius in pixels and must be > 0, got {self.hole_radius_px}")
        if self.holes == 0 and self.hole_radius_px != FAULT_DEFAULTS["hole_radius_px"]:
            raise InputError(f"hole_radius_px ({self.hole_radius_px}) sizes the holes: it needs holes > 0")
        if not -1.0 < self.focal_error <= 1.0:
            raise InputError(f"focal_error is relative and must be in (-1, 1], got {self.focal_error}")
        if not 0.0 <= self.pose_error_deg <= 180.0 or self.pose_error_mm < 0:
            raise InputError(
                f"pose errors must be in [0, 180] degrees and >= 0 mm, got {self.pose_error_deg} deg, "
                f"{self.pose_error_mm} mm"
            )
        if not self.noise and (self.noise_scale != 1.0 or self.dropout is not None or self.holes != 0):
            raise InputError("noise_scale, dropout and holes modify the Kinect noise model: they need noise on")

    def faults(self) -> dict[str, float]:
        """The sensor-fault fields that differ from :data:`FAULT_DEFAULTS` (empty: a fault-free evaluation)."""
        return {k: getattr(self, k) for k, v in FAULT_DEFAULTS.items() if getattr(self, k) != v}

    def to_dict(self) -> dict[str, Any]:
        """JSON-able fields (objects as a list, gripper as its dict); fault fields only when set."""
        d = asdict(self)
        d["objects"] = list(self.objects)
        for k, v in FAULT_DEFAULTS.items():
            if d[k] == v:
                del d[k]
        if d["robot"] == "none":  # configurations made before the arm existed stay unchanged
            del d["robot"]
        if d["workspace"] == "given":  # left out: configurations made before the field existed are unchanged
            del d["workspace"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvalConfig:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        d["objects"] = tuple(d["objects"])
        d["gripper"] = Gripper(**d["gripper"])
        return cls(**d)


@dataclass(frozen=True)
class Task:
    """One run of the simulator.

    Attributes:
        index: position in the protocol's task list (sorts records; decides ``keep_images``).
        task_id: stable identifier, e.g. ``"s1-a-t0003"`` or ``"s2-abcdef-t0003"``; the resume key.
        setup: 1, 2 or 3.
        objects: the objects in this run's scene.
        trial: trial number within the object (setup 1) or the setup (2/3), from 0.
        seed: the run's seed (see :func:`task_seed`).
        keep_images: return the depth views of this run.
    """

    index: int
    task_id: str
    setup: int
    objects: tuple[str, ...]
    trial: int
    seed: int
    keep_images: bool = False


@dataclass(frozen=True)
class TaskResult:
    """What a worker sends back: the task's records and its rendered views.

    Attributes:
        task_id: the task's id.
        records: one JSON-able dict per object attempt, in the order attempted.
        images: ``(file name, PNG bytes)`` per kept view (overlays drawn in the worker, so no depth array or
            Detection has to cross the process boundary).
    """

    task_id: str
    records: tuple[dict[str, Any], ...]
    images: tuple[tuple[str, bytes], ...] = ()


TaskFn = Callable[[EvalConfig, Task], TaskResult]


def task_seed(seed: int, setup: int, objects: tuple[str, ...], trial: int) -> int:
    """Deterministic 63-bit seed of one task from the master seed and the task's identity.

    ``SeedSequence(seed, spawn_key=(setup, trial, *codes))`` with the objects' character codes: independent
    streams for different tasks, and the same seed whatever else the evaluation contains.
    """
    codes = [ord(ch) for ch in ",".join(objects)]
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(setup), int(trial), *codes))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def make_tasks(cfg: EvalConfig) -> tuple[Task, ...]:
    """All tasks of the protocol, trial-major (setup 1 interleaves the objects, so the first tasks - those
    that keep images, and those done first - cover every object). A clutter-removal configuration
    (:class:`graspalign.evaluation.clutter.ClutterConfig`) gives one task per trial."""
    if getattr(cfg, "protocol", None) == "clutter-removal":
        from .clutter import make_clutter_tasks

        return make_clutter_tasks(cfg)  # type: ignore[arg-type]
    groups: list[tuple[str, ...]] = [(k,) for k in cfg.objects] if cfg.setup == 1 else [cfg.objects]
    tasks: list[Task] = []
    for trial in range(cfg.trials):
        for objs in groups:
            i = len(tasks)
            tasks.append(
                Task(
                    index=i,
                    task_id=f"s{cfg.setup}-{''.join(objs)}-t{trial:04d}",
                    setup=cfg.setup,
                    objects=objs,
                    trial=trial,
                    seed=task_seed(cfg.seed, cfg.setup, objs, trial),
                    keep_images=i < cfg.keep_images,
                )
            )
    return tuple(tasks)


def run_config(cfg: EvalConfig, task: Task) -> Any:
    """The simulator's :class:`graspalign.sim.trial.RunConfig` of a task."""
    from ..sim.kinect import KinectNoise
    from ..sim.trial import RunConfig

    if cfg.noise:
        dropout: dict[str, Any] = {} if cfg.dropout is None else {"dropout": cfg.dropout}  # else its default
        noise = KinectNoise(scale=cfg.noise_scale, holes=cfg.holes, hole_radius=cfg.hole_radius_px, **dropout)
    else:
        noise = KinectNoise.off()
    return RunConfig(
        setup=task.setup,
        objects=task.objects,
        seed=task.seed,
        max_reorientations=cfg.max_reorientations,
        gripper=cfg.gripper,
        noise=noise,
        backend=cfg.render_backend,
        keep_images=task.keep_images,
        focal_error=cfg.focal_error,
        pose_error_deg=cfg.pose_error_deg,
        pose_error_m=cfg.pose_error_mm / 1000.0,
        robot=cfg.robot,
        auto_workspace=cfg.workspace == "auto",
    )


def _task_fields(task: Task, attempt: int) -> dict[str, Any]:
    return {"task": task.task_id, "task_index": task.index, "trial": task.trial, "attempt": attempt}


def error_result(cfg: EvalConfig, task: Task, error: str) -> TaskResult:
    """The records of a task that raised or whose worker died: every object of the run fails with
    ``"reason": "error"`` and the ``error`` text (a traceback)."""
    if getattr(cfg, "protocol", None) == "clutter-removal":
        from .clutter import clutter_error_result

        return clutter_error_result(cfg, task, error)  # type: ignore[arg-type]
    recs: tuple[dict[str, Any], ...] = tuple(
        {
            **_task_fields(task, i),
            "setup": task.setup,
            "run": task.trial,
            "seed": task.seed,
            "max_reorientations": cfg.max_reorientations,
            "object": key,
            "instance": None,
            "success": False,
            "reason": "error",
            "error": error,
            "grasp": None,
            "views": [],
            "reorientations": 0,
            "timing_s": {},
            "render_backend": None,
        }
        for i, key in enumerate(task.objects)
    )
    return TaskResult(task.task_id, recs)


def _view_png(
    depth: np.ndarray,
    detection: Any,
    cfg: EvalConfig | ClutterConfig,
    push: tuple[np.ndarray, np.ndarray] | None = None,
) -> bytes:
    """One view as PNG: the detection overlay (with a push's stroke, camera-frame start and end, when given),
    or a colour-mapped depth if the overlay is unavailable."""
    import cv2

    try:
        from ..overlay import draw_push, render_overlay
        from ..sim.kinect import KINECT_V1

        img = render_overlay(depth, detection, KINECT_V1, cfg.gripper, scale=1)
        if push is not None:
            draw_push(img, push[0], push[1], KINECT_V1, scale=1)
    except Exception:  # overlay missing or failing must not cost the trial its record
        z = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        valid = z > 0
        lo, hi = (float(z[valid].min()), float(z[valid].max())) if valid.any() else (0.0, 1.0)
        u8 = np.where(valid, 255 - np.clip((z - lo) / max(hi - lo, 1e-6) * 254, 0, 254), 0).astype(np.uint8)
        img = cv2.applyColorMap(u8, cv2.COLORMAP_VIRIDIS)
        img[~valid] = 0
    ok, buf = cv2.imencode(".png", img)
    return buf.tobytes() if ok else b""


def execute_task(cfg: EvalConfig, task: Task) -> TaskResult:
    """Run one task in the simulator; never raises (an exception becomes :func:`error_result`)."""
    if getattr(cfg, "protocol", None) == "clutter-removal":
        from .clutter import execute_clutter_task

        return execute_clutter_task(cfg, task)  # type: ignore[arg-type]
    try:
        from ..sim.trial import run_scene

        attempts = run_scene(run_config(cfg, task), task.trial)
        records = tuple({**_task_fields(task, i), **a.record} for i, a in enumerate(attempts))
        images: list[tuple[str, bytes]] = []
        seen: set[int] = set()
        for i, a in enumerate(attempts):
            if not a.images or id(a.images[0][0]) in seen:  # "no_target" attempts share one set of views
                continue
            seen.add(id(a.images[0][0]))
            for v, (depth, det) in enumerate(a.images):
                name = f"{task.index:05d}_{task.task_id}_{i:02d}{a.record['object']}_v{v}.png"
                images.append((name, _view_png(depth, det, cfg)))
        return TaskResult(task.task_id, records, tuple(images))
    except Exception:
        return error_result(cfg, task, traceback.format_exc())
