"""The clutter-removal protocol (VGN, Breyer et al. CoRL 2020; GIGA, Edge Grasp Network, OrbitGrasp) as tasks.

One task per trial; a trial is one pile or packed scene of ``objects_per_scene`` objects drawn from an
object set (a folder of URDF objects, ``household`` or a-l keys), cleared round by round by
:func:`graspalign.sim.clutter_trial.run_clutter`; it returns one JSON record per round. The metrics, as
the benchmark defines them:

- grasp success rate (GSR): rounds whose executed grasp lifted an object / executed grasps (rounds where
  detection offered no grasp end the trial and are not grasp attempts);
- declutter rate (DR): objects removed by grasps / objects placed (after the scene settled in the workspace).

With ``max_pushes`` > 0 a round whose detection offers no grasp pushes instead of ending the trial
(:mod:`graspalign.push`); such rounds are counted apart (``pushes``): neither grasp attempts nor failures.

Beside them, not replacing the DR: ``left_at_end`` counts the objects left at the trials' ends that no
parallel-jaw grasp can take in their final pose (:mod:`graspalign.sim.graspable`: wider than the opening
along every closing axis whose two contacts a fingertip can reach above the table), and
``dr_graspable_at_end`` is removed / (placed - those).

Both with Wilson 95 % intervals (:func:`graspalign.evaluation.summary.rate_stats`). Task seeds come from
``SeedSequence(seed, spawn_key=(scene, objects_per_scene, trial))`` alone: the same scenes whatever the
object set's path, the realignment budget (K = 0 / 1 / 3 ablations are paired) or the worker count.
"""

from __future__ import annotations

import traceback
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..errors import InputError
from ..gripper import Gripper
from .protocol import RENDER_BACKENDS, Task, TaskResult, _view_png

__all__ = [
    "CLUTTER_SCHEMA",
    "PROTOCOL",
    "ClutterConfig",
    "clutter_error_result",
    "clutter_seed",
    "execute_clutter_task",
    "make_clutter_tasks",
    "summarize_clutter",
]

PROTOCOL = "clutter-removal"
CLUTTER_SCHEMA = "graspalign/clutter-removal-v1"
FAILURE_CLASSES = ("no_grasp", "slipped", "missed", "collision", "toppled", "unstable", "error")


