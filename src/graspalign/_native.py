"""The dispatch layer between the numpy reference paths and the optional compiled kernels.

``setup.py`` builds the extension ``graspalign._ckernels`` from ``src/graspalign/_c/`` (one C file per module
it accelerates) where a C compiler exists. Each accelerated step is written twice, beside each other in the
module it belongs to: the numpy reference ``_x_numpy(**kw)`` and the compiled wrapper ``_x_c(ext, **kw)``,
which owns every eligibility guard (dtypes, contiguity, sizes) and returns ``None`` where the kernel does not
apply. :func:`dispatch` joins them into the function the algorithm calls, and records the pair in
:data:`REGISTRY`, which one generic test (tests/test_kernel_registry.py) walks to compare both on random
inputs bit for bit. Results from C come back as the same named tuples the references return.

The numpy paths run when the extension is missing or when the environment variable ``GRASPALIGN_NO_C`` is set
(to anything but ``0``) at import. The dispatchers read :data:`kernels` at call time, so tests may set it to
``None`` to force the references.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any, TypeVar

__all__ = ["REGISTRY", "Kernel", "disabled", "dispatch", "kernels", "registry", "status"]

T = TypeVar("T")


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


kernels = _load("_ckernels")  # the extension module, or None: the numpy references run


@dataclass(frozen=True)
class Kernel:
    """One accelerated step: its numpy reference and its compiled wrapper.

    Attributes:
        name: the registry key, ``module.step``.
        reference: the numpy reference, called with keyword arguments only.
        compiled: ``compiled(ext, **kw)`` with the extension module: the same result, or ``None`` where the
            kernel does not apply (the dispatcher then runs the reference).
    """

    name: str
    reference: Callable[..., Any]
    compiled: Callable[..., Any]


REGISTRY: dict[str, Kernel] = {}

# The modules that register kernels (imported by registry()).
_MODULES = ("_linalg", "collision", "contour", "depthprep", "planes", "realign", "robot", "surface", "target")


def dispatch(name: str, reference: Callable[..., T], compiled: Callable[..., T | None]) -> Callable[..., T]:
    """The function an algorithm calls for the step ``name``: the compiled wrapper's result when the extension
    is loaded and the wrapper accepts the inputs, else the reference's. Registers the pair in REGISTRY."""
    if name in REGISTRY:
        raise ValueError(f"kernel {name!r} registered twice")
    REGISTRY[name] = Kernel(name, reference, compiled)

    def call(**kw: Any) -> T:
        ext = kernels
        if ext is not None:
            r = compiled(ext, **kw)
            if r is not None:
                return r
        return reference(**kw)

    call.__name__ = call.__qualname__ = name.rpartition(".")[2]
    call.__doc__ = reference.__doc__
    return call


def registry() -> dict[str, Kernel]:
    """Every registered kernel, by name (imports the modules that register them)."""
    for m in _MODULES:
        importlib.import_module(f"graspalign.{m}")
    return dict(REGISTRY)


def status() -> dict[str, bool]:
    """Which compiled kernels run now, by extension module name."""
    return {"_ckernels": kernels is not None}
