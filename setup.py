"""Optional compiled kernels (bit-identical to the numpy reference paths, which stay the fallback).

Everything else about the package is in pyproject.toml. The extensions are ``optional``: where no C
compiler is present the install still succeeds and graspalign runs the numpy code paths.
"""

from setuptools import Extension, setup

# -ffp-contract=off: no fused multiply-adds, so every float operation rounds exactly like numpy's.
_FLAGS = ["-O3", "-std=c99", "-ffp-contract=off", "-fno-fast-math", "-fno-strict-aliasing"]

setup(
    ext_modules=[
        Extension(f"graspalign.{name}", [f"src/graspalign/{name}.c"], extra_compile_args=_FLAGS, optional=True)
        for name in ("_ccollision", "_cfront")
    ],
)
