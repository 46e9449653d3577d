"""The optional compiled kernels, loaded once at import.

``setup.py`` builds them where a C compiler exists; each is bit-identical to the numpy reference path it
replaces (tests/test_ccollision.py, tests/test_cfront.py), and that numpy path runs when a kernel is
missing or when the environment variable ``GRASPALIGN_NO_C`` is set (to anything but ``0``) at import.
Callers read these attributes at call time, so tests may set them to ``None`` to force the numpy paths.
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

__all__ = ["ccollision", "cfront", "disabled", "status"]


def disabled() -> bool:
    """Whether ``GRASPALIGN_NO_C`` asks for the numpy paths."""
    return os.environ.get("GRASPALIGN_NO_C", "") not in ("", "0")


def _load(name: str) -> ModuleType | None:
    if disabled():
        return None
    try:
        return importlib.import_module(f"graspalign.{name}")
    except ImportError:  # not built (no C compiler at install time)
        return None


kernels = _load("_ckernels")  # built from src/graspalign/_c/, one C file per module it accelerates
ccollision = kernels  # collision._levels_c: footprint sampling and grasp-depth checks
cfront = kernels  # validation, hole filling, support plane, target heights, plane windows


def status() -> dict[str, bool]:
    """Which compiled kernels run now, by extension module name."""
    return {"_ckernels": kernels is not None}
