"""Latency of the push planner (:func:`graspalign.push.plan_push`, one core) on the frames of ``bench_detect.py``.

For each synthetic frame and each real PrimeSense frame (without ROI: the automatic workspace), the push of
the detector's target (``Detection.surface_mask``, inside ``Detection.workspace_mask``) is planned; the
detection runs once, outside the timing. A push is planned only when a round offers no grasp, so its time
adds to such rounds, not to ``detect``.

Usage::

    .venv/bin/python benchmarks/bench_push.py [--repeats N] [--out DIR]

prints a table of medians per frame (and whether a push was found) and writes ``DIR/bench_push.json``
(default ``out/bench/``).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign.gripper import Gripper
from graspalign.pipeline import detect
from graspalign.push import plan_push


def run(repeats: int, frames: list[C.Frame] | None = None) -> dict[str, Any]:
    if frames is None:
        real, _ = C.real_frames()
        frames = [*C.synthetic_frames(), *real]
    gripper = Gripper()
    rows: dict[str, Any] = {}
    for f in frames:
        det = detect(f.depth, f.camera, gripper)
        args = {"allowed": det.workspace_mask, "target_mask": det.surface_mask}
        push = plan_push(f.depth, f.camera, gripper, **args)
        ms = [C.timed(lambda f=f, a=args: plan_push(f.depth, f.camera, gripper, **a))[1] for _ in range(repeats)]
        rows[f"{f.name}_{f.group}"] = {
            "push": push is not None,
            "travel_m": None if push is None else round(push.travel, 4),
            "ms": C.summarize(ms),
        }
    return {"machine": C.machine_info(), "repeats": repeats, "frames": rows}


def table(res: dict[str, Any]) -> str:
    lines = ["| frame | push | travel (m) | median ms | p95 ms |", "|---|---|---|---|---|"]
    for name, r in res["frames"].items():
        travel = "-" if r["travel_m"] is None else f"{r['travel_m']:.3f}"
        lines.append(
            f"| {name} | {'yes' if r['push'] else 'no'} | {travel} | {r['ms']['median']:.1f} | {r['ms']['p95']:.1f} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    a = ap.parse_args(argv)
    C.single_thread()
    res = run(a.repeats)
    print(table(res))
    C.write_json(a.out / "bench_push.json", res)
    med = [r["ms"]["median"] for r in res["frames"].values()]
    print(f"probe {C.speed_probe():.2f} ms; median over frames {np.median(med):.1f} ms")
    return res


if __name__ == "__main__":
    main()
