"""The closed loop of the paper's Fig. 1: detect -> (realign -> move the camera -> detect)*.

The caller supplies ``view(pose) -> depth`` and so decides how the camera moves (a robot, a simulator, a
test's renderer); poses are 4x4 camera poses in the initial camera frame (optical: x right, y down, z
forward; metres).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .camera import Camera
from .depth_io import loop_inputs
from .errors import InputError
from .gripper import Gripper
from .pipeline import DetectConfig, detect
from .push import Push, PushConfig, plan_target_push
from .results import Detection, Grasp
from .robot import reachable_realignment

__all__ = ["LoopResult", "View", "centre_pose", "grasp_loop", "near_any", "unchanged_around"]

View = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class LoopResult:
    """Outcome of :func:`grasp_loop`.

    Attributes:
        grasp: the chosen grasp, expressed in the INITIAL camera frame, or ``None``.
        grasp_pose: 4x4 pose of that grasp in the initial camera frame, or ``None``.
        views: ``(camera pose in the initial camera frame, Detection)`` for every view taken.
        reorientations: number of realignments performed.
        grasp_view: index into ``views`` of the view whose detection gave ``grasp``, or ``None``.
        push: with ``grasp_loop(push=...)`` and no grasp in any view: the push of the first view's target
            (:func:`graspalign.push.plan_push`, initial camera frame), or ``None``.
    """

    grasp: Grasp | None
    grasp_pose: np.ndarray | None
    views: tuple[tuple[np.ndarray, Detection], ...]
    reorientations: int
    grasp_view: int | None = None
    push: Push | None = None


def centre_pose(point: np.ndarray, standoff: float | None = None) -> np.ndarray:
    """Pose (in the current camera frame) of a camera with the same orientation whose optical axis passes
    through ``point`` at distance ``standoff`` (default: the point's current depth): paper Fig. 1b."""
    p = np.asarray(point, dtype=np.float64)
    d = float(p[2]) if standoff is None else float(standoff)
    t = np.eye(4)
    t[:3, 3] = p - np.array([0.0, 0.0, d])
    return t


def _grasp_in(grasp: Grasp, pose: np.ndarray) -> Grasp:
    r = pose[:3, :3]
    return replace(
        grasp,
        position=r @ grasp.position + pose[:3, 3],
        rotation=r @ grasp.rotation,
        contacts=grasp.contacts @ r.T + pose[:3, 3],
    )


def _poses(avoid: Sequence[np.ndarray]) -> np.ndarray:
    """``avoid`` as a float ``(N, 4, 4)`` array of finite poses, or an :class:`InputError`."""
    try:
        a = np.asarray(avoid, dtype=np.float64).reshape(-1, 4, 4) if len(avoid) else np.zeros((0, 4, 4))
    except (TypeError, ValueError) as exc:
        raise InputError(f"avoid must be a sequence of 4x4 poses: {exc}") from None
    if not np.isfinite(a).all():
        raise InputError("avoid holds a pose that is not finite")
    return a


def near_any(pose: np.ndarray, avoid: np.ndarray, radius: float, angle_deg: float) -> bool:
    """Whether grasp pose ``pose`` (4x4) repeats one of ``avoid`` (``(N, 4, 4)``, the same frame): its centre
    within ``radius`` (m) of that one's and its closing axis (column 0, either sign) within ``angle_deg``."""
    if not len(avoid):
        return False
    close = np.linalg.norm(avoid[:, :3, 3] - pose[:3, 3], axis=1) < radius
    aligned = np.abs(avoid[:, :3, 0] @ pose[:3, 0]) > math.cos(math.radians(angle_deg))
    return bool((close & aligned).any())


def unchanged_around(
    pose: np.ndarray,
    before: np.ndarray,
    after: np.ndarray,
    camera: Camera,
    radius: float,
    tol: float = 0.008,
    max_changed: float = 0.05,
) -> bool:
    """Whether the scene within ``radius`` (m) of grasp pose ``pose`` (4x4, in the frame of the camera that
    took both depth images) is the same in ``before`` and ``after`` (``(H, W)`` depth, m, 0/NaN invalid; the
    same camera pose): at most ``max_changed`` of the disc's pixels valid in both differ by more than ``tol``
    (m, scaled by ``max(1, z)^2`` like the sensor noise), and at least half of the disc is valid in both.

    A grasp that failed stays worth avoiding after another object was taken elsewhere only while nothing
    it touched or neighboured has moved (``radius``: the hand's reach around the grasp centre). A centre
    behind the camera or a disc outside the image is never the same.
    """
    before, after = np.asarray(before, dtype=np.float64), np.asarray(after, dtype=np.float64)
    if before.shape != after.shape or before.shape != (camera.height, camera.width):
        raise InputError(f"depth images must both be {camera.height}x{camera.width}, got {before.shape}, {after.shape}")
    x, y, z = np.asarray(pose, dtype=np.float64)[:3, 3]
    if not z > 1e-6:
        return False
    u, v = camera.project(np.array([[x, y, z]]))[0]
    r = radius * math.sqrt(camera.fx * camera.fy) / z
    disc = np.zeros(before.shape, np.uint8)
    if not (np.isfinite([u, v, r]).all() and r < 4 * max(before.shape)):
        return False
    cv2.circle(disc, (round(u), round(v)), max(1, round(r)), 1, -1)
    inside = disc.astype(bool)
    with np.errstate(invalid="ignore"):
        valid = inside & (before > 0) & (after > 0) & np.isfinite(before) & np.isfinite(after)
    n_disc, n = int(inside.sum()), int(valid.sum())
    if n_disc == 0 or n < 0.5 * n_disc:
        return False
    b, a = before[valid], after[valid]
    changed = np.abs(a - b) > tol * np.maximum(1.0, b) ** 2
    return bool(changed.mean() <= max_changed)


def _failed_pixels(camera: Camera, pose: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """``(M, 3)``: pixel ``(u, v)`` and depth (m) of the failed grasp centres (``(N, 4, 4)`` poses in the initial
    camera frame) in front of the camera at ``pose`` (4x4, initial frame)."""
    pts = (failed[:, :3, 3] - pose[:3, 3]) @ pose[:3, :3]  # in this view's optical frame
    pts = pts[pts[:, 2] > 1e-6]
    return np.column_stack([camera.project(pts), pts[:, 2]]) if len(pts) else np.zeros((0, 3))


def _on_failed_object(
    best: Grasp, surface: np.ndarray | None, pose: np.ndarray, camera: Camera, failed: np.ndarray, radius: float
) -> bool:
    """Whether ``best`` (a grasp seen from the camera at ``pose``) is on an object a grasp failed on: its centre
    within ``radius`` (m) of a failed one's, or a failed centre seen on its target ``surface`` (bool ``(H, W)``,
    or ``None``)."""
    if (np.linalg.norm(failed[:, :3, 3] - (pose @ best.pose())[:3, 3], axis=1) < radius).any():
        return True
    if surface is None:
        return False
    h, w = surface.shape
    for u, v, _ in _failed_pixels(camera, pose, failed):
        if np.isfinite([u, v]).all() and 0 <= round(v) < h and 0 <= round(u) < w and surface[round(v), round(u)]:
            return True
    return False


def _grown(mask: np.ndarray, px: int) -> np.ndarray:
    """Bool ``mask`` dilated by ``px`` pixels."""
    k = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return cv2.dilate(np.asarray(mask, dtype=np.uint8), k).astype(bool)


def _without_discs(
    mask: np.ndarray | None,
    shape: tuple[int, int],
    camera: Camera,
    pose: np.ndarray,
    failed: np.ndarray,
    radius: float,
) -> np.ndarray:
    """The allowed pixels ``mask`` (``None``: all of an image of ``shape``) less a disc of ``radius`` (m) around
    each failed grasp centre (``failed``: ``(N, 4, 4)`` poses in the initial camera frame) seen from the camera
    at ``pose`` (4x4, initial frame)."""
    out = np.ones(shape, np.uint8) if mask is None else (np.asarray(mask) != 0).astype(np.uint8)
    f = math.sqrt(camera.fx * camera.fy)
    for u, v, z in _failed_pixels(camera, pose, failed):
        r = radius * f / z
        if np.isfinite([u, v, r]).all() and r < 4 * max(shape):
            cv2.circle(out, (round(u), round(v)), max(1, round(r)), 0, -1)
    return out.astype(bool)


def _risky(g: Grasp, min_depth: float, max_tilt_deg: float) -> bool:
    """A grasp worth improving on: a shallow pinch, or an approach far off the camera's axis (the camera
    then did not see the approach corridor)."""
    return g.depth < min_depth or float(np.degrees(np.arccos(np.clip(g.approach[2], -1.0, 1.0)))) > max_tilt_deg


def grasp_loop(
    view: View,
    camera: Camera,
    gripper: Gripper | None = None,
    *,
    max_reorientations: int = 3,
    centre: bool = True,
    standoff: float | None = None,
    config: DetectConfig | None = None,
    roi: tuple[int, int, int, int] | None = None,
    workspace: Callable[[np.ndarray], np.ndarray | None] | None = None,
    risky_depth: float = 0.010,
    risky_tilt_deg: float = 15.0,
    view_ok: Callable[[np.ndarray], bool] | None = None,
    grasp_ok: Callable[[np.ndarray], bool] | None = None,
    avoid: Sequence[np.ndarray] = (),
    avoid_radius: float = 0.015,
    avoid_angle_deg: float = 30.0,
    avoid_object_radius: float = 0.04,
    push: PushConfig | None = None,
    push_avoid: Sequence[np.ndarray] = (),
) -> LoopResult:
    """detect -> (realign -> detect)* for a caller that can move the camera.

    ``view(pose)`` must return a depth image taken from ``pose``, a 4x4 camera pose in the initial camera
    frame. With ``centre`` the camera first moves to put the nearest object on its optical axis at
    ``standoff`` metres (default: its current distance), as in the paper's Fig. 1b. ``roi`` applies to the
    first view only; ``workspace(pose)``, when given, returns the allowed-pixel mask of every view (e.g. the
    inside of a bin, whose walls must never be the target). For an arm (see :mod:`graspalign.robot`),
    ``view_ok(pose)`` says whether a camera pose can be reached (the centring is skipped and the realignment
    takes the best candidate plane whose view passes) and ``grasp_ok(grasp pose)`` whether a grasp can (only
    those are kept); both poses are 4x4 in the initial camera frame.

    ``avoid`` is the loop's memory of this scene: grasp poses (4x4, initial camera frame) that were tried
    and failed. A grasp that repeats one of them (:func:`near_any`: centre within ``avoid_radius`` metres,
    closing axis within ``avoid_angle_deg``) is not offered again; the view's next grasp is, and when none is
    left the camera is realigned as for a view without a grasp. A grasp that failed on an object that has
    not moved usually fails again the same way (the same pinch slips, the same finger meets the same
    neighbour), and the clutter-removal benchmark ends a trial after two failed rounds in a row. When no
    view offers anything but repeats, the latest view's repeats are offered after all (that view's detection
    in ``views`` then holds them): what failed may have moved since, and no grasp ends the trial. A view
    (not one aimed by a realignment) whose best grasp lies within ``avoid_object_radius`` metres of a failed
    grasp's centre, or whose target surface holds one, is detected again with that surface and discs of that
    radius around the failed centres masked out, and another object's grasps are offered when it has any
    (the failed object is tried again once the others are taken, or when nothing else offers a grasp; 0 =
    off).

    Beyond the paper, the camera is also realigned when the best grasp is risky (shallower than
    ``risky_depth`` or approaching more than ``risky_tilt_deg`` off the optical axis), and when a heap's
    nearest object is a slab leaning on the objects that offer the grasps (``Realignment.slab_first``: the
    camera faces the slab's raised side before they are taken; ``DetectConfig.slab_first``); after a realignment
    the detection targets the plane the camera was aimed at (the image centre). The chosen grasp is the
    latest non-risky one of any view, else the latest one.

    With ``push`` (a :class:`graspalign.push.PushConfig`), when no view offers a grasp, the result carries a
    push of the first view's target (:func:`graspalign.push.plan_push` on the first view, inside its workspace:
    ``workspace``'s mask and ``roi``, else the automatic one), avoiding the push directions ``push_avoid``
    (initial camera frame; e.g. those of pushes that moved nothing).
    """
    view, camera = loop_inputs(view, camera)  # each view's depth (array or DepthImage) is checked by detect
    if max_reorientations < 0:
        raise InputError(f"max_reorientations must be >= 0, got {max_reorientations}")
    on_failure = (config or DetectConfig()).realign_on_failure
    failed = _poses(avoid)
    if not avoid_object_radius >= 0:
        raise InputError(f"avoid_object_radius must be >= 0, got {avoid_object_radius}")
    if not (avoid_radius >= 0 and 0 <= avoid_angle_deg <= 90):
        raise InputError(
            f"avoid_radius must be >= 0 and avoid_angle_deg in [0, 90], got {avoid_radius}, {avoid_angle_deg}"
        )

    def risky(g: Grasp | None) -> bool:
        return g is not None and _risky(g, risky_depth, risky_tilt_deg)

    first_view: list[tuple[np.ndarray, np.ndarray | None]] = []  # the first view's depth and workspace mask

    def look(pose: np.ndarray, first: bool = False, seed: tuple[int, int] | None = None) -> Detection:
        mask = workspace(pose) if workspace is not None else None
        depth = view(pose)
        if first:
            first_view.append((depth, mask))

        asked: dict[bytes, bool] = {}  # grasp_ok per pose: the best grasp is asked by realign_if and the filter

        def reachable_pose(T: np.ndarray) -> bool:
            if grasp_ok is None:
                return True
            key = T.tobytes()
            if key not in asked:
                asked[key] = bool(grasp_ok(T))
            return asked[key]

        def unreachable(g: Grasp) -> bool:
            if grasp_ok is None and not len(failed):
                return False
            T = pose @ g.pose()
            return not reachable_pose(T) or near_any(T, failed, avoid_radius, avoid_angle_deg)

        def run(allowed: np.ndarray | None) -> tuple[Detection, Detection | None]:
            # A risky (or, for an arm, unreachable; or an already failed) grasp also gets a realignment, on the
            # same target (the aimed one after a realignment).
            d = detect(
                depth,
                camera,
                gripper,
                roi=roi if first else None,
                mask=allowed,
                config=config,
                seed_px=seed,
                realign_if=lambda g: on_failure if g is None else risky(g) or unreachable(g),
            )
            if grasp_ok is None and not len(failed):
                return d, None
            # Each grasp's reachability asked once: the repeats, those the memory alone drops, keep it.
            poses = [pose @ g.pose() for g in d.grasps]
            reachable = [(g, T) for g, T in zip(d.grasps, poses, strict=True) if reachable_pose(T)]
            kept = tuple(g for g, T in reachable if not near_any(T, failed, avoid_radius, avoid_angle_deg))
            again = replace(d, grasps=tuple(g for g, _ in reachable)) if reachable and not kept else None
            return replace(d, grasps=kept), again

        d, again = run(mask)
        if seed is None and d.best is not None and len(failed) and avoid_object_radius > 0:
            surface = None if d.surface_mask is None else _grown(d.surface_mask, 5)
            if _on_failed_object(d.best, surface, pose, camera, failed, avoid_object_radius):
                # The best grasp is on an object a grasp failed on: another object first, when one offers one.
                away = _without_discs(mask, (camera.height, camera.width), camera, pose, failed, avoid_object_radius)
                if surface is not None:
                    away &= ~surface
                other, other_again = run(away)
                if other.best is not None:
                    d, again = other, other_again
        repeats.append(again)
        return d

    repeats: list[Detection | None] = []  # per view: its detection with the repeated grasps, if only those

    pose = np.eye(4)
    views = [(pose, look(pose, first=True))]
    first_real = views[-1][1].realignment
    slab_first = first_real is not None and first_real.slab_first and max_reorientations > 0
    # A leaning slab is faced from the first view: centring is on the object of the grasps, not on the slab.
    if views[-1][1].target is not None and centre and not slab_first:
        centred = pose @ centre_pose(views[-1][1].target.point, standoff)
        if view_ok is None or view_ok(centred):
            pose = centred
            views.append((pose, look(pose)))
    aim = (round(camera.cx), round(camera.cy))
    k = 0
    while (real := views[-1][1].realignment) is not None and k < max_reorientations:
        best = views[-1][1].best
        if best is not None and not risky(best) and not real.slab_first:
            break
        if view_ok is not None:
            real = reachable_realignment(real, lambda p, _pose=pose: view_ok(_pose @ p))
            if real is None:  # no candidate plane's view can be reached
                break
        pose = pose @ real.camera_pose
        views.append((pose, look(pose, seed=aim)))
        k += 1
    with_grasp = [i for i, (_, d) in enumerate(views) if d.best is not None]
    if not with_grasp:
        again = [(i, d) for i, d in enumerate(repeats) if d is not None]
        if not again:
            pushed = None
            if push is not None:
                depth0, mask0 = first_view[0]
                pushed = plan_target_push(
                    depth0,
                    camera,
                    gripper or Gripper(),
                    views[0][1],
                    roi=roi,
                    mask=mask0,
                    config=push,
                    avoid=push_avoid,
                )
            return LoopResult(None, None, tuple(views), k, push=pushed)
        # Nothing but repeats: the latest view's repeat is still a chance (what it failed on may have
        # moved since), where no grasp ends the trial.
        i, d_again = again[-1]
        views[i] = (views[i][0], d_again)
        with_grasp = [i]
    safe = [i for i in with_grasp if not risky(views[i][1].best)]
    i = (safe or with_grasp)[-1]
    pose, best = views[i][0], views[i][1].best
    assert best is not None
    pick = _grasp_in(best, pose)
    return LoopResult(pick, pick.pose(), tuple(views), k, grasp_view=i)
