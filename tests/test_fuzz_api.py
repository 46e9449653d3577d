"""Property-based fuzzing of the public API: ``detect``, ``realign``, ``realign_detection``, ``Camera(...)``,
``Gripper(...)`` (the file loaders are fuzzed in ``test_fuzz_files.py``).

The contract under test: every call either returns a result that satisfies the documented invariants, or
raises :class:`graspalign.errors.InputError` whose message names the problem. Nothing else: no other
exception, no warning (warnings are escalated to errors around every call), no call longer than a time
bound (SIGALRM). Whether an input is valid is decided here from the documented contract (shapes, dtypes,
the camera's size, positive focal lengths, ...), never from the code under test, so a valid input that is
refused fails too. The inputs are built from a seed drawn by hypothesis: table planes (tilted or not)
carrying boxes of metric size seen by a pinhole camera, then corrupted (holes of NaN/inf/negative/zero,
noise, tiny or huge scale, constant or random images) and cast to float16..int32, bool, object or complex.

Examples: the ``graspalign-ci`` profile is derandomised (no database) with ``max_examples`` per test set
below (about 4000 in this file, 2700 in test_fuzz_files.py); ``GRASPALIGN_FUZZ=deep`` switches to the
``graspalign-deep`` profile: fresh random examples and ten times as many. The regression tests at the end
pin the minimal reproducers that fuzzing found.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from _fuzz import call  # the shared harness (tests/_fuzz.py)
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import graspalign as ga
from graspalign import pipeline
from graspalign.errors import InputError
from graspalign.grasp_search import SHALLOW_PINCH
from graspalign.pipeline import DetectConfig, realign_detection
from graspalign.results import Detection, Grasp, Realignment

# ------------------------------------------------------------------------------------------------ profiles
settings.register_profile(
    "graspalign-ci",
    deadline=None,  # wall-clock deadlines are flaky on a shared machine: _fuzz.time_bound catches hangs instead
    database=None,
    derandomize=True,
    print_blob=True,
    suppress_health_check=(HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much),
)
settings.register_profile("graspalign-deep", parent=settings.get_profile("graspalign-ci"), derandomize=False)
_DEEP = os.environ.get("GRASPALIGN_FUZZ", "") == "deep"
_PROFILE = settings.get_profile("graspalign-deep" if _DEEP else "graspalign-ci")


def fuzz(max_examples: int) -> settings:
    """The file's profile with ``max_examples`` (times 10 under ``GRASPALIGN_FUZZ=deep``)."""
    return settings(_PROFILE, max_examples=max_examples * (10 if _DEEP else 1))


SMALL_BOUND_S = 10.0  # per call on images up to 64x64 (typically < 50 ms; generous for a loaded machine)
LARGE_BOUND_S = 40.0  # per call on 480x640 (typically 50-300 ms)


def assert_names(exc: InputError | None, problems: set[str]) -> None:
    """The call was refused, with a one-line message containing one of the expected ``problems``."""
    assert exc is not None, f"accepted an input with problems {sorted(problems)}"
    msg = str(exc)
    assert msg and "\n" not in msg, f"message is empty or not one line: {msg!r}"
    assert any(p.lower() in msg.lower() for p in problems), f"{msg!r} names none of {sorted(problems)}"


# -------------------------------------------------------------------------------------------- invariants
def _finite(*xs: Any) -> bool:
    return all(np.all(np.isfinite(np.asarray(x, dtype=np.float64))) for x in xs)


def _assert_rotation(r: np.ndarray) -> None:
    assert r.shape == (3, 3) and _finite(r)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-6)
    assert abs(float(np.linalg.det(r)) - 1.0) < 1e-6


def check_grasp(g: Grasp, grip: ga.Gripper, cam: ga.Camera) -> None:
    """The documented grasp conventions (results.Grasp, GUIDE): finite, right-handed rotation whose
    approach points into the scene, contacts ``width`` apart along the closing axis around ``position``,
    ``width <= opening <= max_opening``, depth within the fingers' reach, score in [0, 1]."""
    assert _finite(g.position, g.contacts, g.width, g.opening, g.depth, g.score, g.pixel)
    _assert_rotation(g.rotation)
    assert g.rotation[2, 2] > 0, "approach axis points away from the scene"
    scale = max(1.0, float(np.abs(g.position).max()))
    assert g.contacts.shape == (2, 3)
    np.testing.assert_allclose(g.contacts.mean(axis=0), g.position, atol=1e-6 * scale)
    d = g.contacts[1] - g.contacts[0]
    assert abs(float(np.linalg.norm(d)) - g.width) <= 1e-6 * scale
    assert abs(float(d @ g.rotation[:, 0])) >= 0.999 * float(np.linalg.norm(d)) - 1e-9 * scale
    assert 0.0 < g.width <= g.opening + 1e-9 <= grip.max_opening + 2e-9
    assert grip.min_depth - 1e-9 <= g.depth <= grip.finger_depth + 1e-9
    assert 0.0 <= g.score <= 1.0
    assert -0.5 - 1e-6 <= g.pixel[0] <= cam.width - 0.5 + 1e-6 and -0.5 - 1e-6 <= g.pixel[1] <= cam.height - 0.5 + 1e-6


