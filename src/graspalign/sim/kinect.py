"""Simulated eye-in-hand Microsoft Kinect v1: clean depth from MuJoCo plus a Kinect noise model.

A :class:`DepthSensor` renders the depth a pinhole camera at ``T_world_cam`` (4x4, OpenCV optical frame:
x right, y down, z forward; world z up, metres) sees in a MuJoCo scene, with the gripper (geom group
``GROUP_HAND``) hidden. Depth is the z coordinate in the optical frame (not the ray length), float32 metres,
``0`` = invalid. Three interchangeable backends give the same image:

* ``"egl"`` / ``"osmesa"``: MuJoCo's OpenGL renderer, reading the (reversed, float) z-buffer;
  the GL context is created explicitly, so neither depends on ``MUJOCO_GL``;
* ``"raycast"``: one ``mujoco.mj_multiRay`` call through all pixel centres; needs no OpenGL.

:func:`apply_noise` then models the sensor (pure function, seeded): axial Gaussian noise growing with
depth (Nguyen, Izadi & Lovell 2012), depth quantization, the working range, random dropouts, optional
blob-shaped holes (clustered dropout) and the IR projector's shadow (pixels the camera sees but the
projector, 7.5 cm to the camera's right, cannot light).

``KINECT_V1`` has square pixels from the 57 deg horizontal field of view, so its vertical field of view is
44.3 deg rather than the 43 deg of the data sheet (the real sensor's pixels are not exactly square).
"""

from __future__ import annotations

import logging
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import cv2
import mujoco
import numpy as np

from ..camera import Camera
from ..errors import InputError
from .physics import GROUP_COLLISION, GROUP_HAND

__all__ = [
    "BACKENDS",
    "KINECT_BASELINE",
    "KINECT_V1",
    "DepthSensor",
    "KinectNoise",
    "add_camera",
    "apply_noise",
    "camera_fovy_deg",
    "shadow_mask",
]

log = logging.getLogger(__name__)

KINECT_V1 = Camera.from_fov(640, 480, 57.0)
KINECT_BASELINE = 0.075  # m, IR projector to IR camera (Khoshelham & Elberink 2012)
BACKENDS = ("egl", "osmesa", "raycast")

# Geom groups the sensor sees: every group but the hand's and the mesh objects' hidden collision parts (same
# mask for the GL and ray-cast backends).
_VISIBLE_GROUPS = np.array(
    [0 if g in (GROUP_HAND, GROUP_COLLISION) else 1 for g in range(mujoco.mjNGROUP)], dtype=np.uint8
)
# MuJoCo cameras look along their -z with +y up; the optical frame is that rotated 180 deg about x.
_CV_TO_MJ = np.diag([1.0, -1.0, -1.0])
# Holes: candidate blobs are drawn from the generator in batches of this size (the image then depends on the
# seed alone), with this log-standard deviation of their radius.
_HOLE_BATCH = 64
_HOLE_LOG_SIGMA = 0.4
_HOLE_SHIFT = 4  # fractional bits of cv2.ellipse's sub-pixel centre and axes


