"""The compiled collision kernel (``graspalign._ckernels.levels``) gives the numpy reference path's bits.

The kernel redoes ``collision._levels_numpy`` (footprint sampling + grasp-depth checks) per candidate in C.
Both paths run here on the same random batches, built to hit the awkward cases: samples off the image or
behind the camera, invalid (0) depth, walls next to the beam, tilted top planes, candidates without room
for a grasp, unusual grippers and configurations. Every output must be equal bit for bit (NaN where NaN).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import sysconfig

import numpy as np
import pytest

from graspalign import _native, collision
from graspalign import synthetic as S
from graspalign.camera import Camera
from graspalign.collision import CollisionConfig, _Geometry, _levels_c, _levels_numpy
from graspalign.gripper import Gripper
from graspalign.pipeline import DetectConfig, detect

_HAS_CC = shutil.which(sysconfig.get_config_var("CC").split()[0] if sysconfig.get_config_var("CC") else "cc")
needs_kernel = pytest.mark.skipif(
    _native.kernels is None,
    reason="graspalign._ckernels is not built (no C compiler at install time): only the numpy path exists to test",
)


def test_kernels_are_built_where_a_compiler_exists() -> None:
    if not _HAS_CC:
        pytest.skip("no C compiler on this machine: the numpy fallbacks are the only paths")
    if _native.disabled():
        pytest.skip("GRASPALIGN_NO_C is set: the numpy paths run by request")
    assert _native.status() == {"_ckernels": True}, "setup.py builds it (pip install -e .)"


def test_env_switch_selects_the_numpy_paths() -> None:
    code = "from graspalign import _native; print(_native.status())"
    for value, on in (("1", False), ("yes", False), ("0", True), ("", True)):
        env = dict(os.environ, GRASPALIGN_NO_C=value)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        want = {"_ckernels": on and _HAS_CC is not None}
        assert out.stdout.strip() == str(want), (value, out.stdout)


def _scene_depth(rng: np.random.Generator, cam: Camera) -> np.ndarray:
    """A table at ~0.6-0.9 m with a few boxes and walls, noise, and holes (0) punched in."""
    shapes = []
    for _ in range(int(rng.integers(1, 5))):
        size = (float(rng.uniform(0.01, 0.09)), float(rng.uniform(0.01, 0.09)), float(rng.uniform(0.005, 0.12)))
        xy = rng.uniform(-0.12, 0.12, 2)
        shapes.append(
            S.Box(
                size=size,
                centre=(float(xy[0]), float(xy[1]), size[2] / 2),
                rotation=S.rot("z", float(rng.uniform(0, 180))),
            )
        )
    pose = S.top_down_pose(float(rng.uniform(0.45, 0.9)))
    r = S.render(S.Scene(tuple(shapes)), cam, pose, noise=S.DepthNoise(), rng=int(rng.integers(1 << 30)))
    z = np.nan_to_num(r.depth.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    z[rng.random(z.shape) < rng.uniform(0.0, 0.15)] = 0.0
    return np.ascontiguousarray(z)


def _batch(
    rng: np.random.Generator, cam: Camera, z: np.ndarray, gripper: Gripper, config: CollisionConfig
) -> _Geometry:
    """Random candidates the way ``evaluate_candidates`` frames them, on a random (tilted) top plane."""
    c = int(rng.integers(1, 40))
    tilt = np.radians(rng.uniform(0.0, 30.0))
    az = rng.uniform(0, 2 * np.pi)
    n = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
    zc = float(np.median(z[z > 0])) if (z > 0).any() else 0.7
    p0 = np.array([0.0, 0.0, zc - rng.uniform(0.0, 0.12)])
    # Pixels over the whole image and beyond its border (samples off the image).
    cen = np.stack([rng.uniform(-40, cam.width + 40, c), rng.uniform(-40, cam.height + 40, c)], axis=1)
    ang = rng.uniform(0, np.pi, c)
    dpx = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    g0, cl, jaw = collision._frame(cam, cen, dpx, n, p0)
    lay = collision._layout(gripper, config)
    d_max = np.minimum(gripper.finger_depth, rng.uniform(-0.01, 0.08, c))
    depths, live = collision._depths(d_max, gripper, lay)
    live |= rng.random(c) < 0.3  # also decide candidates at every depth whatever their room
    return _Geometry(z, cam, g0, cl, jaw, -n, n, p0, lay, depths, live)


def _assert_same(a: collision._Levels, b: collision._Levels) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.shape == y.shape, f.name
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(x.view(np.uint64), y.view(np.uint64), err_msg=f.name)  # bits, NaN too
        else:
            np.testing.assert_array_equal(x.astype(np.int64), y.astype(np.int64), err_msg=f.name)


@needs_kernel
@pytest.mark.parametrize("seed", range(40))
def test_kernel_levels_equal_the_numpy_path_bit_for_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    w = int(rng.choice([160, 320, 640]))
    h = w * 3 // 4
    f = float(rng.uniform(0.8, 1.4)) * w
    fy = f if seed % 3 else f * float(rng.uniform(0.95, 1.05))  # square and non-square pixels
    cam = Camera(w, h, f, fy, w / 2 + float(rng.uniform(-10, 10)), h / 2 + float(rng.uniform(-10, 10)))
    z = _scene_depth(rng, cam)
    gripper = (
        Gripper()
        if seed % 2
        else Gripper(
            max_opening=float(rng.uniform(0.04, 0.14)),
            finger_width=float(rng.uniform(0.008, 0.03)),
            finger_thickness=float(rng.uniform(0.005, 0.02)),
            finger_depth=float(rng.uniform(0.02, 0.06)),
            min_depth=float(rng.uniform(0.002, 0.01)),
        )
    )
    config = (
        CollisionConfig()
        if seed % 4
        else CollisionConfig(
            step=float(rng.choice([0.0007, 0.001, 0.0015])),
            lanes=int(rng.integers(1, 8)),
            levels=int(rng.integers(1, 7)),
            occupancy_tol=float(rng.uniform(0.0, 0.008)),
            slope_window=float(rng.uniform(0.002, 0.008)),
            min_gap=float(rng.uniform(0.0, 0.008)),
        )
    )
    geo = _batch(rng, cam, z, gripper, config)
    got = _levels_c(geo, gripper, config, _native.kernels)
    want = _levels_numpy(geo, gripper, config)
    _assert_same(got, want)


@needs_kernel
def test_random_batches_exercise_every_outcome() -> None:
    """The equality above is only worth something if the batches reach accepted grasps and every reason."""
    seen: set[int] = set()
    accepted = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        cam = Camera(320, 240, 300.0, 300.0, 160.0, 120.0)
        z = _scene_depth(rng, cam)
        geo = _batch(rng, cam, z, Gripper(), CollisionConfig())
        lv = _levels_numpy(geo, Gripper(), CollisionConfig())
        seen |= set(np.unique(lv.code).tolist())
        accepted += int((lv.first >= 0).sum())
    assert seen == {0, 1, 2, 3, 4}, (seen, accepted)
    assert accepted >= 1, accepted


@needs_kernel
def test_every_batch_detect_evaluates_is_equal(monkeypatch: pytest.MonkeyPatch) -> None:
    """The candidates detect really evaluates (T-beam placements on objects) on random cluttered scenes:
    both paths on every batch, and most batches accept grasps."""
    batches, accepted = [], 0
    kernel = _native.kernels

    def both(geo: _Geometry, gripper: Gripper, config: CollisionConfig) -> collision._Levels:
        want = _levels_numpy(geo, gripper, config)
        _assert_same(_levels_c(geo, gripper, config, kernel), want)
        batches.append(len(geo.g0))
        return want

    monkeypatch.setattr(_native, "kernels", None)
    monkeypatch.setattr(collision, "_levels_numpy", both)
    cam = Camera(640, 480, 525.0, 525.0, 319.5, 239.5)
    for seed in range(8):
        rng = np.random.default_rng(1000 + seed)
        det = detect(_scene_depth(rng, cam), cam)
        accepted += len(det.grasps)
    assert len(batches) >= 8 and accepted >= 20, (batches, accepted)


@needs_kernel
@pytest.mark.parametrize("name", ["box", "lying_prism", "setup3_dense"])
def test_detect_is_identical_with_and_without_the_kernel(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import _common

    fr = next(f for f in _common.synthetic_frames() if f.name == name)
    got = detect(fr.depth, fr.camera, config=DetectConfig())
    monkeypatch.setattr(_native, "kernels", None)
    want = detect(fr.depth, fr.camera, config=DetectConfig())
    assert len(got.grasps) == len(want.grasps) > 0
    for g, h in zip(got.grasps, want.grasps, strict=True):
        assert g.score == h.score and g.width == h.width and g.opening == h.opening and g.depth == h.depth
        np.testing.assert_array_equal(g.position, h.position)
        np.testing.assert_array_equal(g.contacts, h.contacts)
    assert [(r.pixel, r.reason) for r in got.rejections] == [(r.pixel, r.reason) for r in want.rejections]
