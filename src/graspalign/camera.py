"""Pinhole camera model in the OpenCV optical frame, and intrinsics file formats.

Frame: x right, y down, z forward along the optical axis (OpenCV, ROS REP 103 ``*_optical_frame``).
Units: metres; pixel coordinates ``(u, v)`` with ``u`` the column and ``v`` the row; pixel centres
at integer coordinates (OpenCV convention), so ``cx = (width - 1) / 2`` for a centred principal point.
"""

from __future__ import annotations

import functools
import json
import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ._validate import finite_real
from .errors import InputError
from .fileio import read_bounded

__all__ = ["FOOTPRINT_RANGE", "Camera", "check_footprint", "load_camera"]

# The usable size of one pixel at the working distance, metres (checked by detect/realign per image, where
# the distance is known). Above 50 mm a pixel is wider than a gripper's fingers (11-22 mm for the presets)
# and than most objects it can hold: no contour, edge or finger footprint can be resolved. Below 1 um the
# 15-pixel plane window spans less than any depth sensor's noise, and an 85 mm opening would cover more
# pixels than the largest accepted image side (100000). Outside these bounds the intrinsics or the depth
# units are wrong (e.g. fx in metres instead of pixels, depth in um), and the floating-point geometry
# degenerates (fx = 1e300 or a subnormal fx overflows or divides by zero).
FOOTPRINT_RANGE = (1e-6, 0.05)


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics (no distortion; rectify first).

    Attributes:
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        w, h = self.width, self.height
        if (
            not (isinstance(w, (int, np.integer)) and isinstance(h, (int, np.integer)))
            or isinstance(w, bool)
            or isinstance(h, bool)
            or w < 1
            or h < 1
        ):
            raise InputError(f"camera size must be positive integers, got {w!r}x{h!r}")
        if w > 100_000 or h > 100_000:
            raise InputError(f"camera size {w}x{h} is implausibly large (limit 100000 pixels per side)")
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(finite_real(x) is not None for x in vals):
            raise InputError(f"camera intrinsics must be finite real numbers, got fx,fy,cx,cy={vals!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (-0.5 <= self.cx <= w - 0.5 and -0.5 <= self.cy <= h - 0.5):
            raise InputError(f"principal point ({self.cx}, {self.cy}) lies outside the {w}x{h} image")
        object.__setattr__(self, "width", int(w))
        object.__setattr__(self, "height", int(h))
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @classmethod
    def from_fov(cls, width: int, height: int, fov_x_deg: float, fov_y_deg: float | None = None) -> Camera:
        """Camera with a centred principal point from the horizontal field of view (degrees).

        With ``fov_y_deg`` omitted the pixels are square (fy = fx). Kinect v1: ``from_fov(640, 480, 57)``.
        """
        for fov in (fov_x_deg, fov_y_deg):
            if fov is not None and not (finite_real(fov) is not None and 1e-3 <= float(fov) < 180.0):
                raise InputError(f"field of view must be in [0.001, 180) degrees, got {fov_x_deg}, {fov_y_deg}")
        if not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in (width, height)):
            raise InputError(f"camera size must be positive integers, got {width!r}x{height!r}")
        fx = (width / 2.0) / math.tan(math.radians(float(fov_x_deg)) / 2.0)
        fy = fx if fov_y_deg is None else (height / 2.0) / math.tan(math.radians(float(fov_y_deg)) / 2.0)
        return cls(width, height, fx, fy, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fov_x_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx)))

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (e.g. 0.5 for half resolution)."""
        w = max(1, round(self.width * factor))
        h = max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return Camera(w, h, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    def with_size(self, width: int, height: int) -> Camera:
        return replace(self, width=width, height=height)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel ray slopes ``(x/z, y/z)``: two arrays of shape ``(width,)`` and ``(height,)``."""
        u = (np.arange(self.width, dtype=np.float64) - self.cx) / self.fx
        v = (np.arange(self.height, dtype=np.float64) - self.cy) / self.fy
        return u, v

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """Points ``(H, W, 3)`` in the optical frame from a depth image ``(H, W)`` (z in metres).

        Invalid depth (0/NaN) gives NaN points where NaN, zero points where 0: mask with ``depth > 0``.
        """
        self._check_shape(depth)
        xs, ys = self.rays()
        z = depth.astype(np.float64, copy=False)
        return np.stack([z * xs[None, :], z * ys[:, None], z], axis=-1)

    def backproject_pixels(self, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Points ``(N, 3)`` from pixel coordinates ``u, v`` (any float) and depths ``z`` (metres)."""
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        return np.stack([(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z], axis=-1)

    def backproject_pixel(self, u: float, v: float, z: float) -> np.ndarray:
        """The point ``(3,)`` of one pixel ``(u, v)`` at depth ``z`` (m): :meth:`backproject_pixels` of scalars
        (the same float64 operations) without its array handling."""
        z = float(z)
        return np.array([(float(u) - self.cx) / self.fx * z, (float(v) - self.cy) / self.fy * z, z])

    def pixels_on_plane(self, px: np.ndarray, normal: np.ndarray, point: np.ndarray) -> np.ndarray:
        """Points ``(..., 3)`` where the rays of the pixels ``px`` (``(..., 2)``, ``(u, v)``) meet the plane
        through ``point`` with normal ``normal`` (optical frame, m); NaN where a ray runs along the plane
        (``|ray . normal| < 1e-6``)."""
        px = np.asarray(px, dtype=np.float64)
        n = np.asarray(normal, dtype=np.float64)
        r = np.stack([(px[..., 0] - self.cx) / self.fx, (px[..., 1] - self.cy) / self.fy, np.ones(px.shape[:-1])], -1)
        den = r @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(np.abs(den) < 1e-6, np.nan, (np.asarray(point, dtype=np.float64) @ n) / den)
        return r * t[..., None]

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` as ``(u, v)`` of points ``(..., 3)`` in the optical frame."""
        p = np.asarray(points, dtype=np.float64)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)

    def pixel_size(self, z: float) -> float:
        """Metric size in metres of one pixel at depth ``z`` (geometric mean of x and y)."""
        return float(z) / math.sqrt(self.fx * self.fy)

    def _check_shape(self, depth: np.ndarray) -> None:
        if depth.shape[:2] != (self.height, self.width):
            raise InputError(
                f"depth image is {depth.shape[1]}x{depth.shape[0]} but the camera is {self.width}x{self.height}"
            )

    def to_dict(self) -> dict[str, float | int]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}


