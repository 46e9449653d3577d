"""Interleaved A/B latency of ``detect`` and ``realign`` in one process, on the benchmark frames.

Two comparisons (one core, as the other benchmarks):

* ``--against SRC``: this checkout against another one's package (``SRC`` = its ``src`` directory with the
  extension built in place, e.g. ``git worktree add /tmp/old <commit>`` and ``python setup.py build_ext
  --inplace`` there), loaded as ``graspalign_old``. Every result is first compared bit for bit.
* ``--numpy``: the compiled kernels against the numpy reference paths (``_native.kernels = None``, what
  ``GRASPALIGN_NO_C=1`` selects), alternately in the same process.

With ``--against``, both packages run the detection that commits before the automatic workspace (19cf62f),
the heap search (363bbaf), the support-noise flattening (5f570ad) and the pads' margin (0a24de0) knew:
``auto_workspace=False``, ``HeapConfig(objects=1, rescue=False)``, ``CollisionConfig(support_noise=0,
pad_margin=0)``, each set only where the package's config has the field (``--current-defaults``: each
package's own defaults instead). The A/B then measures the code, not the later features.

The two variants alternate call by call (and swap order every round), so a slow spell of a shared machine
lands on both alike. Prints per-scene medians (ms) and the median per-call ratio B/A with its quartiles.

Usage::

    .venv/bin/python benchmarks/bench_ab.py --numpy [--rounds 40] [--cpu]
    .venv/bin/python benchmarks/bench_ab.py --against /tmp/old/src [--rounds 40] [--cpu] [--current-defaults]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import sys
import time
from collections.abc import Callable
from typing import Any

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign import _native
from graspalign import pipeline as new_pipeline


def _load_old(src: str) -> Any:
    spec = importlib.util.spec_from_file_location(
        "graspalign_old", f"{src}/graspalign/__init__.py", submodule_search_locations=[f"{src}/graspalign"]
    )
    assert spec is not None and spec.loader is not None
    old = importlib.util.module_from_spec(spec)
    sys.modules["graspalign_old"] = old
    spec.loader.exec_module(old)
    native = importlib.import_module("graspalign_old._native")
    if not _native.disabled():  # its loader imports by the installed package's name: point it at its own build
        for attr, ext in (("cfront", "_cfront"), ("ccollision", "_ccollision"), ("kernels", "_ckernels")):
            if hasattr(native, attr):
                try:
                    setattr(native, attr, importlib.import_module(f"graspalign_old.{ext}"))
                except ImportError:
                    pass
    return importlib.import_module("graspalign_old.pipeline"), importlib.import_module("graspalign_old.camera")


# Later features switched off (field -> value), where a package's config has the field.
_LEGACY = {"auto_workspace": False}
_LEGACY_HEAP = {"objects": 1, "rescue": False}
_LEGACY_COLLISION = {"support_noise": 0.0, "pad_margin": 0.0}


def _legacy_config(pipeline: Any) -> Any:
    """The package's DetectConfig with the later features off (None: its defaults already are that)."""
    config_cls = pipeline.DetectConfig
    cfg = config_cls()
    names = {f.name for f in dataclasses.fields(cfg)}
    changes: dict[str, Any] = {k: v for k, v in _LEGACY.items() if k in names}
    for field, legacy in (("heap", _LEGACY_HEAP), ("collision", _LEGACY_COLLISION)):
        if field in names:
            sub = getattr(cfg, field)
            sub_names = {f.name for f in dataclasses.fields(sub)}
            kw = {k: v for k, v in legacy.items() if k in sub_names}
            if kw:
                changes[field] = dataclasses.replace(sub, **kw)
    return dataclasses.replace(cfg, **changes) if changes else None


