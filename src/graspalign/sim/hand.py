"""A simulated parallel-jaw gripper and one physical grasp trial in MuJoCo.

The hand is a *free* body welded to a mocap target: a mocap body moves kinematically (zero velocity), so
fingers attached to it directly would not transmit friction; the weld makes the hand a dynamic body that
follows the target stiffly. Gravity is compensated on all hand bodies, so the weld only carries inertia
and contact loads.

Hand frame (also the hand body's frame): origin = TCP = midpoint between the fingertips; columns
(closing axis x, jaw axis y, approach axis z). Fingers extend along +z from the palm and end at z = 0;
the palm sits ``finger_length`` above the tips. Each finger is a box pad on a prismatic joint whose
coordinate ``q`` is the distance of its inner face from the TCP (opening = 2 q); the two joints are
coupled by an equality constraint like a real linkage gripper.

Finger actuation is switchable with controls only (the model is never modified at run time). Per finger:

- ``<name>_stiff_<side>`` (affine gain, ctrl in [0, 1]): force = ctrl * (-kp q - kv q_dot);
- ``<name>_drive_<side>`` (motor): force = ctrl.

*Hold* (approach): stiff = 1, drive = kp * q_target, i.e. a stiff PD servo at the target opening, far
stronger than the grip, so a round top cannot wedge the fingers open. *Squeeze*: stiff = 0,
drive = -force, a constant closing force; joint damping bounds the closing speed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from ..errors import InputError
from ..gripper import Gripper
from .physics import GROUP_HAND

__all__ = [
    "PARK_POS",
    "REASONS",
    "GraspOutcome",
    "HandHandles",
    "add_hand",
    "execute_grasp",
    "hand_handles",
    "hand_pose",
    "move_hand",
    "opening_of",
    "park_hand",
    "set_opening",
]

# --- geometry and mass -------------------------------------------------------------------------------
FINGER_MARGIN = 0.010  # finger length beyond finger_depth before the palm (m): Gripper.finger_length
PALM_HEIGHT = 0.050  # along the approach axis (m)
PALM_MASS = 0.70  # kg; with two 0.10 kg fingers the hand weighs 0.9 kg like a Robotiq 2F-85
FINGER_MASS = 0.10  # kg
# --- finger servo and squeeze -------------------------------------------------------------------------
HOLD_KP = 5.0e4  # N/m: 60 N lateral load moves a held finger 1.2 mm; omega*dt = 0.7 at 1 ms (stable)
HOLD_KV = 2.0 * np.sqrt(HOLD_KP * FINGER_MASS)  # critical damping, N s/m
CLOSE_SPEED = 0.15  # m/s per finger at full force without contact: joint damping = force / speed
# --- contacts and constraints -------------------------------------------------------------------------
PAD_FRICTION = (1.2, 0.01, 0.0002)  # rubber-like pads; torsional 10 mm resists spinning about the closing axis
PAD_CONDIM = 6  # sliding + torsional + rolling friction at the pads
LIMIT_SOLREF = (0.004, 1.0)  # default (0.02, 1) let a 50 N grip push fingers 2 cm past their limits
LIMIT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
WELD_SOLREF = (0.004, 1.0)  # lag ~ 2 * 4 ms * speed: 3 mm at the default approach's 0.375 m/s peak
WELD_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
COUPLE_SOLREF = (0.004, 1.0)
# --- parking ------------------------------------------------------------------------------------------
PARK_POS = (0.0, 0.0, 1.5)  # m, well above any scene and out of the depth camera's way (hand is hidden too)
_PARK_QUAT = (0.0, 1.0, 0.0, 0.0)  # approach axis pointing down (180 deg about x)
# --- trial ---------------------------------------------------------------------------------------------
PRE_PENETRATION = 0.001  # m: a hand teleported this deep into something at pre-grasp is in collision
REACH_TOL = 0.005  # m: the hand must get this close to the grasp pose
LIFT_OK = 0.05  # m: success needs this target rise
SLIP_RISE = 0.02  # m: a target that rose this much and then failed has slipped
STOP_FORCE = 25.0  # N: total contact force on the hand that stops the approach (robot collision stop)
CHECK_STEPS = 5  # steps between collision checks while approaching
SETTLE_S = 0.05  # s of settling after each motion phase
CLOSE_MIN_S = 0.08  # s: squeeze at least this long before testing for rest
CLOSE_MAX_S = 0.6  # s: give up waiting for the fingers to come to rest
REST_SPEED = 2e-3  # m/s: finger speed regarded as at rest
EMPTY_OPENING = 0.001  # m: fingers closer than this touch each other: nothing between them
REASONS = ("ok", "collision_on_approach", "empty_grasp", "slipped", "not_lifted", "unstable")


# ================================================================================ model building


def add_hand(spec: mujoco.MjSpec, gripper: Gripper, name: str = "hand") -> None:
    """Add the gripper to ``spec`` (built with :func:`graspalign.sim.physics.new_spec`), parked at ``PARK_POS``.

    Adds bodies ``<name>_target`` (mocap) and ``<name>`` (free, joint ``<name>``) welded together,
    finger bodies ``<name>_finger_left/right`` (slide joints of the same names, range [0, max_opening/2]),
    geoms ``<name>_palm``, ``<name>_pad_left/right`` (all in ``GROUP_HAND``), four actuators
    (``<name>_stiff_*``, ``<name>_drive_*``), the finger coupling, the weld and a numeric ``<name>_gripper``
    holding ``(max_opening, finger_width, finger_thickness, finger_length, max_force)`` in m and N.

    Parameters
    ----------
    spec : mujoco.MjSpec
        Scene spec; contact defaults (solref/solimp/friction) should come from ``new_spec``.
    gripper : Gripper
        Finger geometry (m) and squeeze force (N).
    name : str
        Prefix of every element, so several hands could coexist.
    """
    if not isinstance(gripper, Gripper):
        raise InputError(f"gripper must be a Gripper, got {type(gripper).__name__}")
    if not name or not isinstance(name, str):
        raise InputError("hand name must be a non-empty string")
    length = gripper.finger_length
    q_max = gripper.max_opening / 2.0
    t, w = gripper.finger_thickness, gripper.finger_width
    box = mujoco.mjtGeom.mjGEOM_BOX

    spec.worldbody.add_body(name=f"{name}_target", mocap=True, pos=PARK_POS, quat=_PARK_QUAT)
    hand = spec.worldbody.add_body(name=name, pos=PARK_POS, quat=_PARK_QUAT, gravcomp=1.0)
    hand.add_freejoint(name=name)
    # Palm: spans the fully open fingers plus a rim; its underside is finger_length above the tips.
    hand.add_geom(
        name=f"{name}_palm",
        type=box,
        size=[gripper.palm_size[0] / 2.0, gripper.palm_size[1] / 2.0, PALM_HEIGHT / 2.0],
        pos=[0.0, 0.0, -length - PALM_HEIGHT / 2.0],
        mass=PALM_MASS,
        group=GROUP_HAND,
        rgba=[0.25, 0.25, 0.28, 1.0],
    )
    for side, sign in (("left", -1.0), ("right", 1.0)):
        finger = hand.add_body(name=f"{name}_finger_{side}", gravcomp=1.0)
        finger.add_joint(
            name=f"{name}_finger_{side}",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[sign, 0.0, 0.0],
            range=[0.0, q_max],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=gripper.max_force / CLOSE_SPEED,
            solref_limit=list(LIMIT_SOLREF),
            solimp_limit=list(LIMIT_SOLIMP),
        )
        # Box pad: inner face at the joint coordinate; a face (not an edge) meets the object, so boxes and
        # cylinders get several contact points (MuJoCo's multi-CCD) and cannot twist out.
        finger.add_geom(
            name=f"{name}_pad_{side}",
            type=box,
            size=[t / 2.0, w / 2.0, length / 2.0],
            pos=[sign * t / 2.0, 0.0, -length / 2.0],
            mass=FINGER_MASS,
            group=GROUP_HAND,
            friction=list(PAD_FRICTION),
            condim=PAD_CONDIM,
            rgba=[0.15, 0.15, 0.15, 1.0],
        )
        spec.add_actuator(
            name=f"{name}_stiff_{side}",
            target=f"{name}_finger_{side}",
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gaintype=mujoco.mjtGain.mjGAIN_AFFINE,
            gainprm=[0.0, -HOLD_KP, -HOLD_KV] + [0.0] * 7,
            biastype=mujoco.mjtBias.mjBIAS_NONE,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            ctrlrange=[0.0, 1.0],
        )
        spec.add_actuator(
            name=f"{name}_drive_{side}",
            target=f"{name}_finger_{side}",
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED,
            gainprm=[1.0] + [0.0] * 9,
            biastype=mujoco.mjtBias.mjBIAS_NONE,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE,
        )
    # Linkage: right finger mirrors the left (q_r = q_l).
    spec.add_equality(
        name=f"{name}_couple",
        type=mujoco.mjtEq.mjEQ_JOINT,
        objtype=mujoco.mjtObj.mjOBJ_JOINT,
        name1=f"{name}_finger_right",
        name2=f"{name}_finger_left",
        data=[0.0, 1.0, 0.0, 0.0, 0.0] + [0.0] * 7,
        solref=list(COUPLE_SOLREF),
        solimp=list(WELD_SOLIMP),
    )
    # Weld data: anchor(3), relpos(3), relquat(4), torquescale (m: rotation residual weight), and
    # eq_data[11] = 0 so mj_setConst keeps this explicit identity relpose instead of recomputing it.
    spec.add_equality(
        name=f"{name}_weld",
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1=f"{name}_target",
        name2=name,
        data=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        solref=list(WELD_SOLREF),
        solimp=list(WELD_SOLIMP),
    )
    spec.add_exclude(bodyname1=f"{name}_finger_left", bodyname2=f"{name}_finger_right")
    spec.add_numeric(
        name=f"{name}_gripper",
        data=[gripper.max_opening, gripper.finger_width, gripper.finger_thickness, length, gripper.max_force],
    )


@dataclass(frozen=True)
class HandHandles:
    """Ids of the hand's elements in one compiled model (look up once with :func:`hand_handles`).

    Attributes hold MuJoCo ids/addresses; ``geoms``/``pads`` are geom ids, ``bodies`` body ids of the hand;
    ``max_opening``, ``finger_length`` in m, ``max_force`` in N.
    """

    name: str
    mocap: int
    body: int
    qpos: int  # address of the free joint's 7 qpos
    dof: int  # address of the free joint's 6 dofs
    finger_qpos: tuple[int, int]
    finger_dof: tuple[int, int]
    stiff: tuple[int, int]
    drive: tuple[int, int]
    bodies: tuple[int, ...]
    geoms: tuple[int, ...]
    pads: tuple[int, int]
    kp: float
    max_opening: float
    finger_thickness: float
    finger_length: float
    max_force: float


def hand_handles(model: mujoco.MjModel, name: str = "hand") -> HandHandles:
    """Look up the ids of the hand ``name`` added by :func:`add_hand` in a compiled ``model``."""

    def _id(obj: mujoco.mjtObj, n: str) -> int:
        i = mujoco.mj_name2id(model, obj, n)
        if i < 0:
            raise InputError(f"model has no {obj.name[6:].lower()} '{n}': was add_hand(spec, ..., '{name}') used?")
        return int(i)

    def _pair(obj: mujoco.mjtObj, kind: str) -> tuple[int, int]:
        return _id(obj, f"{name}_{kind}_left"), _id(obj, f"{name}_{kind}_right")

    body = _id(mujoco.mjtObj.mjOBJ_BODY, name)
    target = _id(mujoco.mjtObj.mjOBJ_BODY, f"{name}_target")
    fingers = _pair(mujoco.mjtObj.mjOBJ_BODY, "finger")
    joints = _pair(mujoco.mjtObj.mjOBJ_JOINT, "finger")
    free = _id(mujoco.mjtObj.mjOBJ_JOINT, name)
    stiff = _pair(mujoco.mjtObj.mjOBJ_ACTUATOR, "stiff")
    drive = _pair(mujoco.mjtObj.mjOBJ_ACTUATOR, "drive")
    pads = _pair(mujoco.mjtObj.mjOBJ_GEOM, "pad")
    num = _id(mujoco.mjtObj.mjOBJ_NUMERIC, f"{name}_gripper")
    adr = model.numeric_adr[num]
    max_opening, _w, thickness, length, max_force = (float(v) for v in model.numeric_data[adr : adr + 5])
    bodies = (body, *fingers)
    geoms = tuple(int(g) for g in np.flatnonzero(np.isin(model.geom_bodyid, bodies)))
    return HandHandles(
        name=name,
        mocap=int(model.body_mocapid[target]),
        body=body,
        qpos=int(model.jnt_qposadr[free]),
        dof=int(model.jnt_dofadr[free]),
        finger_qpos=(int(model.jnt_qposadr[joints[0]]), int(model.jnt_qposadr[joints[1]])),
        finger_dof=(int(model.jnt_dofadr[joints[0]]), int(model.jnt_dofadr[joints[1]])),
        stiff=stiff,
        drive=drive,
        bodies=bodies,
        geoms=geoms,
        pads=pads,
        kp=float(-model.actuator_gainprm[stiff[0], 1]),
        max_opening=max_opening,
        finger_thickness=thickness,
        finger_length=length,
        max_force=max_force,
    )


# ================================================================================ low-level control


def _quat_of(rot: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, dtype=float).ravel())
    return q


def _teleport(data: mujoco.MjData, h: HandHandles, pos: np.ndarray, quat: np.ndarray) -> None:
    """Put hand and mocap target at ``pos`` (3,) m / ``quat`` (4,) wxyz, at rest (call mj_forward after)."""
    data.mocap_pos[h.mocap] = pos
    data.mocap_quat[h.mocap] = quat
    data.qpos[h.qpos : h.qpos + 3] = pos
    data.qpos[h.qpos + 3 : h.qpos + 7] = quat
    data.qvel[h.dof : h.dof + 6] = 0.0


def set_opening(data: mujoco.MjData, h: HandHandles, opening: float, *, teleport: bool = False) -> float:
    """Hold the fingers rigidly at ``opening`` (m, clamped to [0, max_opening]); returns the clamped value.

    With ``teleport`` the finger joints are also set there at rest (call ``mj_forward`` afterwards).
    """
    q = float(np.clip(opening, 0.0, h.max_opening)) / 2.0
    for i in range(2):
        data.ctrl[h.stiff[i]] = 1.0
        data.ctrl[h.drive[i]] = h.kp * q
        if teleport:
            data.qpos[h.finger_qpos[i]] = q
            data.qvel[h.finger_dof[i]] = 0.0
    return 2.0 * q


def _squeeze(data: mujoco.MjData, h: HandHandles, force: float) -> None:
    """Release the servo and close each finger with a constant ``force`` (N)."""
    for i in range(2):
        data.ctrl[h.stiff[i]] = 0.0
        data.ctrl[h.drive[i]] = -force


def opening_of(data: mujoco.MjData, h: HandHandles) -> float:
    """Current distance between the inner pad faces (m)."""
    return float(data.qpos[h.finger_qpos[0]] + data.qpos[h.finger_qpos[1]])


def hand_pose(data: mujoco.MjData, h: HandHandles) -> np.ndarray:
    """The hand (TCP) frame in the world, (4, 4), from the last ``mj_forward``/``mj_step``."""
    T = np.eye(4)
    T[:3, :3] = data.xmat[h.body].reshape(3, 3)
    T[:3, 3] = data.xpos[h.body]
    return T


def park_hand(model: mujoco.MjModel, data: mujoco.MjData, handles: HandHandles) -> None:
    """Teleport the hand to ``PARK_POS`` with the fingers fully open and at rest; runs ``mj_forward``.

    The hand is moved without sweeping through the scene, so nothing is pushed on the way; an object it held
    is released where it is and falls.
    """
    _teleport(data, handles, np.asarray(PARK_POS, dtype=float), np.asarray(_PARK_QUAT, dtype=float))
    set_opening(data, handles, handles.max_opening, teleport=True)
    mujoco.mj_forward(model, data)


def _min_jerk(n: int) -> np.ndarray:
    """(n,) path parameter in (0, 1] of a minimum-jerk move sampled at the end of each of n steps."""
    s = np.arange(1, n + 1) / n
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def move_hand(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    h: HandHandles,
    p0: np.ndarray,
    p1: np.ndarray,
    n: int,
    stop_force: float,
    touched: set[int],
    on_step: Callable[[mujoco.MjModel, mujoco.MjData], None] | None = None,
) -> bool:
    """Move the hand's mocap target from ``p0`` to ``p1`` (m) in ``n`` physics steps (minimum-jerk), like a
    robot's collision stop: every ``CHECK_STEPS`` steps and at the end the bodies touched are added to
    ``touched``, and when the total contact force on the hand exceeds ``stop_force`` (N) the target is set
    where the hand is (so the weld does not keep shoving) and False is returned. ``on_step`` as in
    :func:`execute_grasp`."""
    path = p0 + _min_jerk(n)[:, None] * (p1 - p0)
    for k in range(n):
        data.mocap_pos[h.mocap] = path[k]
        if on_step is not None:
            on_step(model, data)
        mujoco.mj_step(model, data)
        if k % CHECK_STEPS == CHECK_STEPS - 1 or k == n - 1:
            contacts = _hand_contacts(model, data, h)
            touched.update(b for _, b, _ in contacts)
            if sum(f for _, _, f in contacts) > stop_force:
                data.mocap_pos[h.mocap] = data.xpos[h.body]
                return False
    return True


def _hand_contacts(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    h: HandHandles,
    dist_below: float = np.inf,
) -> list[tuple[int, int, float]]:
    """Contacts of the hand with anything else, deeper than ``dist_below`` (m, negative = penetrating).

    Returns a list of (hand geom id, other body id, normal force N).
    """
    ncon = data.ncon
    if ncon == 0:
        return []
    geom = data.contact.geom[:ncon]
    mine = np.isin(geom, h.geoms)
    # hand-hand pairs are excluded by the model anyway
    rows = np.flatnonzero((mine[:, 0] ^ mine[:, 1]) & (data.contact.dist[:ncon] < dist_below))
    out = []
    f6 = np.zeros(6)
    for i in rows:
        mujoco.mj_contactForce(model, data, int(i), f6)
        hand_col = 0 if mine[i, 0] else 1
        out.append((int(geom[i, hand_col]), int(model.geom_bodyid[geom[i, 1 - hand_col]]), float(f6[0])))
    return out


def _state_ok(data: mujoco.MjData, warn0: np.ndarray) -> bool:
    warn = np.array([w.number for w in data.warning])
    return bool(np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel)) and np.all(warn == warn0))


# ================================================================================ the trial


@dataclass(frozen=True)
class GraspOutcome:
    """Result of one physical grasp trial.

    Attributes:
        success: the target ended >= 5 cm above its start, its centre between the pads along the closing
            axis and touching at least one pad.
        reason: one of ``REASONS``: "ok", "collision_on_approach", "empty_grasp", "slipped", "not_lifted",
            "unstable".
        lift_height: rise of the target's centre of mass at the end (m), final z minus start z.
        approach_contacts: sorted names of bodies other than the hand touched before closing (the table is
            the body it is attached to, often "world").
        final_opening: distance between the inner pad faces at the end (m).
        sim_time: simulated seconds of the trial.
        wall_time: wall-clock seconds of the trial.
    """

    success: bool
    reason: str
    lift_height: float
    approach_contacts: tuple[str, ...]
    final_opening: float
    sim_time: float
    wall_time: float


def _check_pose(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"T_world_grasp must be a finite (4, 4) array, got shape {T.shape}")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(f"T_world_grasp bottom row must be [0, 0, 0, 1], got {T[3]}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InputError("T_world_grasp rotation must be orthonormal and right-handed")
    return T


def _body_id(model: mujoco.MjModel, target: str | int) -> int:
    if isinstance(target, (int, np.integer)) and not isinstance(target, bool):
        if not 0 < int(target) < model.nbody:
            raise InputError(f"target body id {target} out of range 1..{model.nbody - 1}")
        return int(target)
    if isinstance(target, str):
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, target)
        if i < 0:
            raise InputError(f"model has no body '{target}'")
        return int(i)
    raise InputError(f"target_body must be a body name or id, got {type(target).__name__}")


def execute_grasp(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    handles: HandHandles,
    T_world_grasp: np.ndarray,
    opening: float,
    target_body: str | int,
    *,
    pregrasp: float = 0.10,
    lift: float = 0.10,
    hold_s: float = 1.0,
    approach_speed: float = 0.2,
    lift_speed: float = 0.2,
    force: float | None = None,
    on_step: Callable[[mujoco.MjModel, mujoco.MjData], None] | None = None,
) -> GraspOutcome:
    """Run one grasp: pre-grasp, open, approach, squeeze, lift, hold, judge from the physics.

    The hand is teleported to the pre-grasp pose (grasp pose moved back by ``pregrasp`` along the approach
    axis) with the fingers held at ``opening``; it then moves along the approach axis to the grasp pose
    (minimum-jerk), stopping like a robot's collision stop when the contact force on it exceeds
    ``STOP_FORCE``; closes with ``force``; lifts ``lift`` straight up (world +z); holds ``hold_s``.
    The hand is left where the trial ended: call :func:`park_hand` before the scene is used again.

    Parameters
    ----------
    model, data : MuJoCo model and its data; ``data`` is advanced in place.
    handles : HandHandles
        From :func:`hand_handles` on ``model``.
    T_world_grasp : (4, 4) array
        Grasp pose in the world: position = TCP (midpoint between fingertips) at grasp depth; rotation
        columns (closing, jaw, approach).
    opening : float
        Jaw opening to approach with (m), clamped to [0, max_opening].
    target_body : str or int
        The body to be lifted (name or id).
    pregrasp : float
        Approach stroke along the approach axis (m, >= 0).
    lift : float
        Lift height (m, >= ``LIFT_OK`` = 0.05, else success would be impossible).
    hold_s : float
        Seconds to hold the lifted object before judging.
    approach_speed, lift_speed : float
        Mean speeds of the approach and lift motions (m/s, > 0).
    force : float or None
        Squeeze force per pad (N); ``None`` uses the gripper's ``max_force``.
    on_step : callable or None
        ``on_step(model, data)`` before each physics step (each 10 steps while squeezing and holding), after the
        hand's mocap target is set: e.g. an arm following the target. ``None``: nothing is called.

    Returns
    -------
    GraspOutcome
        If the hand at the pre-grasp pose already penetrates something, it is parked at once and the
        outcome is "collision_on_approach".

    Raises
    ------
    InputError
        Malformed pose, unknown target body, non-positive speeds/force, lift below 5 cm.
    """
    wall0 = time.perf_counter()
    T = _check_pose(T_world_grasp)
    target = _body_id(model, target_body)
    if target in handles.bodies:
        raise InputError("target_body is part of the hand")
    force = handles.max_force if force is None else float(force)
    for label, val, low in (
        ("pregrasp", pregrasp, 0.0),
        ("lift", lift, LIFT_OK),
        ("hold_s", hold_s, 0.0),
        ("approach_speed", approach_speed, 1e-6),
        ("lift_speed", lift_speed, 1e-6),
        ("force", force, 1e-6),
        ("opening", opening, 0.0),
    ):
        if not np.isfinite(val) or val < low:
            raise InputError(f"{label} must be finite and >= {low}, got {val}")
    dt = model.opt.timestep
    t0 = data.time
    warn0 = np.array([w.number for w in data.warning])
    approach = T[:3, 2]
    p_grasp = T[:3, 3]
    p_pre = p_grasp - pregrasp * approach
    quat = _quat_of(T[:3, :3])
    h = handles

    def outcome(reason: str, lift_height: float = 0.0) -> GraspOutcome:
        names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in touched}
        return GraspOutcome(
            success=reason == "ok",
            reason=reason,
            lift_height=float(lift_height),
            approach_contacts=tuple(sorted(names)),
            final_opening=opening_of(data, h),
            sim_time=float(data.time - t0),
            wall_time=time.perf_counter() - wall0,
        )

    # --- pre-grasp: teleport, fingers held open
    _teleport(data, h, p_pre, quat)
    set_opening(data, h, opening, teleport=True)
    mujoco.mj_forward(model, data)
    z0 = float(data.xipos[target, 2])
    touched: set[int] = set()
    inside = [b for g, b, _ in _hand_contacts(model, data, h, dist_below=-PRE_PENETRATION)]
    if inside:  # spawned inside something: a real arm could not have got here; do not let it explode
        touched.update(inside)
        park_hand(model, data, h)
        return outcome("collision_on_approach")

    # --- approach with a collision stop
    n = max(1, round(pregrasp / approach_speed / dt))
    blocked = not move_hand(model, data, h, p_pre, p_grasp, n, STOP_FORCE, touched, on_step)
    for _ in range(round(SETTLE_S / dt)):
        if on_step is not None:
            on_step(model, data)
        mujoco.mj_step(model, data)
        touched.update(b for _, b, _ in _hand_contacts(model, data, h))
    if not _state_ok(data, warn0):
        return outcome("unstable")
    if np.linalg.norm(data.xpos[h.body] - p_grasp) > REACH_TOL:
        return outcome("collision_on_approach" if blocked or touched else "unstable")

    # --- close with a finite force until the fingers rest
    _squeeze(data, h, force)
    n_min, n_max = round(CLOSE_MIN_S / dt), round(CLOSE_MAX_S / dt)
    k = 0
    while k < n_max:
        if on_step is not None:
            on_step(model, data)
        mujoco.mj_step(model, data, 10)
        k += 10
        if k >= n_min and max(abs(data.qvel[d]) for d in h.finger_dof) < REST_SPEED:
            break
    pad_bodies = {b for g, b, _ in _hand_contacts(model, data, h) if g in h.pads}
    if not pad_bodies or opening_of(data, h) < EMPTY_OPENING:
        return outcome("empty_grasp", float(data.xipos[target, 2]) - z0)

    # --- lift straight up, then hold
    n = max(1, round(lift / lift_speed / dt))
    start = data.mocap_pos[h.mocap].copy()
    rise = _min_jerk(n) * lift
    z_max = -np.inf
    for k in range(n):
        data.mocap_pos[h.mocap] = start + np.array([0.0, 0.0, rise[k]])
        if on_step is not None:
            on_step(model, data)
        mujoco.mj_step(model, data)
        if k % CHECK_STEPS == 0:
            z_max = max(z_max, float(data.xipos[target, 2]))
    n_hold = round((SETTLE_S + hold_s) / dt)
    for _ in range(0, n_hold, 10):
        if on_step is not None:
            on_step(model, data)
        mujoco.mj_step(model, data, 10)
        z_max = max(z_max, float(data.xipos[target, 2]))

    # --- judge from the physics
    if not _state_ok(data, warn0):
        return outcome("unstable")
    rise_end = float(data.xipos[target, 2]) - z0
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, target, vel, 0)
    if rise_end > lift + 0.05 or np.linalg.norm(vel[3:]) > 2.0:
        return outcome("unstable", rise_end)  # launched, not carried
    if _holds(model, data, h, target) and rise_end >= LIFT_OK:
        return outcome("ok", rise_end)
    return outcome("slipped" if z_max - z0 >= SLIP_RISE else "not_lifted", rise_end)


def _holds(model: mujoco.MjModel, data: mujoco.MjData, h: HandHandles, target: int) -> bool:
    """The target's centre projects between the pads along the closing axis and it touches a pad."""
    T = hand_pose(data, h)
    x = float((data.xipos[target] - T[:3, 3]) @ T[:3, 0])
    between = -data.qpos[h.finger_qpos[0]] <= x <= data.qpos[h.finger_qpos[1]]
    touching = any(g in h.pads and b == target for g, b, _ in _hand_contacts(model, data, h))
    return bool(between and touching)
