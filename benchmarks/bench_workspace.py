"""Latency of the automatic workspace and the heap detection, A/B against detection without them (one core).

On the frames of ``bench_detect.py`` (synthetic scenes; the real PrimeSense frames run twice: with their
table ROI and without any ROI, where the workspace is found in the image), each call of one configuration is
followed by a call of every other, so that the machine's speed drift lands on all of them alike:

* ``plain``: ``DetectConfig(auto_workspace=False, heap=HeapConfig(rescue=False, objects=1))``, detection as
  before;
* ``default``: the defaults (automatic workspace when there is no ROI; in a heap, the next-highest objects
  when the z_min object offers no grasp);
* ``objects3``: the defaults with ``HeapConfig(objects=3)``: alternatives from up to three objects.

With ``--accuracy`` it prints instead, for the shared real frames without ROI (PrimeSense and PhoXi), where
the best grasp lies (on the segmask dilated 4 px, on which object: the segmask cut where neighbouring depths
differ by more than 1 cm), its width against that object's extent on the closing line, and the number of
distinct objects among the top five, for ``plain`` (no workspace, no heaps), the defaults and ``objects=3``.

Usage::

    .venv/bin/python benchmarks/bench_workspace.py [--repeats N] [--out DIR] [--accuracy]

prints a table of medians per frame and writes ``DIR/bench_workspace.json`` (default ``out/bench/``).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign.heaps import HeapConfig
from graspalign.pipeline import DetectConfig, detect

CONFIGS = {
    "plain": DetectConfig(auto_workspace=False, heap=HeapConfig(rescue=False, objects=1)),
    "default": DetectConfig(),
    "objects3": DetectConfig(heap=HeapConfig(objects=3)),
}


def frames() -> list[tuple[str, C.Frame, tuple[int, int, int, int] | None]]:
    out = [(f.name, f, f.roi) for f in C.synthetic_frames()]
    real, _ = C.real_frames()
    for f in real:
        out.append((f.name + "_roi", f, f.roi))
        out.append((f.name + "_auto", f, None))
    return out


def run(repeats: int) -> dict[str, Any]:
    fr = frames()
    ms: dict[str, dict[str, list[float]]] = {name: {k: [] for k in CONFIGS} for name, _, _ in fr}
    info: dict[str, dict[str, Any]] = {}
    for name, f, roi in fr:  # warm-up, and what each configuration returns
        for k, cfg in CONFIGS.items():
            det = detect(f.depth, f.camera, roi=roi, config=cfg)
            info.setdefault(name, {})[k] = {
                "grasps": len(det.grasps),
                "realigned": det.realignment is not None,
                "heap_targets": det.timing_ms.get("heap_targets", 1.0),
            }
    for _ in range(repeats):
        for name, f, roi in fr:
            for k, cfg in CONFIGS.items():
                _, t = C.timed(lambda f=f, roi=roi, cfg=cfg: detect(f.depth, f.camera, roi=roi, config=cfg))
                ms[name][k].append(t)
    rows = {name: {k: C.summarize(v) for k, v in d.items()} for name, d in ms.items()}
    return {"machine": C.machine_info(), "repeats": repeats, "frames": rows, "results": info}


def table(res: dict[str, Any]) -> str:
    rows = []
    for name, d in res["frames"].items():
        p, q, o = d["plain"]["median"], d["default"]["median"], d["objects3"]["median"]
        rows.append(
            [
                name,
                f"{p:.2f}",
                f"{q:.2f}",
                f"{q / p:.2f}x",
                res["results"][name]["default"]["heap_targets"],
                f"{o:.2f}",
                f"{o / p:.2f}x",
                res["results"][name]["objects3"]["heap_targets"],
                f"{d['plain']['min']:.2f}",
                f"{d['default']['min']:.2f}",
            ]
        )
    worst = max(d["default"]["median"] for d in res["frames"].values())
    return C.format_table(
        [
            "frame",
            "plain ms",
            "default ms",
            "ratio",
            "targets",
            "objects=3 ms",
            "ratio",
            "targets",
            "plain min",
            "default min",
        ],
        rows,
        title=f"detect medians (and minima), {res['repeats']} calls each; slowest default median {worst:.2f} ms",
    )


def accuracy() -> str:
    import cv2

    from graspalign import load_camera

    root = C.REAL_DIR.parent
    items = [
        (p, root / "gqcnn-primesense" / "primesense.intr")
        for sub in ("single_object", "clutter")
        for p in sorted((root / "gqcnn-primesense" / sub).glob("depth_*.npy"))
    ]
    items += [(p, root / "gqcnn-phoxi" / "phoxi.intr") for p in sorted((root / "gqcnn-phoxi").glob("depth_*.npy"))]
    rows = []
    for p, intr in items:
        cam = load_camera(intr)
        d = np.load(p).astype(np.float32)
        d = d[..., 0] if d.ndim == 3 else d
        m = cv2.imread(str(p.with_name(p.name.replace("depth", "segmask").replace(".npy", ".png"))), 0) > 0
        lab = cv2.dilate(C.segmask_objects(d, m).astype(np.float32), np.ones((9, 9), np.uint8)).astype(int)  # 4 px
        near = cv2.dilate(m.view(np.uint8), np.ones((9, 9), np.uint8)).view(bool)
        row: list[object] = [f"{p.parent.name}/{p.stem}"]
        for cfg in (CONFIGS["plain"], CONFIGS["default"], CONFIGS["objects3"]):
            det = detect(d, cam, config=cfg)
            px = [(round(g.pixel[0]), round(g.pixel[1])) for g in det.grasps]
            g = det.best
            if g is None:
                row += ["no grasp", "", ""]
                continue
            u, v = px[0]
            on = f"{'yes' if near[v, u] else 'NO'} (object {lab[v, u]})"
            row += [on, f"{1e3 * g.width:.0f} / {1e3 * g.opening:.0f}", len({lab[b, a] for a, b in px[:5]} - {0})]
        rows.append(row)
    return C.format_table(
        [
            "frame",
            "plain: best on segmask",
            "width / opening mm",
            "objects in top 5",
            "default: best on segmask",
            "width / opening",
            "objects in top 5",
            "objects=3: best on segmask",
            "width / opening",
            "objects in top 5",
        ],
        rows,
        title="no ROI, no mask: the automatic workspace on the shared real frames",
    )


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    ap.add_argument("--accuracy", action="store_true", help="the real-frame accuracy table instead of timing")
    a = ap.parse_args(argv)
    C.single_thread()
    if a.accuracy:
        print(accuracy())
        return {}
    res = run(a.repeats)
    print(table(res))
    a.out.mkdir(parents=True, exist_ok=True)
    C.write_json(a.out / "bench_workspace.json", res)
    ratios = [d["default"]["median"] / d["plain"]["median"] for d in res["frames"].values()]
    print(f"probe {C.speed_probe():.2f} ms; median ratio {np.median(ratios):.2f}x")
    return res


if __name__ == "__main__":
    main()
