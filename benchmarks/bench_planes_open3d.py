"""The realignment's plane estimate against Open3D ``PointCloud.segment_plane``.

Both run on the same local point set, the back-projected window around the z_min seed that
:func:`graspalign.planes.find_planes` fits (:func:`graspalign.planes.window_points` with the target
mask), with the same inlier distance (``PlaneSet.threshold``, 3 sigma of the Kinect v1 axial noise at
the seed's depth):

* ``ours``: ``find_planes(depth, camera, seed)`` as ``realign`` calls it, from the depth image: window
  extraction, seeded RANSAC, least-squares refinement, k-planes polish, up to ``max_planes`` = 4 planes;
* ``ours_1``: the same with ``max_planes=1`` (one plane, like ``segment_plane``);
* ``open3d``: ``segment_plane(threshold, ransac_n=3, num_iterations=1000)`` on the window points, with
  Open3D's default ``probability``, so it stops early once 1000 iterations are not needed;
* ``open3d_all``: the same with ``probability=1``: all 1000 hypotheses are scored (the "1000 iterations"
  of the issue). The ``PointCloud`` is built outside Open3D's timers (its cost: ``open3d_build``).

Every time is the median over ``repeats`` calls of ``_common.time_calls`` (wall time, the garbage
collector run before each call; the objects that exist before the first call, most of them Open3D's,
are frozen out of those collections, see :func:`bench_planes`). The ratios are of medians measured in
the same run: ``ratio_all`` = open3d_all / ours (the forced 1000 iterations), ``ratio_all_1`` the same
against ``ours_1``, ``ratio_early`` = open3d / ours. Two variants of ``ratio_all`` separate the machine's
effects from the code's: ``ratio_all_cpu`` from the CPU time of the calling thread (a shared machine
preempts Open3D's 10-40 ms call far more often than our sub-millisecond one, which inflates its wall
time and the wall-time ratio), ``ratio_all_hot`` from back-to-back calls with warm caches (``*_hot``).

Normals: ``agreement_deg`` is the angle between our best plane (most inliers) and Open3D's plane,
``agreement_nearest_deg`` to the nearest of our planes. On synthetic frames each plane is also judged
against the truth: the exact ray-cast normal of the face that holds most of its inliers
(``*_vs_truth_deg``), with the share of its inliers on that face (``*_on_face``; below 1 means the plane
takes points of two faces). ``consensus_*`` counts the window points within the threshold of each
plane; ``open3d_split`` how Open3D's inliers fall on our planes (and the rest).

Open3D is the optional ``[bench]`` extra (it needs the Debian package ``libusb-1.0-0`` to import); without
it the comparison is skipped with a message. Usage::

    .venv/bin/python benchmarks/bench_planes_open3d.py [--repeats N] [--out DIR] [--no-real] [--no-gc-freeze]
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from types import ModuleType
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign.planes import PlaneConfig, find_planes, window_points

TARGET_RATIO = 10.0  # the goal: at least 10x faster than segment_plane with 1000 iterations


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


def cpu_calls(fn: Callable[[], object], repeats: int) -> np.ndarray:
    """CPU times ``(repeats,)`` in ms of ``fn()`` on the calling thread, each after a garbage collection
    like :func:`_common.time_calls`: unlike wall time, not inflated when the scheduler preempts the
    call (a shared machine preempts a 20 ms call far more often than a 1 ms one). Open3D runs on the
    calling thread with ``OMP_NUM_THREADS=1``."""
    fn()
    out = np.empty(repeats)
    for i in range(repeats):
        gc.collect()
        gc.disable()
        try:
            t0 = time.thread_time_ns()
            fn()
            out[i] = (time.thread_time_ns() - t0) * 1e-6
        finally:
            gc.enable()
    return out


def hot_calls(fn: Callable[[], object], repeats: int) -> np.ndarray:
    """Wall times ``(repeats,)`` in ms of back-to-back ``fn()`` calls (garbage collector off, no
    collection in between: warm caches), after one untimed call."""
    fn()
    out = np.empty(repeats)
    gc.disable()
    try:
        for i in range(repeats):
            t0 = time.perf_counter_ns()
            fn()
            out[i] = (time.perf_counter_ns() - t0) * 1e-6
    finally:
        gc.enable()
    return out


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (deg) between two plane normals, sign-insensitive."""
    c = abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(min(1.0, c)))


