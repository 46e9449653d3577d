"""One physical push with the simulated hand (:mod:`.hand`): down beside the object, along the support, up.

The hand is teleported above the push's start with the fingers closed, comes straight down to the start
(stopping like a robot's collision stop when the contact force exceeds ``hand.STOP_FORCE``: something is
where the depth image showed free space), slides along the push direction for the stroke (minimum-jerk, a
protective stop above ``stop_force``, e.g. an object wedged against a heavy neighbour), rises straight up
and is parked. What moved is for the caller to judge from the scene.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

from ..errors import InputError
from .hand import (
    PRE_PENETRATION,
    STOP_FORCE,
    HandHandles,
    _check_pose,
    _hand_contacts,
    _quat_of,
    _state_ok,
    _teleport,
    move_hand,
    park_hand,
    set_opening,
)

__all__ = ["PUSH_REASONS", "PushOutcome", "execute_push"]

PUSH_REASONS = ("ok", "blocked_descent", "stopped", "unstable")
PUSH_STOP_FORCE = 80.0  # N: a UR5e's protective stop is set near this for pushing (its default limit is 150 N)


@dataclass(frozen=True)
class PushOutcome:
    """Result of one physical push.

    Attributes:
        reason: one of :data:`PUSH_REASONS`: "ok" (the whole stroke), "blocked_descent" (touched something
            coming down: no stroke), "stopped" (protective stop during the stroke), "unstable" (physics
            diverged).
        travelled: distance the fingertips moved along the push direction (m).
        contacts: sorted names of the bodies the hand touched.
        sim_time: simulated seconds.
        wall_time: wall-clock seconds.
    """

    reason: str
    travelled: float
    contacts: tuple[str, ...]
    sim_time: float
    wall_time: float


def execute_push(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    handles: HandHandles,
    T_world_start: np.ndarray,
    travel: float,
    *,
    descent: float = 0.10,
    descent_speed: float = 0.2,
    speed: float = 0.10,
    stop_force: float = PUSH_STOP_FORCE,
) -> PushOutcome:
    """Run one push; the hand is parked afterwards (``mj_forward`` done).

    Args:
        T_world_start: (4, 4) hand pose where the stroke begins: TCP (closed fingertips' midpoint) position,
            columns (closing axis = push direction, jaw axis, approach axis = down into the support).
        travel: stroke length along the closing axis (m, > 0).
        descent: the hand comes down this far along the approach axis to the start (m, >= 0).
        descent_speed, speed: mean speeds of the descent and the stroke (m/s, > 0).
        stop_force: total contact force on the hand that stops the stroke (N).
    Raises:
        InputError: malformed pose or non-positive lengths/speeds.
    """
    wall0 = time.perf_counter()
    T = _check_pose(T_world_start)
    for label, val, low in (
        ("travel", travel, 1e-6),
        ("descent", descent, 0.0),
        ("descent_speed", descent_speed, 1e-6),
        ("speed", speed, 1e-6),
        ("stop_force", stop_force, 1e-6),
    ):
        if not np.isfinite(val) or val < low:
            raise InputError(f"{label} must be finite and >= {low}, got {val}")
    dt = model.opt.timestep
    t0 = data.time
    warn0 = np.array([w.number for w in data.warning])
    h = handles
    touched: set[int] = set()
    p_start = T[:3, 3].copy()
    direction = T[:3, 0].copy()

    def outcome(reason: str, travelled: float) -> PushOutcome:
        park_hand(model, data, h)
        names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in touched}
        wall = time.perf_counter() - wall0
        return PushOutcome(reason, float(travelled), tuple(sorted(names)), float(data.time - t0), wall)

    def move(p0: np.ndarray, p1: np.ndarray, mean_speed: float, limit: float) -> bool:
        n = max(1, round(float(np.linalg.norm(p1 - p0)) / mean_speed / dt))
        return move_hand(model, data, h, p0, p1, n, limit, touched)

    p_above = p_start - descent * T[:3, 2]
    _teleport(data, h, p_above, _quat_of(T[:3, :3]))
    set_opening(data, h, 0.0, teleport=True)
    mujoco.mj_forward(model, data)
    if _hand_contacts(model, data, h, dist_below=-PRE_PENETRATION):  # spawned inside something
        return outcome("blocked_descent", 0.0)
    if not move(p_above, p_start, descent_speed, STOP_FORCE):
        return outcome("blocked_descent", 0.0)
    ok = move(p_start, p_start + travel * direction, speed, stop_force)
    for _ in range(50):  # let the pushed object come to rest against the fingers
        mujoco.mj_step(model, data)
    travelled = float((data.xpos[h.body] - p_start) @ direction)
    if not _state_ok(data, warn0):
        return outcome("unstable", travelled)
    up = data.xpos[h.body] + np.array([0.0, 0.0, descent])
    move(data.xpos[h.body].copy(), up, descent_speed, np.inf)
    if not _state_ok(data, warn0):
        return outcome("unstable", travelled)
    return outcome("ok" if ok else "stopped", travelled)
