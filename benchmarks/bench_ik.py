"""UR5e closed-form inverse kinematics of a batch of poses (``graspalign.robot.UR5e.ik_all``).

Times ``ik_all`` (all 8 branches, each verified against the forward kinematics) on ``--poses`` flange poses
from random joint vectors, ``--repeats`` times, and prints the median, the machine and the solution counts.
Goal: 10,000 poses in <= 50 ms (one thread).

    .venv/bin/python benchmarks/bench_ik.py --poses 10000 --repeats 20
"""

from __future__ import annotations

import argparse
import json

import _common as C  # sets the thread limits before numpy loads
import numpy as np

from graspalign.robot import UR5e


def run(poses: int = 10_000, repeats: int = 20, seed: int = 0) -> dict:
    C.single_thread()
    arm = UR5e()
    q = np.random.default_rng(seed).uniform(-np.pi, np.pi, size=(poses, 6))
    T = arm.fk(q)
    times = C.time_calls(lambda: arm.ik_all(T), repeats)
    _, ok = arm.ik_all(T)
    fk_times = C.time_calls(lambda: arm.fk(q), repeats)
    return {
        "poses": poses,
        "ik_all_ms": C.summarize(times),
        "fk_ms": C.summarize(fk_times),
        "solutions_per_pose_mean": float(ok.sum(axis=1).mean()),
        "poses_without_solution": int((ok.sum(axis=1) == 0).sum()),
        "machine": C.machine_info(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--poses", type=int, default=10_000)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    a = p.parse_args(argv)
    r = run(a.poses, a.repeats)
    m = r["machine"]
    print(
        f"machine: {m['cpu_model']}, {m['logical_cores']} cores, load {m['load_average_1_5_15']}, "
        f"numpy {m['versions'].get('numpy')}, git {m['git_head']}"
    )
    ik, fk = r["ik_all_ms"], r["fk_ms"]
    print(
        f"ik_all of {r['poses']} poses: median {ik['median']:.1f} ms (min {ik['min']:.1f}, p95 {ik['p95']:.1f}; "
        f"{r['solutions_per_pose_mean']:.2f} verified solutions per pose, {r['poses_without_solution']} without)"
    )
    print(f"fk of {r['poses']} joint vectors: median {fk['median']:.2f} ms")
    if a.json:
        C.write_json(C.Path(a.json), r)
    else:
        print(json.dumps({k: v for k, v in r.items() if k != "machine"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
