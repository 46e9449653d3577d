"""The UR5e in the MuJoCo scenes: its links as collision capsules, the camera on its flange, joint-space moves.

The paper's cell (Vogt et al. 2022, Fig. 7): the arm stands beside the table, an eye-in-hand camera on its
wrist. Here the arm is kinematic: each link (a :class:`graspalign.robot.Capsule`) is a mocap body placed by
the forward kinematics, so the arm follows its joint-space paths exactly, pushes whatever it meets, and its
contacts are visible. The hand keeps its own grasp physics (:mod:`graspalign.sim.hand`: a free body welded to
a mocap target); the arm puts it at the pre-grasp pose, and the straight approach and lift are checked for
the arm's links every centimetre before they run.

Every motion (start -> view -> realigned view -> pre-grasp, and on to the next attempt's first view) is a
straight line in joint space sampled every ``PATH_STEP`` rad of the largest joint move; at each sample the
links are tested against the table and the bin (capsules against their slabs) and against the objects
(MuJoCo's collision detection). World frame z up, metres; the base frame is the DH frame 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..gripper import Gripper
from ..robot import (
    CARTESIAN_STEP,
    Bin,
    PoseCheck,
    Tool,
    UR5e,
    check_poses,
    depth_points,
    follow_line,
    grasp_path,
    obstacles,
    step_branch,
    tool_for,
)
from . import scenes
from .physics import GROUP_HAND

__all__ = ["BASE_POSITION", "HOME_Q", "ArmFollower", "ArmHandles", "ArmMount", "add_arm", "arm_handles"]

# The base stands beside the table's long side, its foot level with the table top (the paper's Fig. 7): the
# whole table top, the first top-down view 0.70 m above the origin and every centred view are within reach.
BASE_POSITION = (0.0, 0.50, 0.0)
BASE_YAW = -np.pi / 2  # base x axis towards the table
HOME_Q = (np.pi / 2, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)  # elbow up, tool down (rad)
PATH_STEP = np.radians(2.0)  # rad between collision samples of a joint-space move
CLEARANCE = 0.005  # m added to the link radii against the environment


@dataclass(frozen=True)
class ArmMount:
    """The arm in the world: base pose, kinematics and tool.

    Attributes:
        base: (4, 4) pose of the DH base frame in the world.
        arm: kinematics, limits and link capsules.
        tool: flange -> grasp frame and flange -> camera optical frame.
    """

    base: np.ndarray = field(default_factory=lambda: _base_pose(BASE_POSITION, BASE_YAW))
    arm: UR5e = field(default_factory=UR5e)
    tool: Tool = field(default_factory=Tool)

    @classmethod
    def for_gripper(cls, gripper: Gripper) -> ArmMount:
        return cls(tool=tool_for(gripper))


def _base_pose(position: tuple[float, float, float], yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = position
    return T


def _link_geometry(mount: ArmMount) -> list[tuple[str, int, np.ndarray, np.ndarray, float]]:
    """Per capsule: name, the DH frame its body follows, both ends in that frame (m), radius (m)."""
    F = mount.arm.frames(np.zeros(6))
    out = []
    for c in mount.arm.capsules:
        inv_b = np.linalg.inv(F[c.frame_b])
        a = (inv_b @ F[c.frame_a] @ np.r_[c.point_a, 1.0])[:3]
        out.append((c.name, c.frame_b, a, np.asarray(c.point_b, dtype=np.float64), c.radius))
    return out


def add_arm(spec: mujoco.MjSpec, mount: ArmMount, hand: str = "hand", name: str = "arm") -> None:
    """Add the arm's links as mocap bodies ``<name>_<link>`` with one capsule geom each (``GROUP_HAND``: the
    depth camera does not see the arm), excluded from contact with the hand ``hand``'s bodies."""
    for link, _frame, a, b, r in _link_geometry(mount):
        body = spec.worldbody.add_body(name=f"{name}_{link}", mocap=True, pos=[0.0, 0.0, -5.0])
        body.add_geom(
            name=f"{name}_{link}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[*a, *b],
            size=[r, 0, 0],
            group=GROUP_HAND,
            rgba=[0.62, 0.66, 0.72, 1.0],
            contype=1,
            conaffinity=1,
        )
        for part in (hand, f"{hand}_finger_left", f"{hand}_finger_right"):
            spec.add_exclude(bodyname1=f"{name}_{link}", bodyname2=part)


