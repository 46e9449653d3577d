"""Depth validation and hole filling: the view every pipeline step reads (paper Fig. 1, before the target).

A depth input becomes float32 ``(H, W)`` metres along the optical axis with ``0`` for every invalid pixel
(NaN, inf, negative, ``>= MAX_DEPTH``); small holes are then filled with the farthest valid depth around
them (a structured-light sensor's shadows lie on the background side of an edge), and the image may be
downsampled as the paper did.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import cv2
import numpy as np

from ._native import dispatch
from .camera import Camera
from .errors import InputError
from .target import workspace_mask

__all__ = ["MAX_DEPTH", "check_depth", "clean_depth", "downsample", "fill_holes", "prepare_depth", "prepare_view"]

MAX_DEPTH = 100.0  # m: larger values are invalid pixels (e.g. a wrong depth scale turning mm into m x 1000)
# The largest float32 below MAX_DEPTH: OpenCV's THRESH_TOZERO_INV zeroes values above its threshold, and
# ``z > _BELOW_MAX_DEPTH`` is ``z >= MAX_DEPTH`` for float32 z.
_BELOW_MAX_DEPTH = float(np.nextafter(np.float32(MAX_DEPTH), np.float32(0.0)))


def prepare_depth(depth: np.ndarray, camera: Camera | None = None) -> np.ndarray:
    """Validate a depth image and return it as float32 ``(H, W)`` metres with 0 for every invalid pixel.

    Accepts ``(H, W)`` or ``(H, W, 1)`` of any real dtype; NaN, inf, negative values and values beyond
    ``MAX_DEPTH`` (100 m) become 0.
    Raises:
        InputError: wrong shape, non-numeric dtype, size mismatch with ``camera``, no valid pixel.
    """
    return clean_depth(check_depth(depth, camera))[0]


def check_depth(depth: np.ndarray, camera: Camera | None) -> np.ndarray:
    """The 2-D real array of a depth input, or :class:`InputError` (see :func:`prepare_depth`)."""
    try:
        d = np.asarray(depth)
    except (ValueError, TypeError) as exc:
        raise InputError(f"depth is not an array: {exc}") from None
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise InputError(f"depth must be an HxW (or HxWx1) array, got shape {d.shape}")
    if d.shape[0] < 2 or d.shape[1] < 2:
        raise InputError(f"depth image {d.shape[1]}x{d.shape[0]} is too small")
    if d.dtype.kind not in "fiu" or d.dtype.kind == "b":
        raise InputError(f"depth must be a real numeric array, got dtype {d.dtype}")
    if camera is not None and d.shape != (camera.height, camera.width):
        raise InputError(f"depth image is {d.shape[1]}x{d.shape[0]} but the camera is {camera.width}x{camera.height}")
    return d


_F32 = np.dtype(np.float32)  # compared by identity (numpy's native dtypes are singletons)


class Cleaned(NamedTuple):
    """A :func:`prepare_depth` image and whether its holes are filled (as :func:`fill_holes` with the radius
    asked for fills them; with radius 0: whether it has none)."""

    depth: np.ndarray
    filled: bool


def _clean_numpy(*, depth: np.ndarray, fill_radius: int) -> Cleaned:
    d = depth
    with np.errstate(invalid="ignore", over="ignore"):
        # Validity is judged on the float32 value (a float64 just below MAX_DEPTH may round up to it).
        z = d if d.dtype == np.float32 and d.flags.c_contiguous else np.ascontiguousarray(d, dtype=np.float32)
    # Zero every pixel that is not in (0, MAX_DEPTH) with three in-place OpenCV passes instead of numpy's
    # masks and boolean assignment. The first pass also makes the copy when the input is already float32.
    z = cv2.threshold(z, _BELOW_MAX_DEPTH, 0.0, cv2.THRESH_TOZERO_INV, dst=None if z is d else z)[1]  # >= MAX, +inf
    cv2.patchNaNs(z, 0.0)  # before the next pass: OpenCV's comparisons do not treat NaN consistently
    cv2.threshold(z, 0.0, 0.0, cv2.THRESH_TOZERO, dst=z)  # negative, -inf, -0.0 -> +0.0
    if not z.max() > 0:  # z >= 0 and NaN-free here, so the max is the cheapest test
        raise InputError("depth image has no valid pixel (all zero, NaN, inf or negative)")
    if fill_radius > 0:
        return Cleaned(fill_holes(z, fill_radius), True)
    return Cleaned(z, bool(z.min() > 0))


def _clean_c(ext: Any, *, depth: np.ndarray, fill_radius: int) -> Cleaned | None:
    """depthprep.c ``clean``: one pass instead of three (keep 0 < z < MAX_DEPTH in float32 comparisons, false
    for NaN, else +0.0), filling the holes in the same call while they are few (see _C_FILL_MAX_VISITS)."""
    d = depth
    if not (d.ndim == 2 and type(fill_radius) is int):
        return None
    if d.dtype is _F32 and d.flags.c_contiguous:  # the usual input: no conversion (and no errstate to enter)
        z = d
    else:
        with np.errstate(invalid="ignore", over="ignore"):
            z = np.ascontiguousarray(d, dtype=np.float32)
    out = np.empty(z.shape, np.float32) if z is d else z
    h, w = z.shape
    r = max(0, fill_radius)
    max_holes = int(_C_FILL_MAX_VISITS * z.size) // (2 * r + 1) ** 2 if r else 0
    valid, holes, filled = ext.clean(z, out, h, w, r, max_holes)
    if not valid:
        raise InputError("depth image has no valid pixel (all zero, NaN, inf or negative)")
    if r > 0 and holes and not filled:  # too many holes for the kernel's filler: OpenCV's dilation
        return Cleaned(fill_holes(out, r), True)
    return Cleaned(out, bool(r > 0 or not holes))


# prepare_depth's validation of a checked depth array, with the holes filled within fill_radius pixels.
_clean = dispatch("depthprep.clean", _clean_numpy, _clean_c)


def clean_depth(d: np.ndarray, fill_radius: int = 0) -> Cleaned:
    """:func:`prepare_depth` of a checked 2-D real array (:func:`check_depth`) with its holes filled as
    :func:`fill_holes` with ``fill_radius`` fills them, and whether they are filled (radius 0: whether there is
    none; the caller fills them later, e.g. after downsampling)."""
    return _clean(depth=d, fill_radius=fill_radius)


# The C hole filler visits (2 r + 1)^2 pixels per hole; OpenCV's dilation is cheaper beyond this many
# window visits per image pixel (it is separable and vectorised).
_C_FILL_MAX_VISITS = 2.0


def fill_holes(z: np.ndarray, radius: int) -> np.ndarray:
    """Fill each invalid (0) pixel of a :func:`prepare_depth` image (>= 0, no NaN) with the largest depth
    within ``radius`` pixels (m); returns ``z`` itself when nothing is to be filled, else a new array."""
    if radius <= 0 or z.min() > 0:  # z >= 0, so a positive minimum means no hole
        return z
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    out = cv2.dilate(z, k)  # max over the window: invalid (0) never wins against a valid depth
    # Put the valid pixels back into the (fresh) dilation: OpenCV's masked copy (a uint8 view of the bool
    # mask) is several times faster than numpy's boolean assignment or copyto(where=).
    cv2.copyTo(z, (z != 0).view(np.uint8), out)
    return out


def downsample(
    z: np.ndarray, allowed: np.ndarray | None, camera: Camera, f: float
) -> tuple[np.ndarray, np.ndarray | None, Camera]:
    """Depth ``z`` and the allowed-pixel mask (``None``: every pixel) scaled by ``f`` in (0, 1) with
    nearest-neighbour sampling (no depth is invented across an edge), and the scaled camera."""
    cam = camera.scaled(f)
    z = cv2.resize(z, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
    if allowed is not None:
        allowed = cv2.resize(allowed.astype(np.uint8), (cam.width, cam.height), interpolation=cv2.INTER_NEAREST).astype(
            bool
        )
    return z, allowed, cam


def prepare_view(
    depth: np.ndarray,
    camera: Camera,
    roi: tuple[int, int, int, int] | None,
    mask: np.ndarray | None,
    fill_radius: int,
    scale: float,
    seed_px: tuple[int, int] | None,
) -> tuple[np.ndarray, np.ndarray | None, Camera, tuple[int, int] | None]:
    """The view the detector works on: validated depth, its holes filled within ``fill_radius`` px, scaled by
    ``scale`` in (0, 1]; the workspace of ``roi`` ``(x0, y0, x1, y1)`` and ``mask`` (``None`` when neither is
    given: every pixel, which the kernels read without an all-true image), the camera and ``seed_px``
    ``(u, v)`` at that scale.

    Raises:
        InputError: a bad depth image (:func:`prepare_depth`), ROI or mask, or ``scale`` outside (0, 1].
    """
    # At full resolution the C kernel fills the holes while it validates (else fill_holes after resizing).
    full = type(scale) in (int, float) and scale == 1.0 and type(fill_radius) is int
    z, filled = _clean(depth=check_depth(depth, camera), fill_radius=fill_radius if full else 0)  # clean_depth
    allowed = None if roi is None and mask is None else workspace_mask(z.shape, roi, mask)
    f = float(scale)
    if not (0.0 < f <= 1.0):
        raise InputError(f"downsample must be in (0, 1], got {f}")
    cam = camera
    if f < 1.0:
        z, allowed, cam = downsample(z, allowed, camera, f)
        if seed_px is not None:
            seed_px = (round((seed_px[0] + 0.5) * f - 0.5), round((seed_px[1] + 0.5) * f - 0.5))
    if not filled:
        z = fill_holes(z, fill_radius)
    return z, allowed, cam, seed_px
