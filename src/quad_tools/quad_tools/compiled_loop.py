"""The headless closed loop's plain steps, many at a time, in one compiled call.

A plain step is one on ground truth (ideal sensing) with no operator command due and no
propulsion fault pending: the plant to the step, its true state, the flight manager and the
law (the controller's ``fly_vehicle``, the same kernels the onboard stack runs per step) and the
tracking metrics. Each vehicle runs its steps in turn on one core, its state kept close, the
vehicles spread over the cores. :func:`quad_tools.runner.simulate` flies the steps that are not
plain itself, and a test holds the two paths to the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import prange

from quad_core.jit import serial_and_parallel
from quad_sim.plant import (
    MODELS,
    PARALLEL_FROM,
    STATE_SIZE,
    Plant,
    advance_vehicle,
    observe_vehicle,
)
from quad_smc.flight import FlightManager
from quad_smc.onboard import Onboard
from quad_tools.metrics import BatchMetrics, accumulate

#: Changes of flight state one vehicle may log in a call; it stops early when they fill.
EVENTS = 8


def _steps(x, voltage, pp, forces, h: float, every: int, model: int, ground: bool, impulse,
           fp, fmem, table, rows, first: int, period: float, k1: int, reached, ref, log, events,
           logged, p, rotors, mem, out, settle_s: float, limit: float, sum_sq, max_error,
           max_yaw_error, diverged) -> None:
    """Every vehicle i from its step ``reached[i]`` up to k1 (or until its ``events`` fill):
    plant, true state, ``fly_vehicle`` (bound per law), metrics; the changes logged go to
    ``events[i]`` as (step, reason, state before), ``logged[i]`` of them. ``rows[k − first]``
    are step k's rows of the mission ``table``."""
    for i in prange(x.shape[0]):
        scratch, obs = np.empty((5, STATE_SIZE)), np.empty((4, 3))
        pos, vel, euler, rates = obs[0], obs[1], obs[2], obs[3]
        logged[i] = 0
        k = reached[i]
        while k < k1 and logged[i] <= EVENTS - 2:
            if k > 0:  # the voltages of step k − 1 held since
                advance_vehicle(x[i], voltage[i], pp[i], forces, (k - 1) * every * h, h, every,
                                model, ground, impulse[i], scratch)
            t = k * period
            observe_vehicle(x[i], model, pos, vel, euler, rates)
            # fly_vehicle: the law's, a global of each build (_kernel); pose age 0: the truth.
            fly_vehicle(fp[0], fmem[i], table, rows[k - first], t, pos, vel, euler,  # noqa: F821
                        rates, 0.0, ref[i], log[i], p[0], rotors[0], mem[i], out[i])
            voltage[i, :] = out[i].voltage
            accumulate(i, pos, ref[i].position, euler[2], ref[i].yaw, t >= settle_s, limit,
                       sum_sq, max_error, max_yaw_error, diverged)
            for j in range(2):
                if log[i, j, 0] != 0:
                    events[i, logged[i], 0] = k
                    events[i, logged[i], 1], events[i, logged[i], 2] = log[i, j, 0], log[i, j, 1]
                    logged[i] += 1
            k += 1
        reached[i] = k


_BUILDS: dict[Callable, tuple[Callable, Callable]] = {}


def _kernel(vehicle: Callable, n: int) -> Callable:
    """The serial or parallel build of :func:`_steps` bound to one law's ``fly_vehicle``."""
    if vehicle not in _BUILDS:
        law = vehicle.__module__.rsplit('.', 1)[-1]
        _BUILDS[vehicle] = serial_and_parallel(_steps, f'_steps_{law}', fly_vehicle=vehicle)
    return _BUILDS[vehicle][int(n >= PARALLEL_FROM)]


def plain(onboard: Onboard, plant: Plant) -> bool:
    """Whether this stack and plant can fly plain steps: ground truth, a compiled law, no
    propulsion fault."""
    return (onboard.estimator is None and hasattr(onboard.controller, 'VEHICLE')
            and not plant.faults)


def fly(onboard: Onboard, plant: Plant, x: np.ndarray, voltage: np.ndarray, k0: int, k1: int,
        period: float, every: int, metrics: BatchMetrics) -> np.ndarray | None:
    """Fly plain steps k0 … k1 − 1 of every vehicle, ``period`` s and ``every`` plant steps
    apart, from its state x (N, 17) under the voltages (N, 4) of step k0 − 1. Returns the
    voltages of step k1 − 1, or None (nothing flown) where the mission would be
    interpolated."""
    flight, law, n = onboard.flight, onboard.controller, onboard.n
    grid = flight.mission.grid(k0, k1, flight.epochs)
    if grid is None:
        return None
    table, rows = grid
    voltage = np.array(voltage, dtype=float)
    reached = np.full(n, k0, np.int64)
    events, logged = np.zeros((n, EVENTS, 3), np.int64), np.zeros(n, np.int64)
    log = np.zeros((n, 2, 2), np.int64)
    kernel = _kernel(law.VEHICLE, n)
    while reached.min() < k1:
        kernel(x, voltage, plant.params, plant.disturbances, plant.step_s, every,
               MODELS[plant.model], plant.ground_contact, plant.ground_impulse, flight.params,
               flight.memory, table, rows, k0, period, k1, reached, onboard.tracked, log,
               events, logged,
               law.params, law.rotors, law.memory, law.command, metrics.settle_s,
               metrics.divergence_m, metrics.sum_sq, metrics.max_error, metrics.max_yaw_error,
               metrics.diverged)
        _record(flight, events, logged, period)
    metrics.steps += k1 - k0
    onboard.flown()
    return voltage


def _record(flight: FlightManager, events: np.ndarray, logged: np.ndarray, period: float) -> None:
    """The changes the kernel logged, in the order stepping every vehicle at once logs them."""
    found = [(int(events[i, j, 0]), i, j) for i in np.flatnonzero(logged)
             for j in range(logged[i])]
    for k, i, j in sorted(found):
        flight.record(k * period, i, int(events[i, j, 1]), int(events[i, j, 2]))