@dataclass
class ArmHandles:
    """The arm in one compiled model, with its current joint angles (the only mutable state of the arm)."""

    mount: ArmMount
    mocap: tuple[int, ...]
    frames: tuple[int, ...]
    geoms: tuple[int, ...]
    q: np.ndarray
    known: tuple[Bin, ...]
    world_base: np.ndarray  # inverse of mount.base

    # --------------------------------------------------------------------------------------- kinematics
    def place(self, data: mujoco.MjData, q: np.ndarray) -> None:
        """Put the links at joint angles ``q`` (6,) rad (no ``mj_forward``)."""
        F = self.mount.base @ self.mount.arm.frames(np.asarray(q, dtype=np.float64))
        for m, f in zip(self.mocap, self.frames, strict=True):
            data.mocap_pos[m] = F[f, :3, 3]
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, np.ascontiguousarray(F[f, :3, :3]).ravel())
            data.mocap_quat[m] = quat

    def flange_of_camera(self, T_world_cam: np.ndarray) -> np.ndarray:
        """Flange pose in the base frame that puts the camera at ``T_world_cam``."""
        return self.world_base @ T_world_cam @ np.linalg.inv(self.mount.tool.flange_camera)

    def flange_of_grasp(self, T_world_grasp: np.ndarray) -> np.ndarray:
        """Flange pose in the base frame that puts the grasp frame (TCP) at ``T_world_grasp``."""
        return self.world_base @ T_world_grasp @ np.linalg.inv(self.mount.tool.flange_grasp)

    def camera_pose(self, q: np.ndarray) -> np.ndarray:
        """World pose of the camera optical frame at joint angles ``q``."""
        return self.mount.base @ self.mount.arm.fk(np.asarray(q, dtype=np.float64)) @ self.mount.tool.flange_camera

    def solve(
        self,
        T_base_flange: np.ndarray,
        q_ref: np.ndarray | None = None,
        points: np.ndarray | None = None,
        skip_links: int = 0,
    ) -> PoseCheck:
        """IK within the limits, without self collision and clear of the table/bin (and ``points``, base
        frame), nearest ``q_ref`` (default: the current angles)."""
        scene = obstacles(points, self.known)
        return check_poses(
            self.mount.arm, T_base_flange, scene, self.q if q_ref is None else q_ref, CLEARANCE, skip_links
        )[0]

    def view_obstacles(self, depth: np.ndarray | None, camera: object, T_world_cam: np.ndarray | None) -> object:
        """The obstacles a view shows the arm: its depth points (every 4th pixel) and the known table/bin."""
        pts = None
        if depth is not None and T_world_cam is not None:
            pts = depth_points(depth, camera, self.world_base @ T_world_cam, stride=4)  # type: ignore[arg-type]
        return obstacles(pts, self.known)

    def grasp_checks(
        self, T_world_grasp: np.ndarray, scene: object, pregrasp: float = 0.10, lift: float = 0.10
    ) -> tuple[PoseCheck, PoseCheck, PoseCheck]:
        """Pre-grasp, grasp and lift configurations of a grasp against ``scene`` (:meth:`view_obstacles`) on one
        IK branch along the straight approach and lift (:func:`graspalign.robot.grasp_path`), the pre-grasp
        solutions nearest the current angles tried first."""
        return grasp_path(
            self.mount.arm,
            T_world_grasp,
            scene,  # type: ignore[arg-type]
            self.q,
            np.linalg.inv(self.mount.tool.flange_grasp),
            self.world_base,
            pregrasp=pregrasp,
            lift=lift,
            margin=CLEARANCE,
            step=CARTESIAN_STEP,
        )

    def path(self, q0: np.ndarray, T_a: np.ndarray, T_b: np.ndarray) -> list[np.ndarray] | None:
        """Joint angles every ``CARTESIAN_STEP`` along the straight TCP line ``T_a -> T_b`` (world, same
        orientation) on the IK branch of ``q0`` (:func:`graspalign.robot.follow_line`); ``None`` when it is lost."""
        return follow_line(
            self.mount.arm, q0, T_a, T_b, self.world_base, np.linalg.inv(self.mount.tool.flange_grasp), CARTESIAN_STEP
        )

    # ------------------------------------------------------------------------------------------ motion
    def contacts(
        self, model: mujoco.MjModel, data: mujoco.MjData, q: np.ndarray, ignore_bodies: frozenset[int] = frozenset()
    ) -> set[str]:
        """Names of what the links touch at ``q``: "table"/"bin" (capsules against the known slabs) and the
        object bodies (MuJoCo's collision detection; bodies in ``ignore_bodies`` are not counted)."""
        hit: set[str] = set()
        a, b, r = self.mount.arm.segments(np.asarray(q, dtype=np.float64))
        env = [c.frame_a > 0 or c.frame_b > 0 for c in self.mount.arm.capsules]
        for name, slab in zip(("table", "bin"), self.known, strict=False):
            if obstacles(None, (slab,)).hits(a[env], b[env], r[env], 0.0):
                hit.add(name)
        self.place(data, q)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        n = data.ncon
        if n:
            g = data.contact.geom[:n]
            mine = np.isin(g, self.geoms)
            for i in np.flatnonzero(mine[:, 0] ^ mine[:, 1]):
                other = int(g[i, 1] if mine[i, 0] else g[i, 0])
                body = int(model.geom_bodyid[other])
                if body == 0 or body in ignore_bodies or data.contact.dist[i] > 0:
                    continue
                hit.add(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f"body{body}")
        return hit

    def move(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        q_goal: np.ndarray,
        ignore_bodies: frozenset[int] = frozenset(),
    ) -> set[str]:
        """Move in joint space from the current angles to ``q_goal``; returns what the links touched on the
        way (empty: a clear path). The arm ends at ``q_goal`` either way; ``mj_forward`` is run."""
        q0, q1 = self.q.copy(), np.asarray(q_goal, dtype=np.float64)
        n = max(1, int(np.ceil(np.max(np.abs(q1 - q0)) / PATH_STEP)))
        hit: set[str] = set()
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            hit |= self.contacts(model, data, q0 + s * (q1 - q0), ignore_bodies)
        self.q = q1.copy()
        self.place(data, q1)
        mujoco.mj_forward(model, data)
        return hit