def check_footprint(camera: Camera, distance: float) -> None:
    """Refuse intrinsics whose pixel footprint at ``distance`` (m) lies outside :data:`FOOTPRINT_RANGE`.

    The footprint along x is ``distance / fx`` and along y ``distance / fy``; both must be usable.

    Raises:
        InputError: naming the focal lengths, the distance, the footprint and the usable range.
    """
    lo, hi = FOOTPRINT_RANGE
    sizes = (float(distance) / camera.fx, float(distance) / camera.fy)  # Python floats: inf, never an error
    if all(lo <= s <= hi for s in sizes):
        return
    s = min(sizes) if min(sizes) < lo else max(sizes)
    raise InputError(
        f"intrinsics fx={camera.fx:.6g}, fy={camera.fy:.6g} give a pixel footprint of {s:.3g} m at the "
        f"working distance {distance:.4g} m (median depth); usable: {lo:g} to {hi:g} m per pixel "
        f"({lo * 1e6:g} um to {hi * 1e3:g} mm: check that the focal lengths are in pixels and the depth "
        "in metres)"
    )


def _num(d: dict, key: str, path: str) -> float:
    if key not in d:
        raise InputError(f"{path}: intrinsics lack the field '{key}'")
    val = d[key]
    if finite_real(val) is None:
        raise InputError(f"{path}: intrinsics field '{key}' must be a number, got {val!r}")
    return float(val)


