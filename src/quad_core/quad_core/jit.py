"""numba builds and kernels shared by the plant and the controllers."""

from __future__ import annotations

import math
import types
from collections.abc import Callable

import numpy as np
from numba import njit

#: A small kernel of a hot loop, inlined by numba into each caller (before LLVM sees it), where a
#: plain call between kernels passes every array as its fields and every tuple through memory:
#: inlined, the plant's chain (advance → RK4 → derivative) ran 1.8x as fast in the Monte Carlo
#: batch, and the flight manager's and SMC's part of a step fell from 523 to 195 ns. Not for a
#: kernel called straight from a prange loop with records (control_step, vehicle_step,
#: fly_vehicle, track): numba's parfor analysis fails on them inlined.
inlined = njit(cache=True, inline='always')


def serial_and_parallel(func: Callable, name: str | None = None,
                        **bound: Callable) -> tuple[Callable, Callable]:
    """A serial and a parallel (prange on all cores) build of one batch kernel.

    numba's on-disk cache keys a function by its qualified name, not by its ``parallel`` flag,
    so each build compiles a clone with a name of its own; otherwise whichever build is cached
    first is loaded for both. ``bound`` sets globals the kernel calls (one law's step): each
    binding needs a ``name`` of its own, for the same reason.
    """
    builds = []
    scope = {**func.__globals__, **bound} if bound else func.__globals__
    for parallel in (False, True):
        label = (name or func.__name__) + ('_parallel' if parallel else '_serial')
        clone = types.FunctionType(func.__code__, scope, label, func.__defaults__,
                                   func.__closure__)
        clone.__qualname__ = func.__qualname__.replace(func.__name__, label)
        clone.__module__ = func.__module__
        builds.append(njit(cache=True, parallel=parallel)(clone))
    return builds[0], builds[1]


@inlined
def finite_state(pos: np.ndarray, vel: np.ndarray, euler: np.ndarray, rates: np.ndarray) -> bool:
    """Whether one vehicle's state (four 3-vectors) is finite: a controller commands 0 V
    otherwise, so no NaN reaches a motor."""
    for a in range(3):
        if not (math.isfinite(pos[a]) and math.isfinite(vel[a]) and math.isfinite(euler[a])
                and math.isfinite(rates[a])):
            return False
    return True


@inlined
def control_dt(last_t: float, started: bool, t: float, max_step: float) -> tuple:
    """How far a controller's filters and integrators advance at a call at time t, and
    whether they restart; ``last_t`` is the time of the previous call.

    - the first call (not ``started``): nothing to integrate yet, (0, True);
    - 0 < t − last_t ≤ ``max_step``: the time that passed, exactly, (t − last_t, False);
    - a gap, t − last_t > ``max_step`` (lost samples, a stalled loop): integrators advance by
      ``max_step`` at most and the command and derivative filters restart, (max_step, True);
    - a repeated or out-of-order stamp, t ≤ last_t: nothing advances, (0, False).
    """
    if not started:
        return 0.0, True
    dt = t - last_t
    if not dt > 0.0:
        return 0.0, False
    if dt > max_step:
        return max_step, True
    return dt, False


@inlined
def motors_off(out) -> None:
    """One :data:`quad_core.types.COMMAND` record with the motors stopped: 0 V and 0 rad/s,
    every other field NaN (no stage ran)."""
    for a in range(3):
        out.force[a] = out.position_surface[a] = out.attitude_setpoint[a] = np.nan
        out.body_rate[a] = out.torque[a] = out.attitude_surface[a] = np.nan
    out.thrust = np.nan
    for i in range(4):
        out.lift[i] = np.nan
        out.voltage[i] = out.rotor_speed[i] = 0.0