def known_obstacles(setup: int, mount: ArmMount) -> tuple[Bin, ...]:
    """The table top (and in setup 3 the bin) as slabs in the arm's base frame."""
    inv = np.linalg.inv(mount.base)
    top = -scenes.BIN_FLOOR if setup == 3 else 0.0
    table_pose = np.eye(4)
    table_pose[2, 3] = top
    out = [Bin(inv @ table_pose, inner=scenes.TABLE_SIZE, wall_height=0.0, wall=0.0, floor=0.04)]
    if setup == 3:
        out.append(
            Bin(
                inv.copy(),
                inner=scenes.BIN_INNER,
                wall_height=scenes.BIN_WALL_HEIGHT,
                wall=scenes.BIN_WALL,
                floor=scenes.BIN_FLOOR,
            )
        )
    return tuple(out)


def arm_handles(model: mujoco.MjModel, mount: ArmMount, setup: int, name: str = "arm") -> ArmHandles:
    """Look up the arm added by :func:`add_arm`; its joint angles start at the home configuration."""
    geo = _link_geometry(mount)
    bodies = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{name}_{g[0]}") for g in geo]
    geoms = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{name}_{g[0]}") for g in geo]
    return ArmHandles(
        mount,
        tuple(int(model.body_mocapid[b]) for b in bodies),
        tuple(g[1] for g in geo),
        tuple(geoms),
        np.array(HOME_Q),
        known_obstacles(setup, mount),
        np.linalg.inv(mount.base),
    )