@dataclass(frozen=True)
class KinectNoise:
    """Kinect v1 depth noise model; all lengths in metres.

    Attributes:
        enabled: ``False`` returns the clean depth unchanged (see :meth:`off`).
        scale: multiplies the axial standard deviation (0 = no axial noise).
        sigma0, sigma_k: axial noise ``sigma(z) = scale * (sigma0 + sigma_k * (z - 0.4)**2)``
            (Nguyen et al. 2012, fitted for 0.5-3 m and surfaces facing the camera): 1.9 mm at 1 m.
        quantization: depth step; depths are rounded to multiples of it (0 = off). The real sensor
            quantizes disparity to 1/8 px, a step that grows as z**2 (about 2.9 mm at 1 m); this constant
            step is the simpler model.
        min_range, max_range: measured depths outside ``[min_range, max_range]`` are invalid.
        dropout: probability of a random invalid pixel.
        shadow: invalidate the projector's shadow: pixels whose projector ray is blocked by nearer
            geometry, a band on the side of a depth step away from the projector of width
            ``fx * baseline * (1/z_near - 1/z_far)`` px (e.g. 3.6 px for a 5 cm box seen from 0.8 m).
        baseline: projector position on the camera's x axis; positive (Kinect v1: projector to the
            right of the IR camera) puts the shadows left of nearer objects.
        lateral: standard deviation in pixels of a random shift of each pixel's sampling position
            (lateral noise, Nguyen et al. report about 0.8 px); 0 = off.
        holes: clustered dropout: the fraction of the whole image, in [0, 1), covered by blob-shaped invalid
            regions (0 = off). Blobs are filled ellipses with centres uniform over the image (also near its
            border, where they are clipped) and random orientation; each has an equivalent radius
            ``sqrt(a * b)`` (semi-axes ``a >= b``, pixels) drawn lognormally with mean ``hole_radius`` and
            log-standard deviation 0.4, and an axis ratio ``b / a`` uniform in [0.5, 1]. Blobs are added
            until their union covers ``holes`` of the image (they may overlap and merge; the last one
            overshoots by at most its own area). A real sensor loses such patches on specular, dark or
            IR-absorbing surfaces; placing them uniformly, independent of the surface, is a simplification.
        hole_radius: mean equivalent radius of the holes' blobs in pixels (> 0).
    """

    enabled: bool = True
    scale: float = 1.0
    sigma0: float = 0.0012
    sigma_k: float = 0.0019
    quantization: float = 0.001
    min_range: float = 0.4
    max_range: float = 4.0
    dropout: float = 0.005
    shadow: bool = True
    baseline: float = KINECT_BASELINE
    lateral: float = 0.0
    holes: float = 0.0
    hole_radius: float = 6.0

    def __post_init__(self) -> None:
        for name in (f.name for f in fields(self) if f.type == "float"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)):
                raise InputError(f"KinectNoise.{name} must be a number, got {val!r}")
            if not math.isfinite(val):
                raise InputError(f"KinectNoise.{name} must be finite, got {val}")
            if name != "baseline" and val < 0:
                raise InputError(f"KinectNoise.{name} must be >= 0, got {val}")
            object.__setattr__(self, name, float(val))
        if not self.min_range < self.max_range:
            raise InputError(f"KinectNoise needs min_range < max_range, got {self.min_range}, {self.max_range}")
        if self.dropout > 1:
            raise InputError(f"KinectNoise.dropout is a probability, got {self.dropout}")
        if self.holes >= 1:
            raise InputError(f"KinectNoise.holes is a fraction of the image in [0, 1), got {self.holes}")
        if self.hole_radius <= 0:
            raise InputError(f"KinectNoise.hole_radius must be > 0 pixels, got {self.hole_radius}")

    @classmethod
    def off(cls) -> KinectNoise:
        """No noise at all: :func:`apply_noise` returns the clean depth."""
        return cls(enabled=False)

    def axial_sigma(self, z: np.ndarray | float) -> np.ndarray:
        """Axial standard deviation in metres at depth ``z`` (metres), any shape."""
        z = np.asarray(z, dtype=np.float64)
        return self.scale * (self.sigma0 + self.sigma_k * (z - 0.4) ** 2)


DEFAULT_NOISE = KinectNoise()