def _int(d: dict, key: str, path: str) -> int:
    val = _num(d, key, path)
    if val != int(val):
        raise InputError(f"{path}: intrinsics field '{key}' must be an integer, got {val}")
    return int(val)


def camera_from_dict(d: object, path: str = "<intrinsics>") -> Camera:
    """Parse the three accepted JSON layouts (see :func:`load_camera`)."""
    if not isinstance(d, dict):
        raise InputError(f"{path}: intrinsics must be a JSON object")
    args: tuple[float, ...] | None  # width, height (ints), fx, fy, cx, cy
    if "intrinsic_matrix" in d:  # Open3D PinholeCameraIntrinsic: 9 numbers, column-major
        m = d["intrinsic_matrix"]
        if not isinstance(m, list) or len(m) != 9 or not all(finite_real(x) is not None for x in m):
            raise InputError(f"{path}: 'intrinsic_matrix' must be a list of 9 numbers, all finite (column-major 3x3)")
        k = np.asarray(m, dtype=np.float64).reshape(3, 3, order="F")
        off = (k[0, 1], k[1, 0], k[2, 0], k[2, 1], k[2, 2] - 1.0)
        if any(abs(x) > 1e-9 for x in off):
            raise InputError(f"{path}: 'intrinsic_matrix' is not a column-major pinhole matrix without skew")
        args = (_int(d, "width", path), _int(d, "height", path), k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    elif "_fx" in d or "fx" in d:
        p = "_" if "_fx" in d else ""  # gqcnn / autolab_core CameraIntrinsics .intr: the same keys with a "_"
        args = (
            _int(d, p + "width", path),
            _int(d, p + "height", path),
            *(_num(d, p + key, path) for key in ("fx", "fy", "cx", "cy")),
        )
    else:
        args = None
    if args is not None:
        try:
            return Camera(*args)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None
    raise InputError(
        f"{path}: unknown intrinsics layout: expected Open3D 'intrinsic_matrix', gqcnn '_fx', or plain 'fx' keys"
    )


def load_camera(path: str | Path) -> Camera:
    """Load intrinsics from a JSON file.

    Accepted layouts:
      * Open3D ``PinholeCameraIntrinsic``: ``width``, ``height``, ``intrinsic_matrix`` (9 numbers, column-major);
      * gqcnn / autolab ``.intr``: ``_fx``, ``_fy``, ``_cx``, ``_cy``, ``_width``, ``_height``;
      * plain: ``fx``, ``fy``, ``cx``, ``cy``, ``width``, ``height``.

    Raises:
        InputError: missing/unreadable file, invalid JSON, unknown layout, invalid values.
    """
    return camera_from_dict(read_json(path, "intrinsics"), str(path))


def read_json(path: str | os.PathLike[str], what: str, limit: int = 1_000_000) -> object:
    """Parse a small JSON file; every failure is an :class:`InputError` naming the file and ``what``."""
    p = Path(path)
    try:
        os.stat(p)
    except FileNotFoundError:
        raise InputError(f"{p}: cannot read {what} (no such file)") from None
    except (OSError, ValueError):  # ValueError: a NUL byte in the path; read_bounded names the problem
        pass
    raw = read_bounded(p, what, limit)  # refuses pipes, devices and directories before reading
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        # ValueError covers JSONDecodeError and integers beyond Python's digit limit.
        raise InputError(f"{p}: {what} is not valid JSON ({type(exc).__name__}: {str(exc)[:200]})") from None


@functools.lru_cache(maxsize=8)
def cached_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Camera.rays` as read-only arrays, computed once per camera (the hot paths ask for them many
    times per frame)."""
    xs, ys = camera.rays()
    xs.flags.writeable = ys.flags.writeable = False
    return xs, ys