class ArmRun:
    """The arm during one run of a setup: moves, reachability callbacks for the loop, per-attempt counts.

    ``T0`` is the world pose of the loop's initial camera frame (poses given to the callbacks are in it).
    """

    def __init__(
        self, model: mujoco.MjModel, data: mujoco.MjData, handles: ArmHandles, camera: object, T0: np.ndarray
    ) -> None:
        self.model, self.data, self.h, self.camera, self.T0 = model, data, handles, camera, T0
        start = handles.solve(handles.flange_of_camera(T0), q_ref=np.array(HOME_Q))
        if not start.reachable:
            raise RuntimeError(f"the first view is out of the arm's reach ({start.reason}): check BASE_POSITION")
        assert start.q is not None  # a reachable check carries its solution
        handles.q = start.q.copy()
        handles.place(data, handles.q)
        mujoco.mj_forward(model, data)
        self.reset()

    def reset(self) -> None:
        """Start an attempt: no views, no counts."""
        self._views: list[tuple[np.ndarray, np.ndarray]] = []  # (depth, T_world_cam) of each view
        self._scenes: dict[int, object] = {}
        self.counts = {"views_unreachable": 0, "grasps_unreachable": 0, "arm_collisions": 0}
        self.reasons: dict[str, int] = {}
        self.touched: set[str] = set()
        self._grasp_cache: dict[bytes, bool] = {}

    def _why(self, reason: str) -> None:
        self.reasons[reason] = self.reasons.get(reason, 0) + 1

    # ----------------------------------------------------------------------------- the loop's callbacks
    def view_ok(self, pose: np.ndarray) -> bool:
        c = self.h.solve(self.h.flange_of_camera(self.T0 @ pose))
        if not c.reachable:
            self.counts["views_unreachable"] += 1
            self._why(f"view:{c.reason}")
        return c.reachable

    def go_to_view(self, T_world_cam: np.ndarray) -> None:
        """Move the camera to ``T_world_cam`` (an unreachable view leaves the arm where it is; the caller
        renders from the pose anyway: only the first view can be unreachable, and it is by design not)."""
        c = self.h.solve(self.h.flange_of_camera(T_world_cam))
        if not c.reachable:
            self._why(f"view:{c.reason}")
            return
        assert c.q is not None
        hit = self.h.move(self.model, self.data, c.q)
        if hit:
            self.counts["arm_collisions"] += 1
            self.touched |= hit

    def note_view(self, depth: np.ndarray, T_world_cam: np.ndarray) -> None:
        """The loop's next view: its depth image (obstacles for its grasps) and camera pose."""
        self._views.append((depth, T_world_cam))
        self._grasp_cache = {}

    def grasp_checks(self, T_world_grasp: np.ndarray, view: int = -1) -> tuple[PoseCheck, PoseCheck, PoseCheck]:
        key = len(self._views) + view if view < 0 else view
        if key not in self._scenes:
            depth, T_cam = self._views[key] if self._views else (None, None)
            self._scenes[key] = self.h.view_obstacles(depth, self.camera, T_cam)
        return self.h.grasp_checks(T_world_grasp, self._scenes[key])

    def grasp_ok(self, pose: np.ndarray) -> bool:
        key = np.round(pose, 9).tobytes()
        if key not in self._grasp_cache:
            checks = self.grasp_checks(self.T0 @ pose)
            bad = [(k, c) for k, c in zip(("pregrasp", "grasp", "lift"), checks, strict=True) if not c.reachable]
            if bad:
                self.counts["grasps_unreachable"] += 1
                self._why(f"{bad[0][0]}:{bad[0][1].reason}")
            self._grasp_cache[key] = not bad
        return self._grasp_cache[key]

    # ------------------------------------------------------------------------------------- execution
    def to_pregrasp(self, T_world_grasp: np.ndarray, target_body: int, view: int | None) -> str | None:
        """Move to the grasp's pre-grasp configuration and check the straight approach (pre-grasp -> grasp) and
        lift (grasp -> 10 cm up) at ``CARTESIAN_STEP`` intervals, the joint angles following the IK branch of the
        pre-grasp. The arm is left at the pre-grasp configuration: :meth:`follower` then moves its links with the
        hand. Returns ``None`` when clear, else the failure reason ("unreachable", "arm_collision"). ``view``: the
        index of the view the grasp came from (its depth image is the obstacle set, as in the loop's check)."""
        pre, g, up = self.grasp_checks(T_world_grasp, -1 if view is None else view)
        if not (pre.reachable and g.reachable and up.reachable):
            self._why("execute:unreachable")
            return "unreachable"
        assert pre.q is not None
        hit = self.h.move(self.model, self.data, pre.q)
        ignore = frozenset({target_body})
        T_pre, T_up = T_world_grasp.copy(), T_world_grasp.copy()
        T_pre[:3, 3] -= 0.10 * T_world_grasp[:3, 2]
        T_up[2, 3] += 0.10
        q = pre.q
        for T_a, T_b in ((T_pre, T_world_grasp), (T_world_grasp, T_up)):
            qs = self.h.path(q, T_a, T_b)
            if qs is None:
                self._why("execute:unreachable")
                return "unreachable"
            for q in qs:
                hit |= self.h.contacts(self.model, self.data, q, ignore)
        self.h.place(self.data, self.h.q)  # back at the pre-grasp configuration
        mujoco.mj_forward(self.model, self.data)
        if hit:
            self.counts["arm_collisions"] += 1
            self.touched |= hit
            self._why("execute:arm_collision")
            return "arm_collision"
        return None

    def follower(self, hand_mocap: int, hand_bodies: frozenset[int]) -> ArmFollower:
        """The ``on_step`` callback for :func:`graspalign.sim.hand.execute_grasp`: the links follow the hand's
        mocap target (the TCP the arm commands) on the IK branch of the current (pre-grasp) configuration."""
        return ArmFollower(self, hand_mocap, hand_bodies)

    def note_execution(self, follower: ArmFollower) -> str | None:
        """Count what the links touched while following the hand; "arm_collision" / "unreachable" or ``None``."""
        if follower.lost:
            self._why("execute:branch_lost")
        if follower.touched:
            self.counts["arm_collisions"] += 1
            self.touched |= follower.touched
            self._why("execute:arm_collision")
            return "arm_collision"
        return "unreachable" if follower.lost else None

    def record(self, loop: object, max_reorientations: int, standoff: float) -> dict:
        """The attempt's arm entry for ``trials.jsonl``. Also counts a realignment the loop wanted but could not
        reach (it stopped with no grasp, or a risky one, and realignments left) and realignments that went to
        another candidate plane than the best because the best one's view was out of reach."""
        from ..loop import _risky, centre_pose

        views = loop.views  # type: ignore[attr-defined]
        last = views[-1][1] if views else None
        wanted = last is not None and (last.best is None or _risky(last.best, 0.010, 15.0))
        stopped = bool(wanted and last.realignment is not None and loop.reorientations < max_reorientations)  # type: ignore[attr-defined,union-attr]
        first = 1
        if len(views) > 1 and views[0][1].target is not None:
            centred = views[0][0] @ centre_pose(views[0][1].target.point, standoff)
            first = 2 if np.allclose(views[1][0], centred, atol=1e-9) else 1
        substituted = 0
        for i in range(first, len(views)):
            (p0, d0), (p1, _) = views[i - 1], views[i]
            if d0.realignment is not None and not np.allclose(p0 @ d0.realignment.camera_pose, p1, atol=1e-9):
                substituted += 1
        out = {
            **self.counts,
            "realignments_unreachable": int(stopped),
            "realignments_substituted": substituted,
            "reasons": dict(self.reasons),
            "touched": sorted(self.touched),
            "q": np.round(self.h.q, 5).tolist(),
        }
        return out


