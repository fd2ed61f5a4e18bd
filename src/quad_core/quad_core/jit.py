"""numba builds shared by the plant and the controller."""

from __future__ import annotations

import types
from collections.abc import Callable

from numba import njit


def serial_and_parallel(func: Callable) -> tuple[Callable, Callable]:
    """A serial and a parallel (prange on all cores) build of one batch kernel.

    numba's on-disk cache keys a function by its qualified name, not by its ``parallel`` flag,
    so each build compiles a clone with a name of its own; otherwise whichever build is cached
    first is loaded for both.
    """
    builds = []
    for parallel in (False, True):
        suffix = '_parallel' if parallel else '_serial'
        clone = types.FunctionType(func.__code__, func.__globals__, func.__name__ + suffix,
                                   func.__defaults__, func.__closure__)
        clone.__qualname__ = func.__qualname__ + suffix
        clone.__module__ = func.__module__
        builds.append(njit(cache=True, parallel=parallel)(clone))
    return builds[0], builds[1]
