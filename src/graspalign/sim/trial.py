"""One run of the paper's protocol (Section 4, Fig. 1) in the MuJoCo simulation.

A run builds a scene (setup 1: one object; setup 2: a group; setup 3: a dense bin), then, as in the
paper, repeatedly: take a top-down view of the workspace, select the nearest object (z_min), centre the
eye-in-hand camera over it, detect; when there is no grasp move the camera to the realignment pose and
detect again (up to ``max_reorientations``); execute the best grasp in physics (approach, close, lift
10 cm, hold 1 s). Success is judged by the physics only. Every object gets exactly one outcome per run:
a grasped object is placed aside, a failed one is removed by the harness.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import mujoco
import numpy as np

from ..camera import Camera
from ..config import DetectConfig
from ..gripper import Gripper
from ..loop import LoopResult, grasp_loop
from . import hand as hand_mod
from . import scenes
from .kinect import KINECT_V1, DepthSensor, KinectNoise, add_camera
from .physics import GROUP_HAND

__all__ = ["Attempt", "RunConfig", "run_scene", "workspace_polygon"]

INITIAL_HEIGHT = 0.70  # m: the initial top-down view sees the whole group / bin with a Kinect v1
STANDOFF = 0.50  # m: centred view distance (Kinect v1 minimum range 0.4 m)


@dataclass(frozen=True)
class RunConfig:
    """One run of a setup.

    Attributes:
        setup: 1 (isolated), 2 (group a few cm apart), 3 (dense bin).
        objects: object keys; setup 1 takes exactly one.
        seed: seeds the scene poses, the sensor noise and every random choice of the run.
        max_reorientations: realignments allowed per attempt (paper: 1; 0 = single-view baseline).
        gripper: finger geometry shared by the detector and the simulated hand.
        noise: the Kinect model (``KinectNoise.off()`` for ablations).
        backend: depth rendering backend ("auto", "egl", "osmesa", "raycast").
        keep_images: return the depth views for montages.
        detect: detection parameters.
        focal_error: relative error of the intrinsics the detector is given (fx, fy scaled by 1 + e);
            the sensor renders with the true ones (sensor-fault study).
        pose_error_deg, pose_error_m: hand-eye calibration error: the camera really sits at
            ``T_believed @ E`` with E a rotation of this angle about a random axis and a translation of
            this length in a random direction, drawn once per run; grasps are executed in the believed frame.
        robot: "none" (free camera and hand) or "ur5e" (:mod:`graspalign.sim.arm` carries both).
        auto_workspace: give the detector no workspace mask (it finds the table or bin itself).
    """

    setup: int
    objects: tuple[str, ...]
    seed: int
    max_reorientations: int = 1
    gripper: Gripper = field(default_factory=Gripper)
    noise: KinectNoise = field(default_factory=KinectNoise)
    backend: str = "auto"
    keep_images: bool = False
    detect: DetectConfig = field(default_factory=DetectConfig)
    focal_error: float = 0.0
    pose_error_deg: float = 0.0
    pose_error_m: float = 0.0
    robot: str = "none"
    auto_workspace: bool = False


@dataclass(frozen=True)
class Attempt:
    """One object's outcome in a run (one line of ``trials.jsonl``)."""

    record: dict[str, Any]
    images: tuple[tuple[np.ndarray, Any], ...] = ()  # (depth, Detection) per view when keep_images


def workspace_polygon(setup: int) -> tuple[np.ndarray, float]:
    """World ``(4, 2)`` xy corners of the allowed workspace and the height of its rim (m).

    Setup 3 is the inside of the bin, shrunk by 1 cm, with the wall height as rim: bin walls stand
    higher than the objects and must never be the z_min target. Other setups use the table top.
    """
    if setup == 3:
        hx, hy = scenes.BIN_INNER[0] / 2 - 0.01, scenes.BIN_INNER[1] / 2 - 0.01
        rim = scenes.BIN_WALL_HEIGHT
    else:
        hx, hy = scenes.TABLE_SIZE[0] / 2 - 0.01, scenes.TABLE_SIZE[1] / 2 - 0.01
        rim = 0.0
    return np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]), rim


