"""UR5e closed-form inverse kinematics of a batch of poses (``graspalign.robot.UR5e.ik`` and ``ik_all``).

Times ``ik`` (every solution within the joint limits, one ``(k, 6)`` array per pose: the 8 branches, each
verified against the forward kinematics, shifted into the limits, duplicates dropped) and ``ik_all`` (the
padded ``(n, 8, 6)`` branches) on ``--poses`` flange poses from random joint vectors, with the compiled
kernels and with the numpy references (``_native.kernels = None``, as ``GRASPALIGN_NO_C=1``), interleaved
repeat by repeat so that both see the same machine speed, ``--repeats`` times each; prints the medians, the
speed probe (``_common.speed_probe``) at the start and the end, the machine and the solution counts.
Goal: ``ik`` of 10,000 poses in <= 50 ms (one thread).

    .venv/bin/python benchmarks/bench_ik.py --poses 10000 --repeats 30
"""

from __future__ import annotations

import argparse
import json

import _common as C  # sets the thread limits before numpy loads
import numpy as np

from graspalign import _native
from graspalign.robot import UR5e


def run(poses: int = 10_000, repeats: int = 30, seed: int = 0) -> dict:
    C.single_thread()
    arm = UR5e()
    q = np.random.default_rng(seed).uniform(-np.pi, np.pi, size=(poses, 6))
    T = arm.fk(q)
    probe_start = C.speed_probe()
    ext = _native.kernels
    modes = {"compiled": ext, "numpy": None} if ext is not None else {"numpy": None}
    steps = {"ik": lambda: arm.ik(T), "ik_all": lambda: arm.ik_all(T)}
    samples: dict[str, dict[str, list[float]]] = {m: {s: [] for s in steps} for m in modes}
    try:
        for kernels in modes.values():  # warm-up
            _native.kernels = kernels
            for fn in steps.values():
                fn()
        for _ in range(repeats):
            for mode, kernels in modes.items():
                _native.kernels = kernels
                for step, fn in steps.items():
                    samples[mode][step].append(C.timed(fn)[1])
    finally:
        _native.kernels = ext
    fk_times = C.time_calls(lambda: arm.fk(q), repeats)
    probe_end = C.speed_probe()
    counts = np.array([len(s) for s in arm.ik(T)])
    return {
        "poses": poses,
        "ms": {m: {s: C.summarize(v) for s, v in by_step.items()} for m, by_step in samples.items()},
        "fk_ms": C.summarize(fk_times),
        "speed_probe_ms": {"start": probe_start, "end": probe_end},
        "solutions_per_pose_mean": float(counts.mean()),
        "poses_without_solution": int((counts == 0).sum()),
        "machine": C.machine_info(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--poses", type=int, default=10_000)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    a = p.parse_args(argv)
    r = run(a.poses, a.repeats)
    m, probe = r["machine"], r["speed_probe_ms"]
    print(
        f"machine: {m['cpu_model']}, {m['logical_cores']} cores, load {m['load_average_1_5_15']}, "
        f"numpy {m['versions'].get('numpy')}, git {m['git_head']}; "
        f"speed probe {probe['start']:.2f} ms at the start, {probe['end']:.2f} ms at the end"
    )
    for step, what in (("ik", "solutions within the limits"), ("ik_all", "8 verified branches")):
        parts = [
            f"{mode} median {s['median']:.1f} ms (min {s['min']:.1f}, p95 {s['p95']:.1f})"
            for mode, s in ((mode, by_step[step]) for mode, by_step in r["ms"].items())
        ]
        print(f"{step} of {r['poses']} poses ({what}): " + "; ".join(parts))
    print(
        f"fk of {r['poses']} joint vectors: median {r['fk_ms']['median']:.2f} ms; "
        f"{r['solutions_per_pose_mean']:.2f} solutions per pose, {r['poses_without_solution']} poses without"
    )
    if a.json:
        C.write_json(C.Path(a.json), r)
    else:
        print(json.dumps({k: v for k, v in r.items() if k != "machine"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
