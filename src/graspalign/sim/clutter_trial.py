"""One trial of the clutter-removal protocol (VGN, Breyer et al. 2020) in the MuJoCo simulation.

A trial builds one pile or packed scene (:mod:`.clutter_scenes`) and clears it grasp by grasp. Per round:
the start view looks straight down at the workspace from :data:`INITIAL_HEIGHT`; the detector picks its
target and grasp (centring the camera on it and realigning up to ``max_reorientations`` times, through
:func:`graspalign.pipeline.grasp_loop`, restricted to the workspace); the grasp is executed in physics
(approach, close, lift 10 cm, hold 1 s). A round succeeds when some object is lifted and held (any object:
the benchmark's rule; one that is not the one targeted is counted as ``wrong_object``); the lifted objects
are removed. A failed round leaves the scene as physics left it. After every round, objects that left the
workspace are taken out (not counted as removed) and the rest settle again (VGN's ``remove_and_wait``).

The trial ends when the workspace is empty ("cleared"), after ``max_failures`` consecutive failed rounds
("failures"; the benchmark's 2), when detection offers no grasp after its realignments ("no_grasp"; such a
round is recorded but is not a grasp attempt, as in the benchmark), or after ``max_rounds`` rounds.
With ``max_pushes`` > 0, a round whose detection offers no grasp pushes instead, while pushes are left
(:func:`graspalign.push.plan_push` on the start view, the object the detector targeted;
:func:`.pushing.execute_push`): a "pushed" round, neither a grasp attempt nor a failure; a push that moved
nothing or was stopped is not repeated in the same direction. The benchmark has no pushes (``max_pushes = 0``).

Failure classes of an executed round (``outcome``, :func:`failure_class`): "toppled" (a neighbour tipped
over by more than 30 degrees, or the target did on a stopped approach), "collision" (the approach was
stopped; ``hit`` says by what), "slipped" (rose >= 2 cm, then lost; a target that falls and lands on its
side stays "slipped"), "missed" (closed on nothing or did not lift it), "unstable" (the physics diverged).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import mujoco
import numpy as np

from ..config import DetectConfig
from ..errors import InputError
from ..gripper import Gripper
from ..loop import LoopResult, grasp_loop, unchanged_around
from ..push import Push, PushConfig
from . import hand as hand_mod
from .clutter_scenes import SCALES, WORKSPACE_HALF, ClutterScene, build_clutter_scene, in_workspace, remove_and_wait
from .graspable import body_parts_world, parallel_jaw_graspable, support_below
from .kinect import KINECT_V1, DepthSensor, KinectNoise, add_camera
from .object_sets import resolve_object_set
from .objects import quat_to_matrix
from .pushing import execute_push
from .scenes import object_pose, remove_object, settle
from .trial import STANDOFF, _grasp_record, _hit_body, _top_down, _workspace_mask

__all__ = ["INITIAL_HEIGHT", "OUTCOMES", "TRIAL_ENDS", "ClutterRunConfig", "Round", "failure_class", "run_clutter"]

INITIAL_HEIGHT = 0.70  # m above the table: the Kinect v1 sees the whole 30 x 30 cm workspace
TOPPLE_DEG = 30.0
OUTCOMES = ("success", "no_grasp", "pushed", "slipped", "missed", "collision", "toppled", "unstable", "empty")
PUSH_MOVED = 0.01  # m: an object whose centre moved this far in a push counts as moved by it
TRIAL_ENDS = ("cleared", "failures", "no_grasp", "max_rounds")
_MISSED = {
    "empty_grasp": "missed",
    "not_lifted": "missed",
    "slipped": "slipped",
    "collision_on_approach": "collision",
    "unstable": "unstable",
}


@dataclass(frozen=True)
class ClutterRunConfig:
    """One clutter-removal trial.

    Attributes:
        scene: "pile" or "packed".
        objects: the object set: a folder of URDF objects, "household", or a-l keys ("a-l").
        n_objects: objects drawn for the scene (benchmark: 5).
        seed: seeds the objects drawn, their scales and poses, the sensor noise, every random choice.
        max_reorientations: realignments allowed per round (0 = single view).
        gripper: finger geometry shared by the detector and the simulated hand.
        noise: the Kinect model.
        backend: depth rendering backend.
        keep_images: keep every round's views (for montages); failed rounds always keep the view their grasp
            came from and their last view.
        detect: detection parameters.
        max_failures: consecutive failed rounds that end the trial (benchmark: 2).
        max_rounds: safety cap on rounds (default ``2 * n_objects + 2 + max_pushes``).
        avoid_failed: the grasp loop is given the poses of the rounds that failed since the last success
            (``grasp_loop(avoid=...)``), so that a round does not repeat the grasp that has just failed.
        remember_failures: with ``avoid_failed``, a failed grasp is also avoided after another object's
            success while the start view's depth within the hand's reach of it (half the largest opening
            plus a finger's width) is unchanged since the round it failed in (:func:`graspalign.loop.unchanged_around`):
            nothing it met has moved, so it would fail the same way. Off: the memory is cleared on every success.
        max_pushes: pushes allowed per trial (0: grasps only, the benchmark's rule). A round whose detection
            offers no grasp then pushes the object that offered none (:func:`graspalign.push.plan_push` on
            the start view; :func:`.pushing.execute_push`) instead of ending the trial; a push is a round
            ("pushed"), not a grasp attempt.
        push: the push planner's parameters.
    """

    scene: str
    objects: str
    n_objects: int = 5
    seed: int = 0
    max_reorientations: int = 1
    gripper: Gripper = field(default_factory=Gripper)
    noise: KinectNoise = field(default_factory=KinectNoise)
    backend: str = "auto"
    keep_images: bool = False
    detect: DetectConfig = field(default_factory=DetectConfig)
    max_failures: int = 2
    max_rounds: int | None = None
    avoid_failed: bool = True
    remember_failures: bool = True
    max_pushes: int = 0
    push: PushConfig = field(default_factory=PushConfig)


@dataclass(frozen=True)
class Round:
    """One round's record (one line of ``trials.jsonl``) and its kept views: ``images[k]`` = (depth,
    Detection) of view number ``image_views[k]``."""

    record: dict[str, Any]
    images: tuple[tuple[np.ndarray, Any], ...] = ()
    image_views: tuple[int, ...] = ()


def failure_class(reason: str, toppled_neighbours: list[str], target_toppled: bool) -> str:
    """The failure class of an executed round that lifted nothing, from the hand's ``reason`` and what tipped."""
    if toppled_neighbours or (target_toppled and reason == "collision_on_approach"):
        return "toppled"
    return _MISSED.get(reason, "missed")


COLUMN_HEIGHT = 0.30  # m: the workspace's column above the table that a tilted view may target (the pile's top)
_COLUMN_TILT_DEG = 20.0


def _column_mask(camera: Any, T_world_cam: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """The allowed pixels of a view: the workspace's floor as seen (rays through the polygon ``poly`` (K, 2)
    on the table) and, for a view tilted more than 20 deg from straight down, also every ray through the
    workspace's column up to :data:`COLUMN_HEIGHT`: seen obliquely (a realignment facing a box's side), an
    object standing in the workspace appears far from its floor's image."""
    mask = _workspace_mask(camera, T_world_cam, poly, 0.0)
    if T_world_cam[2, 2] > -np.cos(np.radians(_COLUMN_TILT_DEG)):  # optical axis far from straight down
        inv = np.linalg.inv(T_world_cam)
        pts = [np.column_stack([poly, np.full(len(poly), z)]) for z in np.linspace(0.0, COLUMN_HEIGHT, 7)]
        pc = np.vstack(pts) @ inv[:3, :3].T + inv[:3, 3]
        pc = pc[pc[:, 2] > 1e-3]  # in front of the camera
        if len(pc) >= 3:
            uv = camera.project(pc).astype(np.float32)
            hull = cv2.convexHull(uv)
            col = np.zeros(mask.shape, np.uint8)
            cv2.fillConvexPoly(col, np.round(hull.reshape(-1, 2) * 16).astype(np.int32), 1, shift=4)
            mask |= col.astype(bool)
    return mask


def _up(model: mujoco.MjModel, data: mujoco.MjData, inst: str) -> np.ndarray:
    return quat_to_matrix(object_pose(model, data, inst)[1])[:, 2]


def _held(
    model: mujoco.MjModel, data: mujoco.MjData, h: hand_mod.HandHandles, bodies: dict[str, int], z0: dict[str, float]
) -> list[str]:
    """Instances touching a pad that rose at least ``LIFT_OK`` since the round began."""
    touching: set[int] = set()
    for i in range(data.ncon):
        g1, g2 = int(data.contact.geom[i, 0]), int(data.contact.geom[i, 1])
        if g1 in h.pads:
            touching.add(int(model.geom_bodyid[g2]))
        elif g2 in h.pads:
            touching.add(int(model.geom_bodyid[g1]))
    return [i for i, b in bodies.items() if i in z0 and b in touching and data.xipos[b, 2] - z0[i] >= hand_mod.LIFT_OK]


def _label(name: str, scene: ClutterScene, target: str | None) -> str:
    """A contact body name as the report shows it: table, target or neighbour:<object>."""
    if name.startswith("obj_"):
        inst = name[4:]
        return "target" if inst == target else f"neighbour:{scene.name_of(inst)}"
    return "table" if name in ("world", "table") else name


def _not_executed(outcome: str, reason: str, views_rendered: int) -> dict[str, Any]:
    """The record fields of a round that executed no grasp ("no_grasp", "pushed" or "empty")."""
    return {
        "target": None,
        "object": None,
        "executed": False,
        "success": False,
        "outcome": outcome,
        "reason": reason,
        "views_rendered": views_rendered,
        "lifted": [],
        "wrong_object": False,
        "hit": [],
        "toppled": [],
        "grasp": None,
        "left_workspace": [],
    }


def _push(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    handles: hand_mod.HandHandles,
    scene: ClutterScene,
    remaining: list[str],
    T_push: np.ndarray,
    plan: Push,
) -> tuple[dict[str, Any], list[str], bool]:
    """Execute a planned push (world pose ``T_push``), let the scene settle and take out what left the
    workspace. Returns the round's ``push`` record (with the hand's ``reason``), the instances taken out, and
    whether the push was futile (moved nothing, or was stopped: repeating it would do the same)."""
    pos0 = {i: object_pose(model, data, i)[0].copy() for i in remaining}
    out = execute_push(model, data, handles, T_push, plan.travel)
    settle(model, data, max_time=1.0)
    gone = remove_and_wait(model, data, remaining)
    moved = [
        i for i in remaining if i in gone or np.linalg.norm(object_pose(model, data, i)[0] - pos0[i]) >= PUSH_MOVED
    ]
    rec = {
        "reason": out.reason,
        "start_world": np.round(T_push[:3, 3], 5).tolist(),
        "direction_world": np.round(T_push[:3, 0], 5).tolist(),
        "travel": round(plan.travel, 4),
        "travelled": round(out.travelled, 4),
        "height": round(plan.height, 4),
        "target_height": round(plan.target_height, 4),
        "blocked": round(plan.blocked, 3),
        "pixel": list(plan.pixel),
        "moved": [scene.name_of(i) for i in moved],
        "touched": [_label(n, scene, None) for n in out.contacts],
    }
    return rec, gone, not moved or out.reason != "ok"


def run_clutter(cfg: ClutterRunConfig, trial: int = 0) -> list[Round]:
    """Run one trial; returns one :class:`Round` per round (at least one: an empty scene gives "empty")."""
    rng = np.random.default_rng(cfg.seed)
    oset = resolve_object_set(cfg.objects)
    wall0 = time.perf_counter()
    items = oset.draw(rng, cfg.n_objects, SCALES[cfg.scene])

    def extra(spec: mujoco.MjSpec) -> None:
        hand_mod.add_hand(spec, cfg.gripper)
        add_camera(spec)

    scene = build_clutter_scene(cfg.scene, items, rng, extra=extra)
    model, data = scene.model, scene.data
    handles = hand_mod.hand_handles(model)
    camera = KINECT_V1
    sensor = DepthSensor(model, camera, backend=cfg.backend, noise=cfg.noise)
    poly = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float) * (WORKSPACE_HALF + 0.01)
    body_to_inst = {b: i for i, b in scene.bodies.items()}
    build_s = time.perf_counter() - wall0
    remaining = list(scene.placed)
    base = {
        "scene": cfg.scene,
        "object_set": oset.name,
        "trial": trial,
        "seed": cfg.seed,
        "max_reorientations": cfg.max_reorientations,
        "placed": len(scene.placed),
        "placed_objects": [scene.name_of(i) for i in scene.placed],
        "scene_settled": scene.settled,
        "render_backend": sensor.backend,
    }
    rounds: list[Round] = []
    failures = removed = pushes = 0
    max_rounds = cfg.max_rounds if cfg.max_rounds is not None else 2 * cfg.n_objects + 2 + cfg.max_pushes
    end = "cleared"
    T0 = _top_down(0.0, 0.0, INITIAL_HEIGHT)
    # Grasp poses (initial camera frame) failed since the last success, each with its round's start view; and
    # those failed before it, kept while the start view around them is unchanged (remember_failures).
    failed: list[tuple[np.ndarray, np.ndarray]] = []
    carried: list[tuple[np.ndarray, np.ndarray]] = []
    reach = cfg.gripper.max_opening / 2 + cfg.gripper.finger_width
    # World directions of the futile pushes (moved nothing, or stopped) since the last grasp or push that moved
    # something: the scene is the same, so they are not tried again.
    futile_pushes: list[np.ndarray] = []
    try:
        while remaining:
            if len(rounds) >= max_rounds:
                end = "max_rounds"
                break
            t_round = time.perf_counter()
            n_round = len(rounds)
            depths: list[np.ndarray] = []
            render_ms: list[float] = []

            def view(pose: np.ndarray, _d: list = depths, _r: list = render_ms, _n: int = n_round) -> np.ndarray:
                t = time.perf_counter()
                noise_rng = np.random.default_rng([cfg.seed, _n, len(_r)])
                depth = sensor.render(data, T0 @ pose, rng=noise_rng)
                _r.append((time.perf_counter() - t) * 1e3)
                _d.append(depth)
                return depth

            def workspace(pose: np.ndarray) -> np.ndarray:
                return _column_mask(camera, T0 @ pose, poly)

            t_det = time.perf_counter()
            cached: list[np.ndarray] = []
            if carried:  # the start view, rendered as the loop's first view would be, tells what has moved
                cached.append(view(np.eye(4)))
                failed = [f for f in carried if unchanged_around(f[0], f[1], cached[0], camera, reach)] + failed
                carried = []

            def view_once(pose: np.ndarray, _c: list = cached) -> np.ndarray:
                # The loop's first view is the start view already rendered for the memory.
                return _c.pop() if _c and np.array_equal(pose, np.eye(4)) else view(pose)

            view_error = None
            try:
                loop: LoopResult = grasp_loop(
                    view_once,
                    camera,
                    cfg.gripper,
                    max_reorientations=cfg.max_reorientations,
                    centre=True,
                    standoff=STANDOFF,
                    config=cfg.detect,
                    workspace=workspace,
                    avoid=[p for p, _ in failed],
                    # A push of the target that offered no grasp, planned on the start view, while pushes are left.
                    push=cfg.push if pushes < cfg.max_pushes else None,
                    push_avoid=[T0[:3, :3].T @ d for d in futile_pushes],
                )
            except InputError as exc:
                # A realigned camera that sees no valid depth at all (e.g. closer than the sensor's minimum
                # range): the loop offers nothing this round; the views it took are lost with it.
                view_error = str(exc)
                loop = LoopResult(None, None, (), 0)
            timing = {
                "render": round(sum(render_ms) / 1e3, 4),
                "detect": round(time.perf_counter() - t_det - sum(render_ms) / 1e3, 4),
            }
            views = [
                {
                    "camera_pose_world": np.round(T0 @ p, 5).tolist(),
                    "grasps": len(d.grasps),
                    "target_pixel": list(d.target.pixel) if d.target else None,
                    "realignment_tilt_deg": round(d.realignment.tilt_deg, 3) if d.realignment else None,
                }
                for p, d in loop.views
            ]
            images = tuple((z, d) for z, (_, d) in zip(depths, loop.views, strict=False))
            every = tuple(range(len(images)))
            rec: dict[str, Any] = {
                **base,
                "round": n_round,
                "remaining_before": len(remaining),
                "remaining_objects": [scene.name_of(i) for i in remaining],
                "views": views,
                "reorientations": loop.reorientations,
                "grasp_view": loop.grasp_view,
            }
            target = None
            if loop.grasp_pose is not None:
                Tg = T0 @ loop.grasp_pose
                a = Tg[:3, 2]
                target = body_to_inst.get(_hit_body(model, data, Tg[:3, 3] - 0.3 * a, a))
                if target not in remaining:  # the ray passed between the fingers: the nearest object
                    d = [np.linalg.norm(data.xipos[scene.bodies[i]] - Tg[:3, 3]) for i in remaining]
                    target = remaining[int(np.argmin(d))]
            if loop.grasp is None:
                plan = loop.push
                if plan is None:
                    reason = "view_without_depth" if view_error else "no_grasp"
                    if not view_error and not any(d.target for _, d in loop.views):
                        reason = "no_target"
                    rec.update(_not_executed("no_grasp", reason, len(depths)))
                    timing["total"] = round(time.perf_counter() - t_round, 4)
                    rec["timing_s"] = timing
                    rounds.append(Round(rec, images, every))
                    end = "no_grasp"
                    break
                pushes += 1
                t_ex = time.perf_counter()
                T_push = T0 @ plan.pose()  # planned in the start view's frame
                push_rec, gone, futile = _push(model, data, handles, scene, remaining, T_push, plan)
                timing["physics"] = round(time.perf_counter() - t_ex, 4)
                failed, carried = [], []  # the scene changed: earlier failures say nothing about it
                if futile:  # the same push would do the same again: another direction next time
                    futile_pushes.append(T_push[:3, 0].copy())
                else:
                    futile_pushes.clear()
                rec.update(
                    _not_executed("pushed", push_rec.pop("reason"), len(depths)),
                    left_workspace=[scene.name_of(i) for i in gone],
                    push=push_rec,
                )
                remaining = [i for i in remaining if i not in gone]
                timing["total"] = round(time.perf_counter() - t_round, 4)
                rec["timing_s"] = timing
                rounds.append(Round(rec, images, every))
                continue
            assert target is not None
            z0 = {i: float(data.xipos[scene.bodies[i], 2]) for i in remaining}
            up0 = {i: _up(model, data, i) for i in remaining}
            t_ex = time.perf_counter()
            out = hand_mod.execute_grasp(
                model, data, handles, T0 @ loop.grasp_pose, loop.grasp.opening, scene.bodies[target]
            )
            lifted = _held(model, data, handles, {i: scene.bodies[i] for i in remaining}, z0)
            for i in lifted:
                remove_object(model, data, i)
            hand_mod.park_hand(model, data, handles)
            settle(model, data, max_time=1.0)
            timing["physics"] = round(time.perf_counter() - t_ex, 4)
            still = [i for i in remaining if i not in lifted]
            toppled = [
                i
                for i in still
                if in_workspace(model, data, i)
                and np.degrees(np.arccos(np.clip(_up(model, data, i) @ up0[i], -1, 1))) > TOPPLE_DEG
            ]
            gone = remove_and_wait(model, data, still)
            success = bool(lifted)
            if success:
                outcome = "success"
                failures = 0
                removed += len(lifted)
                carried, failed = (failed if cfg.remember_failures else []), []
                futile_pushes.clear()
            else:
                if cfg.avoid_failed and loop.grasp_pose is not None:
                    failed.append((loop.grasp_pose, depths[0]))
                outcome = failure_class(
                    out.reason, [scene.name_of(i) for i in toppled if i != target], target in toppled
                )
                failures += 1
            rec.update(
                target=target,
                object=scene.name_of(target),
                executed=True,
                success=success,
                outcome=outcome,
                reason=out.reason,
                lifted=[scene.name_of(i) for i in lifted],
                wrong_object=success and target not in lifted,
                hit=sorted({_label(n, scene, target) for n in out.approach_contacts}) if not success else [],
                toppled=[scene.name_of(i) for i in toppled],
                left_workspace=[scene.name_of(i) for i in gone],
                grasp={**_grasp_record(loop.grasp, T0 @ loop.grasp_pose), "lift_height": round(out.lift_height, 4)},
            )
            remaining = [i for i in still if i not in gone]
            timing["total"] = round(time.perf_counter() - t_round, 4)
            rec["timing_s"] = timing
            rounds.append(Round(rec, images, every) if (cfg.keep_images or not success) else Round(rec))
            if failures >= cfg.max_failures:
                end = "failures"
                break
        # What is left and which of it no parallel jaw can take where it lies (:mod:`.graspable`).
        left = [scene.name_of(i) for i in remaining]
        stuck = [
            scene.name_of(i)
            for i in remaining
            if not parallel_jaw_graspable(
                body_parts_world(model, data, scene.bodies[i]),
                support_below(model, data, scene.bodies[i]),
                cfg.gripper,
                cfg.detect.collision.floor_margin,
            )
        ]
    finally:
        sensor.close()
    if not rounds:
        rounds.append(
            Round(
                {
                    **base,
                    "round": 0,
                    "remaining_before": 0,
                    "remaining_objects": [],
                    "views": [],
                    "reorientations": 0,
                    "grasp_view": None,
                    **_not_executed("empty", "empty_scene", 0),
                    "timing_s": {},
                }
            )
        )
    for r in rounds:
        r.record["removed_total"] = removed
        r.record["remaining_after_trial"] = len(remaining)
        r.record["trial_end"] = end
        r.record["left_objects"] = left
        r.record["left_ungraspable"] = stuck
        r.record["last"] = r is rounds[-1]
    rounds[0].record["timing_s"]["scene_build"] = round(build_s, 4)
    if not cfg.keep_images:  # a failed round keeps the view of its grasp and its last view
        kept: list[Round] = []
        for r in rounds:
            gv = r.record.get("grasp_view")
            keep = sorted({len(r.images) - 1, *(() if gv is None else (gv,))}) if r.images else []
            kept.append(Round(r.record, tuple(r.images[k] for k in keep), tuple(keep)))
        rounds = kept
    return rounds
