"""End tool realignment: choose a neighbouring plane and the camera pose facing it (paper Section 3.2).

When the grasp search finds nothing, the paper turns the end tool so that its camera looks along the
negative normal of the largest plane cluster around the z_min point, so that surface is seen parallel and
the grasp search (Section 3.1, which needs a camera-facing surface) can run again.

Choice of plane. Candidates come from :func:`graspalign.planes.find_planes`, ranked by inlier count
(the paper's rule), RMS as tie-break. A plane whose normal lies within ``min_tilt_deg`` of the current
optical axis is already faced: looking along it again yields the same depth image of that surface (a
pinhole camera sees a fronto-parallel plane with constant depth wherever it is in the image), and the
grasp search already failed on that view, so such planes are never chosen. A tilted plane is kept even
if it is the surface that was just searched: seen obliquely its contour and depth band are poor, and
facing it is exactly the paper's remedy. To allow merely re-centring on a faced plane, pass
``min_tilt_deg=0``. When no plane qualifies (e.g. the flat top of a box seen from straight above with no
other face in the window) the result is ``None``.

Frames: everything in the current camera's optical frame (x right, y down, z forward), metres.
"""

from __future__ import annotations

import math

import numpy as np

from .camera import Camera
from .errors import InputError
from .planes import PlaneConfig, PlaneSet, find_planes
from .results import Realignment

__all__ = ["choose_plane", "look_along", "realign"]


def _vec3(a: object, name: str) -> tuple[float, float, float]:
    v = np.asarray(a, dtype=np.float64)
    if v.shape != (3,):
        raise InputError(f"{name} must be a finite 3-vector, got {a!r}")
    x, y, z = v.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise InputError(f"{name} must be a finite 3-vector, got {a!r}")
    return x, y, z


