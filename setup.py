"""Optional compiled kernels (bit-identical to the numpy reference paths, which stay the fallback).

Everything else about the package is in pyproject.toml. The extension is ``optional``: where no C compiler
is present the install still succeeds and graspalign runs the numpy code paths. Its sources are
``src/graspalign/_c/``, one file per Python module it accelerates.
"""

from pathlib import Path

from setuptools import Extension, setup

# -ffp-contract=off: no fused multiply-adds, so every float operation rounds exactly like numpy's.
_FLAGS = ["-O3", "-std=c99", "-ffp-contract=off", "-fno-fast-math", "-fno-strict-aliasing", "-Wall", "-Wextra"]
_SOURCES = sorted(str(p.as_posix()) for p in Path("src/graspalign/_c").glob("*.c"))

setup(
    ext_modules=[
        Extension(
            "graspalign._ckernels",
            _SOURCES,
            depends=["src/graspalign/_c/kernels.h"],
            extra_compile_args=_FLAGS,
            optional=True,
        )
    ],
)
