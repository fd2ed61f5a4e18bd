"""Desired-angle derivatives θ̇_d, θ̈_d, φ̇_d, φ̈_d (errata item 8, docs/errata.md).

The converter (4) gives θ_d and φ_d but not their derivatives. A second-order command filter

    θ̈_c = ω_n² (θ_d − θ_c) − 2 ζ ω_n θ̇_c

turns θ_d into a smooth θ_c whose θ̇_c and θ̈_c are exact, so the attitude loop tracks θ_c with
consistent derivatives. Its bandwidth is ω_n: it lags θ_d by about 2ζ/ω_n seconds and passes
noise above ω_n at −40 dB/decade.

It is discretized exactly (zero-order hold: θ_d held between two calls) over the time that
really passed between them, in closed form: with x = (θ_c, θ̇_c) and the rest point (θ_d, 0),
x(t + dt) − (θ_d, 0) = Φ(dt) (x(t) − (θ_d, 0)), Φ(dt) = exp(A dt). So it is stable and exact for
any ω_n·dt, and cheap enough to evaluate at every call.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from numba import njit

from quad_core.jit import inlined


@njit(cache=True)
def transition(natural_frequency_rad_s: float, damping: float, dt_s: float) -> tuple:
    """Φ(dt) = exp(A dt) of the filter, A = [[0, 1], [−ω_n², −2ζω_n]], as the 2×2 matrix
    (Φ11, Φ12, Φ21, Φ22) row-major, in closed form: under-, critically and over-damped.

    With a = ζω_n, e^{A dt} = e^{−a dt} [[c + a s, s], [−ω_n² s, c − a s]] where c, s are
    cos(ω_d dt), sin(ω_d dt)/ω_d (ω_d = ω_n √(1 − ζ²)), 1 and dt at ζ = 1, or the hyperbolic
    versions (ω_d = ω_n √(ζ² − 1)) written with the two real poles so nothing overflows.
    """
    wn, a = natural_frequency_rad_s, damping * natural_frequency_rad_s
    if damping < 1.0:
        wd = wn * math.sqrt(1.0 - damping * damping)
        decay = math.exp(-a * dt_s)
        c, s = decay * math.cos(wd * dt_s), decay * math.sin(wd * dt_s) / wd
    elif damping == 1.0:
        decay = math.exp(-a * dt_s)
        c, s = decay, decay * dt_s
    else:
        wd = wn * math.sqrt(damping * damping - 1.0)
        slow, fast = math.exp((wd - a) * dt_s), math.exp(-(a + wd) * dt_s)  # e^{λ₁dt}, e^{λ₂dt}
        c = 0.5 * (slow + fast)
        # (slow − fast) / 2ω_d, without the cancellation of two close exponentials.
        spread = 2.0 * wd * dt_s
        s = (fast * math.expm1(spread) if spread < 1.0 else slow - fast) / (2.0 * wd)
    return c + a * s, s, -wn * wn * s, c - a * s


class Filtered(NamedTuple):
    """One filtered command: θ_c, θ̇_c, θ̈_c now."""

    value: float
    rate: float
    acceleration: float


@inlined
def advance(phi: tuple, value: float, rate: float, held: float) -> tuple:
    """(θ_c, θ̇_c) after dt with θ_d = ``held`` over it; Φ = :func:`transition` (dt)."""
    e0, e1 = value - held, rate
    return held + phi[0] * e0 + phi[1] * e1, phi[2] * e0 + phi[3] * e1


@inlined
def output(natural_frequency_rad_s: float, damping: float, value: float, rate: float,
           target: float) -> Filtered:
    """θ_c, θ̇_c and θ̈_c = ω_n² (θ_d − θ_c) − 2ζω_n θ̇_c with the new target θ_d."""
    wn = natural_frequency_rad_s
    return Filtered(value, rate, wn * wn * (target - value) - 2.0 * damping * wn * rate)
