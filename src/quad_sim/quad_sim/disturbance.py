"""External forces in the world frame: half-sine impulse shocks and constant forces (Section 4),
and Dryden wind gusts (MIL-F-8785C) sampled ahead of time from a seed."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from quad_core.config import spec
from quad_core.jit import inlined

AXES = {'x': 0, 'y': 1, 'z': 2}
PULSE, CONSTANT, SAMPLED = 0.0, 1.0, 2.0
#: Schedule row: kind, start s, width s, force x, y, z N. A SAMPLED row is a header: width is
#: the sample period, the x force column the count M of sample rows that follow it (their
#: force columns hold the samples, interpolated linearly).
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


@dataclass(frozen=True)
class DrydenGust:
    """Dryden turbulence (MIL-F-8785C) as a world-frame force k·v_gust(t), t0 ≤ t < t0 + duration.

    The gust velocity has the Dryden spectra for a mean wind ``airspeed_m_s`` along world x:
    u (x) first order, H_u = σ_u √(2L_u/(πV)) / (1 + (L_u/V)s); v (y) and w (z) second order,
    H = σ √(L/(πV)) (1 + √3 (L/V)s) / (1 + (L/V)s)². The force is the plant's linear drag
    acting on the gust, k·v_gust, so ``drag_n_s_m`` should be the airframe's. Defaults: the
    MIL-F-8785C low-altitude model at 15 m (L_w = h, L_u = L_v = h/(0.177 + 0.000823h)^1.2 in
    ft) in light turbulence (σ_w = 0.1 W20 with W20 = 7.7 m/s, σ_u = σ_v = σ_w/(0.177 +
    0.000823h)^0.4), and the Pelican's 0.1 N·s/m.
    """

    KIND: ClassVar[str] = 'dryden'
    t_s: float = spec(0.0, low=0.0, unit='s')
    duration_s: float = spec(120.0, low=0.0, low_open=True, high=1e5, unit='s')
    sigma_m_s: tuple[float, ...] = spec((1.42, 1.42, 0.77), low=0.0, high=50.0, length=3,
                                        unit='m/s')
    length_scale_m: tuple[float, ...] = spec((93.0, 93.0, 15.0), low=0.1, high=1e4, length=3,
                                             unit='m')
    airspeed_m_s: float = spec(5.0, low=0.1, high=100.0, unit='m/s')
    drag_n_s_m: tuple[float, ...] = spec((0.1, 0.1, 0.1), low=0.0, high=100.0, length=3,
                                         unit='N·s/m')
    sample_s: float = spec(0.01, low=1e-4, high=1.0, unit='s')
    seed: int = spec(0, low=0, high=2**63 - 1)


Disturbance = Impulse | ConstantForce | DrydenGust


def dryden_velocity(gust: DrydenGust) -> np.ndarray:
    """(M, 3) gust velocity samples, m/s, every ``sample_s`` from ``t_s``; reproducible from
    ``seed``.

    Each axis's shaping filter is driven by unit white noise through first-order stages
    x ← a x + b ε with a = exp(−dt/τ), τ = L/V, which is exact for the first-order pole; the
    filters start after a 5τ burn-in, so the gust is stationary from its first sample.
    """
    rng = np.random.default_rng(gust.seed)
    dt = gust.sample_s
    n = int(math.ceil(gust.duration_s / dt)) + 1
    out = np.zeros((n, 3))
    for a in range(3):
        sigma, tau = gust.sigma_m_s[a], gust.length_scale_m[a] / gust.airspeed_m_s
        burn = int(math.ceil(5.0 * tau / dt))
        noise = rng.standard_normal(burn + n)
        decay = math.exp(-dt / tau)
        # u: H_u exactly (variance σ²). v, w: x1 has variance σ²/2, x2 = x1/(1 + τs), and
        # y = x2 + √3 τ ẋ2 = x2 + √3 (x1 − x2) has variance σ².
        scale = sigma * math.sqrt(1.0 - decay**2) * (1.0 if a == 0 else math.sqrt(0.5))
        x1 = x2 = 0.0
        for k in range(burn + n):
            if k >= burn:
                out[k - burn, a] = x1 if a == 0 else x2 + math.sqrt(3.0) * (x1 - x2)
            x2 = decay * x2 + (1.0 - decay) * x1
            x1 = decay * x1 + scale * noise[k]
    return out


def schedule(disturbances: Sequence[Disturbance]) -> np.ndarray:
    """The (K, 6) array the plant kernels evaluate at every RK4 stage."""
    rows = []
    for d in disturbances:
        row = np.zeros(6)
        if isinstance(d, Impulse):
            row[:3] = PULSE, d.t_s, d.width_s
            row[FORCE + AXES[d.axis]] = d.peak_n
        elif isinstance(d, ConstantForce):
            row[:3] = CONSTANT, d.t_s, 0.0
            row[FORCE:] = d.force_n
        else:
            samples = np.zeros((round(d.duration_s / d.sample_s) + 1, 6))
            samples[:, FORCE:] = dryden_velocity(d)[:len(samples)] * np.asarray(d.drag_n_s_m)
            row[:4] = SAMPLED, d.t_s, d.sample_s, len(samples)
            rows.append(row)
            rows.extend(samples)
            continue
        rows.append(row)
    return np.array(rows).reshape(-1, 6)


@njit(cache=True)
def _pulse_gain(row: np.ndarray, t: float) -> float:
    """The factor on an impulse or constant row's force at time t."""
    if t < row[START]:
        return 0.0
    if row[KIND] != PULSE:
        return 1.0
    phase = (t - row[START]) / row[WIDTH]
    return math.sin(math.pi * phase) if phase <= 1.0 else 0.0


@njit(cache=True)
def _sampled(sched: np.ndarray, k: int, t: float, axis: int) -> float:
    """The samples after header row k, interpolated linearly at t; zero outside them."""
    pos = (t - sched[k, START]) / sched[k, WIDTH]
    if not 0.0 <= pos < sched[k, FORCE] - 1:
        return 0.0
    j = int(pos)
    w = pos - j
    return (1.0 - w) * sched[k + 1 + j, FORCE + axis] + w * sched[k + 2 + j, FORCE + axis]


@inlined
def force_at(sched: np.ndarray, t: float) -> tuple:
    """Total external force (N) in the world frame at time t."""
    fx = fy = fz = 0.0
    k = 0
    while k < sched.shape[0]:
        if sched[k, KIND] == SAMPLED:
            fx += _sampled(sched, k, t, 0)
            fy += _sampled(sched, k, t, 1)
            fz += _sampled(sched, k, t, 2)
            k += 1 + int(sched[k, FORCE])
            continue
        gain = _pulse_gain(sched[k], t)
        fx += gain * sched[k, FORCE]
        fy += gain * sched[k, FORCE + 1]
        fz += gain * sched[k, FORCE + 2]
        k += 1
    return fx, fy, fz