def look_along(normal: np.ndarray, point: np.ndarray, standoff: float, up_hint: np.ndarray) -> np.ndarray:
    """Pose of a camera looking at ``point`` along ``-normal`` from ``standoff`` metres.

    Args:
        normal: ``(3,)`` plane normal pointing to the side the camera is to be on (need not be unit).
        point: ``(3,)`` the point to look at (m).
        standoff: distance from the camera centre to ``point`` along the optical axis (m), > 0.
        up_hint: ``(3,)`` direction that should point upwards in the new image (optical ``-y``); only its
            component perpendicular to the optical axis matters.

    Returns:
        ``(4, 4)`` rigid transform: rotation columns ``(x, y, z)`` with ``z = -normal / |normal|``,
        ``-y`` the unit projection of ``up_hint``, ``x = y x z`` (right-handed); translation
        ``point + standoff * normal / |normal|``. Same frame as the inputs.

    Raises:
        InputError: non-finite input, zero normal, ``standoff <= 0``, or ``up_hint`` parallel to ``normal``.
    """
    # Scalar arithmetic: a handful of 3-vectors, where numpy's per-call overhead would dominate.
    nx, ny, nz = _vec3(normal, "normal")
    px, py, pz = _vec3(point, "point")
    ux, uy, uz = _vec3(up_hint, "up_hint")
    if isinstance(standoff, bool) or not (math.isfinite(float(standoff)) and float(standoff) > 0):
        raise InputError(f"standoff must be a positive distance in metres, got {standoff!r}")
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not nn > 0:
        raise InputError("normal must be non-zero")
    zx, zy, zz = -nx / nn, -ny / nn, -nz / nn
    d = ux * zx + uy * zy + uz * zz
    yx, yy, yz = -(ux - d * zx), -(uy - d * zy), -(uz - d * zz)
    ly = math.sqrt(yx * yx + yy * yy + yz * yz)
    if ly <= 1e-9 * max(1.0, math.sqrt(ux * ux + uy * uy + uz * uz)):
        raise InputError("up_hint is parallel to the normal: the camera's roll is undefined")
    yx, yy, yz = yx / ly, yy / ly, yz / ly
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # x = y cross z
    s = float(standoff)
    return np.array(
        [
            [xx, yx, zx, px - s * zx],
            [xy, yy, zy, py - s * zy],
            [xz, yz, zz, pz - s * zz],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def realign(
    depth: np.ndarray,
    camera: Camera,
    seed_px: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),  # noqa: B008 - a frozen dataclass is immutable
    *,
    standoff: float | None = None,
    min_tilt_deg: float = 5.0,
    surface_mask: np.ndarray | None = None,
) -> Realignment | None:
    """The camera pose that faces the best plane around the z_min seed (paper 3.2), or ``None``.

    Args:
        depth: ``(H, W)`` depth (m) of the current view; 0, NaN and inf are invalid.
        camera: its intrinsics.
        seed_px: ``(u, v)`` of the z_min point ``A``; on invalid depth the nearest-to-camera valid pixel
            within ``config.recentre_px`` (else the nearest valid pixel) is used; ``None`` is returned
            when the window has no valid depth.
        config: plane detection parameters (``method="paper"`` reproduces the paper's clustering).
        standoff: distance (m) from the new camera to the plane's inlier centroid; ``None`` keeps the
            current camera's distance to that centroid.
        min_tilt_deg: planes whose view direction is within this angle (deg) of the current optical axis
            are already faced and not chosen (see the module docstring); ``0`` allows them.
        surface_mask: optional ``(H, W)`` bool of pixels allowed to support planes, e.g. the target
            object's above-support region (keeps the table and neighbouring objects out, paper Fig. 5).
            Passing only the searched top surface restricts the result to that surface.

    Returns:
        :class:`~graspalign.results.Realignment` with the chosen plane, ``camera_pose`` (4, 4) of the new
        camera in the current camera frame (optical axis ``-plane.normal``, looking at ``plane.point``
        from ``standoff``, x axis as close as possible to the current x axis: minimal roll),
        ``tilt_deg`` between the old and new optical axes, and all qualifying candidates best first;
        ``None`` when no plane qualifies.
    """
    if isinstance(min_tilt_deg, bool) or not (0.0 <= float(min_tilt_deg) < 90.0):
        raise InputError(f"min_tilt_deg must be in [0, 90) degrees, got {min_tilt_deg!r}")
    if float(min_tilt_deg) > config.max_tilt_deg:
        raise InputError(f"min_tilt_deg {min_tilt_deg} exceeds config.max_tilt_deg {config.max_tilt_deg}")
    if standoff is not None and (
        isinstance(standoff, bool) or not (math.isfinite(float(standoff)) and float(standoff) > 0)
    ):
        raise InputError(f"standoff must be a positive distance in metres or None, got {standoff!r}")
    found = find_planes(depth, camera, seed_px, config, mask=surface_mask, pixels=False)  # planes only
    return choose_plane(found, standoff=standoff, min_tilt_deg=min_tilt_deg)


def choose_plane(found: PlaneSet, *, standoff: float | None = None, min_tilt_deg: float = 5.0) -> Realignment | None:
    """:func:`realign`'s choice among the planes ``found`` around a seed (arguments as there, unchecked)."""
    # Tilt between the old optical axis (0, 0, 1) and the new one, -normal.
    cos_min = math.cos(math.radians(float(min_tilt_deg)))
    candidates = tuple(p for p in found.planes if -float(p.normal[2]) <= cos_min + 1e-12)
    if not candidates:
        return None
    best = candidates[0]
    dist = float(standoff) if standoff is not None else math.hypot(*best.point.tolist())
    # New optical axis z_new = -normal. Up hint whose projection makes the new x axis the projection of
    # the old x axis (minimal roll): with up = x_old x z_new = (0, -z_new_z, z_new_y), -y = up / |up|
    # and x = y x z = proj(x_old) / |proj(x_old)|.
    ny, nz = float(best.normal[1]), float(best.normal[2])
    pose = look_along(best.normal, best.point, dist, np.array([0.0, nz, -ny]))
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -nz))))
    return Realignment(best, pose, tilt, candidates)