class ArmFollower:
    """Moves the arm's links with the hand during a grasp, one physics step at a time.

    Called before each physics step (:func:`graspalign.sim.hand.execute_grasp`'s ``on_step``). When the hand's
    mocap target (the commanded TCP) has moved, the flange pose that puts the TCP there is solved in closed form
    and the solution nearest the previous joint angles is taken (the branch following of :func:`graspalign.robot.
    follow_line`, at every 1 ms step instead of every 1 cm); the links' mocap poses are set, so they take part in
    the step's contacts. Each call also reads the contacts the previous step produced: a link touching an
    object (MuJoCo's contacts; mocap links and static geoms do not collide in MuJoCo, so the table and the bin
    are tested as capsules against their slabs, as in :meth:`ArmHandles.contacts`). Every step, not every few:
    the IK runs only when the target moved (the approach and the lift), and a contact lasting one step counts.
    """

    def __init__(self, run: ArmRun, hand_mocap: int, hand_bodies: frozenset[int]) -> None:
        self.run, self.mocap, self.hand_bodies = run, hand_mocap, hand_bodies
        self.h = run.h
        self.touched: set[str] = set()
        self.lost = False
        self.steps = 0
        self._target: bytes | None = None
        arm = self.h.mount.arm
        self._env = np.array([c.frame_a > 0 or c.frame_b > 0 for c in arm.capsules])
        self._geoms = np.array(self.h.geoms)

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.steps += 1
        self._read_contacts(model, data)
        key = data.mocap_pos[self.mocap].tobytes() + data.mocap_quat[self.mocap].tobytes()
        if key == self._target or self.lost:
            return
        self._target = key
        T = np.eye(4)
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, data.mocap_quat[self.mocap])
        T[:3, :3], T[:3, 3] = mat.reshape(3, 3), data.mocap_pos[self.mocap]
        q = step_branch(self.h.mount.arm, self.h.flange_of_grasp(T), self.h.q)
        if q is None:  # a real arm would stop here; the links stay where they were
            self.lost = True
            return
        self.h.q = q
        self.h.place(data, q)
        a, b, r = self.h.mount.arm.segments(q)
        for name, slab in zip(("table", "bin"), self.h.known, strict=False):
            if obstacles(None, (slab,)).hits(a[self._env], b[self._env], r[self._env], 0.0):
                self.touched.add(name)

    def _read_contacts(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        n = data.ncon
        if not n:
            return
        g = data.contact.geom[:n]
        mine = np.isin(g, self._geoms)
        for i in np.flatnonzero(mine[:, 0] ^ mine[:, 1]):
            other = int(g[i, 1] if mine[i, 0] else g[i, 0])
            body = int(model.geom_bodyid[other])
            if body in self.hand_bodies or data.contact.dist[i] > 0:
                continue
            name = "table" if body == 0 else mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)
            self.touched.add(name or f"body{body}")


