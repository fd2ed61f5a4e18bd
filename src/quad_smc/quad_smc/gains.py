"""Switching gains from the uncertainty bounds of eq. (13), corrected as in errata item 5
(docs/errata.md).

For a channel with sliding surface s, V = s²/2 decreases at least as fast as β0|s|/m (or /I)
when β covers every model mismatch term of ṡ. The terms that carry a tracking error |e| make
the bound depend on the error, so it is evaluated at a configured error bound
(:class:`SynthesisBounds`) and holds while the errors stay inside it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from quad_core.airframe import Airframe
from quad_core.config import spec

CHANNELS = ('x', 'y', 'z', 'theta', 'phi', 'psi')


@dataclass(frozen=True)
class Uncertainty:
    """Relative half-ranges of the uncertain parameters: the true value is p̂·(1 ± δ)."""

    mass: float = spec(0.0, low=0.0, high=0.9)
    #: Ix, Iy and Iz together.
    inertia: float = spec(0.0, low=0.0, high=0.9)
    drag: float = spec(0.0, low=0.0, high=0.9)
    c_tau: float = spec(0.0, low=0.0, high=0.9)


@dataclass(frozen=True)
class SynthesisBounds:
    """Where eq. (13) is evaluated: β0 and the error and rate bounds that the |e| terms need."""

    #: β0 per channel (x, y, z in N; θ, φ, ψ in N·m): the guaranteed reaching margin.
    beta0: tuple[float, ...] = spec((0.5, 0.5, 0.5, 0.05, 0.05, 0.05), low=0.0,
                                    low_open=True, length=6)
    #: Bound on the velocity errors |e2|, |e4|, |e6|.
    velocity_error_m_s: float = spec(0.5, low=0.0, unit='m/s')
    #: Bound on the angular rate errors |e8|, |e10|, |e12|.
    rate_error_rad_s: float = spec(0.5, low=0.0, unit='rad/s')
    #: Bound on the Euler rates in the coupling terms of eq. (10).
    rate_rad_s: float = spec(1.0, low=0.0, unit='rad/s')
    #: Bound on |θ̈_d|, |φ̈_d| from the command filter (errata item 8).
    angle_accel_rad_s2: float = spec(5.0, low=0.0, unit='rad/s²')


def switching_gain_bounds(nominal: Airframe, lambdas: np.ndarray, uncertainty: Uncertainty,
                          bounds: SynthesisBounds, v_bar: np.ndarray,
                          a_bar: np.ndarray, yaw_accel_bar: float = 0.0) -> np.ndarray:
    """The least β per channel (x, y, z, θ, φ, ψ) that satisfies eq. (13), errata item 5.

    ``v_bar`` and ``a_bar`` are max |ẋ_d| and |ẍ_d| per axis over the trajectory.
    """
    m, g = nominal.mass_kg, nominal.gravity_m_s2
    ix, iy, iz = nominal.inertia_kg_m2
    dm, di, dk, dc = (uncertainty.mass, uncertainty.inertia, uncertainty.drag,
                      uncertainty.c_tau)
    b0, ev, ew = np.asarray(bounds.beta0), bounds.velocity_error_m_s, bounds.rate_error_rad_s
    rate2, ang = bounds.rate_rad_s**2, bounds.angle_accel_rad_s2
    drag = np.asarray(nominal.drag_n_s_m) * dk * (np.asarray(v_bar) + ev)
    gravity = np.array([0.0, 0.0, g])  # errata 5: gravity enters the z bound
    position = b0[:3] + m * dm * (gravity + np.asarray(lambdas[:3]) * ev + a_bar) + drag
    theta = b0[3] + iy * di * (lambdas[3] * ew + ang) + (ix + iz) * di * rate2
    phi = b0[4] + ix * di * (lambdas[4] * ew + ang) + (iy + iz) * di * rate2
    # A c_τ mismatch scales the delivered yaw torque by c_τ/ĉ_τ ≥ 1 − δ (errata 5).
    psi = (b0[5] + iz * (di + dc) * (lambdas[5] * ew + yaw_accel_bar)
           + ((ix + iy) * di + dc * abs(iy - ix)) * rate2) / (1.0 - dc)
    return np.concatenate([position, [theta, phi, psi]])


def gain_check(beta: np.ndarray, bound: np.ndarray) -> dict[str, dict[str, float | bool]]:
    """Per channel: the configured β, the bound of eq. (13) and whether β meets it."""
    return {c: {'beta': float(b), 'bound': float(lo), 'ok': bool(b >= lo)}
            for c, b, lo in zip(CHANNELS, beta, bound)}


def warn_low_gains(check: dict[str, dict[str, float | bool]], preset: str) -> None:
    """Warn, naming channel, value and bound, for each β below its bound."""
    for channel, row in check.items():
        if not row['ok']:
            warnings.warn(f"{preset}: beta_{channel} = {row['beta']:.4g} is below its eq. (13) "
                          f"bound {row['bound']:.4g}; robustness to the configured uncertainty "
                          'is not guaranteed', stacklevel=2)
