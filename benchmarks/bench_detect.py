"""Latency of grasp detection and realignment on one core.

Measures, on 640x480 Kinect-like frames (ray-cast scenes with Kinect v1 noise, and the real gqcnn PrimeSense
frames when ``../shared/data/real`` exists):

* ``detect`` per scene and per stage (``Detection.timing_ms``): median, p95, frames/s;
* ``realign``: the plane stage alone (what ``detect`` spends when no grasp is found) and the public
  ``pipeline.realign`` from a depth image (support plane + target selection + planes);
* the plane estimate against Open3D ``segment_plane`` (``bench_planes_open3d.py``);
* cost against resolution (320x240 .. 1920x1080, one scene, intrinsics scaled) with a log-log exponent
  and a plot;
* ``DetectConfig(downsample=f)``: time and accuracy (grasp width / centre / closing axis against the
  ray-cast boxes' geometry) for f = 1, 0.75, 0.5, 0.25;
* the peak RSS of one ``graspalign detect`` process on a 1280x720 frame (``bench_memory.py``).

Process start and file I/O are excluded from every timing (frames are rendered or loaded first).

Usage::

    .venv/bin/python benchmarks/bench_detect.py [--repeats N] [--out DIR] [--sections detect,realign,...]

writes ``DIR/bench.json`` (default ``out/bench/``) with the machine description and
``DIR/resolution.png``.
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign.camera import Camera
from graspalign.pipeline import DetectConfig, detect
from graspalign.pipeline import realign as pipeline_realign
from graspalign.realign import realign as plane_realign
from graspalign.results import Detection, Grasp
from graspalign.synthetic import Box, DepthNoise, Scene, demo_scenes, render, to_world, top_down_pose

# workspace: the automatic one (no ROI, no mask); free: the depth the collision check reads (lost depth
# inside the top, the support's noise flattened); heap: the further objects tried after the z_min one.
STAGES = (
    "prepare",
    "workspace",
    "support",
    "target",
    "surface",
    "free",
    "contour",
    "tbeam",
    "collision",
    "realign",
    "heap",
    "total",
)
RESOLUTIONS: tuple[tuple[int, int], ...] = ((320, 240), (640, 480), (1280, 720), (1920, 1080))
FACTORS: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25)
SECTIONS = ("detect", "realign", "planes", "resolution", "downsample", "memory", "simulation")


# ------------------------------------------------------------------------------------------------ detect
GROUPS = {"synthetic": ("single", "setup2", "setup3"), "real": ("real",)}


def bench_detect_frames(frames: Sequence[C.Frame], repeats: int, warmup: int = 1) -> dict[str, Any]:
    """Per-stage statistics of :func:`detect` per scene, and pooled over the synthetic and real scenes.

    Frames with the same ``name`` (different noise seeds of one scene) are cycled through, so the
    ``repeats`` samples of a scene cover all of them. The scenes take turns (one call each per round):
    on a shared machine whose speed drifts by tens of percent over seconds, a slow spell then lands on
    every scene alike instead of on whichever scene ran during it.

    Returns:
        ``{"scenes": {scene: {"group", "frames", "grasps" (of the first frame), "realigned", "stages":
        {stage: summarize(ms)}, "wall": summarize(ms)}}, "pooled": {"synthetic" | "real": {stage:
        summarize(ms)}}}``; a stage is listed when ``detect`` ran it (``realign`` only without grasps).
    """
    by_name: dict[str, list[C.Frame]] = {}
    for f in frames:
        by_name.setdefault(f.name, []).append(f)
    stage_ms: dict[str, dict[str, list[float]]] = {name: {} for name in by_name}
    wall: dict[str, list[float]] = {name: [] for name in by_name}
    first: dict[str, Detection] = {}
    for group in by_name.values():
        for f in group[: max(warmup, 0)]:
            detect(f.depth, f.camera, roi=f.roi)
    for i in range(repeats):
        for name, group in by_name.items():
            f = group[i % len(group)]
            det, ms = C.timed(lambda f=f: detect(f.depth, f.camera, roi=f.roi))
            first.setdefault(name, det)
            wall[name].append(ms)
            for k, v in det.timing_ms.items():
                stage_ms[name].setdefault(k, []).append(v)
    scenes: dict[str, dict[str, Any]] = {}
    pooled: dict[str, dict[str, list[float]]] = {g: {} for g in GROUPS}
    for name, group in by_name.items():
        for g, members in GROUPS.items():
            if group[0].group in members:
                for k, v in stage_ms[name].items():
                    pooled[g].setdefault(k, []).extend(v)
        scenes[name] = {
            "group": group[0].group,
            "frames": len(group),
            "grasps": len(first[name].grasps),
            "realigned": first[name].realignment is not None,
            "stages": {k: C.summarize(stage_ms[name][k]) for k in STAGES if k in stage_ms[name]},
            "wall": C.summarize(wall[name]),
        }
    return {
        "scenes": scenes,
        "pooled": {g: {k: C.summarize(p[k]) for k in STAGES if k in p} for g, p in pooled.items() if p},
    }


def detect_tables(results: dict[str, Any], target_ms: float = 10.0) -> str:
    """The per-scene and per-stage tables of :func:`bench_detect_frames` as Markdown."""
    sc = results["scenes"]
    rows = [
        (
            n,
            r["group"],
            r["grasps"],
            "yes" if r["realigned"] else "no",
            r["stages"]["total"]["median"],
            r["stages"]["total"]["p95"],
            r["stages"]["total"]["fps"],
            "ok" if r["stages"]["total"]["median"] <= target_ms else "OVER",
        )
        for n, r in sc.items()
    ]
    parts = [
        C.format_table(
            ("scene", "group", "grasps", "realigned", "median ms", "p95 ms", "frames/s", f"<= {target_ms:g} ms"),
            rows,
            "detect per scene (total):",
        )
    ]
    stages = [s for s in STAGES if any(s in r["stages"] for r in sc.values())]
    for stat in ("median", "p95"):
        wide = [(n, *(r["stages"].get(s, {}).get(stat, float("nan")) for s in stages)) for n, r in sc.items()]
        parts.append(C.format_table(("scene", *stages), wide, f"detect {stat} ms per scene and stage:"))
    for label, pooled in results["pooled"].items():
        rows3 = [(k, s["n"], s["median"], s["p95"], s["fps"]) for k, s in pooled.items()]
        parts.append(
            C.format_table(
                ("stage", "samples", "median ms", "p95 ms", "frames/s"),
                rows3,
                f"detect per stage, all {label} scenes pooled:",
            )
        )
    return "\n".join(parts)


# ----------------------------------------------------------------------------------------------- realign
def bench_realign(frames: Sequence[C.Frame], repeats: int) -> dict[str, dict[str, Any]]:
    """Realignment cost per frame.

    ``plane_stage`` times :func:`graspalign.realign.realign` once around the z_min seed, restricted to
    the target's above-support pixels (the first and usually only plane search of ``detect``'s
    ``realign`` stage); ``end_to_end`` times :func:`graspalign.pipeline.realign` from the depth image
    (validation, hole filling, support plane, target selection, plane searches; the top surface only
    when the seed window finds no neighbouring face). Frames take turns, as in :func:`bench_detect_frames`.
    """
    out: dict[str, dict[str, Any]] = {}
    calls: dict[str, tuple[Callable[[], object], Callable[[], object]]] = {}
    for f in frames:
        if f.name in out:
            continue
        tv = C.select(f)
        if tv is None:
            out[f.name] = {"skipped": "no target"}
            continue
        plane = lambda f=f, tv=tv: plane_realign(tv.depth, f.camera, tv.seed_px, surface_mask=tv.component)  # noqa: E731
        e2e = lambda f=f: pipeline_realign(f.depth, f.camera, roi=f.roi)  # noqa: E731
        res, e2e_res = plane(), e2e()  # also the warm-up
        calls[f.name] = (plane, e2e)
        out[f.name] = {
            "seed_px": tv.seed_px,
            "found": res is not None,
            "found_end_to_end": e2e_res is not None,
            "tilt_deg": None if res is None else res.tilt_deg,
        }
    ms: dict[str, tuple[list[float], list[float]]] = {name: ([], []) for name in calls}
    for _ in range(repeats):
        for name, (plane, e2e) in calls.items():
            ms[name][0].append(C.timed(plane)[1])
            ms[name][1].append(C.timed(e2e)[1])
    for name, (p_ms, e_ms) in ms.items():
        out[name]["plane_stage"] = C.summarize(p_ms)
        out[name]["end_to_end"] = C.summarize(e_ms)
    return out


def realign_table(results: dict[str, dict[str, Any]], target_ms: float = 3.0) -> str:
    rows = []
    for n, r in results.items():
        if "skipped" in r:
            rows.append((n, r["skipped"], "", "", "", "", "", "", ""))
            continue
        p, e = r["plane_stage"], r["end_to_end"]
        yn = lambda b: "yes" if b else "no"  # noqa: E731
        rows.append(
            (
                n,
                yn(r["found"]),
                p["median"],
                p["p95"],
                "ok" if p["median"] <= target_ms else "OVER",
                yn(r["found_end_to_end"]),
                e["median"],
                e["p95"],
                "ok" if e["median"] <= target_ms else "OVER",
            )
        )
    timed_ = [r for r in results.values() if "skipped" not in r]
    for label, sel in (
        ("all frames", timed_),
        ("frames with a plane", [r for r in timed_ if r["found_end_to_end"]]),
        ("frames without", [r for r in timed_ if not r["found_end_to_end"]]),
    ):
        if sel:
            pm = float(np.median([r["plane_stage"]["median"] for r in sel]))
            em = float(np.median([r["end_to_end"]["median"] for r in sel]))
            rows.append((f"{label} ({len(sel)}): median of medians", "", pm, "", "", "", em, "", ""))
    return C.format_table(
        (
            "scene",
            "plane found",
            "plane-stage median ms",
            "p95",
            f"<= {target_ms:g} ms",
            "found (e2e)",
            "end-to-end median ms",
            "p95",
            f"<= {target_ms:g} ms",
        ),
        rows,
        "realign per frame:",
    )


# -------------------------------------------------------------------------------------------- resolution
def bench_resolution(
    repeats: int,
    sizes: Sequence[tuple[int, int]] = RESOLUTIONS,
    scene_name: str = "clutter",
    fov_deg: float = 57.0,
    noise_seed: int = 0,
) -> dict[str, Any]:
    """:func:`detect` on one demo scene rendered at several image sizes.

    Every size uses ``Camera.from_fov(w, h, fov_deg)``: the same horizontal field of view, so focal
    lengths scale with the width (a 16:9 frame sees a narrower vertical field than 4:3). The scene is
    the one ``demo_scenes`` builds for the 640x480 Kinect, kept identical for every size.

    Returns:
        ``{"scene", "rows": [{"width", "height", "megapixels", "grasps", "total": summarize,
        "stage_median_ms": {...}}], "exponent": slope of log(total median) against log(megapixels)}``.
    """
    scene, pose = demo_scenes(C.KINECT)[scene_name]
    rows = []
    for w, h in sizes:
        cam = Camera.from_fov(w, h, fov_deg)
        depth = render(scene, cam, pose, noise=DepthNoise(), rng=noise_seed).depth
        detect(depth, cam)  # warm-up
        timed = [C.timed(lambda cam=cam, depth=depth: detect(depth, cam)) for _ in range(repeats)]
        dets, t = [d for d, _ in timed], [ms for _, ms in timed]
        stages = {
            k: float(np.median([d.timing_ms[k] for d in dets if k in d.timing_ms]))
            for k in STAGES
            if any(k in d.timing_ms for d in dets)
        }
        best = dets[-1].best
        rows.append(
            {
                "width": w,
                "height": h,
                "megapixels": w * h / 1e6,
                "grasps": len(dets[-1].grasps),
                "best_width_m": None if best is None else best.width,
                "total": C.summarize(t),
                "stage_median_ms": stages,
            }
        )
    mp = [r["megapixels"] for r in rows]
    tot = [r["total"]["median"] for r in rows]
    exp = C.loglog_exponent(mp, tot) if len(rows) >= 2 else float("nan")
    # Fixed per-frame costs (the metric collision sampling) flatten the small sizes: also fit from VGA up.
    big = [i for i, m in enumerate(mp) if m >= 0.3]
    exp_big = C.loglog_exponent([mp[i] for i in big], [tot[i] for i in big]) if len(big) >= 2 else float("nan")
    stage_exp = {}
    for k in STAGES:
        ys = [r["stage_median_ms"].get(k) for r in rows]
        if len(rows) >= 2 and all(y is not None and y > 0 for y in ys):
            stage_exp[k] = C.loglog_exponent(mp, ys)  # type: ignore[arg-type]
    return {
        "scene": scene_name,
        "fov_x_deg": fov_deg,
        "rows": rows,
        "exponent": exp,
        "exponent_from_vga": exp_big,
        "stage_exponent": stage_exp,
    }


def resolution_table(res: dict[str, Any]) -> str:
    rows = [
        (
            f"{r['width']}x{r['height']}",
            r["megapixels"],
            r["grasps"],
            r["total"]["median"],
            r["total"]["p95"],
            r["total"]["fps"],
            r["total"]["median"] / r["megapixels"],
        )
        for r in res["rows"]
    ]
    t = C.format_table(
        ("size", "MP", "grasps", "median ms", "p95 ms", "frames/s", "ms/MP"),
        rows,
        f"detect vs resolution (scene {res['scene']}):",
    )
    se = ", ".join(f"{k} {v:.2f}" for k, v in res["stage_exponent"].items())
    return (
        f"{t}\nlog-log exponent of total ms vs megapixels: {res['exponent']:.3f} over all sizes, "
        f"{res['exponent_from_vga']:.3f} from 640x480 up (per stage, all sizes: {se})"
    )


def plot_resolution(res: dict[str, Any], path: Path) -> Path:
    """Log-log plot of detect ms vs megapixels (total and stages) with a linear reference through the
    640x480 point (or the first point)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mp = np.array([r["megapixels"] for r in res["rows"]])
    tot = np.array([r["total"]["median"] for r in res["rows"]])
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
    ax.plot(mp, tot, "o-", lw=2, color="k", label=f"total (exponent {res['exponent']:.2f})")
    for k in ("support", "target", "surface", "collision", "tbeam"):
        ys = [r["stage_median_ms"].get(k, np.nan) for r in res["rows"]]
        ax.plot(mp, ys, ".--", lw=1, label=k)
    ref_i = int(np.argmin(np.abs(mp - 0.3072)))
    xs = np.geomspace(mp.min(), mp.max(), 20)
    ax.plot(xs, tot[ref_i] * xs / mp[ref_i], ":", color="grey", label="linear reference (∝ MP)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("megapixels")
    ax.set_ylabel("median wall time per frame (ms, 1 core)")
    ax.set_title(f"graspalign.detect vs resolution, scene '{res['scene']}'")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


# -------------------------------------------------------------------------------------------- downsample
def random_boxes(n: int, seed: int = 0) -> list[Box]:
    """``n`` upright boxes on the table at uniform random yaws in [0, 180) deg, offsets within +-5 cm,
    sizes 30-70 x 40-120 x 30-80 mm (the short side fits an 85 mm gripper). Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        size = (rng.uniform(0.03, 0.07), rng.uniform(0.04, 0.12), rng.uniform(0.03, 0.08))
        x, y = rng.uniform(-0.05, 0.05, 2)
        out.append(Box.on_table([float(s) for s in size], float(x), float(y), float(rng.uniform(0.0, 180.0))))
    return out


def box_extent(box: Box, direction_world: np.ndarray) -> float:
    """Extent (m) of ``box`` along the unit ``direction_world``: the distance between the two parallel
    jaws closing along it when both touch the box, ``sum_i size_i |d . axis_i|``."""
    d = np.asarray(direction_world, float)
    d = d / np.linalg.norm(d)
    return float(np.sum(np.asarray(box.size) * np.abs(box.R.T @ d)))


def box_grasp_errors(grasp: Grasp, box: Box, T_world_cam: np.ndarray) -> dict[str, float]:
    """Errors of a grasp on an upright box against the box's geometry.

    Returns:
        ``width_err_mm``: ``grasp.width`` minus the box extent along the grasp's closing axis (mm);
        ``centre_closing_mm``: offset of the grasp centre from the box's mid-plane along the closing
        axis (mm, the centring of eq. 1); ``centre_xy_mm``: horizontal distance from the box's vertical
        axis (mm); ``axis_err_deg``: angle between the horizontal closing axis and the nearest side-face
        normal (deg).
    """
    r = T_world_cam[:3, :3]
    c = r @ grasp.closing_axis
    c_h = np.array([c[0], c[1], 0.0])
    c_h /= np.linalg.norm(c_h)
    p = to_world(grasp.position, T_world_cam)
    off = p - box.c
    ax = box.R[:, :2]  # the two horizontal face normals of an upright box
    cosang = float(np.max(np.abs(ax.T @ c_h)))
    return {
        "width_err_mm": (grasp.width - box_extent(box, c_h)) * 1e3,
        "centre_closing_mm": abs(float(off @ c_h)) * 1e3,
        "centre_xy_mm": float(np.hypot(off[0], off[1])) * 1e3,
        "axis_err_deg": math.degrees(math.acos(min(1.0, cosang))),
    }


def bench_downsample(
    n_boxes: int = 16, factors: Sequence[float] = FACTORS, seed: int = 0, camera: Camera = C.KINECT
) -> dict[str, Any]:
    """Time and accuracy of ``DetectConfig(downsample=f)`` on :func:`random_boxes` (640x480, Kinect noise,
    camera 0.65 m above the table). Each box is detected once untimed (the accuracy sample, also the
    warm-up) and once timed per factor.

    Returns:
        ``{"boxes", "factors": {f: {"found", "time": summarize, errors: {median_abs, p95_abs, max_abs}}}}``.
    """
    pose = top_down_pose(C.CAMERA_HEIGHT)
    boxes = random_boxes(n_boxes, seed)
    depths = [render(Scene((b,)), camera, pose, noise=DepthNoise(), rng=seed + i).depth for i, b in enumerate(boxes)]
    out: dict[str, Any] = {"boxes": n_boxes, "seed": seed, "factors": {}}
    for f in factors:
        cfg = DetectConfig(downsample=f)
        errs: dict[str, list[float]] = {}
        times: list[float] = []
        found = 0
        for b, d in zip(boxes, depths, strict=True):
            det = detect(d, camera, config=cfg)
            times.append(float(C.time_calls(lambda d=d, cfg=cfg: detect(d, camera, config=cfg), 1, warmup=0)[0]))
            if det.best is None:
                continue
            found += 1
            for k, v in box_grasp_errors(det.best, b, pose).items():
                errs.setdefault(k, []).append(v)
        summary = {
            k: {
                "median_abs": float(np.median(np.abs(v))),
                "p95_abs": float(np.percentile(np.abs(v), 95)),
                "max_abs": float(np.max(np.abs(v))),
                "mean": float(np.mean(v)),
            }
            for k, v in errs.items()
        }
        out["factors"][f"{f:g}"] = {"found": found, "time": C.summarize(times), "errors": summary}
    return out


def downsample_table(res: dict[str, Any]) -> str:
    rows = []
    for f, r in res["factors"].items():
        e = r["errors"]

        def g(k: str, s: str, e: dict[str, dict[str, float]] = e) -> float:
            return e[k][s] if k in e else float("nan")

        rows.append(
            (
                f,
                f"{r['found']}/{res['boxes']}",
                r["time"]["median"],
                r["time"]["p95"],
                g("width_err_mm", "median_abs"),
                g("width_err_mm", "max_abs"),
                g("width_err_mm", "mean"),
                g("centre_closing_mm", "median_abs"),
                g("centre_closing_mm", "max_abs"),
                g("centre_xy_mm", "median_abs"),
                g("axis_err_deg", "median_abs"),
                g("axis_err_deg", "max_abs"),
            )
        )
    return C.format_table(
        (
            "factor",
            "grasped",
            "median ms",
            "p95 ms",
            "|w err| med mm",
            "|w err| max mm",
            "w err mean mm",
            "centre (closing) med mm",
            "max mm",
            "centre xy med mm",
            "axis med deg",
            "axis max deg",
        ),
        rows,
        f"downsample: time and accuracy on {res['boxes']} boxes at random yaws (best grasp):",
    )


# ------------------------------------------------------------------------------------------------- hooks
def bench_simulation(repeats: int) -> dict[str, Any]:
    """Hook for the simulator's trials/s per core, measured elsewhere (``graspalign.sim``): replace this
    function or set ``EXTRA["simulation"]`` to a ``(repeats) -> dict`` callable to fold it into bench.json."""
    return {"skipped": "simulation trials/s per core are measured by the simulation benchmark, not here"}


EXTRA: dict[str, Callable[[int], dict[str, Any]]] = {"simulation": bench_simulation}


# -------------------------------------------------------------------------------------------------- main
def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="example: .venv/bin/python benchmarks/bench_detect.py --repeats 30",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--repeats", type=int, default=20, help="timed runs per measurement (default 20)")
    p.add_argument("--out", type=Path, default=Path("out/bench"), help="output directory (default out/bench)")
    p.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated subset of {','.join(SECTIONS)} (default all)",
    )
    p.add_argument("--frames-per-scene", type=int, default=3, help="noise seeds per synthetic scene (default 3)")
    p.add_argument("--boxes", type=int, default=16, help="random boxes of the downsample accuracy test")
    p.add_argument("--no-real", action="store_true", help="skip the real gqcnn frames")
    a = p.parse_args(argv)
    unknown = set(a.sections.split(",")) - set(SECTIONS)
    if unknown or a.repeats < 1 or a.frames_per_scene < 1 or a.boxes < 1:
        p.error(f"bad arguments (unknown sections {sorted(unknown)})" if unknown else "counts must be >= 1")
    return a


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the selected benchmarks, print the tables, write ``bench.json`` (and ``resolution.png``)."""
    a = _parse(argv)
    C.single_thread()
    sections = a.sections.split(",")
    report: dict[str, Any] = {"machine": C.machine_info(), "repeats": a.repeats}
    m = report["machine"]
    probes = report["speed_probe_ms"] = {"start": C.speed_probe()}
    print(
        f"# machine: {m['cpu_model']}, {m['cores_available']} cores available,"
        f" load {m['load_average_1_5_15']}, versions {m['versions']}, compiled kernels {m['compiled_kernels']};"
        f" speed probe {probes['start']:.2f} ms"
    )
    frames: list[C.Frame] = []
    if {"detect", "realign", "planes"} & set(sections):
        for s in range(a.frames_per_scene):
            frames += C.synthetic_frames(C.KINECT, s)
        if not a.no_real:
            real, why = C.real_frames()
            if why:
                print(why)
            report["real_frames"] = why or f"{len(real)} frames from {C.REAL_DIR}"
            frames += real
    first = list({f.name: f for f in reversed(frames)}.values())[::-1]  # one frame per scene, noise seed 0
    # Long-lived objects (modules, frames) out of the collector's way: a full collection before every
    # timed call (C.timed) would walk them all and evict the caches, ~0.7 ms a camera loop never pays.
    gc.freeze()
    report["gc_frozen_objects"] = gc.get_freeze_count()
    if "detect" in sections:
        report["detect"] = bench_detect_frames(frames, a.repeats)
        print(detect_tables(report["detect"]))
    if "realign" in sections:
        report["realign"] = bench_realign(first, a.repeats)
        print(realign_table(report["realign"]))
    if "planes" in sections:
        import bench_planes_open3d

        report["planes_vs_open3d"] = bench_planes_open3d.bench_planes(first, a.repeats)
        print(bench_planes_open3d.planes_table(report["planes_vs_open3d"]))
        gc.freeze()  # bench_planes unfreezes on exit
    if "resolution" in sections:
        report["resolution"] = bench_resolution(a.repeats)
        report["resolution"]["plot"] = str(plot_resolution(report["resolution"], a.out / "resolution.png"))
        print(resolution_table(report["resolution"]))
        print(f"plot: {report['resolution']['plot']}")
    if "downsample" in sections:
        report["downsample"] = bench_downsample(a.boxes)
        print(downsample_table(report["downsample"]))
    if "memory" in sections:
        import bench_memory

        report["memory"] = bench_memory.bench_memory(a.out)
        print(bench_memory.memory_table(report["memory"]))
    for name, fn in EXTRA.items():
        if name in sections:
            report[name] = fn(a.repeats)
            print(f"{name}: {report[name]}")
    report["machine"]["load_average_at_end"] = C.machine_info()["load_average_1_5_15"]
    probes["end"] = C.speed_probe()
    print(
        f"# speed probe: {probes['start']:.2f} ms at the start, {probes['end']:.2f} ms at the end"
        " (a fixed reference workload: a slower machine gives a larger number)"
    )
    path = C.write_json(a.out / "bench.json", report)
    print(f"wrote {path}")
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
