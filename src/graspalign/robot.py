"""The arm: UR5e kinematics from its published DH table, and which grasps and views it can reach.

The paper's system is a UR5e with a parallel gripper and an eye-in-hand camera (Vogt et al. 2022, Section 4).
:class:`UR5e` has the forward kinematics (the product of the standard Denavit-Hartenberg transforms
``Rz(theta) Tz(d) Tx(a) Rx(alpha)``) and the closed-form inverse kinematics (Hawkins, *Analytic Inverse
Kinematics for the Universal Robots UR-5/UR-10 Arms*, 2013): up to 8 solutions per pose, vectorised over a
batch of poses, each verified against the forward kinematics; where the compiled kernels are built they run it
(``_c/robot.c``, bit-identical), the numpy code here being their reference. :class:`Tool` holds the two offsets from the
flange (to the grasp frame and to the camera's optical frame). :func:`reachable` tells for each grasp whether
its pre-grasp, grasp and lift poses, and for each realignment view whether its camera pose, have an inverse
kinematics solution within the joint limits whose links (capsules) hit neither each other, nor the points of
the depth image, nor a known bin; and why not when they do not.

Frames: the arm's *base frame* is the DH frame 0 (z up along the first joint's axis, at the foot of the
robot); the *flange frame* is DH frame 6 (z out of the tool flange). Poses are 4x4 homogeneous transforms
``T_parent_child``; metres, radians. Joint angles ``q`` are (6,) radians, the DH ``theta`` of joints 1-6.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ._native import dispatch
from .errors import InputError
from .gripper import Gripper

if TYPE_CHECKING:
    from .camera import Camera
    from .results import Grasp, Realignment

__all__ = [
    "REASONS",
    "UR5E_DH",
    "Bin",
    "Capsule",
    "GraspReach",
    "PoseCheck",
    "Reachability",
    "Tool",
    "UR5e",
    "annotate",
    "check_poses",
    "depth_points",
    "follow_line",
    "grasp_path",
    "load_transform",
    "obstacles",
    "reachable",
    "reachable_realignment",
    "step_branch",
    "tool_for",
    "tools",
]

TWO_PI = 2.0 * math.pi
# UR5e standard DH (Universal Robots, "DH parameters for calculations of kinematics and dynamics"): d, a, alpha.
UR5E_DH = (
    (0.1625, 0.0, math.pi / 2),
    (0.0, -0.425, 0.0),
    (0.0, -0.3922, 0.0),
    (0.1333, 0.0, math.pi / 2),
    (0.0997, 0.0, -math.pi / 2),
    (0.0996, 0.0, 0.0),
)
UR5E_LIMITS = ((-TWO_PI, TWO_PI),) * 2 + ((-math.pi, math.pi),) + ((-TWO_PI, TWO_PI),) * 3  # rad; elbow +-pi
# Reasons a pose (or a grasp) is not reachable, in the order they are tested.
REASONS = ("ok", "no_ik", "joint_limit", "self_collision", "collision")
IK_TOL = 1e-9  # m and rotation-matrix entries: a closed-form solution must reproduce the pose this well
CARTESIAN_STEP = 0.01  # m between the IK samples of a straight approach or lift
UNIQUE_TOL = 1e-9  # rad: solutions closer than this in every joint are one (singular branches repeat)
BRANCH_JUMP = 0.5  # rad: a joint moving more between two samples means the IK branch was lost


def _dh(theta: np.ndarray, d: float, a: float, alpha: float) -> np.ndarray:
    """(..., 4, 4) standard DH transforms ``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` for angles ``theta`` (...)."""
    c, s = np.cos(theta), np.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    out = np.zeros((*np.shape(theta), 4, 4))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2], out[..., 0, 3] = c, -s * ca, s * sa, a * c
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2], out[..., 1, 3] = s, c * ca, -c * sa, a * s
    out[..., 2, 1], out[..., 2, 2], out[..., 2, 3] = sa, ca, d
    out[..., 3, 3] = 1.0
    return out


def _inv(T: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _wrap(x: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - x, TWO_PI)


def _wrap1(x: np.ndarray) -> np.ndarray:
    """Angles in (-3 pi, 3 pi] brought 2 pi closer to (-pi, pi] (one step of :func:`_wrap`, cheaper)."""
    return x - TWO_PI * (x > np.pi) + TWO_PI * (x <= -np.pi)


def _poses(T: np.ndarray, what: str = "pose") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4) or T.ndim not in (2, 3) or not np.all(np.isfinite(T)):
        raise InputError(f"{what} must be a finite (4, 4) or (n, 4, 4) array, got shape {T.shape}")
    return T


@dataclass(frozen=True)
class Capsule:
    """A link's collision capsule: the segment between two points fixed in DH frames, and a radius.

    Attributes:
        name: link name.
        frame_a, point_a: the segment's first end, ``point_a`` (3,) m in DH frame ``frame_a`` (0 = base).
        frame_b, point_b: the second end, in DH frame ``frame_b``.
        radius: m.
    """

    name: str
    frame_a: int
    point_a: tuple[float, float, float]
    frame_b: int
    point_b: tuple[float, float, float]
    radius: float


# UR5e links as capsules, sized from the published drawings: base and shoulder housings ~0.15 m across,
# upper arm and forearm tubes offset along the (parallel) joint-2..4 axes by the shoulder offset 0.138 m
# and its difference with the elbow offset 0.131 m (the DH table folds both into d4 = 0.1333), wrist housings
# ~0.09 m across. Generous by ~5 mm so that a model that clears the scene leaves a margin on the real arm.
UR5E_CAPSULES = (
    Capsule("base", 0, (0.0, 0.0, 0.0), 0, (0.0, 0.0, 0.09), 0.080),
    Capsule("shoulder", 1, (0.0, 0.0, -0.06), 1, (0.0, 0.0, 0.138), 0.065),
    Capsule("upper_arm", 1, (0.0, 0.0, 0.138), 2, (0.0, 0.0, 0.138), 0.055),
    Capsule("elbow", 2, (0.0, 0.0, 0.0), 2, (0.0, 0.0, 0.138), 0.050),
    Capsule("forearm", 2, (0.0, 0.0, 0.007), 3, (0.0, 0.0, 0.007), 0.042),
    Capsule("wrist_1", 3, (0.0, 0.0, -0.04), 4, (0.0, 0.0, 0.0), 0.045),
    Capsule("wrist_2", 4, (0.0, 0.0, -0.045), 5, (0.0, 0.0, 0.0), 0.045),
    Capsule("wrist_3", 5, (0.0, 0.0, -0.045), 6, (0.0, 0.0, -0.045), 0.045),
)
# Capsule pairs that never count as a self collision: neighbours along the chain and links that touch by
# construction (the shoulder housing and the upper arm's first end, the elbow housing and both tubes, the
# three wrist housings among themselves).
_ADJACENT = frozenset(
    frozenset(p)
    for p in (
        ("base", "shoulder"),
        ("shoulder", "upper_arm"),
        ("upper_arm", "elbow"),
        ("elbow", "forearm"),
        ("upper_arm", "forearm"),
        ("forearm", "wrist_1"),
        ("wrist_1", "wrist_2"),
        ("wrist_2", "wrist_3"),
        ("wrist_1", "wrist_3"),
        ("elbow", "wrist_1"),
    )
)


@dataclass(frozen=True)
class UR5e:
    """A UR5e arm: standard DH table, joint limits, collision capsules.

    Attributes:
        dh: six ``(d, a, alpha)`` rows (m, m, rad), default the published UR5e values.
        limits: six ``(low, high)`` joint limits (rad); default +-2 pi, elbow +-pi.
        capsules: link collision capsules in the DH frames.
    """

    dh: tuple[tuple[float, float, float], ...] = UR5E_DH
    limits: tuple[tuple[float, float], ...] = UR5E_LIMITS
    capsules: tuple[Capsule, ...] = UR5E_CAPSULES

    @property
    def reach(self) -> float:
        """Largest distance (m) from the shoulder (DH frame 1 origin) to the wrist centre (frame 4 origin)."""
        return math.hypot(abs(self.dh[1][1]) + abs(self.dh[2][1]), self.dh[3][0])

    def frames(self, q: np.ndarray) -> np.ndarray:
        """(..., 7, 4, 4) poses of DH frames 0..6 in the base frame for joint angles ``q`` (..., 6) rad."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1:] != (6,):
            raise InputError(f"joint angles must have shape (..., 6), got {q.shape}")
        out = np.empty((*q.shape[:-1], 7, 4, 4))
        out[..., 0, :, :] = np.eye(4)
        for i, (d, a, alpha) in enumerate(self.dh):
            out[..., i + 1, :, :] = out[..., i, :, :] @ _dh(q[..., i], d, a, alpha)
        return out

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Flange pose (..., 4, 4) in the base frame for joint angles ``q`` (..., 6) rad.

        The product ``prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` written out for the UR's structure (joints
        2-4 parallel; alpha = pi/2, 0, 0, pi/2, -pi/2, 0), element by element over the batch.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1:] != (6,):
            raise InputError(f"joint angles must have shape (..., 6), got {q.shape}")
        self._check_structure()
        q1, q2, q3, q4, q5, q6 = np.moveaxis(q, -1, 0)
        q23 = q2 + q3
        rows = _fk_trig(
            self.dh,
            np.cos(q1),
            np.sin(q1),
            np.cos(q2),
            np.sin(q2),
            np.cos(q23),
            np.sin(q23),
            np.cos(q23 + q4),
            np.sin(q23 + q4),
            np.cos(q5),
            np.sin(q5),
            np.cos(q6),
            np.sin(q6),
        )
        out = np.zeros((*q.shape[:-1], 4, 4))
        for i in range(3):
            for j in range(4):
                out[..., i, j] = rows[i][j]
        out[..., 3, 3] = 1.0
        return out

    def _check_structure(self) -> None:
        """The closed forms assume the UR's structure: only d1, a2, a3, d4, d5, d6 and these alphas."""
        d, a, al = zip(*self.dh, strict=True)
        if any(abs(x) > 0 for x in (d[1], d[2], a[0], a[3], a[4], a[5])) or not np.allclose(
            al, (math.pi / 2, 0, 0, math.pi / 2, -math.pi / 2, 0), atol=1e-15
        ):
            raise InputError(
                "the closed-form kinematics need a UR-type DH table (d2=d3=a1=a4=a5=a6=0, "
                "alpha = pi/2, 0, 0, pi/2, -pi/2, 0)"
            )

    def ik_all(self, T: np.ndarray, tol: float = IK_TOL) -> tuple[np.ndarray, np.ndarray]:
        """The 8 closed-form branches for flange poses ``T`` (n, 4, 4) (or one (4, 4)) in the base frame.

        Returns ``(q, ok)``: ``q`` (n, 8, 6) rad, each angle wrapped to (-pi, pi] (NaN where the branch does
        not exist), and ``ok`` (n, 8) bool: the branch exists and ``fk(q)`` reproduces ``T`` within ``tol``
        (m for the translation, absolute for the rotation entries). Joint limits are not applied. Branch
        order: shoulder (left/right) x wrist (flip) x elbow (up/down). At a wrist singularity (sin q5 = 0)
        q6 is set to 0 and q4 takes the whole rotation about the aligned axes.
        """
        T = _poses(T)
        if T.ndim == 2:
            T = T[None]
        self._check_structure()
        return _ik_branches(T=T, dh=self.dh, tol=float(tol))

    def within_limits(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shift each angle of ``q`` (..., 6) by a multiple of 2 pi into the joint limits where possible.

        Returns ``(q_lim, ok)``: ``q_lim`` the shifted angles (the value nearest the original that lies inside
        the limits, else the original), ``ok`` (...) bool: every joint fits.
        """
        return _within_limits(np.asarray(q, dtype=np.float64), self.limits)

    def ik(self, T: np.ndarray, tol: float = IK_TOL) -> np.ndarray | list[np.ndarray]:
        """All closed-form joint solutions of flange pose(s) ``T`` in the base frame, within the joint limits.

        ``T`` (4, 4) gives a ``(k, 6)`` array (k <= 8, 0 when unreachable), each row with ``fk(q) == T``
        within ``tol``; angles in (-pi, pi] where the limits allow (a joint with +-2 pi limits may also take
        ``q +- 2 pi``: see :meth:`nearest`). ``T`` (n, 4, 4) gives a list of n such arrays; the work is
        vectorised over the batch (:meth:`ik_all` returns the padded (n, 8, 6) form).
        """
        T = _poses(T)
        self._check_structure()
        sol, counts = _ik(T=T[None] if T.ndim == 2 else T, dh=self.dh, tol=float(tol), limits=self.limits)
        if T.ndim == 2:
            return sol
        bounds = [0, *np.cumsum(counts).tolist()]
        return [sol[i:j] for i, j in itertools.pairwise(bounds)]

    def nearest(self, solutions: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        """The solutions (k, 6) shifted by multiples of 2 pi within the limits to lie nearest ``q_ref`` (6,),
        sorted by their largest joint move from ``q_ref`` (the joint-space motion's duration)."""
        sol = np.asarray(solutions, dtype=np.float64).reshape(-1, 6)
        ref = np.asarray(q_ref, dtype=np.float64).reshape(6)
        lo = np.array([lim[0] for lim in self.limits])
        hi = np.array([lim[1] for lim in self.limits])
        best = sol.copy()
        for shift in (-TWO_PI, TWO_PI, -2 * TWO_PI, 2 * TWO_PI):
            cand = sol + shift
            better = (cand >= lo) & (cand <= hi) & (np.abs(cand - ref) < np.abs(best - ref))
            best = np.where(better, cand, best)
        order = np.argsort(np.max(np.abs(best - ref), axis=1), kind="stable")
        return best[order]

    def segments(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Capsule segments for joint angles ``q`` (..., 6): ends ``a``, ``b`` (..., m, 3) m in the base frame,
        radii (m,)."""
        F = self.frames(q)
        a = np.stack([F[..., c.frame_a, :3, :3] @ c.point_a + F[..., c.frame_a, :3, 3] for c in self.capsules], -2)
        b = np.stack([F[..., c.frame_b, :3, :3] @ c.point_b + F[..., c.frame_b, :3, 3] for c in self.capsules], -2)
        return a, b, np.array([c.radius for c in self.capsules])

    def self_collision(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(...) bool: two non-adjacent capsules of the arm at ``q`` (..., 6) come closer than ``margin`` (m)."""
        a, b, r = self.segments(q)
        names = [c.name for c in self.capsules]
        pairs = [
            (i, j)
            for i in range(len(names))
            for j in range(i + 1, len(names))
            if frozenset((names[i], names[j])) not in _ADJACENT
        ]
        i, j = (np.array(x) for x in zip(*pairs, strict=True))
        d = segment_distance(a[..., i, :], b[..., i, :], a[..., j, :], b[..., j, :])
        return np.any(d < r[i] + r[j] + margin, axis=-1)


def _unique_rows(q: np.ndarray, tol: float = UNIQUE_TOL) -> np.ndarray:
    """Rows of ``q`` (k, 6) without the duplicates that singular branches produce (first kept)."""
    keep: list[int] = []
    for i in range(len(q)):
        if not any(np.max(np.abs(q[i] - q[j])) <= tol for j in keep):
            keep.append(i)
    return q[keep]


def _fk_trig(
    dh: tuple[tuple[float, float, float], ...],
    c1: Any,
    s1: Any,
    c2: Any,
    s2: Any,
    c23: Any,
    s23: Any,
    c234: Any,
    s234: Any,
    c5: Any,
    s5: Any,
    c6: Any,
    s6: Any,
) -> list[list[Any]]:
    """The top three rows of :meth:`UR5e.fk` for the DH table ``dh`` (``rows[i][j]``, arrays broadcastable to the
    inputs' common shape) from the cosines and sines of q1, q2, q2+q3, q2+q3+q4, q5, q6."""
    (d1, _, _), (_, a2, _), (_, a3, _), (d4, _, _), (d5, _, _), (d6, _, _) = dh
    # Frame 4 in frame 1: rotation Rz(q234) Rx(pi/2), origin (x, y, d4); frame 6 in frame 4: R46, p46.
    x = a2 * c2 + a3 * c23
    y = a2 * s2 + a3 * s23
    # R14 = [[c234, 0, s234], [s234, 0, -c234], [0, 1, 0]]; R46 rows: [c5c6, -c5s6, -s5], [s5c6, -s5s6, c5],
    # [-s6, -c6, 0]; p46 = (-d6 s5, d6 c5, d5).
    r46 = ((c5 * c6, -c5 * s6, -s5), (s5 * c6, -s5 * s6, c5), (-s6, -c6))
    r16 = [
        [c234 * r46[0][j] + s234 * r46[2][j] for j in range(2)] + [-c234 * s5],
        [s234 * r46[0][j] - c234 * r46[2][j] for j in range(2)] + [-s234 * s5],
        list(r46[1]),
    ]
    p46x, p46y = -d6 * s5, d6 * c5
    p16 = (x + c234 * p46x + s234 * d5, y + s234 * p46x - c234 * d5, d4 + p46y)
    # Frame 1 in the base: R01 = [[c1, 0, s1], [s1, 0, -c1], [0, 1, 0]], origin (0, 0, d1).
    rows = [
        [c1 * r16[0][j] + s1 * r16[2][j] for j in range(3)],
        [s1 * r16[0][j] - c1 * r16[2][j] for j in range(3)],
        r16[1],
    ]
    rows[0].append(c1 * p16[0] + s1 * p16[2])
    rows[1].append(s1 * p16[0] - c1 * p16[2])
    rows[2] = [*rows[2], d1 + p16[1]]
    return rows


class _Branches(NamedTuple):
    """:meth:`UR5e.ik_all`'s result: ``q`` (n, 8, 6) rad (NaN where a branch does not exist), ``ok`` (n, 8)."""

    q: np.ndarray
    ok: np.ndarray


def _ik_branches_numpy(*, T: np.ndarray, dh: tuple[tuple[float, float, float], ...], tol: float) -> _Branches:
    """:meth:`UR5e.ik_all` for flange poses ``T`` (n, 4, 4) float64 of a UR-type DH table ``dh`` (checked by
    the caller), vectorised over the poses and the 8 branches (the reference of robot.c ``ik_branches``)."""
    (d1, _, _), (_, a2, _), (_, a3, _), (d4, _, _), (d5, _, _), (d6, _, _) = dh
    n = T.shape[0]
    px, py, pz = T[:, 0, 3], T[:, 1, 3], T[:, 2, 3]
    xs, ys, zs = T[:, :3, 0], T[:, :3, 1], T[:, :3, 2]  # flange axes in the base frame, (n, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        # q1: the wrist centre P05 = P06 - d6 z6 lies d4 off the plane of the arm (the base cylinder).
        wx, wy = px - d6 * zs[:, 0], py - d6 * zs[:, 1]
        r = np.hypot(wx, wy)
        c = d4 / r
        exists1 = (r > 0) & (c <= 1.0 + 1e-12)
        phi = np.arccos(np.clip(c, -1.0, 1.0))
        psi = np.arctan2(wy, wx)
        q1 = _wrap1(np.stack([psi + phi + np.pi / 2, psi - phi + np.pi / 2], axis=1))  # (n, 2)
        s1, c1 = np.sin(q1), np.cos(q1)
        # q5: the flange position's component along the shoulder axis.
        c5 = (px[:, None] * s1 - py[:, None] * c1 - d4) / d6
        exists5 = np.abs(c5) <= 1.0 + 1e-12
        a5 = np.arccos(np.clip(c5, -1.0, 1.0))
    q5 = np.stack([a5, -a5], axis=2)  # (n, 2, 2)
    s5, cq5 = np.sin(q5), np.cos(q5)
    s1b, c1b = s1[:, :, None], c1[:, :, None]
    # q6: the base frame's x and y axes seen in the flange frame (rows of R06).
    Xx, Xy = xs[:, 0, None, None], ys[:, 0, None, None]
    Yx, Yy = xs[:, 1, None, None], ys[:, 1, None, None]
    sg = np.where(s5 >= 0, 1.0, -1.0)
    num_y = (-Xy * s1b + Yy * c1b) * sg
    num_x = (Xx * s1b - Yx * c1b) * sg
    q6 = np.where(np.abs(s5) < 1e-10, 0.0, np.arctan2(num_y, num_x))
    s6, c6 = np.sin(q6), np.cos(q6)

    # Frame 4 origin in the base: P04 = P06 + d5 (s6 x6 + c6 y6) - d6 z6; then in frame 1.
    def ax(m: np.ndarray, k: int) -> np.ndarray:
        return m[:, k, None, None]

    p4x = px[:, None, None] + d5 * (s6 * ax(xs, 0) + c6 * ax(ys, 0)) - d6 * ax(zs, 0)
    p4y = py[:, None, None] + d5 * (s6 * ax(xs, 1) + c6 * ax(ys, 1)) - d6 * ax(zs, 1)
    p4z = pz[:, None, None] + d5 * (s6 * ax(xs, 2) + c6 * ax(ys, 2)) - d6 * ax(zs, 2)
    x = c1b * p4x + s1b * p4y
    y = p4z - d1
    # Frame 4's x axis in the base: R06 (c5 c6, -c5 s6, -s5); in frame 1.
    vx = cq5 * c6 * ax(xs, 0) - cq5 * s6 * ax(ys, 0) - s5 * ax(zs, 0)
    vy = cq5 * c6 * ax(xs, 1) - cq5 * s6 * ax(ys, 1) - s5 * ax(zs, 1)
    vz = cq5 * c6 * ax(xs, 2) - cq5 * s6 * ax(ys, 2) - s5 * ax(zs, 2)
    col0x, col0y = (c1b * vx + s1b * vy)[..., None], vz[..., None]
    with np.errstate(invalid="ignore"):
        c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
        exists3 = np.abs(c3) <= 1.0 + 1e-12
        a3c = np.arccos(np.clip(c3, -1.0, 1.0))
    q3 = np.stack([a3c, -a3c], axis=3)  # (n, 2, 2, 2)
    sa3 = np.sin(a3c)
    s3 = np.stack([sa3, -sa3], axis=3)
    cc3 = np.cos(a3c)[..., None]
    q2 = _wrap1(np.arctan2(y, x)[..., None] - np.arctan2(a3 * s3, a2 + a3 * cc3))
    # q4: the planar links turn about z1 by q2 + q3 + q4, and frame 4's x axis is at angle q2 + q3 + q4.
    ang = _wrap1(_wrap1(np.arctan2(col0y, col0x) - q2 - q3))
    shape = (n, 2, 2, 2)
    q = np.stack(
        [
            np.broadcast_to(q1[:, :, None, None], shape),
            q2,
            q3,
            np.broadcast_to(ang, shape),
            np.broadcast_to(q5[..., None], shape),
            np.broadcast_to(q6[..., None], shape),
        ],
        axis=-1,
    ).reshape(n, 8, 6)
    exists = np.broadcast_to(
        exists1[:, None, None, None] & exists5[:, :, None, None] & exists3[..., None], shape
    ).reshape(n, 8)
    q = np.where(exists[..., None], q, np.nan)
    # Verify every branch against the forward kinematics, from the same cosines and sines (q4 enters only
    # through q2 + q3 + q4, whose direction is (col0x, col0y)).
    h = np.hypot(col0x, col0y)
    with np.errstate(invalid="ignore", divide="ignore"):
        c2, s2 = np.cos(q2), np.sin(q2)
        rows = _fk_trig(
            dh,
            c1b[..., None],
            s1b[..., None],
            c2,
            s2,
            c2 * cc3 - s2 * s3,  # cos(q2 + q3)
            s2 * cc3 + c2 * s3,  # sin(q2 + q3)
            col0x / h,
            col0y / h,
            cq5[..., None],
            s5[..., None],
            c6[..., None],
            s6[..., None],
        )
        err: np.ndarray = np.zeros(shape)
        for i in range(3):
            for j in range(4):
                np.maximum(err, np.abs(rows[i][j] - T[:, i, j, None, None, None]), out=err)
    ok = exists & (err.reshape(n, 8) <= tol)
    return _Branches(q, ok)


def _ik_branches_c(
    ext: Any, *, T: np.ndarray, dh: tuple[tuple[float, float, float], ...], tol: float
) -> _Branches | None:
    """robot.c ``ik_branches``: the same operations pose by pose, branch by branch."""
    if not (T.dtype == np.float64 and T.ndim == 3 and T.shape[1:] == (4, 4)):
        return None
    T = np.ascontiguousarray(T)
    n = T.shape[0]
    q = np.empty((n, 8, 6))
    ok = np.empty((n, 8), dtype=bool)
    (d1, _, _), (_, a2, _), (_, a3, _), (d4, _, _), (d5, _, _), (d6, _, _) = dh
    ext.ik_branches(
        T, n, float(d1), float(a2), float(a3), float(d4), float(d5), float(d6), float(tol), q, ok.view(np.uint8)
    )
    return _Branches(q, ok)


_ik_branches = dispatch("robot.ik_branches", _ik_branches_numpy, _ik_branches_c)


def _within_limits(q: np.ndarray, limits: Sequence[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`UR5e.within_limits` of ``q`` (..., 6) float64 for the six ``(low, high)`` ``limits``."""
    lo = np.array([lim[0] for lim in limits])
    hi = np.array([lim[1] for lim in limits])
    out = q.copy()
    fits = (q >= lo) & (q <= hi)
    for shift in (TWO_PI, -TWO_PI):
        cand = q + shift
        take = ~fits & (cand >= lo) & (cand <= hi)
        out = np.where(take, cand, out)
        fits |= take
    return out, np.all(fits, axis=-1)


class _Solutions(NamedTuple):
    """:meth:`UR5e.ik`'s solutions of n poses: ``q`` (m, 6) rad, pose by pose, ``counts`` (n,) int64 per pose."""

    q: np.ndarray
    counts: np.ndarray


def _solutions_numpy(*, q: np.ndarray, ok: np.ndarray, limits: Sequence[tuple[float, float]]) -> _Solutions:
    """The verified branches ``ok`` (n, 8) of ``q`` (n, 8, 6) shifted into the joint ``limits``
    (:func:`_within_limits`), those that fit, without the duplicates that singular branches produce
    (:func:`_unique_rows` pose by pose, vectorised over the poses)."""
    lim, fits = _within_limits(np.where(ok[..., None], q, 0.0), limits)
    ok = ok & fits
    keep = np.zeros_like(ok)
    for i in range(ok.shape[1]):
        dup = np.zeros(len(ok), dtype=bool)
        for j in range(i):
            dup |= keep[:, j] & (np.max(np.abs(lim[:, i] - lim[:, j]), axis=-1) <= UNIQUE_TOL)
        keep[:, i] = ok[:, i] & ~dup
    return _Solutions(lim[keep], np.count_nonzero(keep, axis=1).astype(np.int64))


def _ik_numpy(
    *, T: np.ndarray, dh: tuple[tuple[float, float, float], ...], tol: float, limits: Sequence[tuple[float, float]]
) -> _Solutions:
    """:meth:`UR5e.ik`'s solutions of the flange poses ``T`` (n, 4, 4): :func:`_ik_branches_numpy`, then
    :func:`_solutions_numpy`. The reference of robot.c ``ik_solutions``."""
    q, ok = _ik_branches_numpy(T=T, dh=dh, tol=tol)
    return _solutions_numpy(q=q, ok=ok, limits=limits)


def _ik_c(
    ext: Any,
    *,
    T: np.ndarray,
    dh: tuple[tuple[float, float, float], ...],
    tol: float,
    limits: Sequence[tuple[float, float]],
) -> _Solutions | None:
    """robot.c ``ik_solutions``: both steps pose by pose, without the (n, 8, 6) branches in between."""
    if not (T.dtype == np.float64 and T.ndim == 3 and T.shape[1:] == (4, 4) and len(limits) == 6):
        return None
    T = np.ascontiguousarray(T)
    n = T.shape[0]
    out = np.empty((8 * n, 6))
    counts = np.empty(n, dtype=np.int64)
    bounds = np.array(limits, dtype=np.float64).reshape(6, 2)
    (d1, _, _), (_, a2, _), (_, a3, _), (d4, _, _), (d5, _, _), (d6, _, _) = dh
    m = ext.ik_solutions(
        T,
        n,
        float(d1),
        float(a2),
        float(a3),
        float(d4),
        float(d5),
        float(d6),
        float(tol),
        np.ascontiguousarray(bounds[:, 0]),
        np.ascontiguousarray(bounds[:, 1]),
        UNIQUE_TOL,
        out,
        counts,
    )
    return _Solutions(out[:m], counts)  # a view: ik slices it per pose anyway


_ik = dispatch("robot.ik", _ik_numpy, _ik_c)


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Distance (...) between segments ``p0-p1`` and ``q0-q1`` (..., 3) (Ericson, Real-Time Collision
    Detection, 5.1.9, vectorised)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    den = a * e - b * b
    eps = 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(den > eps, np.clip((b * f - c * e) / den, 0.0, 1.0), 0.0)
        s = np.where(a > eps, s, 0.0)
        t = np.where(e > eps, (b * s + f) / e, 0.0)
        # clamp t and recompute s
        s = np.where(t < 0.0, np.where(a > eps, np.clip(-c / a, 0.0, 1.0), 0.0), s)
        s = np.where(t > 1.0, np.where(a > eps, np.clip((b - c) / a, 0.0, 1.0), 0.0), s)
    t = np.clip(t, 0.0, 1.0)
    diff = (p0 + s[..., None] * d1) - (q0 + t[..., None] * d2)
    return np.sqrt(np.sum(diff * diff, -1))


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (n,) of points ``p`` (n, 3) to the segment ``a-b`` (3,)."""
    ab = b - a
    den = float(ab @ ab)
    t = np.clip(((p - a) @ ab) / den, 0.0, 1.0) if den > 0 else np.zeros(len(p))
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


# ------------------------------------------------------------------------------------------------- the tool
PALM_HEIGHT = 0.050  # m: the gripper body between the flange coupling and the fingers (as in graspalign.sim)
COUPLING = 0.010  # m: flange adapter plate
CAMERA_OFFSET = (0.0, 0.10, 0.04)  # m in the flange frame: the camera beside the gripper, looking along it


def _flange_grasp(gripper: Gripper) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = COUPLING + PALM_HEIGHT + gripper.finger_length
    return T


def _flange_camera(offset: Sequence[float] = CAMERA_OFFSET) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = np.asarray(offset, dtype=np.float64)
    return T


@dataclass(frozen=True)
class Tool:
    """What is mounted on the flange: the grasp frame and the camera's optical frame, both in the flange frame.

    Attributes:
        flange_grasp: (4, 4) pose of the grasp frame (TCP between the fingertips; columns closing, jaw,
            approach = flange z) in the flange frame.
        flange_camera: (4, 4) pose of the camera optical frame (x right, y down, z forward = flange z) in
            the flange frame.
        name: the gripper preset it was made for.
    """

    flange_grasp: np.ndarray = field(default_factory=lambda: _flange_grasp(Gripper()))
    flange_camera: np.ndarray = field(default_factory=_flange_camera)
    name: str = "robotiq-2f85"

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "flange_grasp": np.round(self.flange_grasp, 6).tolist(),
            "flange_camera": np.round(self.flange_camera, 6).tolist(),
        }


def tool_for(gripper: Gripper, camera_offset: Sequence[float] = CAMERA_OFFSET) -> Tool:
    """The tool of a gripper: the TCP ``coupling + palm + finger_length`` along the flange z axis; the camera at
    ``camera_offset`` (m, flange frame) with its optical axis along the flange z axis and its x along the
    flange x (the grasp's closing axis at zero roll)."""
    return Tool(_flange_grasp(gripper), _flange_camera(camera_offset), gripper.name)


def tools() -> dict[str, Tool]:
    """The tool of every gripper preset (:data:`graspalign.gripper.PRESETS`), by preset name."""
    from .gripper import PRESETS

    return {k: tool_for(g) for k, g in PRESETS.items()}


# --------------------------------------------------------------------------------------------- environment
@dataclass(frozen=True)
class Bin:
    """A known open box (bin) as wall slabs in the base frame.

    Attributes:
        pose: (4, 4) bin frame in the arm's base frame: origin at the centre of the inner floor, z up.
        inner: inner floor size (x, y) m.
        wall_height: wall height above the floor (m).
        wall: wall thickness (m).
        floor: floor thickness (m).
    """

    pose: np.ndarray
    inner: tuple[float, float]
    wall_height: float
    wall: float = 0.008
    floor: float = 0.010

    def boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(centre (3,), half-size (3,)) of the floor and the four walls in the bin frame."""
        hx, hy = self.inner[0] / 2, self.inner[1] / 2
        t, h, f = self.wall, self.wall_height, self.floor
        return [
            (np.array([0.0, 0.0, -f / 2]), np.array([hx + t, hy + t, f / 2])),
            (np.array([hx + t / 2, 0.0, h / 2]), np.array([t / 2, hy + t, h / 2])),
            (np.array([-hx - t / 2, 0.0, h / 2]), np.array([t / 2, hy + t, h / 2])),
            (np.array([0.0, hy + t / 2, h / 2]), np.array([hx, t / 2, h / 2])),
            (np.array([0.0, -hy - t / 2, h / 2]), np.array([hx, t / 2, h / 2])),
        ]

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (n,) of points (n, 3) in the base frame to the nearest slab (0 inside one)."""
        R, t = self.pose[:3, :3], self.pose[:3, 3]
        p = (np.asarray(points, dtype=np.float64) - t) @ R  # into the bin frame
        boxes = self.boxes()
        c = np.array([bx[0] for bx in boxes])
        h = np.array([bx[1] for bx in boxes])
        q = np.maximum(np.abs(p[:, None, :] - c) - h, 0.0)
        return np.sqrt(np.min(np.sum(q * q, axis=-1), axis=1))


def _samples(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    """Points along each segment a-b (m, 3) at most ``step`` apart; (m, k, 3)."""
    k = max(2, math.ceil(float(np.max(np.linalg.norm(b - a, axis=-1))) / step) + 1)
    t = np.linspace(0.0, 1.0, k)
    return a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]


@dataclass(frozen=True)
class _Scene:
    """Obstacles in the base frame: a KD-tree of depth points and known bins."""

    tree: Any
    bins: tuple[Bin, ...]

    def hits(self, a: np.ndarray, b: np.ndarray, r: np.ndarray, margin: float) -> bool:
        """Some capsule (ends a, b (m, 3), radii r (m,)) comes within ``margin`` of an obstacle."""
        pts = _samples(a, b, 0.01)  # 1 cm spacing: a point at distance r from the axis is within r + 0.2 mm
        rad = np.broadcast_to(r[:, None] + margin, pts.shape[:2]).ravel()
        flat = pts.reshape(-1, 3)
        if self.tree is not None:
            d, _ = self.tree.query(flat, k=1, distance_upper_bound=float(np.max(rad)))
            if np.any(d < rad):
                return True
        return any(np.any(b_.distance(flat) < rad) for b_ in self.bins)


def obstacles(base_points: np.ndarray | None, bins: Sequence[Bin] = ()) -> _Scene:
    """Obstacles for :func:`check_poses`: points (n, 3) in the base frame (a KD-tree) and known bins."""
    tree = None
    if base_points is not None and len(base_points):
        from scipy.spatial import cKDTree  # type: ignore[import-untyped]

        tree = cKDTree(base_points)
    return _Scene(tree, tuple(bins))


def depth_points(depth: np.ndarray, camera: Camera, base_from_camera: np.ndarray, stride: int = 2) -> np.ndarray:
    """(n, 3) base-frame points of the valid depth pixels (every ``stride``-th row and column)."""
    z = np.asarray(depth, dtype=np.float64)[::stride, ::stride]
    vv, uu = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    ok = np.isfinite(z) & (z > 0)
    pc = camera.backproject_pixels(uu[ok].astype(np.float64), vv[ok].astype(np.float64), z[ok])
    T = np.asarray(base_from_camera, dtype=np.float64)
    return pc @ T[:3, :3].T + T[:3, 3]


# --------------------------------------------------------------------------------------------- reachability
@dataclass(frozen=True)
class PoseCheck:
    """Whether one flange pose is reachable.

    Attributes:
        reachable: a collision-free solution within the joint limits exists.
        reason: one of ``REASONS``: "ok", or the first test every solution failed ("no_ik": none exists;
            "joint_limit": all outside the limits; "self_collision"; "collision": with the depth points or a
            bin).
        q: (6,) rad, the chosen solution (nearest the reference configuration), or ``None``.
    """

    reachable: bool
    reason: str
    q: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "reachable": self.reachable,
            "reason": self.reason,
            "q": None if self.q is None else np.round(self.q, 6).tolist(),
        }


@dataclass(frozen=True)
class GraspReach:
    """Reachability of one grasp: its pre-grasp, grasp and lift poses.

    Attributes:
        reachable: all three poses are reachable.
        reason: "ok" or ``<stage>:<reason>`` of the first unreachable stage, e.g. "grasp:collision".
        pregrasp, grasp, lift: the three pose checks.
    """

    reachable: bool
    reason: str
    pregrasp: PoseCheck
    grasp: PoseCheck
    lift: PoseCheck

    def to_json(self) -> dict[str, Any]:
        return {
            "reachable": self.reachable,
            "reason": self.reason,
            "q": {k: getattr(self, k).to_json()["q"] for k in ("pregrasp", "grasp", "lift")},
        }


@dataclass(frozen=True)
class Reachability:
    """:func:`reachable`'s answer: one entry per grasp and per view, in the order given."""

    grasps: tuple[GraspReach, ...]
    views: tuple[PoseCheck, ...] = ()


def check_poses(
    arm: UR5e,
    T_flange: np.ndarray,
    scene: _Scene | None = None,
    q_ref: np.ndarray | None = None,
    margin: float = 0.005,
    skip_links: int = 0,
) -> list[PoseCheck]:
    """Check flange poses (n, 4, 4) in the base frame: IK, limits, self collision, environment collision.

    ``q_ref`` (6,): the preferred configuration (solutions tried nearest first); ``margin`` (m) added to
    every capsule radius against the environment; ``skip_links`` the last links left out of the environment
    test (the wrist next to a grasped object).
    """
    T = _poses(T_flange)
    T = T[None] if T.ndim == 2 else T
    q_all, ok = arm.ik_all(T)
    ref = np.zeros(6) if q_ref is None else np.asarray(q_ref, dtype=np.float64)
    out = []
    # The base stands on its mount (often the table the depth image sees): it is left out of the environment
    # test, as are the last ``skip_links`` links.
    env = np.array([c.frame_a > 0 or c.frame_b > 0 for c in arm.capsules])
    env[len(env) - skip_links :] = False
    for i in range(len(T)):
        if not np.any(ok[i]):
            out.append(PoseCheck(False, "no_ik"))
            continue
        sol, fits = arm.within_limits(q_all[i][ok[i]])
        sol = sol[fits]
        if not len(sol):
            out.append(PoseCheck(False, "joint_limit"))
            continue
        sol = arm.nearest(_unique_rows(sol), ref)
        selfc = arm.self_collision(sol)
        if np.all(selfc):
            out.append(PoseCheck(False, "self_collision"))
            continue
        chosen = None
        for s in sol[~selfc]:
            if scene is None:
                chosen = s
                break
            a, b, r = arm.segments(s)
            if not scene.hits(a[env], b[env], r[env], margin):
                chosen = s
                break
        out.append(PoseCheck(True, "ok", chosen) if chosen is not None else PoseCheck(False, "collision"))
    return out


def _env_mask(arm: UR5e, skip_links: int) -> np.ndarray:
    """Links tested against the environment: not the base (it stands on its mount), not the last ``skip_links``."""
    env = np.array([c.frame_a > 0 or c.frame_b > 0 for c in arm.capsules])
    env[len(env) - skip_links :] = False
    return env


def _clear(arm: UR5e, q: np.ndarray, scene: _Scene, margin: float, skip_links: int) -> bool:
    a, b, r = arm.segments(q)
    env = _env_mask(arm, skip_links)
    return not scene.hits(a[env], b[env], r[env], margin)


def step_branch(
    arm: UR5e, T_flange: np.ndarray, q_prev: np.ndarray, max_jump: float = BRANCH_JUMP
) -> np.ndarray | None:
    """The solution for one flange pose (4, 4) within the limits nearest ``q_prev`` (6,) rad, or ``None`` when
    there is none or it is more than ``max_jump`` rad away in some joint (the IK branch of ``q_prev`` is lost)."""
    return _nearest_on_branch(arm, arm.ik(T_flange), q_prev, max_jump)  # type: ignore[arg-type]


def _nearest_on_branch(arm: UR5e, sol: np.ndarray, q_prev: np.ndarray, max_jump: float) -> np.ndarray | None:
    """Of one pose's IK solutions ``sol`` (k, 6) rad, the one within the limits nearest ``q_prev``, or ``None``
    when there is none or it is more than ``max_jump`` rad away in some joint."""
    sol, fits = arm.within_limits(sol)
    near = arm.nearest(sol[fits], q_prev) if np.any(fits) else sol[:0]
    if not len(near) or np.max(np.abs(near[0] - q_prev)) > max_jump:
        return None
    return near[0]


def follow_line(
    arm: UR5e,
    q0: np.ndarray,
    T_a: np.ndarray,
    T_b: np.ndarray,
    base_from_frame: np.ndarray,
    tcp_from_flange: np.ndarray,
    step: float = CARTESIAN_STEP,
    max_jump: float = BRANCH_JUMP,
) -> list[np.ndarray] | None:
    """Joint angles every ``step`` (m) along the straight TCP line ``T_a -> T_b`` (4, 4 each, same orientation,
    in a frame placed in the base frame by ``base_from_frame``) on the IK branch of ``q0``; the flange pose of a
    TCP pose T is ``base_from_frame @ T @ tcp_from_flange``. ``None`` when the branch is lost (no solution within
    ``max_jump`` rad of the previous one: a real arm would stop)."""
    n = max(1, int(np.ceil(np.linalg.norm(T_b[:3, 3] - T_a[:3, 3]) / step)))
    T = np.repeat(T_a[None], n, axis=0)
    T[:, :3, 3] = T_a[:3, 3] + np.linspace(0.0, 1.0, n + 1)[1:, None] * (T_b[:3, 3] - T_a[:3, 3])
    out, q = [], q0
    for sol in arm.ik(np.stack([base_from_frame @ t @ tcp_from_flange for t in T])):
        nxt = _nearest_on_branch(arm, sol, q, max_jump)
        if nxt is None:
            return None
        q = nxt
        out.append(q)
    return out


def _follow_clear(
    arm: UR5e,
    q0: np.ndarray,
    T_a: np.ndarray,
    T_b: np.ndarray,
    base_from_frame: np.ndarray,
    tcp_from_flange: np.ndarray,
    scene: _Scene,
    margin: float,
    step: float,
) -> tuple[np.ndarray | None, str]:
    qs = follow_line(arm, q0, T_a, T_b, base_from_frame, tcp_from_flange, step)
    if qs is None:
        return None, "no_ik"
    for q in qs:
        if arm.self_collision(q):
            return None, "self_collision"
        if not _clear(arm, q, scene, margin, 2):  # the last two wrist links sit just above the grasped object
            return None, "collision"
    return qs[-1], "ok"


def grasp_path(
    arm: UR5e,
    T_grasp: np.ndarray,
    scene: _Scene,
    q_ref: np.ndarray | None,
    tcp_from_flange: np.ndarray,
    base_from_frame: np.ndarray | None = None,
    *,
    pregrasp: float = 0.10,
    lift: float = 0.10,
    margin: float = 0.005,
    step: float = CARTESIAN_STEP,
) -> tuple[PoseCheck, PoseCheck, PoseCheck]:
    """Pre-grasp, grasp and lift configurations of one grasp on a single IK branch.

    ``T_grasp`` (4, 4): the grasp (TCP) pose in a frame whose +z is up (the lift direction), placed in the base
    frame by ``base_from_frame`` (default identity: the base frame). The pre-grasp solutions nearest ``q_ref``
    come first; each is followed along the straight approach (``pregrasp`` m back along the approach axis ->
    grasp) and lift (``lift`` m up) every ``step`` m on its own branch (:func:`follow_line`), every sample within
    the limits, free of self collision and clear of ``scene`` (the two last wrist links left out on the
    approach and lift); the first branch whose whole path is clear is taken. A failure is reported at the first
    stage (pre-grasp, grasp = the approach, lift) where every branch failed.
    """
    B = np.eye(4) if base_from_frame is None else base_from_frame
    pre = T_grasp.copy()
    pre[:3, 3] -= pregrasp * T_grasp[:3, 2]
    up = T_grasp.copy()
    up[2, 3] += lift
    F_pre = B @ pre @ tcp_from_flange
    c_pre = check_poses(arm, F_pre, scene, q_ref, margin)[0]
    if not c_pre.reachable:
        return c_pre, PoseCheck(False, c_pre.reason), PoseCheck(False, c_pre.reason)
    ref = np.zeros(6) if q_ref is None else np.asarray(q_ref, dtype=np.float64)
    sols, fits = arm.within_limits(arm.ik(F_pre))  # type: ignore[arg-type]
    sols = arm.nearest(sols[fits], ref)
    fail = ("grasp", "no_ik")
    for q0 in sols:
        if arm.self_collision(q0) or not _clear(arm, q0, scene, margin, 0):
            continue
        q_g, why = _follow_clear(arm, q0, pre, T_grasp, B, tcp_from_flange, scene, margin, step)
        if q_g is None:
            if fail[0] == "grasp":
                fail = ("grasp", why)
            continue
        q_up, why = _follow_clear(arm, q_g, T_grasp, up, B, tcp_from_flange, scene, margin, step)
        if q_up is None:
            fail = ("lift", why)  # this branch got past the approach
            continue
        return PoseCheck(True, "ok", q0), PoseCheck(True, "ok", q_g), PoseCheck(True, "ok", q_up)
    bad = PoseCheck(False, fail[1])
    return (c_pre, bad, PoseCheck(False, fail[1])) if fail[0] == "grasp" else (c_pre, PoseCheck(True, "ok"), bad)


def reachable(
    grasps: Sequence[Grasp] | Sequence[np.ndarray],
    base_from_camera: np.ndarray,
    *,
    arm: UR5e | None = None,
    tool: Tool | None = None,
    depth: np.ndarray | None = None,
    camera: Camera | None = None,
    bins: Sequence[Bin] = (),
    views: Sequence[np.ndarray] = (),
    pregrasp: float = 0.10,
    lift: float = 0.10,
    q_ref: np.ndarray | None = None,
    margin: float = 0.005,
) -> Reachability:
    """Which grasps and views a UR5e can reach without collision.

    Args:
        grasps: grasps (or their (4, 4) poses) in the camera optical frame.
        base_from_camera: (4, 4) pose of the camera optical frame in the arm's base frame.
        arm, tool: the arm (default :class:`UR5e`) and its tool (default the Robotiq 2F-85's).
        depth, camera: the depth image (m) the grasps came from and its intrinsics: its points (in the base
            frame) are obstacles for the links; points hidden behind them are not known and not tested.
        bins: known bins (base frame).
        views: camera poses (4, 4) in the camera frame of the image (e.g. ``Realignment.camera_pose``).
        pregrasp: the pre-grasp stand-off along the approach axis (m); lift: the lift along base +z (m).
        q_ref: (6,) the current joint angles; solutions nearest it are preferred.
        margin: clearance added to every link radius against the environment (m).

    Returns:
        :class:`Reachability`. A grasp is reachable when one IK branch stays within the limits and free of
        collision from its pre-grasp pose along the straight approach and lift, sampled every 1 cm
        (:func:`grasp_path`); the approach and the lift leave out the two last wrist links against the
        environment (they sit just above the grasped object, which the detector already checked against the
        hand).
    """
    arm = arm or UR5e()
    tool = tool or Tool()
    B = _poses(base_from_camera, "base_from_camera")
    if B.ndim != 2:
        raise InputError("base_from_camera must be one (4, 4) pose")
    pts = None
    if depth is not None:
        if camera is None:
            raise InputError("reachable: a depth image needs its camera intrinsics")
        pts = depth_points(depth, camera, B)
    scene = obstacles(pts, bins)
    inv_grasp = _inv(tool.flange_grasp)
    inv_cam = _inv(tool.flange_camera)
    view_checks = []
    if len(views):
        Tv = np.stack([B @ np.asarray(v, dtype=np.float64) @ inv_cam for v in views])
        view_checks = check_poses(arm, Tv, scene, q_ref, margin)
    results = []
    for g in grasps:
        Tg = B @ (np.asarray(g, dtype=np.float64) if isinstance(g, np.ndarray) else g.pose())
        c_pre, c_g, c_up = grasp_path(arm, Tg, scene, q_ref, inv_grasp, pregrasp=pregrasp, lift=lift, margin=margin)
        bad = [(k, c) for k, c in (("pregrasp", c_pre), ("grasp", c_g), ("lift", c_up)) if not c.reachable]
        reason = "ok" if not bad else f"{bad[0][0]}:{bad[0][1].reason}"
        results.append(GraspReach(not bad, reason, c_pre, c_g, c_up))
    return Reachability(tuple(results), tuple(view_checks))


def reachable_realignment(realignment: Realignment | None, ok: Any) -> Realignment | None:
    """The best candidate plane of ``realignment`` whose camera pose satisfies ``ok(pose) -> bool``, or ``None``.

    Each candidate's pose is built as :func:`graspalign.realign.choose_plane` builds the best one's (looking
    along the plane's negative normal at its centroid with minimal roll, from the chosen pose's distance), so
    the first candidate's is the realignment's own pose.
    """
    if realignment is None:
        return None
    from dataclasses import replace

    from .realign import look_along

    if ok(realignment.camera_pose):
        return realignment
    dist = float(np.linalg.norm(realignment.camera_pose[:3, 3] - realignment.plane.point))
    for plane in realignment.candidates[1:]:
        ny, nz = float(plane.normal[1]), float(plane.normal[2])
        pose = look_along(plane.normal, plane.point, dist, np.array([0.0, nz, -ny]))
        if ok(pose):
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, -nz))))
            return replace(realignment, plane=plane, camera_pose=pose, tilt_deg=tilt)
    return None


# ------------------------------------------------------------------------------------------------- file I/O
def load_transform(path: str | Path) -> np.ndarray:
    """A (4, 4) rigid transform from a file: JSON (a 4x4 nested list, or an object with ``matrix``, or with
    ``rotation`` (3x3) and ``translation`` (3,)), or the gqcnn/autolab ``.tf`` text form (from_frame,
    to_frame, translation line, three rotation rows). For ``--base-from-camera`` the file holds the camera's
    pose in the arm's base frame (``.tf``: from_frame the camera, to_frame the base).

    Raises:
        InputError: unreadable file, wrong shape, non-finite entries, rotation not orthonormal.
    """
    from .fileio import read_bounded

    p = Path(path)
    # A regular file only (a pipe or a device would block or never end), at most 1 MB.
    data = read_bounded(p, "transform", 1 << 20)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: cannot read transform: {exc}") from None
    if p.suffix.lower() == ".tf":
        rows = [ln.split() for ln in text.splitlines() if ln.strip()]
        try:
            vals = [[float(x) for x in r] for r in rows[2:6]]
        except ValueError:
            raise InputError(f"{p}: .tf needs from_frame, to_frame, then 4 lines of numbers") from None
        if len(vals) != 4 or any(len(v) != 3 for v in vals):
            raise InputError(f"{p}: .tf needs from_frame, to_frame, a translation line and 3 rotation rows")
        T = np.eye(4)
        T[:3, 3] = vals[0]
        T[:3, :3] = vals[1:]
    else:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{p}: invalid JSON: {exc.msg} (line {exc.lineno})") from None
        if isinstance(d, dict) and "matrix" in d:
            d = d["matrix"]
        if isinstance(d, dict) and "rotation" in d and "translation" in d:
            T = np.eye(4)
            try:
                T[:3, :3] = np.asarray(d["rotation"], dtype=np.float64)
                T[:3, 3] = np.asarray(d["translation"], dtype=np.float64)
            except (ValueError, TypeError):
                raise InputError(f"{p}: rotation must be 3x3 and translation 3 numbers") from None
        else:
            try:
                T = np.asarray(d, dtype=np.float64)
            except (ValueError, TypeError):
                raise InputError(f"{p}: transform must be a 4x4 array of numbers") from None
            if T.shape == (3, 4):
                T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"{p}: transform must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise InputError(f"{p}: not a rigid transform (rotation must be orthonormal, bottom row 0 0 0 1)")
    return T


def annotate(
    doc: dict[str, Any],
    grasps: Sequence[Grasp],
    realignment: Realignment | None,
    depth: np.ndarray,
    camera: Camera,
    base_from_camera: np.ndarray,
    gripper: Gripper,
) -> dict[str, Any]:
    """Add the UR5e's reachability to a detection JSON document (``Detection.to_dict``), in place.

    Every grasp gets ``"reachability": {"reachable", "reason", "q"}`` (``q``: the pre-grasp, grasp and lift
    joint angles, rad, or null), the realignment (when there is one) gets the same for its camera pose, and
    the document gets ``"robot": {"model": "ur5e", "base_from_camera", "tool"}``. Obstacles: the image's own
    depth points. Returns ``doc``.
    """
    tool = tool_for(gripper)
    views = [realignment.camera_pose] if realignment is not None else []
    r = reachable(grasps, base_from_camera, tool=tool, depth=depth, camera=camera, views=views)
    for g_doc, g in zip(doc.get("grasps", []), r.grasps, strict=False):
        g_doc["reachability"] = g.to_json()
    if realignment is not None and doc.get("realignment") is not None:
        doc["realignment"]["reachability"] = r.views[0].to_json()
    doc["robot"] = {"model": "ur5e", "base_from_camera": np.round(base_from_camera, 6).tolist(), "tool": tool.to_json()}
    return doc
