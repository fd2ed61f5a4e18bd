"""Desired-angle derivatives θ̇_d, θ̈_d, φ̇_d, φ̈_d (errata item 8).

The converter (4) gives θ_d and φ_d but not their derivatives. A second-order command filter

    θ̈_c = ω_n² (θ_d − θ_c) − 2 ζ ω_n θ̇_c

turns θ_d into a smooth θ_c whose θ̇_c and θ̈_c are exact, so the attitude loop tracks θ_c with
consistent derivatives. Its bandwidth is ω_n: it lags θ_d by about 2ζ/ω_n seconds and passes
noise above ω_n at −40 dB/decade. The filter is discretized exactly (zero-order hold) at the
control period, so it is stable for any ω_n·dt.
"""

from __future__ import annotations

import numpy as np


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (small matrices)."""
    norm = np.linalg.norm(a, np.inf)
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    scaled = a / 2.0**squarings
    result, term = np.eye(len(a)), np.eye(len(a))
    for k in range(1, 20):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def command_filter(natural_frequency_rad_s: float, damping: float,
                   dt_s: float) -> np.ndarray:
    """The (2, 3) ZOH update [A_d | B_d]: (θ_c, θ̇_c)ₖ₊₁ = A_d (θ_c, θ̇_c)ₖ + B_d θ_dₖ."""
    wn2, two_zeta_wn = natural_frequency_rad_s**2, 2.0 * damping * natural_frequency_rad_s
    augmented = np.zeros((3, 3))
    augmented[:2, :2] = [[0.0, 1.0], [-wn2, -two_zeta_wn]]
    augmented[1, 2] = wn2
    return expm(augmented * dt_s)[:2]