def render_cell(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    size: tuple[int, int] = (960, 720),
    lookat: tuple[float, float, float] = (0.0, 0.15, 0.25),
    distance: float = 1.9,
    azimuth: float = 215.0,
    elevation: float = -22.0,
) -> np.ndarray:
    """An RGB picture (H, W, 3) uint8 of the cell with the arm and the hand (all geom groups shown)."""
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 1
    cam = mujoco.MjvCamera()
    cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = lookat, distance, azimuth, elevation
    with mujoco.Renderer(model, size[1], size[0]) as r:
        r.update_scene(data, cam, scene_option=opt)
        return r.render().copy()


def picture_realigned(setup: int, objects: tuple[str, ...], seed: int, path: str, view_index: int = 2) -> dict:
    """Run the first attempt of a scene with the arm and write a PNG of the cell when the camera reaches view
    ``view_index`` (0 overview, 1 centred, 2 the first realignment); returns what the loop did.

    ``python -c "from graspalign.sim.arm import picture_realigned as p; print(p(1, ('c',), 5, 'docs/ur5e.png'))"``
    """
    import cv2

    from ..loop import grasp_loop
    from . import hand as hand_mod
    from .kinect import KINECT_V1, DepthSensor, KinectNoise, add_camera
    from .trial import INITIAL_HEIGHT, STANDOFF, _top_down, _workspace_mask, workspace_polygon

    mount = ArmMount()
    rng = np.random.default_rng(seed)

    def extra(spec: mujoco.MjSpec) -> None:
        hand_mod.add_hand(spec, Gripper())
        add_camera(spec)
        add_arm(spec, mount)

    sc = scenes.build_scene(setup, objects, rng, extra=extra)
    model, data = sc.model, sc.data
    T0 = _top_down(0.0, 0.0, INITIAL_HEIGHT)
    run = ArmRun(model, data, arm_handles(model, mount, setup), KINECT_V1, T0)
    sensor = DepthSensor(model, KINECT_V1, noise=KinectNoise())
    poly, rim = workspace_polygon(setup)
    shots: list[np.ndarray] = []
    hh = hand_mod.hand_handles(model)
    model.vis.headlight.ambient[:] = 0.45
    model.vis.headlight.diffuse[:] = 0.6

    def view(pose: np.ndarray) -> np.ndarray:
        run.go_to_view(T0 @ pose)
        depth = sensor.render(data, T0 @ pose, rng=np.random.default_rng([seed, 0, len(shots)]))
        run.note_view(depth, T0 @ pose)
        # for the picture only: the hand (parked out of the sensor's way in the trials) shown on the flange
        T = mount.base @ mount.arm.fk(run.h.q) @ mount.tool.flange_grasp
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).ravel())
        data.qpos[hh.qpos : hh.qpos + 3], data.qpos[hh.qpos + 3 : hh.qpos + 7] = T[:3, 3], quat
        mujoco.mj_forward(model, data)
        shots.append(render_cell(model, data))
        hand_mod.park_hand(model, data, hh)
        return depth

    try:
        loop = grasp_loop(
            view,
            KINECT_V1,
            Gripper(),
            max_reorientations=1,
            standoff=STANDOFF,
            workspace=lambda p: _workspace_mask(KINECT_V1, T0 @ p, poly, rim),
            view_ok=run.view_ok,
            grasp_ok=run.grasp_ok,
        )
    finally:
        sensor.close()
    shot = shots[min(view_index, len(shots) - 1)]
    cv2.imwrite(str(path), cv2.cvtColor(shot, cv2.COLOR_RGB2BGR))
    return {
        "views": len(loop.views),
        "reorientations": loop.reorientations,
        "shown": min(view_index, len(shots) - 1),
        "tilt_deg": [round(d.realignment.tilt_deg, 1) for _, d in loop.views if d.realignment is not None],
        "arm": run.record(loop, 1, STANDOFF),
    }
