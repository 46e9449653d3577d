"""How much the machine's speed drifts while it measures (numbers on a shared machine).

Alternates the fixed reference workload ``_common.speed_probe`` with ``detect`` on the synthetic
benchmark scenes for ``--seconds``, then prints the range of both and their correlation. A high
correlation means a slow detect is a slow machine, not slow code: compare runs by their probes.

Usage::

    .venv/bin/python benchmarks/bench_drift.py [--seconds 60] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign.pipeline import detect


def drift(seconds: float, frames: Sequence[C.Frame]) -> dict[str, Any]:
    """Pairs (probe ms, median detect ms over ``frames``) taken back to back for ``seconds``."""
    for f in frames:
        detect(f.depth, f.camera, roi=f.roi)
    probe, det = [], []
    end = time.monotonic() + seconds
    while time.monotonic() < end or not probe:
        probe.append(C.speed_probe(5))
        det.append(float(np.median([C.timed(lambda f=f: detect(f.depth, f.camera, roi=f.roi))[1] for f in frames])))
    p, d = np.array(probe), np.array(det)
    corr = float(np.corrcoef(p, d)[0, 1]) if len(p) > 2 and p.std() > 0 and d.std() > 0 else float("nan")
    return {
        "pairs": len(p),
        "probe_ms": C.summarize(p),
        "detect_ms": C.summarize(d),
        "correlation": corr,
        "probe_range": [float(p.min()), float(p.max())],
        "detect_range": [float(d.min()), float(d.max())],
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    a = ap.parse_args(argv)
    C.single_thread()
    res = drift(a.seconds, C.synthetic_frames())
    res["machine"] = C.machine_info()
    (p0, p1), (d0, d1) = res["probe_range"], res["detect_range"]
    print(
        f"{res['pairs']} pairs over {a.seconds:g} s: probe {p0:.2f}-{p1:.2f} ms, detect (median of the scenes)"
        f" {d0:.2f}-{d1:.2f} ms, correlation {res['correlation']:.2f}"
    )
    print(f"wrote {C.write_json(a.out / 'drift.json', res)}")
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