def check_realignment(r: Realignment) -> None:
    """Rigid pose whose optical axis is ``-plane.normal``; camera-facing unit normal; ``tilt_deg`` is the
    angle between the old optical axis (0, 0, 1) and the new one."""
    pose, plane = r.camera_pose, r.plane
    assert pose.shape == (4, 4) and _finite(pose, plane.normal, plane.point, r.tilt_deg, plane.rms)
    np.testing.assert_array_equal(pose[3], [0.0, 0.0, 0.0, 1.0])
    _assert_rotation(pose[:3, :3])
    assert abs(float(np.linalg.norm(plane.normal)) - 1.0) < 1e-6
    assert float(plane.normal @ plane.point) < 0, "plane normal does not face the camera"
    np.testing.assert_allclose(pose[:3, 2], -plane.normal, atol=1e-6)
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(pose[2, 2])))))
    assert abs(tilt - r.tilt_deg) < 1e-3
    # A raised edge's face is constructed, not fitted (realign.raised_edge): no inliers.
    assert plane.inliers > 0 if not r.raised_edge else (plane.inliers == 0 and plane.rms == 0.0)
    if r.candidates:
        assert r.candidates[0] is plane


def check_detection(
    det: Detection, cam: ga.Camera, grip: ga.Gripper, top_k: int, allowed: np.ndarray | None, rescaled: bool
) -> None:
    """Image size, target inside the workspace and on its pixel's ray, grasps best first, JSON without
    NaN that round-trips."""
    assert isinstance(det, Detection)
    assert (det.width, det.height) == (cam.width, cam.height)
    if det.target is None:
        assert det.grasps == () and det.realignment is None
    else:
        u, v = det.target.pixel
        assert 0 <= u < cam.width and 0 <= v < cam.height
        p = det.target.point
        assert p.shape == (3,) and _finite(p) and p[2] > 0
        assert det.target.surface_pixels >= 0
        if not rescaled:
            if allowed is not None:
                assert allowed[v, u], "target outside the workspace ROI/mask"
            np.testing.assert_allclose(cam.backproject_pixels(u, v, p[2]), p, rtol=1e-6, atol=1e-12)
    assert len(det.grasps) <= top_k
    # Best first (grasp_search.rank_grasps with the default deep_first): deeper grasps before pinches, by score
    pinch = grip.min_depth + SHALLOW_PINCH
    keys = [(g.depth < pinch, -g.score) for g in det.grasps]
    assert keys == sorted(keys)
    for g in det.grasps:
        check_grasp(g, grip, cam)
    if det.realignment is not None:
        check_realignment(det.realignment)
    if det.support_normal is not None:
        assert _finite(det.support_normal) and abs(float(np.linalg.norm(det.support_normal)) - 1.0) < 1e-6
    doc = json.loads(json.dumps(det.to_dict(source="fuzz"), allow_nan=False))
    assert doc["schema"] == "graspalign/detection-v1" and len(doc["grasps"]) == len(det.grasps)


# ------------------------------------------------------------------------------------------- strategies
@dataclass(frozen=True)
class Case:
    """One fuzz input and what the documented contract says about it.

    Attributes:
        depth: the array handed to the API (any shape/dtype).
        camera: the intrinsics handed to the API.
        gripper, roi, mask, config: the other arguments.
        problems: message keywords of every contract violation of this input (empty: valid).
        allowed: bool ``(H, W)`` workspace (ROI and mask) when given and valid, else ``None``.
        recipe: ``(h, w, seed, corruptions)`` that rebuilds the float64 depth with :func:`scene` and
            :func:`corrupt` (for reproducers).
    """

    depth: Any
    camera: ga.Camera
    gripper: ga.Gripper
    roi: tuple[int, int, int, int] | None
    mask: np.ndarray | None
    config: DetectConfig
    problems: frozenset[str]
    allowed: np.ndarray | None
    recipe: tuple[int, int, int, tuple[str, ...]] = (0, 0, 0, ())


def _plane_depth(cam: ga.Camera, normal: np.ndarray, dist: float) -> np.ndarray:
    """Depth ``(H, W)`` of the plane ``normal @ p = dist`` (``dist > 0`` on the optical axis) along each
    pixel's ray; rays parallel to or away from the plane get 0."""
    xs, ys = cam.rays()
    denom = normal[0] * xs[None, :] + normal[1] * ys[:, None] + normal[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(denom > 1e-6, dist / denom, 0.0)
    return z


def scene(rng: np.random.Generator, h: int, w: int) -> tuple[np.ndarray, ga.Camera]:
    """A table (possibly tilted) 0.4-3 m away carrying 0-4 boxes of 1.5-12 cm seen by a pinhole camera whose
    image spans 0.15-0.6 m at the table: the kind of input that reaches the T-beam and collision stages."""
    table = float(rng.choice([0.4, 0.65, 0.65, 1.0, 3.0]))
    span = float(rng.choice([0.15, 0.25, 0.25, 0.4, 0.6]))
    f = max(w, h) * table / span
    fy = f * float(rng.choice([1.0, 1.0, 1.0, 0.8, 1.25]))
    cx = (w - 1) / 2 + float(rng.uniform(-0.3, 0.3)) * (w - 1)
    cy = (h - 1) / 2 + float(rng.uniform(-0.3, 0.3)) * (h - 1)
    cam = ga.Camera(w, h, f, fy, cx, cy)
    tilt = math.radians(float(rng.choice([0.0, 0.0, 5.0, 20.0, 40.0])))
    az = float(rng.uniform(0, 2 * math.pi))
    normal = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)])
    z = _plane_depth(cam, normal, table * normal[2])
    xs, ys = cam.rays()
    for _ in range(int(rng.choice([0, 1, 1, 1, 2, 2, 3, 4]))):
        sx, sy = rng.uniform(0.015, 0.08), rng.uniform(0.015, 0.12)
        top = table - float(rng.uniform(0.01, 0.12))
        c = rng.uniform(-0.3, 0.3, 2) * span
        yaw = float(rng.uniform(0, math.pi))
        px = xs[None, :] * top - c[0]
        py = ys[:, None] * top - c[1]
        inside = (np.abs(px * math.cos(yaw) + py * math.sin(yaw)) <= sx / 2) & (
            np.abs(-px * math.sin(yaw) + py * math.cos(yaw)) <= sy / 2
        )
        z = np.where(inside & ((z <= 0) | (z > top)), top, z)
    sigma = float(rng.choice([0.0, 0.0005, 0.002, 0.01]))
    if sigma:
        z = z + rng.normal(0.0, sigma, z.shape) * (z > 0)
    return z, cam