def true_face(frame: C.Frame, pixels_uv: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The face holding most of ``pixels_uv`` ``(K, 2)``: its exact ray-cast normal (camera frame,
    unit) and the share of the pixels on it; ``None`` for a real frame or an empty set.

    A face is a (shape label, surface normal) pair of the rendering; normals are compared to 1e-3."""
    r = frame.rendering
    if r is None or len(pixels_uv) == 0:
        return None
    u, v = pixels_uv[:, 0], pixels_uv[:, 1]
    key = np.column_stack([r.labels[v, u].astype(np.float64), np.round(r.normals[v, u].astype(np.float64), 3)])
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    k = int(np.argmax(counts))
    n_world = r.normals[v, u][inverse.ravel() == k].astype(np.float64).mean(axis=0)
    n_cam = n_world @ r.T_world_cam[:3, :3]  # world -> optical: R^T n
    return n_cam / np.linalg.norm(n_cam), float(counts[k] / len(pixels_uv))


def consensus(points: np.ndarray, normal: np.ndarray, point: np.ndarray, threshold: float) -> int:
    """Points of ``(N, 3)`` within ``threshold`` m of the plane through ``point`` with ``normal``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    return int(np.count_nonzero(np.abs((points - point) @ n) < threshold))


def _split(inlier_px: np.ndarray, plane_pixels: Sequence[np.ndarray]) -> list[int]:
    """How many of ``inlier_px`` ``(K, 2)`` fall on each of ``plane_pixels``, then the remainder."""
    w = int(max(inlier_px[:, 0].max(), *(p[:, 0].max() for p in plane_pixels if len(p)))) + 1
    key = inlier_px[:, 1] * w + inlier_px[:, 0]
    out = [int(np.count_nonzero(np.isin(key, p[:, 1] * w + p[:, 0]))) for p in plane_pixels]
    return [*out, len(inlier_px) - sum(out)]


def _ratio_summary(rows: list[dict[str, Any]], key: str) -> dict[str, float]:
    vals = [r[key] for r in rows]
    if not vals:
        return {"median": float("nan"), "min": float("nan"), "n": 0}
    return {"median": float(np.median(vals)), "min": float(min(vals)), "n": len(vals)}


def bench_planes(
    frames: Sequence[C.Frame],
    repeats: int,
    num_iterations: int = 1000,
    config: PlaneConfig | None = None,
    gc_freeze: bool = True,
) -> dict[str, Any]:
    """Time and compare the plane estimates per frame (see the module docstring).

    ``gc_freeze=False`` keeps the objects that exist before the first call (most of them Open3D's) in
    the collection before every timed call, for comparison.

    Returns:
        ``{"skipped": reason}`` without Open3D, else ``{"open3d_version", "num_iterations", "frames":
        {name: {...}}, "ratio_all": {median, min, n}, "ratio_early": {...}, "ratio_all_1": {...},
        "ratio_median"}`` (``ratio_median``: median over frames of the early-exit ratio, as before).
    """
    config = config or PlaneConfig()
    o3d, why = load_open3d()
    if o3d is None:
        print(why)
        return {"skipped": why}
    one = replace(config, max_planes=1)
    out: dict[str, Any] = {"open3d_version": o3d.__version__, "num_iterations": num_iterations, "frames": {}}
    # Importing open3d adds ~57k long-lived Python objects (3x the rest of the process), which the
    # collection before every timed call would sweep, evicting the caches: that slows the short numpy
    # call 1.5x and a compiled loop not at all. Freezing what exists now keeps those collections as
    # cheap as in the other benchmarks (objects created later are still collected).
    gc.collect()
    if gc_freeze:
        gc.freeze()
    out["gc_frozen_objects"] = gc.get_freeze_count()
    try:
        _bench_frames(frames, repeats, num_iterations, config, one, o3d, out)
    finally:
        if gc_freeze:
            gc.unfreeze()
    rows = [r for r in out["frames"].values() if "ours" in r]
    for key in ("ratio_all", "ratio_all_1", "ratio_all_cpu", "ratio_all_hot", "ratio_early"):
        out[key] = _ratio_summary(rows, key)
    out["ratio_median"] = out["ratio_early"]["median"]
    truth = [r for r in rows if r["ours_vs_truth_deg"] is not None]
    out["max_vs_truth_deg"] = {
        "ours": max((r["ours_vs_truth_deg"] for r in truth), default=None),
        "open3d": max((r["open3d_vs_truth_deg"] for r in truth), default=None),
    }
    return out


def _bench_frames(
    frames: Sequence[C.Frame],
    repeats: int,
    num_iterations: int,
    config: PlaneConfig,
    one: PlaneConfig,
    o3d: ModuleType,
    out: dict[str, Any],
) -> None:
    """The per-frame part of :func:`bench_planes`: fills ``out["frames"]``."""
    for f in frames:
        tv = C.select(f)
        if tv is None:
            out["frames"][f.name] = {"skipped": "no target"}
            continue
        z, seed, mask = tv.depth, tv.seed_px, tv.component
        wp = window_points(z, f.camera, seed, config, mask=mask)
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
        ours = lambda z=z, f=f, s=seed, m=mask: find_planes(z, f.camera, s, config, mask=m)  # noqa: E731
        t_ours = C.time_calls(ours, repeats)
        t_hot = hot_calls(ours, repeats)
        t_one = C.time_calls(lambda z=z, f=f, s=seed, m=mask: find_planes(z, f.camera, s, one, mask=m), repeats)
        t_o3d = C.time_calls(lambda pcd=pcd, thr=thr: pcd.segment_plane(thr, 3, num_iterations), repeats)
        # probability=1 disables Open3D's early exit: all num_iterations hypotheses are scored.
        t_all = C.time_calls(lambda pcd=pcd, thr=thr: pcd.segment_plane(thr, 3, num_iterations, 1.0), repeats)
        t_build = C.time_calls(lambda p=pts: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)), repeats)
        t_all_hot = hot_calls(lambda pcd=pcd, thr=thr: pcd.segment_plane(thr, 3, num_iterations, 1.0), repeats)
        c_ours = cpu_calls(ours, repeats)
        c_all = cpu_calls(lambda pcd=pcd, thr=thr: pcd.segment_plane(thr, 3, num_iterations, 1.0), repeats)
        best = ps.planes[0]
        inl_px = px[np.asarray(inl, dtype=np.int64)]
        gt_ours, gt_o3d = true_face(f, ps.pixels[0]), true_face(f, inl_px)
        s_ours, s_one, s_o3d, s_all = (C.summarize(t) for t in (t_ours, t_one, t_o3d, t_all))
        s_hot, s_all_hot = C.summarize(t_hot), C.summarize(t_all_hot)
        s_cpu, s_all_cpu = C.summarize(c_ours), C.summarize(c_all)
        out["frames"][f.name] = {
            "points": int(pts.shape[0]),
            "threshold_m": thr,
            "seed_px": seed,
            "planes_ours": len(ps.planes),
            "ours": s_ours,
            "ours_hot": s_hot,
            "ours_cpu": s_cpu,
            "ours_1": s_one,
            "open3d": s_o3d,
            "open3d_no_early_exit": s_all,
            "open3d_build": C.summarize(t_build),
            "open3d_no_early_exit_hot": s_all_hot,
            "open3d_no_early_exit_cpu": s_all_cpu,
            "ratio_all": s_all["median"] / s_ours["median"],
            "ratio_all_cpu": s_all_cpu["median"] / s_cpu["median"],
            "ratio_all_hot": s_all_hot["median"] / s_hot["median"],
            "ratio_all_1": s_all["median"] / s_one["median"],
            "ratio_early": s_o3d["median"] / s_ours["median"],
            "ratio_open3d_over_ours": s_o3d["median"] / s_ours["median"],  # = ratio_early (older key)
            "ratio_open3d_over_ours_1": s_o3d["median"] / s_one["median"],
            "inliers_ours": [int(p.inliers) for p in ps.planes],
            "inliers_open3d": len(inl),
            "consensus_ours": consensus(pts, best.normal, best.point, thr),
            "consensus_open3d": consensus(pts, n_o3d, p_o3d, thr),
            "open3d_split": _split(inl_px, ps.pixels),
            "agreement_deg": _angle(best.normal, n_o3d),
            "agreement_nearest_deg": min(_angle(p.normal, n_o3d) for p in ps.planes),
            "ours_vs_truth_deg": None if gt_ours is None else _angle(best.normal, gt_ours[0]),
            "ours_on_face": None if gt_ours is None else gt_ours[1],
            "open3d_vs_truth_deg": None if gt_o3d is None else _angle(n_o3d, gt_o3d[0]),
            "open3d_on_face": None if gt_o3d is None else gt_o3d[1],
        }


