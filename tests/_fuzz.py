"""Shared harness of the property-based tests: a wall-clock bound, the accept-or-InputError call, and depth
images with values at the edges of what the pipeline takes as valid."""

from __future__ import annotations

import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from graspalign.depthprep import MAX_DEPTH
from graspalign.errors import InputError

BOUND_S = 10.0  # per call (typically < 50 ms; generous for a loaded machine)


class Hang(Exception):
    """A call exceeded its wall-clock bound."""


@contextmanager
def time_bound(seconds: float) -> Iterator[None]:
    """Raise :class:`Hang` inside the block after ``seconds`` of wall time (SIGALRM, main thread only;
    elsewhere the elapsed time is checked afterwards)."""
    t0 = time.perf_counter()
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        assert time.perf_counter() - t0 < seconds, f"call took {time.perf_counter() - t0:.1f} s > {seconds} s"
        return

    def on_alarm(signum: int, frame: Any) -> None:
        raise Hang(f"call did not return within {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def call(fn: Callable[..., Any], *args: Any, bound: float = BOUND_S, **kwargs: Any) -> tuple[Any, InputError | None]:
    """``(result, None)`` or ``(None, the InputError)``; any other exception or any warning propagates."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with time_bound(bound):
            try:
                return fn(*args, **kwargs), None
            except InputError as exc:
                return None, exc


# Depths (m) at the edges of validity: zero of both signs, negative, NaN, infinities, MAX_DEPTH and just below
# it in float64 and float32, float32 underflow and subnormals, a float32 overflow, and just under 100 m.
AWKWARD_DEPTHS = np.array(
    [
        0.0,
        -0.0,
        -1.0,
        np.nan,
        np.inf,
        -np.inf,
        MAX_DEPTH,
        np.nextafter(MAX_DEPTH, 0.0),
        np.float32(MAX_DEPTH) - 1e-6,
        1e-30,
        1e-45,
        1e30,
        99.99999999999,
    ]
)


def awkward_depth(rng: np.random.Generator, shape: tuple[int, int], hole_frac: float = 0.2) -> np.ndarray:
    """Float64 depths (m) uniform in [0.2, 3] with a fraction ``hole_frac`` of the pixels drawn from
    :data:`AWKWARD_DEPTHS`."""
    d = rng.uniform(0.2, 3.0, shape)
    pick = rng.random(shape) < hole_frac
    d[pick] = rng.choice(AWKWARD_DEPTHS, size=int(pick.sum()))
    return d