_MAX_DEPTH = float(getattr(pipeline, "MAX_DEPTH", math.inf))  # documented: farther pixels are invalid
_BAD_VALUES = np.array([0.0, np.nan, np.inf, -np.inf, -0.3, -1e30])


def corrupt(rng: np.random.Generator, z: np.ndarray, kind: str) -> np.ndarray:
    """The scene's depth (float64) with a corruption ``kind`` applied."""
    z = z.copy()
    if kind == "holes":
        bad = rng.random(z.shape) < float(rng.choice([0.01, 0.1, 0.5, 0.95]))
        z[bad] = _BAD_VALUES[rng.integers(0, len(_BAD_VALUES), int(bad.sum()))]
    elif kind == "blob_hole":  # a sensor shadow / specular hole over part of the image
        y0, x0 = rng.integers(0, z.shape[0]), rng.integers(0, z.shape[1])
        z[y0 : y0 + int(rng.integers(1, z.shape[0] + 1)), x0 : x0 + int(rng.integers(1, z.shape[1] + 1))] = float(
            rng.choice(_BAD_VALUES)
        )
    elif kind == "scale":  # tiny or huge units (a depth in km, in nm, or nonsense magnitudes)
        with np.errstate(over="ignore"):
            z = z * float(rng.choice([1e-30, 1e-6, 1e-3, 1e3, 1e6, 1e30, 1e300]))
    elif kind == "constant":
        z[:] = float(rng.choice([0.65, 1e-20, 1e20, 0.0, np.nan, np.inf, -1.0]))
    elif kind == "single":
        z[:] = 0.0
        z[int(rng.integers(0, z.shape[0])), int(rng.integers(0, z.shape[1]))] = 0.7
    elif kind == "random":
        z = rng.uniform(-1.0, 5.0, z.shape)
    elif kind == "spikes":  # a few pixels very near or very far (flying pixels)
        n = max(1, z.size // 50)
        idx = rng.integers(0, z.size, n)
        z.flat[idx] = rng.choice([1e-4, 1e-9, 50.0, 1e9], n)
    return z


def cast(z: np.ndarray, dtype: str) -> np.ndarray:
    """``z`` (float64 metres) as ``dtype``: integers hold whole metres or millimetres' worth of metres."""
    with np.errstate(all="ignore"):
        if dtype in ("uint16", "int32"):
            info = np.iinfo(dtype)
            return np.clip(np.nan_to_num(np.round(z), nan=0, posinf=0, neginf=0), info.min, info.max).astype(dtype)
        if dtype == "object":
            return z.astype(object)
        if dtype == "complex":
            return z.astype(np.complex128)
        if dtype == "bool":
            return z > 0.5
        return z.astype(dtype)


def depth_problems(depth: Any, cam: ga.Camera) -> set[str]:
    """Message keywords of every way ``depth`` breaks the documented contract of ``detect`` for ``cam``:
    ``(H, W)`` or ``(H, W, 1)``, at least 2x2, real numeric dtype (not bool), the camera's size, and some
    pixel finite, positive and below ``pipeline.MAX_DEPTH`` (where defined) as float32 metres."""
    a = np.asarray(depth)
    out = set()
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        return {"shape"}
    if min(a.shape) < 2:
        out.add("too small")
    if a.dtype.kind not in "fiu":
        out.add("dtype")
        return out
    if a.shape != (cam.height, cam.width):
        out.add("camera")
    with np.errstate(all="ignore"):
        z = a.astype(np.float32)
    if not np.any(np.isfinite(z) & (z > 0) & (z < _MAX_DEPTH)):
        out.add("no valid pixel")
    elif footprint_problem(z, cam):
        out.add("footprint")
    return out


FOOTPRINT = (1e-6, 0.05)  # m per pixel: the documented usable range (camera.FOOTPRINT_RANGE)


def documented_working_distance(z: np.ndarray) -> float:
    """The documented working distance of a float32 ``(H, W)`` image with some valid pixel: the median of the
    valid pixels on every ceil(H/32)-th row and ceil(W/32)-th column, else of the whole image."""
    h, w = z.shape
    grid = z[:: math.ceil(h / 32), :: math.ceil(w / 32)]
    for sample in (grid, z):
        ok = np.isfinite(sample) & (sample > 0) & (sample < _MAX_DEPTH)
        if ok.any():
            return float(np.median(sample[ok].astype(np.float64)))
    raise AssertionError("no valid pixel")


def footprint_problem(z: np.ndarray, cam: ga.Camera) -> bool:
    """Whether one pixel at the working distance spans less than 1 um or more than 50 mm along x or y."""
    d = documented_working_distance(z)
    with np.errstate(all="ignore"):
        sizes = (d / cam.fx, d / cam.fy)
    return not all(FOOTPRINT[0] <= s <= FOOTPRINT[1] for s in sizes)


grippers = st.one_of(
    st.just(ga.Gripper()),
    st.just(ga.PRESETS["franka-hand"]),
    st.builds(
        lambda mo, fw, ft, fd, md, cl: ga.Gripper(
            max_opening=mo,
            finger_width=fw,
            finger_thickness=ft,
            finger_depth=fd,
            min_depth=md * fd,
            clearance=cl,
            name="fuzz",
        ),
        st.floats(0.005, 0.2),
        st.floats(0.002, 0.05),
        st.floats(0.002, 0.03),
        st.floats(0.005, 0.1),
        st.floats(0.0, 0.9),
        st.floats(0.0, 0.03),
    ),
)


def focal_lengths() -> st.SearchStrategy[float]:
    """Positive finite doubles: log-uniform over all 632 decades (subnormals to 1e308), log-uniform over 1-1e7
    (where the usable footprints of 0.1-10 m distances and their bounds lie), and fixed extremes."""
    log_uniform = st.floats(-323.3, 308.2).map(lambda e: min(max(10.0**e, 5e-324), 1.7e308))
    return st.one_of(
        log_uniform,
        st.floats(0.0, 7.0).map(lambda e: 10.0**e),  # the decades around the usable range, boundaries included
        st.sampled_from([5e-324, 2.2e-308, 1e-300, 1e-30, 1e-10, 1.0, 8.0, 13.0, 1e5, 6.5e5, 1e7, 1e30, 1e300]),
    )


def centres(side: int) -> st.SearchStrategy[float]:
    """Principal point coordinates across the whole documented range ``[-0.5, side - 0.5]``, ends included."""
    return st.one_of(st.floats(-0.5, side - 0.5), st.sampled_from([-0.5, side - 0.5, (side - 1) / 2]))


_CORRUPTIONS = ["none"] * 4 + ["holes", "blob_hole", "scale", "constant", "single", "random", "spikes"]


def rebuild(h: int, w: int, seed: int, corruptions: tuple[str, ...]) -> tuple[np.ndarray, ga.Camera, tuple[str, ...]]:
    """The float64 depth ``(h, w)`` and camera of :func:`scene` with ``corruptions`` applied, all from ``seed``."""
    rng = np.random.default_rng(seed)
    z, cam = scene(rng, h, w)
    for kind in corruptions:
        z = corrupt(rng, z, kind)
    return z, cam, corruptions


_SIDES = [1, 2, 3, *range(4, 65), *range(32, 65)]  # 1-3 px now and then, mostly 32-64 px


def _pick(draw: st.DrawFn, options: list[Any]) -> Any:
    """One of ``options`` (repeat an entry to weight it); shrinks towards the first."""
    return draw(st.sampled_from(options))


@st.composite
def cases(draw: st.DrawFn, big: bool = False) -> Case:
    """A depth image, camera, gripper, ROI, mask and config, with the contract's verdict (about two in
    three inputs valid)."""
    h, w = (480, 640) if big else (_pick(draw, _SIDES), _pick(draw, _SIDES))
    seed = draw(st.integers(0, 2**63 - 1))
    z, cam, corruptions = rebuild(h, w, seed, tuple(draw(st.lists(st.sampled_from(_CORRUPTIONS), max_size=2))))
    rng = np.random.default_rng([seed, 1])
    dtypes = ["float64", "float32", "float16", "uint16", "int32"]
    depth: Any = cast(z, "float32" if big else _pick(draw, dtypes * 6 + ["bool", "object", "complex"]))
    layout = "hw" if big else _pick(draw, ["hw"] * 24 + ["hw1", "hw2", "flat", "scalar"])
    if layout == "hw1":
        depth = depth[..., None]
    elif layout == "hw2":
        depth = np.stack([depth, depth], axis=-1)
    elif layout == "flat":
        depth = depth.ravel()
    elif layout == "scalar":
        depth = depth.ravel()[0]
    camera_kind = _pick(draw, ["scene"] * 8 + ["wild", "mismatch", "decades", "decades"])
    if camera_kind == "wild":  # extreme but valid intrinsics
        fx = draw(st.floats(1e-3, 1e6))
        fy = fx * _pick(draw, [1.0, 1e-3, 1e3])
        cam = ga.Camera(w, h, fx, fy, draw(st.floats(-0.5, w - 0.5)), draw(st.floats(-0.5, h - 0.5)))
    elif camera_kind == "decades":  # any positive double: subnormal to huge, log-uniform, centres anywhere
        fx, fy = draw(focal_lengths()), draw(st.one_of(st.just(None), focal_lengths()))
        cam = ga.Camera(w, h, fx, fx if fy is None else fy, draw(centres(w)), draw(centres(h)))
    elif camera_kind == "mismatch":
        dw, dh = _pick(draw, [(1, 0), (0, 1), (-1, 0), (w, h)])
        if w + dw >= 1 and h + dh >= 1:
            cam = ga.Camera.from_fov(w + dw, h + dh, 57.0)
    grip = draw(grippers)
    problems = depth_problems(depth, cam)
    allowed = np.ones((h, w), bool)
    roi = None
    roi_kind = _pick(draw, ["none"] * 6 + ["valid"] * 3 + ["invalid"])
    if roi_kind == "valid":
        x0, y0 = draw(st.integers(0, (w - 1) // 4)), draw(st.integers(0, (h - 1) // 4))
        roi = (x0, y0, draw(st.integers(max(x0 + 1, 3 * w // 4), w)), draw(st.integers(max(y0 + 1, 3 * h // 4), h)))
    elif roi_kind == "invalid":  # empty, reversed or reaching outside the image
        roi = _pick(draw, [(0, 0, 0, h), (2, 0, 1, h), (-1, 0, w, h), (0, 0, w + 1, h), (0, 0, w, h + 5)])
    if roi is not None:
        x0, y0, x1, y1 = roi
        if 0 <= x0 < x1 <= cam.width and 0 <= y0 < y1 <= cam.height:
            allowed[:] = False
            allowed[y0:y1, x0:x1] = True
        else:
            problems.add("ROI")
    mask = None
    mask_kind = _pick(draw, ["none"] * 7 + ["random", "blob", "wrong_shape"])
    if mask_kind == "wrong_shape":
        mask = np.ones((h + 1, w), bool)
        problems.add("mask")
    elif mask_kind != "none":
        if mask_kind == "random":
            m = rng.random((h, w)) < float(rng.choice([0.5, 0.95, 1.0]))
        else:
            m = np.zeros((h, w), bool)
            m[h // 4 : h - h // 4, w // 4 : w - w // 4] = True
        allowed &= m
        mask = m.astype(_pick(draw, [bool, np.uint8, np.float32]))
        if m.shape != (cam.height, cam.width):
            problems.add("mask")
    cfg = DetectConfig(
        top_k=draw(st.integers(1, 6)),
        fill_holes_px=draw(st.integers(0, 3)),
        downsample=_pick(draw, [1.0] * 6 + [0.5, 0.3]),
        realign_on_failure=draw(st.booleans()),
    )
    ws = (roi is not None or mask is not None) and allowed.shape == (cam.height, cam.width)
    return Case(
        depth, cam, grip, roi, mask, cfg, frozenset(problems), allowed if ws else None, (h, w, seed, corruptions)
    )


def _snapshot(a: Any) -> Any:
    return a.copy() if isinstance(a, np.ndarray) else a


def _unchanged(before: Any, after: Any) -> bool:
    if not isinstance(before, np.ndarray):
        return True
    if before.dtype.kind in "fc":
        return bool(np.array_equal(before, after, equal_nan=True))
    if before.dtype.kind == "O":  # the copy holds the same objects: compare identities (NaN != NaN)
        return before.shape == after.shape and all(a is b for a, b in zip(before.flat, after.flat, strict=True))
    return bool(np.array_equal(before, after))


# ------------------------------------------------------------------------------------------ the fuzzing
def _outcome(det: Detection) -> str:
    """Statistics label (``pytest --hypothesis-show-statistics``): how far the pipeline got."""
    if det.target is None:
        return "no target"
    return "grasps" if det.grasps else ("realignment" if det.realignment is not None else "target only")


def _run_detect(case: Case, bound: float) -> None:
    before = _snapshot(case.depth)
    det, exc = call(
        ga.detect, case.depth, case.camera, case.gripper, roi=case.roi, mask=case.mask, config=case.config, bound=bound
    )
    assert _unchanged(before, case.depth), "detect modified its input array"
    if case.problems:
        event("refused")
        assert_names(exc, set(case.problems))
        return
    assert exc is None, f"valid input refused: {exc}"
    event(_outcome(det))
    check_detection(det, case.camera, case.gripper, case.config.top_k, case.allowed, case.config.downsample < 1)


@fuzz(1200)
@given(cases())
def test_detect_on_fuzzed_small_inputs_returns_a_valid_detection_or_input_error(case: Case) -> None:
    _run_detect(case, SMALL_BOUND_S)


@fuzz(12)
@given(cases(big=True))
def test_detect_on_fuzzed_480x640_inputs_returns_a_valid_detection_or_input_error(case: Case) -> None:
    _run_detect(case, LARGE_BOUND_S)


def _run_realign(case: Case, bound: float) -> None:
    before = _snapshot(case.depth)
    det, exc = call(realign_detection, case.depth, case.camera, case.roi, case.mask, case.config, bound=bound)
    assert _unchanged(before, case.depth), "realign_detection modified its input array"
    r, exc2 = call(
        ga.realign, case.depth, case.camera, case.gripper, roi=case.roi, mask=case.mask, config=case.config, bound=bound
    )
    if case.problems:
        event("refused")
        assert_names(exc, set(case.problems))
        assert_names(exc2, set(case.problems))
        return
    assert exc is None and exc2 is None, f"valid input refused: {exc or exc2}"
    event(_outcome(det))
    check_detection(det, case.camera, case.gripper, case.config.top_k, case.allowed, False)
    assert det.grasps == ()
    # realign() is realign_detection().realignment: same seed, same plane.
    assert (r is None) == (det.realignment is None)
    if r is not None:
        check_realignment(r)
        np.testing.assert_allclose(r.camera_pose, det.realignment.camera_pose, atol=1e-12)


@fuzz(400)
@given(cases())
def test_realign_on_fuzzed_inputs_returns_a_valid_realignment_none_or_input_error(case: Case) -> None:
    _run_realign(case, SMALL_BOUND_S)


@fuzz(6)
@given(cases(big=True))
def test_realign_on_fuzzed_480x640_inputs_returns_a_valid_realignment_none_or_input_error(case: Case) -> None:
    _run_realign(case, LARGE_BOUND_S)


def test_fuzzed_scenes_reach_the_grasp_and_realignment_stages() -> None:
    """The generator is not vacuous: on its uncorrupted scenes detection often finds grasps and
    realignments, so the invariants above are exercised on real results."""
    grasps = realigns = 0
    for seed in range(60):
        z, cam = scene(np.random.default_rng(seed), 48, 64)
        if not (z > 0).any():
            continue
        det = ga.detect(z, cam)
        grasps += bool(det.grasps)
        r = realign_detection(z, cam).realignment
        realigns += r is not None
    assert grasps >= 10 and realigns >= 10, (grasps, realigns)


_SCENE_Z, _SCENE_CAM = scene(np.random.default_rng(3), 48, 64)  # a table with boxes, 48x64


@fuzz(400)
@given(
    fx=st.one_of(focal_lengths(), st.floats(1.8, 6.4).map(lambda e: 10.0**e)),  # and often a usable one
    fy=st.one_of(st.none(), st.none(), focal_lengths()),  # None: fy = fx
    cx=centres(64),
    cy=centres(48),
    realign=st.booleans(),
)
def test_any_focal_length_gives_a_result_or_a_footprint_error(
    fx: float, fy: float | None, cx: float, cy: float, realign: bool
) -> None:
    """A valid scene seen through any positive intrinsics (subnormal to 1e308 over all decades, centres anywhere
    in the image): a valid result when one pixel spans 1 um-50 mm at the working distance, else an InputError
    naming the footprint; never a traceback (fx = 1e300 divided by zero, fx = 1e-300 indexed an empty array)."""
    cam = ga.Camera(64, 48, fx, fx if fy is None else fy, cx, cy)
    if realign:
        res, exc = call(realign_detection, _SCENE_Z, cam, bound=SMALL_BOUND_S)
    else:
        res, exc = call(ga.detect, _SCENE_Z, cam, bound=SMALL_BOUND_S)
    if footprint_problem(_SCENE_Z.astype(np.float32), cam):
        event("refused")
        assert_names(exc, {"footprint"})
        return
    event("accepted")
    assert exc is None, f"usable intrinsics refused: {exc}"
    check_detection(res, cam, ga.Gripper(), 5, None, False)


def test_focal_length_generator_covers_accepted_and_refused_footprints() -> None:
    """The scene's camera (2.3 mm pixels at 3 m) is accepted; 100x shorter or 10000x longer focal lengths are
    refused."""
    z = _SCENE_Z.astype(np.float32)
    c = _SCENE_CAM
    assert not footprint_problem(z, c) and (_SCENE_Z > 0).any()
    for k in (1e-2, 1e4):
        assert footprint_problem(z, ga.Camera(64, 48, c.fx * k, c.fy * k, c.cx, c.cy))


# ------------------------------------------------------------------------------------------ Camera(...)
_NOT_A_NUMBER_SMALL = st.one_of(
    st.none(), st.text(max_size=4), st.just(1j), st.just([1.0]), st.just(np.array([2.0, 3.0]))
)
_NOT_A_NUMBER = st.one_of(_NOT_A_NUMBER_SMALL, st.just(10**400), st.just(-(10**400)))  # beyond float's range
_REALS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-2e3, 2e3),
    st.integers(-(10**6), 10**6),
    st.sampled_from([0, 0.0, -0.0, 1e-300, 5e-324, 1e300, -0.5]),
    st.floats(-1e4, 1e4, width=32).map(np.float32),
    st.integers(-(10**9), 10**9).map(np.int64),
)
_SIZES = st.one_of(
    st.integers(-3, 2000), st.integers(1, 2000).map(np.int32), st.sampled_from([640.0, 0.5, float("nan")])
)


def _is_real(x: Any) -> bool:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def camera_problems(w: Any, h: Any, fx: Any, fy: Any, cx: Any, cy: Any) -> set[str]:
    """Message keywords of the documented Camera contract: positive integer size, finite real intrinsics,
    positive focal lengths, principal point within ``[-0.5, size - 0.5]``."""
    if not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 1 for s in (w, h)):
        return {"size"}
    out: set[str] = set()
    names = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
    bad = [k for k, v in names.items() if not _is_real(v)]
    if bad:
        return {"finite", "number", *bad}
    if fx <= 0 or fy <= 0:
        out.add("focal")
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        out.add("principal point")
    return out


@fuzz(1000)
@given(
    w=_SIZES,
    h=_SIZES,
    fx=_REALS,
    fy=_REALS,
    cx=st.one_of(_REALS, st.floats(-1, 700)),
    cy=st.one_of(_REALS, st.floats(-1, 500)),
)
def test_camera_construction_accepts_exactly_the_documented_intrinsics(
    w: Any, h: Any, fx: Any, fy: Any, cx: Any, cy: Any
) -> None:
    cam, exc = call(ga.Camera, w, h, fx, fy, cx, cy)
    problems = camera_problems(w, h, fx, fy, cx, cy)
    if problems:
        assert_names(exc, problems)
        return
    assert exc is None, f"valid intrinsics refused: {exc}"
    assert (cam.width, cam.height) == (int(w), int(h)) and type(cam.width) is int
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (float(fx), float(fy), float(cx), float(cy))
    np.testing.assert_array_equal(cam.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    if 1e-6 <= min(cam.fx, cam.fy) and max(cam.fx, cam.fy) <= 1e12:  # no float overflow in the round trip
        # A pixel back-projected at 1 m and projected again lands where it started.
        u, v = 0.25 * cam.width, 0.75 * cam.height
        uv = cam.project(cam.backproject_pixels(u, v, 1.0))
        np.testing.assert_allclose(uv, [u, v], rtol=1e-9, atol=1e-6 * max(1.0, abs(cam.cx), abs(cam.cy)))
    json.dumps(cam.to_dict(), allow_nan=False)
    from graspalign.camera import camera_from_dict

    assert camera_from_dict(json.loads(json.dumps(cam.to_dict()))) == cam


@fuzz(200)
@given(field=st.sampled_from(["fx", "fy", "cx", "cy"]), value=_NOT_A_NUMBER)
def test_camera_construction_refuses_values_that_are_not_real_numbers(field: str, value: Any) -> None:
    """None, strings, complex numbers, sequences and integers beyond float's range are bad input too."""
    kw: dict[str, Any] = {"width": 32, "height": 24, "fx": 40.0, "fy": 40.0, "cx": 15.5, "cy": 11.5, field: value}
    _, exc = call(ga.Camera, **kw)
    assert_names(exc, {field, "number", "finite"})


@fuzz(200)
@given(
    w=st.integers(-2, 4000),
    h=st.integers(-2, 4000),
    fov=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(0, 180)),
)
def test_camera_from_fov_gives_the_field_of_view_or_input_error(w: int, h: int, fov: float) -> None:
    cam, exc = call(ga.Camera.from_fov, w, h, fov)
    if w < 1 or h < 1 or not (0 < fov < 180):
        assert_names(exc, {"size", "field of view"})
        return
    if exc is not None:  # a field of view too small to give a finite focal length (or below a stated limit)
        assert_names(exc, {"finite", "field of view"})
        assert fov < 1e-3 or math.tan(math.radians(fov) / 2) < 1e-300
        return
    assert abs(cam.fov_x_deg - fov) <= 1e-9 * fov + 1e-12
    assert (cam.cx, cam.cy) == ((w - 1) / 2, (h - 1) / 2) and cam.fx == cam.fy


# ----------------------------------------------------------------------------------------- Gripper(...)
_GRIPPER_FIELDS = (
    "max_opening",
    "finger_width",
    "finger_thickness",
    "finger_depth",
    "min_depth",
    "clearance",
    "max_force",
)
_LIMITS = {"max_opening": 1.0, "finger_width": 0.5, "finger_thickness": 0.5, "finger_depth": 1.0}
_GRIP_VALUES = st.one_of(
    st.floats(0.0, 0.2),
    st.floats(0.0, 0.2),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -0.0, -0.01, 1e-300, 2.0, 1e300, True]),
    st.integers(-3, 3),
    _NOT_A_NUMBER_SMALL,
    st.floats(0, 0.25, width=32).map(np.float32),
)


def gripper_problems(kw: dict[str, Any]) -> set[str]:
    """Message keywords of the documented Gripper contract: finite real numbers, positive (``min_depth``
    and ``clearance`` may be 0), plausible metre sizes, ``min_depth < finger_depth``."""
    d = {f: getattr(ga.Gripper, f) for f in _GRIPPER_FIELDS} | kw
    out = set()
    for f in _GRIPPER_FIELDS:
        v = d[f]
        if not _is_real(v):
            out |= {f}
        elif v < 0 or (v == 0 and f not in ("min_depth", "clearance")):
            out |= {f}
    if out:
        return out
    if any(d[f] > lim for f, lim in _LIMITS.items()):
        return {"metre"}
    if float(d["min_depth"]) >= float(d["finger_depth"]):  # as the Gripper compares: in float64, not float32
        return {"min_depth"}
    return set()


@fuzz(1000)
@given(st.dictionaries(st.sampled_from(_GRIPPER_FIELDS), _GRIP_VALUES, max_size=7))
def test_gripper_construction_accepts_exactly_the_documented_geometry(kw: dict[str, Any]) -> None:
    g, exc = call(ga.Gripper, **kw)
    problems = gripper_problems(kw)
    if problems:
        assert_names(exc, problems)
        return
    assert exc is None, f"valid gripper refused: {exc}"
    for f in _GRIPPER_FIELDS:
        assert type(getattr(g, f)) is float
    assert ga.Gripper(**g.to_dict()) == g
    assert g.finger_length > g.finger_depth
    assert all(math.isfinite(s) and s > g.finger_width for s in g.palm_size[1:])
    assert g.palm_size[0] > g.max_opening
    json.dumps(g.to_dict(), allow_nan=False)


# ------------------------------------------------------------------------------ regressions (reproducers)
# Minimal inputs on which fuzzing found the contract broken. Each must raise InputError (or, for the
# warnings, return quietly); they fail until the core modules are fixed.
_Z = np.full((32, 32), 0.65)
_Z[10:20, 12:18] = 0.60
_CAM = ga.Camera(32, 32, 70.0, 70.0, 15.5, 15.5)


@pytest.mark.parametrize(
    "fx", ["70", None, 1j, np.array([70.0, 1.0]), 10**400], ids=["str", "none", "complex", "array", "huge_int"]
)
def test_camera_with_non_numeric_focal_length_raises_input_error(fx: Any) -> None:
    _, exc = call(ga.Camera, 32, 32, fx, 70.0, 15.5, 15.5)
    assert_names(exc, {"fx", "number", "finite"})


def test_camera_from_fov_with_a_subnormal_field_of_view_raises_input_error() -> None:
    """tan(radians(5e-324) / 2) is 0: ZeroDivisionError in Camera.from_fov."""
    _, exc = call(ga.Camera.from_fov, 640, 480, 5e-324)
    assert_names(exc, {"field of view", "finite"})


def test_camera_from_fov_given_a_string_raises_input_error() -> None:
    _, exc = call(ga.Camera.from_fov, 640, 480, "57")
    assert_names(exc, {"field of view"})


@pytest.mark.parametrize(
    "value",
    [np.float32(0.08), np.int64(1) / np.int64(20), np.float16(0.05)],
    ids=["float32", "float64_from_ints", "float16"],
)
def test_gripper_accepts_numpy_floats(value: Any) -> None:
    """Camera accepts numpy scalars; Gripper refuses np.float32 ("must be a finite number")."""
    g, exc = call(ga.Gripper, max_opening=value)
    assert exc is None, exc
    assert g.max_opening == float(value)


@pytest.mark.parametrize("value", [10**400, -(10**400)], ids=["huge", "huge_negative"])
def test_gripper_with_an_integer_beyond_float_range_raises_input_error(value: int) -> None:
    _, exc = call(ga.Gripper, max_opening=value)
    assert_names(exc, {"max_opening"})


@pytest.mark.parametrize(
    "roi", [(1, 2, 3), (0.0, 0.0, float("nan"), 5.0), "0,0,5,5"], ids=["three_values", "nan", "string"]
)
def test_malformed_roi_raises_input_error(roi: Any) -> None:
    for fn in (ga.detect, ga.realign):
        _, exc = call(fn, _Z, _CAM, roi=roi)
        assert_names(exc, {"ROI"})


@pytest.mark.parametrize("mask", [np.ones(32, bool), np.True_], ids=["1d", "scalar"])
def test_mask_that_is_not_2d_raises_input_error(mask: Any) -> None:
    _, exc = call(ga.detect, _Z, _CAM, mask=mask)
    assert_names(exc, {"mask"})


def test_ragged_nested_list_depth_raises_input_error() -> None:
    _, exc = call(ga.detect, [[0.6, 0.6], [0.6]], ga.Camera(2, 2, 2.0, 2.0, 0.5, 0.5))
    assert_names(exc, {"depth"})


def test_tilted_table_with_boxes_gives_no_invalid_value_warning() -> None:
    """tbeam.place_tbeams multiplies the infinite exit distance of rays that leave nowhere by a zero
    direction component (inf * 0): a RuntimeWarning on a plain noisy scene, printed by the CLI."""
    z, cam, _ = rebuild(41, 36, 1, ())  # tilted table 0.58-1.0 m away, boxes, 2 mm noise, all pixels valid
    det, exc = call(ga.detect, z, cam)
    assert exc is None and det.target is not None


def test_grasp_on_a_sub_millimetre_object_has_a_positive_width() -> None:
    """A grasp of width 0 (both contacts at one point) is returned for a 10 micron 'object' 0.1 mm in front
    of the camera; the documented conventions need 0 < width <= opening."""
    z = np.zeros((9, 9))
    z[6, 2], z[1, 8] = 1e-4, 0.7
    det, exc = call(
        ga.detect,
        z,
        ga.Camera(9, 9, 45.0, 45.0, 4.0, 4.0),
        ga.PRESETS["franka-hand"],
        config=DetectConfig(fill_holes_px=3),
    )
    assert exc is None
    assert all(g.width > 0 for g in det.grasps), [g.width for g in det.grasps]


def test_huge_focal_length_with_huge_depth_gives_no_overflow_warning() -> None:
    """target.select_target compares float32 heights with a Python float beyond float32's range."""
    z = np.full((6, 36), 1e30)
    z[1:5, 10:30] = 0.5e30
    cam = ga.Camera(36, 6, 97019.8, 97019.8, 33.3, 5.0)
    call(ga.detect, z, cam)
