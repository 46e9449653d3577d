"""Pictures of what the detector found and why it rejected candidates.

:func:`render_overlay` draws on the colour-mapped depth image (near = bright, invalid = black):

* the target's contour polygon (white) and its z_min seed (white cross);
* the best grasp: both finger footprints (``finger_thickness`` x ``finger_width`` rectangles at the approach
  opening, projected from their 3-D corners at the grasp depth) filled green, the closing line and the
  two contacts; other accepted grasps as thin light-green outlines;
* rejected T-beam placements as faint short ticks along their closing direction, coloured by reason, with
  a legend;
* the realignment: an arrow along the new optical axis arriving at the chosen plane point, and its tilt;
* a header: number of grasps, best width/opening/score (or the realignment), total time.

The output is ``(scale * H, scale * W, 3)`` BGR uint8: image pixel ``(u, v)`` (centre at integer
coordinates) maps to ``((u + 0.5) * scale - 0.5, (v + 0.5) * scale - 0.5)``. Small images are upscaled
by an integer factor (:func:`overlay_scale`) so that text and thin lines stay legible.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .camera import Camera
from .errors import InputError
from .gripper import Gripper
from .results import Detection, Grasp

if TYPE_CHECKING:
    from .depth_io import DepthImage
    from .push import Push

__all__ = [
    "BEST_COLOR",
    "REASON_COLORS",
    "colorize_depth",
    "draw_push",
    "finger_footprints",
    "overlay_scale",
    "render_overlay",
    "save_overlay",
]

# BGR colours, chosen to stand out against the grey-blue depth map (COLORMAP_BONE).
BEST_COLOR = (0, 255, 0)
OTHER_COLOR = (150, 255, 150)
CONTOUR_COLOR = (255, 0, 255)  # magenta: visible on the bright (near) object top
ARROW_COLOR = (255, 255, 0)  # cyan
PUSH_COLOR = (0, 165, 255)  # orange: the stroke of a push
REASON_COLORS: dict[str, tuple[int, int, int]] = {
    "too_wide": (0, 140, 255),  # orange
    "collision": (0, 0, 255),  # red
    "too_shallow": (0, 230, 255),  # yellow
    "no_antipodal": (255, 160, 60),  # light blue
    "too_tilted": (180, 105, 255),  # pink
    "sloped": (60, 200, 120),  # green
}
_UNKNOWN_REASON = (200, 200, 200)
_SHIFT = 4  # sub-pixel bits for cv2 drawing
_ONE = 1 << _SHIFT
_TARGET_SIZE = 640  # upscale until the longer side reaches about this many pixels
_MAX_SCALE = 8


def overlay_scale(width: int, height: int) -> int:
    """Integer upscale factor for an image of ``width`` x ``height`` pixels (1 for 640 px and larger)."""
    return int(min(_MAX_SCALE, max(1, math.ceil(_TARGET_SIZE / max(width, height, 1)))))


def colorize_depth(depth: np.ndarray, scale: int = 1, roi: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Colour-map a depth image: BGR uint8 ``(scale * H, scale * W, 3)``.

    The valid depths (finite, > 0, metres) are stretched between their 0.5th and 99.5th percentiles, taken
    inside ``roi`` ``(x0, y0, x1, y1)`` when given (so that a near robot arm outside the workspace does not
    wash out the table): a few outliers cannot dominate, yet an object covering 1 % of the image still
    gets the bright end. Near is bright, far is dark, invalid pixels are black.
    """
    z = np.asarray(depth, dtype=np.float32)
    if z.ndim == 3 and z.shape[2] == 1:
        z = z[..., 0]
    if z.ndim != 2 or z.size == 0:
        raise InputError(f"depth must be an HxW array, got shape {z.shape}")
    valid = np.isfinite(z) & (z > 0)
    img = np.zeros((*z.shape, 3), np.uint8)
    region = valid
    if roi is not None:
        region = np.zeros_like(valid)
        x0, y0, x1, y1 = roi
        region[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = True
        region &= valid
        if not region.any():
            region = valid
    if region.any():
        lo, hi = np.percentile(z[region], [0.5, 99.5])
        span = max(float(hi - lo), 1e-3)  # a flat scene still gets a defined mapping
        g = np.clip((hi - np.where(valid, z, hi)) / span, 0.0, 1.0)
        # Keep the darkest valid value above black so that invalid pixels remain distinguishable.
        g8 = (40 + 215 * g).astype(np.uint8)
        img = cv2.applyColorMap(g8, cv2.COLORMAP_BONE)
        img[~valid] = 0
    if scale > 1:
        # uint8 in, uint8 out (OpenCV's stubs type the result as any numeric array)
        img = np.asarray(
            cv2.resize(img, (z.shape[1] * scale, z.shape[0] * scale), interpolation=cv2.INTER_NEAREST), np.uint8
        )
    return img


def finger_footprints(grasp: Grasp, gripper: Gripper) -> np.ndarray:
    """3-D corners ``(2, 4, 3)`` (camera frame, metres) of the two finger footprints at the grasp depth.

    Each finger spans ``finger_thickness`` along the closing axis outward from its inner pad face at
    ``opening / 2`` from ``grasp.position``, and ``finger_width`` along the jaw axis, centred.
    """
    c, j = grasp.rotation[:, 0], grasp.rotation[:, 1]
    inner = grasp.opening / 2.0
    half_w = gripper.finger_width / 2.0
    out = np.empty((2, 4, 3))
    for i, side in enumerate((-1.0, 1.0)):
        a = grasp.position + side * inner * c
        b = grasp.position + side * (inner + gripper.finger_thickness) * c
        out[i] = [a - half_w * j, b - half_w * j, b + half_w * j, a + half_w * j]
    return out


# ------------------------------------------------------------------------------------------------ drawing
def _thick(s: int) -> int:
    """Line thickness (output pixels) of contours and ticks at upscale ``s``: 2 px, growing slowly."""
    return max(2, (s + 2) // 2)


def _to_out(px: np.ndarray, s: int) -> np.ndarray:
    """Image pixel coordinates ``(..., 2)`` -> fixed-point output coordinates for cv2 (``_SHIFT`` bits)."""
    q = (np.asarray(px, dtype=np.float64) + 0.5) * s - 0.5
    return np.round(q * _ONE).astype(np.int32)


def _project(camera: Camera, pts: np.ndarray) -> np.ndarray | None:
    """Pixels ``(..., 2)`` of 3-D points, or ``None`` if any lies behind (or almost at) the camera."""
    pts = np.asarray(pts, dtype=np.float64)
    if not np.all(pts[..., 2] > 1e-3):
        return None
    return camera.project(pts)


def _text(
    img: np.ndarray,
    lines: list[str],
    org: tuple[int, int],
    fs: float,
    colors: list[tuple[int, int, int]],
    anchor_bottom: bool = False,
) -> None:
    """Lines of text on a translucent dark box whose top-left (or bottom-left) corner is ``org``."""
    th = max(1, round(fs * 2))
    sizes = [cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, fs, th) for t in lines]
    lh = max(sz[0][1] + sz[1] for sz in sizes) + max(2, round(4 * fs))
    w = max(sz[0][0] for sz in sizes) + round(12 * fs)
    h = lh * len(lines) + round(6 * fs)
    x0, y0 = org
    if anchor_bottom:
        y0 -= h
    x0 = max(0, min(x0, img.shape[1] - 1))
    y0 = max(0, min(y0, img.shape[0] - 1))
    x1, y1 = min(img.shape[1], x0 + w), min(img.shape[0], y0 + h)
    img[y0:y1, x0:x1] = (img[y0:y1, x0:x1] * 0.15).astype(np.uint8)
    for k, (t, col) in enumerate(zip(lines, colors, strict=True)):
        y = y0 + (k + 1) * lh - sizes[k][1] // 2
        cv2.putText(img, t, (x0 + round(6 * fs), y), cv2.FONT_HERSHEY_SIMPLEX, fs, col, th, cv2.LINE_AA)


def _draw_rejections(img: np.ndarray, det: Detection, s: int) -> None:
    if not det.rejections:
        return
    layer = img.copy()
    half = 6.0 / s  # tick half-length in image pixels: 6 output pixels at any scale
    for r in det.rejections:
        d = np.array([math.cos(r.angle), math.sin(r.angle)]) * half
        p = np.asarray(r.pixel, dtype=np.float64)
        a, b = _to_out(p - d, s), _to_out(p + d, s)
        col = REASON_COLORS.get(r.reason, _UNKNOWN_REASON)
        cv2.line(layer, tuple(a), tuple(b), col, _thick(s), cv2.LINE_AA, _SHIFT)
    cv2.addWeighted(layer, 0.55, img, 0.45, 0.0, dst=img)  # faint: they are diagnostics, not results


def _draw_grasp(img: np.ndarray, g: Grasp, camera: Camera, gripper: Gripper, s: int, best: bool) -> None:
    feet = _project(camera, finger_footprints(g, gripper))
    if feet is None:
        return
    col = BEST_COLOR if best else OTHER_COLOR
    polys = [_to_out(f, s) for f in feet]
    if best:
        for p in polys:
            cv2.fillPoly(img, [p], col, cv2.LINE_AA, _SHIFT)
            cv2.polylines(img, [p], True, (0, 0, 0), 1, cv2.LINE_AA, _SHIFT)
        # Closing line between the inner pad faces' centres, and the two contacts on the object.
        inner = _project(camera, _inner_faces(g))
        if inner is not None:
            a, b = _to_out(inner, s)
            cv2.line(img, tuple(a), tuple(b), col, max(1, s), cv2.LINE_AA, _SHIFT)
        contacts = _project(camera, g.contacts)
        if contacts is not None:
            for c in _to_out(contacts, s):
                cv2.circle(img, tuple(c), max(2, s + 1) * _ONE, (255, 255, 255), -1, cv2.LINE_AA, _SHIFT)
    else:
        cv2.polylines(img, polys, True, col, 1, cv2.LINE_AA, _SHIFT)
        c = _project(camera, _inner_faces(g))
        if c is not None:
            a, b = _to_out(c, s)
            cv2.line(img, tuple(a), tuple(b), col, 1, cv2.LINE_AA, _SHIFT)


def _inner_faces(g: Grasp) -> np.ndarray:
    """Centres ``(2, 3)`` of the two inner pad faces at the approach opening (camera frame, metres)."""
    c = g.rotation[:, 0] * (g.opening / 2.0)
    return np.stack([g.position - c, g.position + c])


def _draw_realignment(img: np.ndarray, det: Detection, camera: Camera, s: int, fs: float) -> None:
    r = det.realignment
    if r is None:
        return
    p = np.asarray(r.plane.point, dtype=np.float64)
    axis = np.asarray(r.camera_pose, dtype=np.float64)[:3, 2]  # new optical axis, = -plane normal
    # The arrow arrives at the plane point along the new optical axis, from 8 cm before it.
    tail = p - 0.08 * axis
    uv = _project(camera, np.stack([tail, p]))
    if uv is None:
        return
    a, b = _arrow(img, uv, s, ARROW_COLOR, 12.0)
    cv2.circle(img, tuple(b), max(3, 2 * s) * _ONE, ARROW_COLOR, 1, cv2.LINE_AA, _SHIFT)
    ox, oy = (a >> _SHIFT).tolist()
    _text(img, [f"tilt {r.tilt_deg:.0f} deg"], (ox + 6, oy + 6), fs, [ARROW_COLOR])


def _arrow(
    img: np.ndarray, uv: np.ndarray, s: int, color: tuple[int, int, int], head_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """An arrow from pixel ``uv[0]`` to ``uv[1]`` outlined in black, its head about ``head_px`` output pixels
    (times ``s``) long; returns both ends in fixed-point output coordinates."""
    a, b = _to_out(uv, s)
    length = float(np.hypot(*(uv[1] - uv[0]))) * s
    tip = 0.25 if length < 1 else min(0.35, head_px * s / length)
    cv2.arrowedLine(img, tuple(a), tuple(b), (0, 0, 0), max(3, s) + 2, cv2.LINE_AA, _SHIFT, tip)
    cv2.arrowedLine(img, tuple(a), tuple(b), color, max(3, s), cv2.LINE_AA, _SHIFT, tip)
    return a, b


def draw_push(img: np.ndarray, start: np.ndarray, end: np.ndarray, camera: Camera, scale: int = 1) -> None:
    """Draw a push's stroke (camera-frame ``start`` -> ``end``, m) as an arrow on an overlay ``img`` rendered at
    ``scale``, in place; nothing if a point lies behind the camera."""
    uv = _project(camera, np.stack([np.asarray(start, float), np.asarray(end, float)]))
    if uv is None:
        return
    a, _ = _arrow(img, uv, scale, PUSH_COLOR, 14.0)
    ox, oy = (a >> _SHIFT).tolist()
    _text(img, ["push"], (ox + 6, oy + 6), 0.45 * scale, [PUSH_COLOR])


def _header(det: Detection, gripper: Gripper) -> list[str]:
    n = len(det.grasps)
    if det.target is None:
        head = "no object above the support plane"
    elif det.best is not None:
        b = det.best
        head = (
            f"{n} grasp{'s' if n != 1 else ''} | best width {b.width * 1e3:.1f} mm, opening "
            f"{b.opening * 1e3:.0f}/{gripper.max_opening * 1e3:.0f} mm, score {b.score:.2f}"
        )
        if det.realignment is not None and det.realignment.slab_first:
            head += f" | slab first: realign tilt {det.realignment.tilt_deg:.1f} deg"
    elif det.realignment is not None:
        edge = ", a raised edge" if det.realignment.raised_edge else ""
        head = f"0 grasps | realign: tilt {det.realignment.tilt_deg:.1f} deg{edge}"
    else:
        head = "0 grasps | no plane to realign to"
    total = det.timing_ms.get("total")
    tail = f"{len(det.rejections)} rejected"
    ws = det.workspace
    if ws is not None and ws.get("source") == "auto":
        tail += f" | workspace auto: {len(ws.get('walls', []))} walls, {ws.get('excluded_regions', 0)} excluded"
    if total is not None:
        tail += f" | {total:.0f} ms"
    return [head, tail]


def _draw_workspace(img: np.ndarray, det: Detection, s: int) -> None:
    """An automatic workspace: outside dimmed, its outline in the ROI's colour."""
    m = det.workspace_mask
    if m is None or m.shape != (det.height, det.width):
        return
    m8 = m.view(np.uint8) if m.dtype == bool else (m != 0).view(np.uint8)
    big = cv2.resize(m8, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST) if s > 1 else m8
    out = big == 0
    img[out] = (img[out] * 0.45).astype(np.uint8)
    cnts, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(img, cnts, -1, (0, 200, 255), 1, cv2.LINE_AA)


def render_overlay(
    depth: np.ndarray,
    detection: Detection,
    camera: Camera | None = None,
    gripper: Gripper | None = None,
    *,
    roi: tuple[int, int, int, int] | None = None,
    scale: int | None = None,
    push: Push | None = None,
) -> np.ndarray:
    """Draw ``detection`` on the colour-mapped ``depth`` (see the module docstring).

    Args:
        depth: ``(H, W)`` metres, 0/NaN/inf invalid; the image the detection ran on.
        detection: the result of ``detect``/``realign`` for this image (target, grasps, contour may be
            ``None``/empty).
        camera: intrinsics used to project the fingers and the realignment arrow (default: a 57 deg
            horizontal field of view, Kinect v1, for the image size).
        gripper: finger geometry (default: Robotiq 2F-85).
        roi: ``(x0, y0, x1, y1)`` workspace rectangle to outline, pixels, inclusive-exclusive.
        scale: integer upscale factor (default :func:`overlay_scale`).
        push: a planned push (:func:`graspalign.push.plan_push`, same camera frame) to draw as an arrow.
    Returns:
        BGR uint8 ``(scale * H, scale * W, 3)``.
    Raises:
        InputError: the depth size differs from the detection's or the camera's, or ``scale < 1``.
    """
    z = np.asarray(depth)
    if z.ndim == 3 and z.shape[2] == 1:
        z = z[..., 0]
    if z.ndim != 2 or z.shape != (detection.height, detection.width):
        raise InputError(
            f"depth of shape {z.shape} does not match the detection's {detection.width}x{detection.height} image"
        )
    h, w = z.shape
    cam = camera or Camera.from_fov(w, h, 57.0)
    if (cam.width, cam.height) != (w, h):
        raise InputError(f"camera is {cam.width}x{cam.height} but the image is {w}x{h}")
    grip = gripper or Gripper()
    s = overlay_scale(w, h) if scale is None else int(scale)
    if s < 1:
        raise InputError(f"overlay scale must be a positive integer, got {scale}")
    img = colorize_depth(z, s, roi)
    fs = float(np.clip(w * s / 1400.0, 0.4, 1.2))

    if roi is not None:
        x0, y0, x1, y1 = roi
        cv2.rectangle(img, (x0 * s, y0 * s), (x1 * s - 1, y1 * s - 1), (0, 200, 255), 1, cv2.LINE_AA)
    _draw_workspace(img, detection, s)
    _draw_rejections(img, detection, s)
    if detection.contour is not None and len(detection.contour) >= 2:
        cv2.polylines(img, [_to_out(detection.contour, s)], True, CONTOUR_COLOR, _thick(s), cv2.LINE_AA, _SHIFT)
    if detection.target is not None:
        c = _to_out(np.asarray(detection.target.pixel, dtype=np.float64), s)
        arm = (4 * s + 2) * _ONE
        for d in ((arm, 0), (0, arm)):
            cv2.line(
                img,
                (c[0] - d[0], c[1] - d[1]),
                (c[0] + d[0], c[1] + d[1]),
                CONTOUR_COLOR,
                _thick(s),
                cv2.LINE_AA,
                _SHIFT,
            )
    for g in detection.grasps[1:][::-1]:
        _draw_grasp(img, g, cam, grip, s, best=False)
    if detection.best is not None:
        _draw_grasp(img, detection.best, cam, grip, s, best=True)
    _draw_realignment(img, detection, cam, s, fs)
    if push is not None:
        draw_push(img, push.start, push.end, cam, s)

    head = _header(detection, grip)
    _text(img, head, (0, 0), fs, [(255, 255, 255), (200, 200, 200)])
    reasons = [r for r in REASON_COLORS if r != "too_tilted"]
    if any(r.reason == "too_tilted" for r in detection.rejections):
        reasons.append("too_tilted")
    _text(
        img,
        ["rejected:", *reasons],
        (0, img.shape[0]),
        fs * 0.85,
        [(200, 200, 200)] + [REASON_COLORS[r] for r in reasons],
        anchor_bottom=True,
    )
    return img


def save_overlay(
    path: str | os.PathLike[str],
    depth: np.ndarray | DepthImage,
    detection: Detection,
    camera: Camera | None = None,
    gripper: Gripper | None = None,
    *,
    roi: tuple[int, int, int, int] | None = None,
    scale: int | None = None,
    protect: Iterable[str | os.PathLike[str]] = (),
    push: Push | None = None,
) -> Path:
    """Render the overlay (:func:`render_overlay`) and write it atomically; the extension picks the format.

    ``depth`` may be the :class:`~graspalign.depth_io.DepthImage` that ``load_depth`` returned: its file is then
    never overwritten, like every file in ``protect`` (also through a symlink or a hard link).

    Raises:
        InputError: as :func:`render_overlay`, an extension OpenCV cannot encode, or ``path`` is an input
            (the DepthImage's file or one in ``protect``), refused before anything is written.
        OSError: the directory cannot be created or written.
    """
    from .depth_io import DepthImage
    from .fileio import atomic_write_image, check_not_input

    protect = tuple(protect)
    if isinstance(depth, DepthImage):
        protect, depth = (*protect, depth.path), depth.depth
    check_not_input(path, protect)  # before rendering
    img = render_overlay(depth, detection, camera, gripper, roi=roi, scale=scale, push=push)
    return atomic_write_image(path, img, protect=protect)