def _workspace_mask(camera: Camera, T_world_cam: np.ndarray, poly: np.ndarray, rim: float) -> np.ndarray:
    """Pixels whose view ray passes inside the workspace both at the floor and at the rim height."""
    mask = np.ones((camera.height, camera.width), np.uint8)
    inv = np.linalg.inv(T_world_cam)
    for zlev in {0.0, rim}:
        pw = np.column_stack([poly, np.full(len(poly), zlev), np.ones(len(poly))])
        pc = (inv @ pw.T).T[:, :3]
        if np.any(pc[:, 2] <= 1e-3):
            continue  # behind the camera: no constraint from this level
        uv = camera.project(pc)
        m = np.zeros_like(mask)
        cv2.fillConvexPoly(m, np.round(uv * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
        mask &= m
    return mask.astype(bool)


def _pose_error(rng: np.random.Generator, angle_deg: float, dist_m: float) -> np.ndarray:
    """A 4x4 rigid error: rotation by ``angle_deg`` about a random axis, translation of ``dist_m``."""
    e = np.eye(4)
    if angle_deg:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        a = np.radians(angle_deg)
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        e[:3, :3] = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
    if dist_m:
        d = rng.normal(size=3)
        e[:3, 3] = dist_m * d / np.linalg.norm(d)
    return e


def _top_down(x: float, y: float, height: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical z down, x along world x, y along world -y
    t[:3, 3] = (x, y, height)
    return t


def _hit_body(model: mujoco.MjModel, data: mujoco.MjData, origin: np.ndarray, direction: np.ndarray) -> int:
    """Body id hit first by a ray (hand hidden), or -1."""
    geomid = np.array([-1], dtype=np.int32)
    groups = np.ones(6, np.uint8)
    groups[GROUP_HAND] = 0
    d = mujoco.mj_ray(model, data, origin, direction / np.linalg.norm(direction), groups, 1, -1, geomid)
    if d < 0 or geomid[0] < 0:
        return -1
    return int(model.geom_bodyid[geomid[0]])


def _grasp_record(g: Any, T_world_grasp: np.ndarray) -> dict[str, Any]:
    return {
        "position_world": np.round(T_world_grasp[:3, 3], 5).tolist(),
        "rotation_world": np.round(T_world_grasp[:3, :3], 5).tolist(),
        "width": round(g.width, 5),
        "opening": round(g.opening, 5),
        "depth": round(g.depth, 5),
        "score": round(g.score, 5),
    }


def run_scene(cfg: RunConfig, run_index: int = 0) -> list[Attempt]:
    """Execute one run; returns one :class:`Attempt` per object in the scene, in the order attempted."""
    rng = np.random.default_rng(cfg.seed)
    camera = KINECT_V1  # what the sensor renders with
    seen = camera  # what the detector is told
    if cfg.focal_error:
        f = 1.0 + cfg.focal_error
        seen = Camera(camera.width, camera.height, camera.fx * f, camera.fy * f, camera.cx, camera.cy)
    E = _pose_error(np.random.default_rng([cfg.seed, 7]), cfg.pose_error_deg, cfg.pose_error_m)
    wall0 = time.perf_counter()

    mount = None
    if cfg.robot == "ur5e":
        from . import arm as arm_mod

        mount = arm_mod.ArmMount.for_gripper(cfg.gripper)

    def extra(spec: mujoco.MjSpec) -> None:
        hand_mod.add_hand(spec, cfg.gripper)
        add_camera(spec)
        if mount is not None:
            arm_mod.add_arm(spec, mount)

    scene = scenes.build_scene(cfg.setup, cfg.objects, rng, extra=extra)
    model, data = scene.model, scene.data
    handles = hand_mod.hand_handles(model)
    sensor = DepthSensor(model, camera, backend=cfg.backend, noise=cfg.noise)
    backend = sensor.backend
    body_to_instance = {b: inst for inst, b in scene.object_bodies.items()}
    key_of = {p.instance: p.key for p in scene.placements}
    poly, rim = workspace_polygon(cfg.setup)
    robot = None
    if mount is not None:
        robot = arm_mod.ArmRun(
            model, data, arm_mod.arm_handles(model, mount, cfg.setup), seen, _top_down(0.0, 0.0, INITIAL_HEIGHT)
        )
    build_s = time.perf_counter() - wall0
    remaining = list(scene.object_bodies)
    attempts: list[Attempt] = []
    try:
        while remaining:
            t_att = time.perf_counter()
            T0 = _top_down(0.0, 0.0, INITIAL_HEIGHT)
            images: list[tuple[np.ndarray, Any]] = []
            render_ms: list[float] = []

            def view(
                pose: np.ndarray,
                _T0: np.ndarray = T0,
                _images: list = images,
                _render_ms: list = render_ms,
                _attempt: int = len(attempts),
            ) -> np.ndarray:
                t = time.perf_counter()
                # Each (attempt, view) draws its own sensor noise: an extra view (a realignment) leaves every
                # later view of the run unchanged, so K=0 and K=1 runs are paired comparisons.
                noise_rng = np.random.default_rng([cfg.seed, _attempt, len(_render_ms)])
                if robot is not None:  # the camera rides on the flange: the arm moves it there
                    robot.go_to_view(_T0 @ pose)
                depth = sensor.render(data, _T0 @ pose @ E, rng=noise_rng)
                if robot is not None:
                    robot.note_view(depth, _T0 @ pose)
                _render_ms.append((time.perf_counter() - t) * 1e3)
                if cfg.keep_images:
                    _images.append((depth, None))
                return depth

            def workspace(pose: np.ndarray, _T0: np.ndarray = T0) -> np.ndarray:
                return _workspace_mask(camera, _T0 @ pose, poly, rim)

            t_det = time.perf_counter()
            if robot is not None:
                robot.reset()
            loop: LoopResult = grasp_loop(
                view,
                seen,
                cfg.gripper,
                max_reorientations=cfg.max_reorientations,
                centre=True,
                standoff=STANDOFF,
                config=cfg.detect,
                workspace=None if cfg.auto_workspace else workspace,
                view_ok=None if robot is None else robot.view_ok,
                grasp_ok=None if robot is None else robot.grasp_ok,
            )
            detect_s = time.perf_counter() - t_det - sum(render_ms) / 1e3
            views = []
            for pose, det in loop.views:
                Tw = T0 @ pose
                views.append(
                    {
                        "camera_pose_world": np.round(Tw, 5).tolist(),
                        "grasps": len(det.grasps),
                        "target_pixel": list(det.target.pixel) if det.target else None,
                        "realignment_tilt_deg": (round(det.realignment.tilt_deg, 3) if det.realignment else None),
                        "detect_ms": round(det.timing_ms.get("total", 0.0), 3),
                    }
                )
            if cfg.keep_images:
                images = [(img, det) for (img, _), (_, det) in zip(images, loop.views, strict=True)]
            # Which object did the pipeline target? The body under the executed grasp's centre (a ray down its
            # approach axis), else the body hit by the ray through the seed of the view the grasp came from
            # (or of the last view that saw a target).
            seen_views = [i for i, (_, d) in enumerate(loop.views) if d.target is not None]
            ref = loop.grasp_view if loop.grasp_view is not None else (seen_views[-1] if seen_views else None)
            target_inst = None
            if loop.grasp_pose is not None:
                Tg = T0 @ loop.grasp_pose
                a = Tg[:3, 2]
                target_inst = body_to_instance.get(_hit_body(model, data, Tg[:3, 3] - 0.3 * a, a))
            if target_inst is None and ref is not None:
                ref_pose, ref_det = loop.views[ref]
                Tw = T0 @ ref_pose @ E  # the harness knows the true camera pose and intrinsics
                assert ref_det.target is not None  # ref is a view that saw a target
                ray = Tw[:3, :3] @ camera.backproject_pixel(*ref_det.target.pixel, 1.0)
                target_inst = body_to_instance.get(_hit_body(model, data, Tw[:3, 3], ray))
            record: dict[str, Any] = {
                "setup": cfg.setup,
                "run": run_index,
                "seed": cfg.seed,
                "max_reorientations": cfg.max_reorientations,
                "reorientations": loop.reorientations,
                "grasp_view": loop.grasp_view,
                "views": views,
            }
            if robot is not None:
                record["arm"] = robot.record(loop, cfg.max_reorientations, STANDOFF)
            if ref is None or target_inst is None or target_inst not in remaining:
                # Nothing (or nothing left) is seen as a target: every remaining object fails.
                for inst in remaining:
                    attempts.append(
                        Attempt(
                            {
                                **record,
                                "object": key_of[inst],
                                "instance": inst,
                                "success": False,
                                "reason": "no_target",
                                "grasp": None,
                                "timing_s": {"total": round(time.perf_counter() - t_att, 4)},
                            },
                            tuple(images),
                        )
                    )
                    scenes.remove_object(model, data, inst)
                remaining = []
                break
            timing = {"render": round(sum(render_ms) / 1e3, 4), "detect": round(detect_s, 4)}
            if loop.grasp is None:
                outcome_reason, success, grasp_rec = "no_grasp", False, None
            else:
                assert loop.grasp_pose is not None  # grasp_loop sets it with loop.grasp
                T_world_grasp = T0 @ loop.grasp_pose
                t_ex = time.perf_counter()
                blocked = None
                if robot is not None:
                    blocked = robot.to_pregrasp(T_world_grasp, scene.object_bodies[target_inst], loop.grasp_view)
                    record["arm"] = {**robot.record(loop, cfg.max_reorientations, STANDOFF), "execute": blocked or "ok"}
                if blocked is not None:
                    success, outcome_reason = False, blocked
                    grasp_rec = {**_grasp_record(loop.grasp, T_world_grasp)}
                else:
                    follow = None if robot is None else robot.follower(handles.mocap, frozenset(handles.bodies))
                    out = hand_mod.execute_grasp(
                        model,
                        data,
                        handles,
                        T_world_grasp,
                        loop.grasp.opening,
                        scene.object_bodies[target_inst],
                        on_step=follow,
                    )
                    success, outcome_reason = out.success, out.reason
                    if robot is not None and follow is not None:
                        # the links followed the hand in the physics: touching anything is a protective stop
                        during = robot.note_execution(follow)
                        record["arm"] = {
                            **robot.record(loop, cfg.max_reorientations, STANDOFF),
                            "execute": during or "ok",
                            "physics_reason": out.reason,
                            "touched_during": sorted(follow.touched),
                        }
                        if during is not None:
                            success, outcome_reason = False, during
                    grasp_rec = {
                        **_grasp_record(loop.grasp, T_world_grasp),
                        "lift_height": round(out.lift_height, 4),
                        "approach_contacts": list(out.approach_contacts),
                    }
                timing["physics"] = round(time.perf_counter() - t_ex, 4)
                hand_mod.park_hand(model, data, handles)
            scenes.remove_object(model, data, target_inst)
            remaining.remove(target_inst)
            scenes.settle(model, data, max_time=1.0)
            timing["total"] = round(time.perf_counter() - t_att, 4)
            attempts.append(
                Attempt(
                    {
                        **record,
                        "object": key_of[target_inst],
                        "instance": target_inst,
                        "success": bool(success),
                        "reason": outcome_reason,
                        "grasp": grasp_rec,
                        "timing_s": timing,
                    },
                    tuple(images),
                )
            )
    finally:
        sensor.close()
    if attempts:
        attempts[0].record["timing_s"]["scene_build"] = round(build_s, 4)
    for a in attempts:
        a.record["render_backend"] = backend
    return attempts