@dataclass(frozen=True)
class ClutterConfig:
    """One clutter-removal evaluation.

    Attributes:
        scene: "pile" or "packed".
        objects: object set: a folder of URDF objects, "household", or a-l keys ("a-l").
        trials: scenes to clear.
        objects_per_scene: objects drawn per scene (benchmark: 5).
        max_reorientations: realignments allowed per round (K; 0 = single view).
        max_pushes: pushes allowed per trial when detection offers no grasp (0: grasps only, the benchmark).
        seed: master seed (>= 0).
        gripper: finger geometry shared by the detector and the simulated hand.
        noise: the Kinect v1 noise model.
        render_backend: depth rendering backend.
        keep_images: trials with index below this keep every round's views (the montage); failed rounds
            always keep their last view.
    """

    protocol: ClassVar[str] = PROTOCOL
    scene: str
    objects: str
    trials: int
    objects_per_scene: int = 5
    max_reorientations: int = 1
    max_pushes: int = 0
    seed: int = 0
    gripper: Gripper = field(default_factory=Gripper)
    noise: bool = True
    render_backend: str = "auto"
    keep_images: int = 2

    def __post_init__(self) -> None:
        from ..sim.clutter_scenes import SCENES  # lazy: mujoco
        from ..sim.object_sets import resolve_object_set

        if self.scene not in SCENES:
            raise InputError(f"scene must be one of {', '.join(SCENES)}, got {self.scene!r}")
        resolve_object_set(self.objects)  # validates
        object.__setattr__(self, "objects", str(self.objects))
        for name in ("trials", "objects_per_scene", "max_reorientations", "max_pushes", "seed", "keep_images"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)):
                raise InputError(f"evaluation {name} must be an integer, got {val!r}")
            object.__setattr__(self, name, int(val))
        if self.trials < 1 or self.objects_per_scene < 1:
            raise InputError("trials and objects_per_scene must be >= 1")
        if min(self.max_reorientations, self.max_pushes, self.seed, self.keep_images) < 0:
            raise InputError("max_reorientations, max_pushes, seed and keep_images must be >= 0")
        if not isinstance(self.gripper, Gripper):
            raise InputError(f"gripper must be a Gripper, got {type(self.gripper).__name__}")
        if self.render_backend not in RENDER_BACKENDS:
            raise InputError(f"render backend must be one of {', '.join(RENDER_BACKENDS)}, got {self.render_backend!r}")
        object.__setattr__(self, "noise", bool(self.noise))

    @property
    def label(self) -> str:
        return f"{self.scene} {self.object_set_name}"

    @property
    def object_set_name(self) -> str:
        from ..sim.object_sets import resolve_object_set

        return resolve_object_set(self.objects).name

    def to_dict(self) -> dict[str, Any]:
        return {"protocol": PROTOCOL, **asdict(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ClutterConfig:
        d = {k: v for k, v in d.items() if k not in ("protocol", "schema")}
        d["gripper"] = Gripper(**d["gripper"])
        return cls(**d)


def clutter_seed(seed: int, scene: str, objects_per_scene: int, trial: int) -> int:
    """Deterministic 63-bit seed of one trial (independent of the object set and of K)."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(*(ord(c) for c in scene), int(objects_per_scene), int(trial)))
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def make_clutter_tasks(cfg: ClutterConfig) -> tuple[Task, ...]:
    """One task per trial (``setup`` 0, no fixed objects: the trial draws them)."""
    return tuple(
        Task(
            index=t,
            task_id=f"{cfg.scene}-n{cfg.objects_per_scene}-t{t:04d}",
            setup=0,
            objects=(),
            trial=t,
            seed=clutter_seed(cfg.seed, cfg.scene, cfg.objects_per_scene, t),
            keep_images=t < cfg.keep_images,
        )
        for t in range(cfg.trials)
    )


def _run_config(cfg: ClutterConfig, task: Task) -> Any:
    from ..sim.clutter_trial import ClutterRunConfig
    from ..sim.kinect import KinectNoise

    return ClutterRunConfig(
        scene=cfg.scene,
        objects=cfg.objects,
        n_objects=cfg.objects_per_scene,
        seed=task.seed,
        max_reorientations=cfg.max_reorientations,
        max_pushes=cfg.max_pushes,
        gripper=cfg.gripper,
        noise=KinectNoise() if cfg.noise else KinectNoise.off(),
        backend=cfg.render_backend,
        keep_images=task.keep_images,
    )


def clutter_error_result(cfg: ClutterConfig, task: Task, error: str) -> TaskResult:
    """A trial that raised or whose worker died: one record, outcome "error" (placed unknown: not in DR)."""
    rec = {
        "task": task.task_id,
        "task_index": task.index,
        "trial": task.trial,
        "attempt": 0,
        "scene": cfg.scene,
        "seed": task.seed,
        "round": 0,
        "placed": None,
        "executed": False,
        "success": False,
        "outcome": "error",
        "reason": "error",
        "error": error,
        "object": None,
        "views": [],
        "reorientations": 0,
        "timing_s": {},
        "render_backend": None,
        "trial_end": "error",
        "removed_total": 0,
        "last": True,
    }
    return TaskResult(task.task_id, (rec,))


def execute_clutter_task(cfg: ClutterConfig, task: Task) -> TaskResult:
    """Run one trial in the simulator; never raises (an exception becomes :func:`clutter_error_result`)."""
    try:
        from ..sim.clutter_trial import run_clutter

        rounds = run_clutter(_run_config(cfg, task), task.trial)
        records = tuple(
            {"task": task.task_id, "task_index": task.index, "trial": task.trial, "attempt": i, **r.record}
            for i, r in enumerate(rounds)
        )
        images: list[tuple[str, bytes]] = []
        for i, r in enumerate(rounds):
            for v, (depth, det) in zip(r.image_views, r.images, strict=True):
                push = _push_in_view(r.record, v)
                images.append((f"{task.index:05d}_{task.task_id}_r{i:02d}_v{v}.png", _view_png(depth, det, cfg, push)))
        return TaskResult(task.task_id, records, tuple(images))
    except Exception:
        return clutter_error_result(cfg, task, traceback.format_exc())


def _push_in_view(rec: Mapping[str, Any], view: int) -> tuple[np.ndarray, np.ndarray] | None:
    """A pushed round's stroke (start, end) in the camera frame of its view ``view``, for the overlay."""
    push, views = rec.get("push"), rec.get("views") or []
    if not push or view >= len(views):
        return None
    T = np.asarray(views[view]["camera_pose_world"], dtype=float)
    start = np.asarray(push["start_world"], dtype=float)
    end = start + float(push["travel"]) * np.asarray(push["direction_world"], dtype=float)
    inv = np.linalg.inv(T)
    return inv[:3, :3] @ start + inv[:3, 3], inv[:3, :3] @ end + inv[:3, 3]


def round_class(r: Mapping[str, Any]) -> str:
    """A round's class from its facts: "success", "no_grasp", "error", "empty", or the failure class of an
    executed round (:func:`graspalign.sim.clutter_trial.failure_class`; records written before
    ``toppled_target`` existed take a toppled object of the target's name as the target)."""
    if r.get("success"):
        return "success"
    if not r.get("executed"):
        return str(r.get("outcome"))
    from ..sim.clutter_trial import failure_class

    toppled = list(r.get("toppled") or [])
    tt = r.get("toppled_target")
    if tt is None:
        tt = r.get("object") in toppled
    if tt and r.get("object") in toppled:
        toppled.remove(r.get("object"))
    return failure_class(str(r.get("reason")), toppled, bool(tt))


def _dr(removed: int, placed: int) -> dict[str, Any]:
    from .summary import rate_stats

    s = rate_stats(removed, placed)
    return {"removed": s["successes"], "placed": s["attempts"], "rate": s["rate"], "ci95": s["ci95"]}


def summarize_clutter(
    cfg: ClutterConfig, records: Iterable[Mapping[str, Any]], total_tasks: int | None = None
) -> dict[str, Any]:
    """The ``summary.json`` document of a clutter-removal evaluation (pure; no wall-clock times).

    GSR over executed rounds, DR over the placed objects of completed trials, failure classes of the failed
    rounds (``no_grasp`` rounds included: each ends its trial), what collisions hit, how trials ended, the
    objects targeted, and ``per_object_set`` breakdowns.
    """
    from .summary import rate_stats

    recs = sorted(records, key=lambda r: (r["task_index"], r["attempt"]))
    total = cfg.trials if total_tasks is None else total_tasks
    sets: dict[str, list[int]] = {}
    per_obj: dict[str, list[int]] = {}
    fails: Counter = Counter()
    hits: Counter = Counter()
    ends: Counter = Counter()
    placed_hist: Counter = Counter()
    backends: set[str] = set()
    succ = att = removed = placed = wrong = no_grasp = pushes = pushes_moved = pushed_out = 0
    left = stuck = 0
    stuck_kinds: Counter = Counter()
    judged = True  # every completed trial says what it left (records written before the fields existed do not)
    for r in recs:
        name = str(r.get("object_set") or cfg.object_set_name)
        s = sets.setdefault(name, [0, 0, 0, 0])
        if r.get("executed"):
            att += 1
            s[1] += 1
            ok = bool(r["success"])
            succ += ok
            s[0] += ok
            wrong += bool(r.get("wrong_object"))
            o = per_obj.setdefault(str(r.get("object")), [0, 0])
            o[0] += ok
            o[1] += 1
        if r.get("outcome") == "pushed":
            pushes += 1
            pushes_moved += bool((r.get("push") or {}).get("moved"))
            pushed_out += len(r.get("left_workspace") or [])
        elif not r.get("success") and r.get("outcome") != "empty":
            fails[round_class(r)] += 1
            no_grasp += r.get("outcome") == "no_grasp"
            hits.update(r.get("hit") or [])
        if r.get("last"):
            ends[str(r.get("trial_end"))] += 1
            if r.get("placed") is not None:
                removed += int(r.get("removed_total") or 0)
                placed += int(r["placed"])
                s[2] += int(r.get("removed_total") or 0)
                s[3] += int(r["placed"])
                placed_hist[int(r["placed"])] += 1
                if "left_ungraspable" in r:
                    left += len(r.get("left_objects") or [])
                    stuck += len(r["left_ungraspable"])
                    stuck_kinds.update(r["left_ungraspable"])
                else:
                    judged = False
        if r.get("render_backend"):
            backends.add(str(r["render_backend"]))
    return {
        "schema": CLUTTER_SCHEMA,
        "protocol": PROTOCOL,
        "scene": cfg.scene,
        "objects": cfg.objects,
        "object_set": cfg.object_set_name,
        "objects_per_scene": cfg.objects_per_scene,
        "trials": cfg.trials,
        "max_reorientations": cfg.max_reorientations,
        "max_pushes": cfg.max_pushes,
        "seed": cfg.seed,
        "noise": cfg.noise,
        "gripper": cfg.gripper.to_dict(),
        "tasks": {"total": int(total), "completed": len({r["task"] for r in recs})},
        "gsr": rate_stats(succ, att),
        "dr": _dr(removed, placed),
        # Beside the DR, not instead of it: the objects left that no parallel jaw can take in their final pose
        # (graspalign.sim.graspable) and the DR over the other objects placed.
        "left_at_end": {
            "objects": left,
            "ungraspable": stuck,
            "ungraspable_objects": {k: int(stuck_kinds[k]) for k in sorted(stuck_kinds)},
        }
        if judged
        else None,
        "dr_graspable_at_end": _dr(removed, placed - stuck) if judged else None,
        "rounds": {
            "total": len([r for r in recs if r.get("outcome") != "empty"]),
            "executed": att,
            "no_grasp": no_grasp,
            "pushed": pushes,
        },
        # Rounds that pushed instead of grasping (--max-pushes): not grasp attempts, not failures; objects that
        # left the workspace in them are not removed (a trial whose last object was pushed out ends "cleared").
        "pushes": {"total": pushes, "moved_something": pushes_moved, "pushed_out": pushed_out},
        "failures": {k: int(fails[k]) for k in sorted(fails)},
        "wrong_object": int(wrong),
        "collision_hits": {k: int(hits[k]) for k in sorted(hits)},
        "trial_ends": {k: int(ends[k]) for k in sorted(ends)},
        "placed_per_trial": {str(k): int(placed_hist[k]) for k in sorted(placed_hist)},
        "per_object_set": {k: {"gsr": rate_stats(v[0], v[1]), "dr": _dr(v[2], v[3])} for k, v in sorted(sets.items())},
        "per_object": {k: rate_stats(*v) for k, v in sorted(per_obj.items())},
        "render_backends": sorted(backends),
    }