def shadow_mask(depth: np.ndarray, fx: float, baseline: float = KINECT_BASELINE) -> np.ndarray:
    """Pixels the camera sees but a projector at ``(baseline, 0, 0)`` in the optical frame cannot light.

    Rows are epipolar lines (the baseline is along x), so each row is solved on its own: a point at column
    ``u`` with disparity ``d = fx * baseline / z`` lies on projector column ``u - d``; it is lit only if no
    pixel further towards the projector maps to a smaller projector column (a nearer surface in the way).

    Parameters
    ----------
    depth : (H, W) array
        Depth in metres, ``<= 0`` or non-finite = invalid (neither shadowed nor casting shadows).
    fx : float
        Horizontal focal length in pixels.
    baseline : float
        Projector offset along the camera's x axis in metres; its sign picks the shadow side.

    Returns
    -------
    (H, W) bool array, True where shadowed.
    """
    z = np.asarray(depth, dtype=np.float64)
    if z.ndim != 2:
        raise InputError(f"depth must be an (H, W) array, got shape {z.shape}")
    if baseline < 0:  # mirror so that the projector is always on +x
        return shadow_mask(z[:, ::-1], fx, -baseline)[:, ::-1]
    valid = (z > 0) & (z < np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        proj_u = np.arange(z.shape[1]) - (fx * baseline) / z
    proj_u[~valid] = np.inf  # invalid pixels cast no shadow
    # Smallest projector column strictly to the right of each pixel.
    right_min = np.full_like(proj_u, np.inf)
    right_min[:, :-1] = np.minimum.accumulate(proj_u[:, :0:-1], axis=1)[:, ::-1]
    return valid & (proj_u > right_min + 1e-3)  # tolerance: float noise on surfaces grazing the projector


def apply_noise(
    depth: np.ndarray,
    noise: KinectNoise = DEFAULT_NOISE,
    rng: np.random.Generator | int | None = None,
    camera: Camera = KINECT_V1,
) -> np.ndarray:
    """A Kinect-like measurement of the clean depth image (pure function; same seed, same image).

    Order: projector shadow (from the clean geometry), lateral jitter, axial noise, quantization,
    working range, dropouts, holes. Random draws: the axial noise and the dropouts always, then the lateral
    jitter and the holes only when switched on, in that order, so switching either on leaves the earlier
    draws (and ``holes=0`` the whole image) as they were.

    Parameters
    ----------
    depth : (H, W) array
        Clean depth in metres along the optical axis; ``0``, NaN or inf = invalid.
    noise : KinectNoise
        The model; ``KinectNoise.off()`` returns a float32 copy of ``depth``.
    rng : numpy Generator or int seed
        Source of all random draws (``None``: fresh entropy, not reproducible).
    camera : Camera
        Intrinsics of the image (the shadow width depends on ``fx``); must match ``depth``'s size.

    Returns
    -------
    (H, W) float32 array, metres, ``0`` = invalid.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
        raise InputError(f"depth must be a numeric (H, W) array, got {depth.dtype} of shape {depth.shape}")
    if depth.shape != (camera.height, camera.width):
        raise InputError(
            f"depth image is {depth.shape[1]}x{depth.shape[0]} but the camera is {camera.width}x{camera.height}"
        )
    if not noise.enabled:
        return depth.astype(np.float32, copy=True)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    h, w = depth.shape
    valid = (depth > 0) & (depth < np.inf)  # also drops NaN
    z = np.where(valid, depth, 0.0).astype(np.float64, copy=False)
    if noise.shadow and noise.baseline != 0:
        valid &= ~shadow_mask(z, camera.fx, noise.baseline)
    axial = gen.standard_normal((h, w))
    drop = gen.random((h, w), dtype=np.float32) < noise.dropout
    if noise.lateral > 0:  # drawn last, so that switching it on leaves the other draws as they were
        dv, du = np.rint(gen.standard_normal((2, h, w)) * noise.lateral).astype(np.intp)
        rows = np.clip(np.arange(h)[:, None] + dv, 0, h - 1)
        cols = np.clip(np.arange(w)[None, :] + du, 0, w - 1)
        z, valid = z[rows, cols], valid[rows, cols]
    if noise.holes > 0:  # after every other draw, likewise: holes=0 gives the image as before the field existed
        valid &= ~_hole_mask(h, w, noise.holes, noise.hole_radius, gen)
    z += noise.axial_sigma(z) * axial
    if noise.quantization > 0:
        z = np.rint(z / noise.quantization) * noise.quantization
    valid &= (z >= noise.min_range) & (z <= noise.max_range) & ~drop
    return np.where(valid, z, 0.0).astype(np.float32)


def _hole_mask(height: int, width: int, fraction: float, radius: float, gen: np.random.Generator) -> np.ndarray:
    """Blob-shaped holes covering ``fraction`` of a ``height`` x ``width`` image (see :class:`KinectNoise`).

    Candidate ellipses are drawn from ``gen`` in batches of a fixed size and painted one by one until the
    painted area reaches ``fraction * height * width`` pixels; the unused rest of the last batch is discarded,
    so the mask and the generator's state afterwards depend only on the generator's state before.

    Returns:
        (height, width) bool array, True inside a hole.
    """
    mask = np.zeros((height, width), dtype=np.uint8)
    target = fraction * height * width
    covered = 0
    one = 1 << _HOLE_SHIFT
    mu = math.log(radius) - _HOLE_LOG_SIGMA**2 / 2  # lognormal with mean `radius`
    while covered < target:
        u = gen.random((4, _HOLE_BATCH))  # centre x, centre y, axis ratio, angle
        rho = np.exp(mu + _HOLE_LOG_SIGMA * gen.standard_normal(_HOLE_BATCH))
        ratio = 0.5 + 0.5 * u[2]
        # Pixel centres are integers, so the image spans [-0.5, W - 0.5) x [-0.5, H - 0.5).
        cx = np.rint((u[0] * width - 0.5) * one).astype(np.int64)
        cy = np.rint((u[1] * height - 0.5) * one).astype(np.int64)
        a = np.rint(rho / np.sqrt(ratio) * one).astype(np.int64)
        b = np.rint(rho * np.sqrt(ratio) * one).astype(np.int64)
        angle = 180.0 * u[3]
        for i in range(_HOLE_BATCH):
            cv2.ellipse(
                mask,
                (int(cx[i]), int(cy[i])),
                (int(a[i]), int(b[i])),
                float(angle[i]),
                0.0,
                360.0,
                1,
                thickness=-1,
                lineType=cv2.LINE_8,
                shift=_HOLE_SHIFT,
            )
            covered = cv2.countNonZero(mask)
            if covered >= target:
                break
    return mask.astype(bool)


def camera_fovy_deg(camera: Camera) -> float:
    """MuJoCo ``fovy`` (degrees) that reproduces ``camera``'s projection exactly.

    MuJoCo's fovy camera has square pixels and its principal point at the image centre, i.e.
    ``cx = (W - 1) / 2`` in OpenCV pixel coordinates.

    Raises:
        InputError: the camera has non-square pixels or an off-centre principal point.
    """
    if not _fovy_representable(camera):
        raise InputError(
            f"a MuJoCo fovy camera needs fx == fy and a centred principal point, got fx={camera.fx}, "
            f"fy={camera.fy}, cx={camera.cx}, cy={camera.cy} for {camera.width}x{camera.height}"
        )
    return math.degrees(2.0 * math.atan(camera.height / (2.0 * camera.fy)))


def _fovy_representable(camera: Camera) -> bool:
    return (
        abs(camera.fx - camera.fy) <= 1e-9 * camera.fx
        and abs(camera.cx - (camera.width - 1) / 2) <= 1e-9
        and abs(camera.cy - (camera.height - 1) / 2) <= 1e-9
    )


def add_camera(spec: mujoco.MjSpec, name: str = "kinect", camera: Camera = KINECT_V1) -> mujoco.MjsCamera:
    """Add a fixed camera for :class:`DepthSensor` to the spec's worldbody.

    Its pose is a placeholder (1 m above the origin, looking down): the sensor sets it from ``T_world_cam``
    at every render. ``fovy`` (always degrees in MJCF) comes from ``camera`` when it is representable, else
    the sensor falls back to ray casting.
    """
    fovy = camera_fovy_deg(camera) if _fovy_representable(camera) else 45.0
    # Identity quat: a MuJoCo camera looks along world -z, i.e. optical frame diag(1, -1, -1).
    cam = spec.worldbody.add_camera(name=name, pos=[0.0, 0.0, 1.0], quat=[1.0, 0.0, 0.0, 0.0], fovy=fovy)
    cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_FIXED
    return cam


def _check_pose(T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"T_world_cam must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise InputError("T_world_cam's rotation is not a proper orthonormal matrix")
    return R.copy(), T[:3, 3].copy()


# --------------------------------------------------------------------------------------------- backends


class _RaycastDepth:
    """Depth by casting one ray per pixel centre with ``mj_multiRay`` (no OpenGL)."""

    name = "raycast"

    def __init__(self, model: mujoco.MjModel, camera: Camera) -> None:
        self._model = model
        xs, ys = camera.rays()
        d = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None], 1.0), axis=-1).reshape(-1, 3)
        norm = np.linalg.norm(d, axis=1)
        self._dirs = d / norm[:, None]  # unit directions, optical frame
        self._cos = 1.0 / norm  # optical z of a unit ray: converts ray length to depth
        self._shape = (camera.height, camera.width)
        n = self._dirs.shape[0]
        self._geomid = np.empty(n, dtype=np.int32)
        self._dist = np.empty(n, dtype=np.float64)
        self._cutoff = float(model.vis.map.zfar * model.stat.extent)  # same far plane as the GL backends

    def render(self, data: mujoco.MjData, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        vec = np.ascontiguousarray((self._dirs @ R.T).ravel())
        mujoco.mj_multiRay(
            self._model,
            data,
            t,
            vec,
            _VISIBLE_GROUPS,
            1,
            -1,
            self._geomid,
            self._dist,
            None,
            self._dirs.shape[0],
            self._cutoff,
        )
        hit = (self._geomid >= 0) & (self._dist >= 0)
        return np.where(hit, self._dist * self._cos, 0.0).astype(np.float32).reshape(self._shape)

    def close(self) -> None:
        pass


_MAX_NEAR = 0.02  # m, GL near clipping plane at most
_GL_STATUS: dict[str, str | None] = {}  # backend -> None if usable in this process, else why not


def _gl_context_class(backend: str) -> Callable[[int, int], Any]:
    """MuJoCo's EGL or OSMesa ``GLContext`` class, imported on demand."""
    prev_platform = os.environ.get("PYOPENGL_PLATFORM")
    had_opengl = "OpenGL" in sys.modules
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.osmesa import GLContext
        return GLContext
    except Exception:
        _forget_pyopengl(prev_platform, had_opengl)
        raise


def _forget_pyopengl(prev_platform: str | None, had_opengl: bool) -> None:
    """Undo a failed backend import so the other GL platform can still be tried.

    mujoco.egl / mujoco.osmesa set PYOPENGL_PLATFORM, and PyOpenGL binds its platform once per import:
    only safe to undo if nobody had imported PyOpenGL before.
    """
    if had_opengl:
        return
    if prev_platform is None:
        os.environ.pop("PYOPENGL_PLATFORM", None)
    for mod in [m for m in sys.modules if m == "OpenGL" or m.startswith(("OpenGL.", "mujoco.egl", "mujoco.osmesa"))]:
        del sys.modules[mod]


class _GLDepth:
    """Depth from MuJoCo's OpenGL renderer in an explicitly created EGL or OSMesa context."""

    def __init__(self, model: mujoco.MjModel, camera: Camera, cam_id: int, backend: str) -> None:
        self.name = backend
        self._model = model
        self._ctx: Any = None
        self._mjr: mujoco.MjrContext | None = None
        w, h = camera.width, camera.height
        self._ctx = _gl_context_class(backend)(w, h)
        try:
            self._setup(model, camera, cam_id)
        except BaseException:
            self.close()
            raise

    def _setup(self, model: mujoco.MjModel, camera: Camera, cam_id: int) -> None:
        w, h = camera.width, camera.height
        self._ctx.make_current()
        vis = model.vis
        saved = (vis.quality.offsamples, vis.global_.offwidth, vis.global_.offheight)
        try:
            # No multisampling: resolving a multisampled depth buffer blends edges into in-between depths.
            vis.quality.offsamples = 0
            vis.global_.offwidth = max(w, saved[1])
            vis.global_.offheight = max(h, saved[2])
            self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        finally:
            vis.quality.offsamples, vis.global_.offwidth, vis.global_.offheight = saved
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr)
        self._mjr.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 2 * model.ngeom))
        flags = self._scene.flags
        for f in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
            flags[getattr(mujoco.mjtRndFlag, f)] = False
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True  # flat colours: no lighting or texture work
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = _VISIBLE_GROUPS
        self._opt.sitegroup[:] = 0  # the sensor sees geoms only, like the ray caster
        for f in ("mjVIS_TENDON", "mjVIS_FLEXVERT", "mjVIS_FLEXEDGE", "mjVIS_FLEXFACE", "mjVIS_SKIN"):
            if hasattr(mujoco.mjtVisFlag, f):
                self._opt.flags[getattr(mujoco.mjtVisFlag, f)] = False
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = cam_id
        self._cam_id = cam_id
        self._fovy = camera_fovy_deg(camera)
        self._rect = mujoco.MjrRect(0, 0, w, h)
        self._buf = np.empty((h, w), dtype=np.float32)

    def render(self, data: mujoco.MjData, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        if self._mjr is None:
            raise RuntimeError("render() after close()")
        del R, t  # the pose is already in data.cam_xpos / cam_xmat
        self._ctx.make_current()
        self._model.cam_fovy[self._cam_id] = self._fovy  # per render: another sensor may share the camera
        catmask = mujoco.mjtCatBit.mjCAT_STATIC.value | mujoco.mjtCatBit.mjCAT_DYNAMIC.value
        mujoco.mjv_updateScene(self._model, data, self._opt, None, self._cam, catmask, self._scene)
        # The model's near plane scales with the scene's extent (1.4 cm for a 3 m table, more for a large
        # floor): cap it so that close views of the hand's surroundings are not clipped.
        m = self._model
        near = min(float(m.vis.map.znear * m.stat.extent), _MAX_NEAR)
        far = float(m.vis.map.zfar * m.stat.extent)
        for glcam in self._scene.camera:
            k = near / glcam.frustum_near  # the frustum's sides are given at the near plane
            glcam.frustum_bottom *= k
            glcam.frustum_top *= k
            glcam.frustum_center *= k
            glcam.frustum_width *= k
            glcam.frustum_near = near
        mujoco.mjr_render(self._rect, self._scene, self._mjr)
        mujoco.mjr_readPixels(None, self._buf, self._rect, self._mjr)
        # Reversed z: buffer 1 at the near plane, 0 at the far plane (and where nothing was drawn).
        x = np.flipud(self._buf).astype(np.float64)  # GL rows run bottom-up
        z = far * near / ((far - near) * x + near)
        return np.where(x > 0, z, 0.0).astype(np.float32)

    def close(self) -> None:
        if self._mjr is not None and self._ctx is not None:
            self._ctx.make_current()
            self._mjr.free()
        self._mjr = None
        if self._ctx is not None:
            self._ctx.free()
        self._ctx = None


def _probe_gl(backend: str) -> str | None:
    """Whether ``backend`` renders correct depth in this process (cached): None if so, else the reason.

    A broken EGL/OSMesa may import fine and fail only when a context is created or may render nonsense,
    so the probe renders a box at a known depth.
    """
    if backend in _GL_STATUS:
        return _GL_STATUS[backend]
    prev_platform, had_opengl = os.environ.get("PYOPENGL_PLATFORM"), "OpenGL" in sys.modules
    cam = Camera.from_fov(16, 12, 60.0)
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[1.0, 1.0, 0.01], pos=[0.0, 0.0, -0.01])
    add_camera(spec, "probe", cam)
    reason: str | None = None
    r = None
    try:
        model = spec.compile()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)  # the placeholder pose: 1 m above the box top, looking down
        r = _GLDepth(model, cam, 0, backend)
        depth = r.render(data, np.eye(3), np.zeros(3))
        if not abs(float(depth[6, 8]) - 1.0) < 2e-4:  # also rejects a coarse fixed-point depth buffer
            reason = f"probe rendered depth {float(depth[6, 8]):.4f} m where 1 m was expected"
    except Exception as exc:  # any failure (ImportError, RuntimeError, mujoco.FatalError, ...) disqualifies
        reason = f"{type(exc).__name__}: {exc}"
    finally:
        if r is not None:
            r.close()
    if reason is not None:
        _forget_pyopengl(prev_platform, had_opengl)
    _GL_STATUS[backend] = reason
    return reason


