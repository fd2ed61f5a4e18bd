"""numba builds and kernels shared by the plant and the controllers."""

from __future__ import annotations

import math
import types
from collections.abc import Callable

import numpy as np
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


@njit(cache=True)
def finite_state(pos: np.ndarray, vel: np.ndarray, euler: np.ndarray, rates: np.ndarray) -> bool:
    """Whether one vehicle's state (four 3-vectors) is finite: a controller commands 0 V
    otherwise, so no NaN reaches a motor."""
    for a in range(3):
        if not (math.isfinite(pos[a]) and math.isfinite(vel[a]) and math.isfinite(euler[a])
                and math.isfinite(rates[a])):
            return False
    return True