def _bits(x: Any, fields: set[str] | None = None) -> Any:
    """A hashable bit-exact form of a result (timings left out; of a dataclass only the ``fields`` named,
    default all)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        names = [f.name for f in dataclasses.fields(x) if f.name != "timing_ms"]
        return tuple((n, _bits(getattr(x, n))) for n in names if fields is None or n in fields)
    if isinstance(x, np.ndarray):
        return (x.dtype.str, x.shape, x.tobytes())
    if isinstance(x, (list, tuple)):
        return tuple(_bits(v) for v in x)
    if isinstance(x, dict):
        return tuple((k, _bits(v)) for k, v in sorted(x.items()) if k != "timing_ms")
    if isinstance(x, float):
        return x.hex()
    return repr(x)


def _same(a: Any, b: Any) -> bool:
    """Whether two results agree bit for bit on what both versions report: a field only one version's result
    class has (e.g. ``Detection.workspace``, added later) is left out, at every level."""
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        common = {f.name for f in dataclasses.fields(a)} & {f.name for f in dataclasses.fields(b)} - {"timing_ms"}
        return all(_same(getattr(a, n), getattr(b, n)) for n in sorted(common))
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(_bits(a) == _bits(b))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--against", metavar="SRC", help="the other checkout's src directory (A)")
    group.add_argument("--numpy", action="store_true", help="A: the compiled kernels, B: the numpy references")
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--cpu", action="store_true", help="time by the process's CPU time instead of wall time")
    ap.add_argument(
        "--current-defaults",
        action="store_true",
        help="with --against: each package's own defaults (else both with the later features off)",
    )
    args = ap.parse_args()
    frames = C.synthetic_frames() + C.real_frames()[0]
    ext = _native.kernels
    variants: dict[str, Callable[[], None]]
    if args.numpy:
        if ext is None:
            sys.exit("the compiled kernels are not loaded (not built, or GRASPALIGN_NO_C is set)")

        def compiled() -> None:
            _native.kernels = ext

        def numpy_only() -> None:
            _native.kernels = None

        variants = {"compiled": compiled, "numpy": numpy_only}
        mods = {"compiled": new_pipeline, "numpy": new_pipeline}
        cams = {name: [f.camera for f in frames] for name in variants}
        configs: dict[str, Any] = {name: None for name in variants}
    else:
        old_pipeline, old_camera = _load_old(args.against)
        variants = {"old": lambda: None, "new": lambda: None}
        mods = {"old": old_pipeline, "new": new_pipeline}

        def old_cam(c: Any) -> Any:
            return old_camera.Camera(**{f.name: getattr(c, f.name) for f in dataclasses.fields(c) if f.init})

        cams = {"old": [old_cam(f.camera) for f in frames], "new": [f.camera for f in frames]}
        configs = {name: None if args.current_defaults else _legacy_config(mods[name]) for name in variants}
        print(
            "configs: "
            + ("each package's defaults" if args.current_defaults else "later features off")
            + "; "
            + ", ".join(f"{k}: {'defaults' if c is None else 'changed'}" for k, c in configs.items())
        )
        mismatches = 0
        for i, f in enumerate(frames):
            for fn in ("detect", "realign"):
                kw = {"roi": f.roi} if fn == "detect" else {}
                a = getattr(old_pipeline, fn)(f.depth, cams["old"][i], config=configs["old"], **kw)
                b = getattr(new_pipeline, fn)(f.depth, cams["new"][i], config=configs["new"], **kw)
                if not _same(a, b):
                    mismatches += 1
                    print(f"DIFFERENT: {fn} on {f.name}")
        print(f"bit-identical: {2 * len(frames) - mismatches}/{2 * len(frames)} detect/realign results")
    names = list(variants)
    # Wall time, and this process's CPU time: on a loaded machine the latter leaves out the waits for a core.
    clock = time.process_time if args.cpu else time.perf_counter
    ms: dict[tuple[str, str], list[tuple[str, float]]] = {(s, v): [] for s in ("detect", "realign") for v in names}
    pc = clock
    for r in range(args.rounds):
        for i, f in enumerate(frames):
            for v in names if r % 2 == 0 else names[::-1]:
                variants[v]()
                cam, mod, cfg = cams[v][i], mods[v], configs[v]
                t = pc()
                mod.detect(f.depth, cam, roi=f.roi, config=cfg)
                ms[("detect", v)].append((f.name, (pc() - t) * 1e3))
                t = pc()
                mod.realign(f.depth, cam, config=cfg)
                ms[("realign", v)].append((f.name, (pc() - t) * 1e3))
    if ext is not None:
        _native.kernels = ext
    a, b = names
    info = C.machine_info()
    print(
        f"{info['cpu_model']}, load average {info['load_average_1_5_15']}; {args.rounds} rounds over "
        f"{len(frames)} frames; median {'CPU' if args.cpu else 'wall'} ms"
    )
    for stage in ("detect", "realign"):
        print(f"\n{stage}: scene  {a}  {b}  ({b}/{a})")
        for scene in dict.fromkeys(f.name for f in frames):
            ta = np.median([t for n, t in ms[(stage, a)] if n == scene])
            tb = np.median([t for n, t in ms[(stage, b)] if n == scene])
            print(f"  {scene:24s} {ta:7.2f} {tb:7.2f}  {tb / ta:5.2f}")
        ra = np.array([t for _, t in ms[(stage, a)]])
        rb = np.array([t for _, t in ms[(stage, b)]])
        q = np.percentile(rb / ra, [25, 50, 75])
        print(
            f"  all: median {np.median(ra):.2f} vs {np.median(rb):.2f} ms; per-call ratio {b}/{a} "
            f"{q[1]:.3f} (quartiles {q[0]:.3f}-{q[2]:.3f}), n = {len(ra)}"
        )


if __name__ == "__main__":
    main()