_LOGGED: set[str] = set()


class DepthSensor:
    """A simulated depth camera for a MuJoCo model: clean rendering plus :func:`apply_noise`.

    Parameters
    ----------
    model : mujoco.MjModel
        Must contain a fixed camera ``camera_name`` (see :func:`add_camera`). The sensor writes that
        camera's ``cam_fovy``, ``cam_pos`` and ``cam_quat`` (visual parameters, not physics).
    camera : Camera
        Intrinsics of the produced image. The GL backends need square pixels and a centred principal
        point (see :func:`camera_fovy_deg`); ray casting takes any pinhole camera.
    backend : {"auto", "egl", "osmesa", "raycast"}
        ``"auto"`` takes the first of egl, osmesa, raycast that works here (``.backend`` says which);
        naming a GL backend that fails raises RuntimeError.
    noise : KinectNoise
        Noise applied by :meth:`render` when ``noisy``.
    camera_name : str
        Name of the model camera to drive.
    seed : int
        Seed of the sensor's own random stream, used when :meth:`render` gets no ``rng``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: Camera = KINECT_V1,
        backend: str = "auto",
        noise: KinectNoise = DEFAULT_NOISE,
        camera_name: str = "kinect",
        *,
        seed: int = 0,
    ) -> None:
        if backend not in ("auto", *BACKENDS):
            raise InputError(f"backend must be one of auto, {', '.join(BACKENDS)}; got {backend!r}")
        if not isinstance(noise, KinectNoise):
            raise InputError(f"noise must be a KinectNoise, got {type(noise).__name__}")
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name)
        if cam_id < 0:
            raise InputError(f"the model has no camera named {camera_name!r}; add one with add_camera()")
        if model.cam_mode[cam_id] != mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
            raise InputError(f"camera {camera_name!r} must have mode 'fixed' so that its pose can be set")
        if model.cam_projection[cam_id] != 0 or np.any(model.cam_sensorsize[cam_id] != 0):
            raise InputError(f"camera {camera_name!r} must be a perspective fovy camera (no sensorsize)")
        self.model = model
        self.camera = camera
        self.noise = noise
        self.camera_name = camera_name
        self._cam_id = cam_id
        self._rng = np.random.default_rng(seed)
        self._impl: _GLDepth | _RaycastDepth | None = None
        self._impl, skipped = self._open(backend)
        if self._impl.name not in _LOGGED:  # once per process and backend
            _LOGGED.add(self._impl.name)
            why = f" ({'; '.join(skipped)})" if skipped else ""
            log.info("depth sensor backend: %s%s", self._impl.name, why)

    def _open(self, backend: str) -> tuple[_GLDepth | _RaycastDepth, list[str]]:
        """The first working backend of the requested order, and why the ones before it were skipped."""
        order = BACKENDS if backend == "auto" else (backend,)
        skipped: list[str] = []
        for name in order:
            if name == "raycast":
                return _RaycastDepth(self.model, self.camera), skipped
            if not _fovy_representable(self.camera):
                reason: str | None = "the camera is not a square-pixel centred fovy camera"
            else:
                reason = _probe_gl(name)
            if reason is None:
                try:
                    return _GLDepth(self.model, self.camera, self._cam_id, name), skipped
                except Exception as exc:
                    reason = f"{type(exc).__name__}: {exc}"
            if backend != "auto":
                raise RuntimeError(f"depth backend {name!r} is unavailable: {reason}")
            skipped.append(f"{name}: {reason}")
        raise AssertionError("unreachable: raycast always works")

    @property
    def backend(self) -> str:
        """The backend in use: ``"egl"``, ``"osmesa"`` or ``"raycast"``."""
        if self._impl is None:
            raise RuntimeError("the sensor is closed")
        return self._impl.name

    def set_pose(self, data: mujoco.MjData, T_world_cam: np.ndarray) -> None:
        """Move the model camera to ``T_world_cam`` (4x4, optical frame) without touching the physics state.

        Writes ``model.cam_pos/cam_quat`` (relative to the camera's parent body, so later ``mj_forward``
        calls keep the pose) and ``data.cam_xpos/cam_xmat`` (what the renderer reads), nothing else.
        """
        R, t = _check_pose(T_world_cam)
        self._set_pose(data, R, t)

    def _set_pose(self, data: mujoco.MjData, R: np.ndarray, t: np.ndarray) -> None:
        R_mj = R @ _CV_TO_MJ
        body = self.model.cam_bodyid[self._cam_id]
        Rb, pb = data.xmat[body].reshape(3, 3), data.xpos[body]
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (Rb.T @ R_mj).ravel())
        self.model.cam_pos[self._cam_id] = Rb.T @ (t - pb)
        self.model.cam_quat[self._cam_id] = quat
        data.cam_xpos[self._cam_id] = t
        data.cam_xmat[self._cam_id] = R_mj.ravel()

    def render(
        self,
        data: mujoco.MjData,
        T_world_cam: np.ndarray,
        rng: np.random.Generator | int | None = None,
        noisy: bool = True,
    ) -> np.ndarray:
        """The depth image seen from ``T_world_cam`` with the hand hidden.

        Parameters
        ----------
        data : mujoco.MjData
            State to view; geom poses are read as they are (call ``mj_forward`` after changing ``qpos``).
            Only the camera's ``cam_xpos/cam_xmat`` are written; qpos, qvel and the rest stay unchanged.
        T_world_cam : (4, 4) array
            Camera pose, optical frame (x right, y down, z forward) to world, metres.
        rng : numpy Generator or int seed, optional
            Noise randomness; default: the sensor's own stream (seeded at construction).
        noisy : bool
            ``False`` returns the clean depth.

        Returns
        -------
        (H, W) float32 array: depth along the optical axis in metres, ``0`` = invalid.
        """
        if self._impl is None:
            raise RuntimeError("the sensor is closed")
        R, t = _check_pose(T_world_cam)
        self._set_pose(data, R, t)
        depth = self._impl.render(data, R, t)
        if not noisy or not self.noise.enabled:
            return depth
        return apply_noise(depth, self.noise, self._rng if rng is None else rng, self.camera)

    def close(self) -> None:
        """Free the GL context (if any). Idempotent."""
        if self._impl is not None:
            self._impl.close()
        self._impl = None

    def __enter__(self) -> DepthSensor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass

    def __repr__(self) -> str:
        state = self._impl.name if self._impl is not None else "closed"
        return f"DepthSensor({self.camera.width}x{self.camera.height}, backend={state}, camera={self.camera_name!r})"
