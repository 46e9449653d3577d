"""The realignment's plane estimate against Open3D ``PointCloud.segment_plane`` (issue 4).

Both run on the same local point set, the back-projected window around the z_min seed that
:func:`graspalign.planes.find_planes` uses (``planes._window``), with the same inlier distance
(``PlaneSet.threshold``, 3 sigma of the Kinect v1 axial noise at the seed's depth):

* ``ours``: ``find_planes(depth, camera, seed)`` as ``realign`` calls it (window extraction, seeded
  RANSAC, SVD refinement, up to ``max_planes`` = 4 planes);
* ``ours_1``: the same with ``max_planes=1`` (one plane, like ``segment_plane``);
* ``open3d``: ``segment_plane(threshold, ransac_n=3, num_iterations=1000)`` on the window points (the
  ``PointCloud`` is built outside the timer; its cost is reported as ``open3d_build``).

The ratio ``open3d / ours`` is of medians measured in the same run. Normal agreement: angle (deg) between
our best plane (most inliers) and Open3D's, and on synthetic frames each one's angle to the true normal
(the mean ray-cast normal over its inlier pixels).

Open3D is the optional ``[bench]`` extra (it needs the Debian package ``libusb-1.0-0`` to import); without
it the comparison is skipped with a message. Usage::

    .venv/bin/python benchmarks/bench_planes_open3d.py [--repeats N] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from types import ModuleType
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign import planes as planes_mod
from graspalign.camera import Camera
from graspalign.planes import PlaneConfig, find_planes


def load_open3d() -> tuple[ModuleType | None, str | None]:
    """``(open3d, None)`` or ``(None, reason)`` when it cannot be imported."""
    try:
        import open3d as o3d
    except Exception as exc:  # ImportError, or OSError for a missing libusb-1.0
        return None, (
            f"Open3D comparison skipped: cannot import open3d ({type(exc).__name__}: {exc}); "
            "install the [bench] extra (pip install -e '.[bench]') and apt-get install libusb-1.0-0"
        )
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d, None


def window_points(
    depth: np.ndarray,
    camera: Camera,
    seed: tuple[int, int],
    config: PlaneConfig = PlaneConfig(),  # noqa: B008 - frozen
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The points ``(N, 3)`` (m, optical frame) that ``find_planes(..., mask=mask)`` fits around ``seed``
    and their pixels ``(N, 2)`` int ``(u, v)``, or ``None`` without valid depth near the seed.

    Uses the private ``graspalign.planes._window`` so that the point set is exactly the fitted one."""
    m = None if mask is None else np.asarray(mask, dtype=bool)
    win = planes_mod._window(np.asarray(depth), camera, int(seed[0]), int(seed[1]), config, m)
    if win is None:
        return None
    u0, v0 = win.origin
    return win.points, np.stack([win.cols + u0, win.rows + v0], axis=1)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (deg) between two plane normals, sign-insensitive."""
    c = abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, c)))


def true_normal(frame: C.Frame, pixels_uv: np.ndarray) -> np.ndarray | None:
    """Mean ray-cast surface normal (camera frame, unit) over ``pixels_uv`` ``(K, 2)``; ``None`` for a
    real frame or an empty set."""
    r = frame.rendering
    if r is None or len(pixels_uv) == 0:
        return None
    n_world = r.normals[pixels_uv[:, 1], pixels_uv[:, 0]].astype(np.float64)
    m = (n_world @ r.T_world_cam[:3, :3]).mean(axis=0)  # world -> optical: R^T n
    nn = float(np.linalg.norm(m))
    return m / nn if nn > 0 else None


def consensus(points: np.ndarray, normal: np.ndarray, point: np.ndarray, threshold: float) -> int:
    """Points of ``(N, 3)`` within ``threshold`` m of the plane through ``point`` with ``normal``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    return int(np.count_nonzero(np.abs((points - point) @ n) < threshold))


