"""External forces in the world frame: half-sine impulse shocks and constant forces (Section 4)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from quad_core.config import spec

AXES = {'x': 0, 'y': 1, 'z': 2}
PULSE, CONSTANT = 0.0, 1.0
#: Schedule row: kind, start s, width s, force x, y, z N.
KIND, START, WIDTH, FORCE = 0, 1, 2, 3


@dataclass(frozen=True)
class Impulse:
    """A half-sine force pulse F(t) = peak·sin(π (t − t0)/width) on t0 ≤ t ≤ t0 + width."""

    KIND: ClassVar[str] = 'impulse'
    t_s: float = spec(low=0.0, unit='s')
    axis: str = spec(choices=('x', 'y', 'z'))
    peak_n: float = spec(low=-1000.0, high=1000.0, unit='N')
    width_s: float = spec(0.1, low=1e-3, high=10.0, unit='s')


@dataclass(frozen=True)
class ConstantForce:
    """A constant world-frame force from t0 on."""

    KIND: ClassVar[str] = 'constant'
    force_n: tuple[float, ...] = spec(low=-1000.0, high=1000.0, length=3, unit='N')
    t_s: float = spec(0.0, low=0.0, unit='s')


Disturbance = Impulse | ConstantForce


def schedule(disturbances: Sequence[Disturbance]) -> np.ndarray:
    """The (K, 6) array the plant kernels evaluate at every RK4 stage."""
    rows = np.zeros((len(disturbances), 6))
    for row, d in zip(rows, disturbances):
        if isinstance(d, Impulse):
            row[:3] = PULSE, d.t_s, d.width_s
            row[FORCE + AXES[d.axis]] = d.peak_n
        else:
            row[:3] = CONSTANT, d.t_s, 0.0
            row[FORCE:] = d.force_n
    return rows


@njit(cache=True)
def force_at(sched: np.ndarray, t: float) -> tuple:
    """Total external force (N) in the world frame at time t."""
    fx = fy = fz = 0.0
    for k in range(sched.shape[0]):
        start = sched[k, START]
        if t < start:
            continue
        gain = 1.0
        if sched[k, KIND] == PULSE:
            phase = (t - start) / sched[k, WIDTH]
            if phase > 1.0:
                continue
            gain = math.sin(math.pi * phase)
        fx += gain * sched[k, FORCE]
        fy += gain * sched[k, FORCE + 1]
        fz += gain * sched[k, FORCE + 2]
    return fx, fy, fz
