"""Latency of the automatic workspace and the heap detection, A/B against detection without them (one core).

On the frames of ``bench_detect.py`` (synthetic scenes; the real PrimeSense frames run twice: with their
table ROI and without any ROI, where the workspace is found in the image), each call of one configuration is
followed by a call of every other, so that the machine's speed drift lands on all of them alike:

* ``plain``: ``DetectConfig(auto_workspace=False, heap=HeapConfig(rescue=False, objects=1))``, detection as
  before;
* ``default``: the defaults (automatic workspace when there is no ROI; in a heap, the next-highest objects
  when the z_min object offers no grasp);
* ``objects3``: the defaults with ``HeapConfig(objects=3)``: alternatives from up to three objects.

Usage::

    .venv/bin/python benchmarks/bench_workspace.py [--repeats N] [--out DIR]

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

CONFIGS = {"plain": DetectConfig(auto_workspace=False, heap=HeapConfig(rescue=False, objects=1)),
           "default": DetectConfig(), "objects3": DetectConfig(heap=HeapConfig(objects=3))}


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
            info.setdefault(name, {})[k] = {"grasps": len(det.grasps), "realigned": det.realignment is not None,
                                            "heap_targets": det.timing_ms.get("heap_targets", 1.0)}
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
        rows.append([name, f"{p:.2f}", f"{q:.2f}", f"{q / p:.2f}x", res["results"][name]["default"]["heap_targets"],
                     f"{o:.2f}", f"{o / p:.2f}x", res["results"][name]["objects3"]["heap_targets"]])
    worst = max(d["default"]["median"] for d in res["frames"].values())
    return C.format_table(["frame", "plain ms", "default ms", "ratio", "targets", "objects=3 ms", "ratio", "targets"],
                          rows, title=f"detect medians, {res['repeats']} calls each; slowest default {worst:.2f} ms")


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    a = ap.parse_args(argv)
    C.single_thread()
    res = run(a.repeats)
    print(table(res))
    a.out.mkdir(parents=True, exist_ok=True)
    C.write_json(a.out / "bench_workspace.json", res)
    ratios = [d["default"]["median"] / d["plain"]["median"] for d in res["frames"].values()]
    print(f"probe {C.speed_probe():.2f} ms; median ratio {np.median(ratios):.2f}x")
    return res


if __name__ == "__main__":
    main()