def bench_planes(
    frames: Sequence[C.Frame], repeats: int, num_iterations: int = 1000, config: PlaneConfig | None = None
) -> dict[str, Any]:
    """Time and compare the plane estimates per frame (see the module docstring).

    Returns:
        ``{"skipped": reason}`` without Open3D, else ``{"open3d_version", "num_iterations", "frames":
        {name: {...}}, "ratio_median": median over frames of open3d / ours}``.
    """
    config = config or PlaneConfig()
    o3d, why = load_open3d()
    if o3d is None:
        print(why)
        return {"skipped": why}
    one = replace(config, max_planes=1)
    out: dict[str, Any] = {"open3d_version": o3d.__version__, "num_iterations": num_iterations, "frames": {}}
    for f in frames:
        tv = C.select(f)
        if tv is None:
            out["frames"][f.name] = {"skipped": "no target"}
            continue
        z, seed, mask = tv.depth, tv.seed_px, tv.component
        wp = window_points(z, f.camera, seed, config, mask)
        ps = find_planes(z, f.camera, seed, config, mask=mask)
        if wp is None or not ps.planes:
            out["frames"][f.name] = {"skipped": "no plane around the seed"}
            continue
        pts, px = wp
        thr = float(ps.threshold)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        o3d.utility.random.seed(0)
        (a, b, c, d), inl = pcd.segment_plane(thr, 3, num_iterations)
        n_o3d = np.array([a, b, c]) / np.linalg.norm([a, b, c])
        p_o3d = -d * n_o3d / np.linalg.norm([a, b, c])  # the plane's point nearest the origin
        t_ours = C.time_calls(
            lambda z=z, f=f, s=seed, m=mask: find_planes(z, f.camera, s, config, mask=m), repeats
        )
        t_one = C.time_calls(
            lambda z=z, f=f, s=seed, m=mask: find_planes(z, f.camera, s, one, mask=m), repeats
        )
        t_o3d = C.time_calls(lambda pcd=pcd, thr=thr: pcd.segment_plane(thr, 3, num_iterations), repeats)
        # probability=1 disables Open3D's early exit: all num_iterations hypotheses are scored.
        t_full = C.time_calls(
            lambda pcd=pcd, thr=thr: pcd.segment_plane(thr, 3, num_iterations, 1.0), repeats
        )
        t_build = C.time_calls(lambda p=pts: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)), repeats)
        best = ps.planes[0]
        gt_ours = true_normal(f, ps.pixels[0])
        gt_o3d = true_normal(f, px[np.asarray(inl, dtype=np.int64)])
        s_ours, s_one, s_o3d = C.summarize(t_ours), C.summarize(t_one), C.summarize(t_o3d)
        out["frames"][f.name] = {
            "points": int(pts.shape[0]),
            "threshold_m": thr,
            "seed_px": seed,
            "ours": s_ours,
            "ours_1": s_one,
            "open3d": s_o3d,
            "open3d_no_early_exit": C.summarize(t_full),
            "open3d_build": C.summarize(t_build),
            "ratio_open3d_over_ours": s_o3d["median"] / s_ours["median"],
            "ratio_open3d_over_ours_1": s_o3d["median"] / s_one["median"],
            "inliers_ours": int(best.inliers),
            "inliers_open3d": len(inl),
            "consensus_ours": consensus(pts, best.normal, best.point, thr),
            "consensus_open3d": consensus(pts, n_o3d, p_o3d, thr),
            "agreement_deg": _angle(best.normal, n_o3d),
            "ours_vs_truth_deg": None if gt_ours is None else _angle(best.normal, gt_ours),
            "open3d_vs_truth_deg": None if gt_o3d is None else _angle(n_o3d, gt_o3d),
        }
    ratios = [r["ratio_open3d_over_ours"] for r in out["frames"].values() if "ours" in r]
    out["ratio_median"] = float(np.median(ratios)) if ratios else float("nan")
    return out


def planes_table(res: dict[str, Any]) -> str:
    if "skipped" in res:
        return str(res["skipped"])
    rows = []
    opt = lambda v: float("nan") if v is None else v  # noqa: E731
    for n, r in res["frames"].items():
        if "skipped" in r:
            rows.append((n, r["skipped"], *[""] * 11))
            continue
        rows.append(
            (
                n,
                r["points"],
                r["threshold_m"] * 1e3,
                r["ours"]["median"],
                r["ours_1"]["median"],
                r["open3d"]["median"],
                r["open3d_no_early_exit"]["median"],
                r["open3d_build"]["median"],
                r["ratio_open3d_over_ours"],
                f"{r['consensus_ours']}/{r['consensus_open3d']}",
                r["agreement_deg"],
                opt(r["ours_vs_truth_deg"]),
                opt(r["open3d_vs_truth_deg"]),
            )
        )
    head = (
        "scene",
        "points",
        "thr mm",
        "ours ms",
        "ours 1-plane ms",
        "o3d ms",
        "o3d all-iter ms",
        "o3d build ms",
        "o3d/ours",
        "consensus ours/o3d",
        "agree deg",
        "ours-truth deg",
        "o3d-truth deg",
    )
    t = C.format_table(
        head,
        rows,
        f"plane estimate vs Open3D {res['open3d_version']} segment_plane "
        f"(ransac_n=3, num_iterations={res['num_iterations']}), medians:",
    )
    return f"{t}\nmedian ratio open3d / ours over frames: {res['ratio_median']:.2f}"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description="plane estimate vs Open3D segment_plane on the realign window")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--out", type=Path, default=Path("out/bench"))
    a = p.parse_args(argv)
    C.single_thread()
    frames = C.synthetic_frames(C.KINECT, 0)
    real, why = C.real_frames()
    if why:
        print(why)
    res = bench_planes(frames + real, a.repeats)
    print(planes_table(res))
    print(f"wrote {C.write_json(a.out / 'planes_open3d.json', {'machine': C.machine_info(), 'planes': res})}")
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
