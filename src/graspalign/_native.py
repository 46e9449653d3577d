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
import inspect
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
_MODULES = ("_linalg", "collision", "contour", "depthprep", "planes", "realign", "robot", "surface", "target", "tbeam")


def dispatch(name: str, reference: Callable[..., T], compiled: Callable[..., T | None]) -> Callable[..., T]:
    """The function an algorithm calls for the step ``name``: the compiled wrapper's result when the extension
    is loaded and the wrapper accepts the inputs, else the reference's. Registers the pair in REGISTRY.

    The function has the reference's keyword-only signature written out (generated once here), so a call
    passes its arguments on by name without packing them into a dict twice (``**kw``: about 2 us a call of
    13 arguments, against 0.3 us)."""
    if name in REGISTRY:
        raise ValueError(f"kernel {name!r} registered twice")
    params = list(inspect.signature(reference).parameters.values())
    if any(p.kind is not p.KEYWORD_ONLY or p.name.startswith("_") or p.name == "kernels" for p in params):
        raise TypeError(f"kernel {name!r}: the reference must take keyword-only arguments (not _x or kernels)")
    fn = name.rpartition(".")[2]
    if not fn.isidentifier():
        raise ValueError(f"kernel {name!r}: the part after the last dot must be an identifier")
    REGISTRY[name] = Kernel(name, reference, compiled)
    defaults = {p.name: p.default for p in params if p.default is not inspect.Parameter.empty}
    signature = ", ".join(p.name + (f"=_defaults[{p.name!r}]" if p.name in defaults else "") for p in params)
    passed = ", ".join(f"{p.name}={p.name}" for p in params)
    # `kernels` is read from this module's globals at each call: tests may set it to None.
    source = (
        f"def _make(_reference, _compiled, _defaults):\n"
        f"    def {fn}({'*, ' + signature if params else ''}):\n"
        f"        _ext = kernels\n"
        f"        if _ext is not None:\n"
        f"            _r = _compiled(_ext, {passed})\n"
        f"            if _r is not None:\n"
        f"                return _r\n"
        f"        return _reference({passed})\n"
        f"    return {fn}\n"
    )
    namespace: dict[str, Any] = {}
    exec(compile(source, f"<dispatch {name}>", "exec"), globals(), namespace)
    call: Callable[..., T] = namespace["_make"](reference, compiled, defaults)
    call.__qualname__ = fn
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
