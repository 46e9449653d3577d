"""Measured gain of the end tool realignment (paper 3.2) over a single view, in the MuJoCo simulation.

Runs the paper's protocol for K = 0, 1, 3 reorientations, once with graspalign's full detection and once
with the paper's top-surface-only detection (``DetectConfig(silhouette_fallback=False)``), where the
realignment is the only way out of a view without a grasp. Prints a Markdown table (successes / attempts).

    python benchmarks/bench_realign_gain.py --setup 3 --objects a-f --runs 10
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _run(args: tuple[int, tuple[str, ...], int, int, bool]) -> tuple[int, int, int]:
    from graspalign.pipeline import DetectConfig
    from graspalign.sim.trial import RunConfig, run_scene

    setup, objects, seed, k, fallback = args
    cfg = RunConfig(
        setup=setup, objects=objects, seed=seed, max_reorientations=k, detect=DetectConfig(silhouette_fallback=fallback)
    )
    atts = run_scene(cfg)
    return (
        sum(a.record["success"] for a in atts),
        len(atts),
        sum(a.record["reorientations"] > 0 and a.record["success"] for a in atts),
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--setup", type=int, default=3)
    p.add_argument("--objects", default="a-f")
    p.add_argument("--runs", type=int, default=10, help="runs per object (setup 1) or scene runs (2, 3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    from graspalign.sim.objects import parse_object_keys

    keys = parse_object_keys(a.objects)
    groups = [(k,) for k in keys] if a.setup == 1 else [keys]
    seeds = np.random.SeedSequence(a.seed).generate_state(a.runs * len(groups)).tolist()
    print("| detection | K=0 | K=1 | K=3 | successes after a realignment (K=1 / K=3) |\n|---|---|---|---|---|")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as ex:
        for fallback, name in ((False, "paper (top surface only)"), (True, "graspalign (with silhouette fallback)")):
            cells, rescued = [], []
            for k in (0, 1, 3):
                jobs = [
                    (a.setup, g, int(seeds[i * len(groups) + j]), k, fallback)
                    for i in range(a.runs)
                    for j, g in enumerate(groups)
                ]
                res = list(ex.map(_run, jobs))
                ok, n, r = (sum(x[i] for x in res) for i in range(3))
                cells.append(f"{ok}/{n} ({100 * ok / max(n, 1):.0f} %)")
                rescued.append(str(r))
            print(f"| {name} | {cells[0]} | {cells[1]} | {cells[2]} | {rescued[1]} / {rescued[2]} |")
    print(f"\nsetup {a.setup}, objects {a.objects}, {a.runs} runs, seed {a.seed}: {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