def planes_table(res: dict[str, Any]) -> str:
    """The per-frame table and the ratio / normal summary lines."""
    if "skipped" in res:
        return str(res["skipped"])
    opt = lambda x: "-" if x is None else x  # noqa: E731
    rows = []
    for n, r in res["frames"].items():
        if "skipped" in r:
            rows.append((n, r["skipped"], *([""] * 14)))
            continue
        rows.append(
            (
                n,
                r["points"],
                r["threshold_m"] * 1e3,
                r["ours"]["median"],
                r["ours_hot"]["median"],
                r["ours_1"]["median"],
                r["open3d"]["median"],
                r["open3d_no_early_exit"]["median"],
                r["ratio_all"],
                r["ratio_early"],
                f"{'+'.join(map(str, r['inliers_ours']))} / {r['inliers_open3d']}",
                f"{r['consensus_ours']}/{r['consensus_open3d']}",
                r["agreement_deg"],
                r["agreement_nearest_deg"],
                opt(r["ours_vs_truth_deg"]),
                opt(r["open3d_vs_truth_deg"])
                if r["open3d_on_face"] is None
                else f"{r['open3d_vs_truth_deg']:.2f} ({100 * r['open3d_on_face']:.0f} %)",
            )
        )
    head = (
        "scene",
        "points",
        "thr mm",
        "ours ms",
        "ours hot ms",
        "ours 1-plane ms",
        "o3d ms",
        "o3d 1000-iter ms",
        "1000-iter/ours",
        "o3d/ours",
        "inliers ours / o3d",
        "consensus ours/o3d",
        "agree deg",
        "agree nearest deg",
        "ours-truth deg",
        "o3d-truth deg (on face)",
    )
    t = C.format_table(
        head,
        rows,
        f"plane estimate vs Open3D {res['open3d_version']} segment_plane "
        f"(ransac_n=3, num_iterations={res['num_iterations']}), medians:",
    )
    ra, r1, re_ = res["ratio_all"], res["ratio_all_1"], res["ratio_early"]
    frozen = f"{res['gc_frozen_objects']} objects frozen out of the collections before each call"
    mt = res["max_vs_truth_deg"]
    ok = "yes" if ra["n"] and ra["min"] >= TARGET_RATIO else "NO"
    lines = [
        t,
        frozen,
        f"open3d 1000 iterations (probability=1) / ours: median {ra['median']:.1f}x, min {ra['min']:.1f}x "
        f"over {ra['n']} frames (>= {TARGET_RATIO:g}x on every frame: {ok}); 1-plane: median "
        f"{r1['median']:.1f}x, min {r1['min']:.1f}x",
        f"  same, CPU time of the calling thread (not inflated by preemption): median "
        f"{res['ratio_all_cpu']['median']:.1f}x, min {res['ratio_all_cpu']['min']:.1f}x; back-to-back calls "
        f"(warm): median {res['ratio_all_hot']['median']:.1f}x, min {res['ratio_all_hot']['min']:.1f}x",
        f"open3d early exit (default probability) / ours: median {re_['median']:.2f}x, min {re_['min']:.2f}x",
    ]
    if mt["ours"] is not None:
        lines.append(
            f"normals vs the true face (synthetic frames): ours max {mt['ours']:.2f} deg, "
            f"open3d max {mt['open3d']:.2f} deg"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description="plane estimate vs Open3D segment_plane on the realign window")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--out", type=Path, default=Path("out/bench"))
    p.add_argument("--no-real", action="store_true", help="skip the real frames")
    p.add_argument(
        "--no-gc-freeze",
        action="store_true",
        help="let the collection before every timed call sweep all objects, Open3D's included",
    )
    a = p.parse_args(argv)
    C.single_thread()
    frames = C.synthetic_frames(C.KINECT, 0)
    real: list[C.Frame] = []
    if not a.no_real:
        real, why = C.real_frames()
        if why:
            print(why)
    info = C.machine_info()
    res = bench_planes(frames + real, a.repeats, gc_freeze=not a.no_gc_freeze)
    print(planes_table(res))
    info_end = C.machine_info()
    report = {"machine": info, "machine_at_end": info_end, "planes": res}
    print(f"wrote {C.write_json(a.out / 'planes_open3d.json', report)}")
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
