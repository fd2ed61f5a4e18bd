"""The signal distributor of eq. (2), as corrected in errata item 1, and its inverse.

Rows are (F, τ1, τ2, τ3): total thrust, pitch torque about body y, roll torque about body x and
yaw torque. With rotor i at body (x_i, y_i) and spin s_i (−1 counter-clockwise seen from above,
+1 clockwise), a lift f_i along body z gives τ1 = −x_i f_i, τ2 = y_i f_i and τ3 = c_τ s_i f_i.
The paper's "+" layout puts rotors 1, 2 at (±l, 0) and 3, 4 at (0, ∓l).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Condition number above which a layout is rejected as singular.
MAX_CONDITION = 1e8


def mixer_matrix(positions_m: np.ndarray, spins: np.ndarray, c_tau_m: float) -> np.ndarray:
    """Eq. (2): the 4×4 map from rotor lifts (N) to (F, τ1, τ2, τ3) in (N, N·m)."""
    positions_m = np.asarray(positions_m, dtype=float)
    return np.array([
        np.ones(4),
        -positions_m[:, 0],
        positions_m[:, 1],
        c_tau_m * np.asarray(spins, dtype=float),
    ])


def plus_layout(arm_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotor positions (4, 2) in m and spins (4,) of the paper's "+" frame (errata item 1)."""
    positions = np.array([[arm_m, 0.0], [-arm_m, 0.0], [0.0, -arm_m], [0.0, arm_m]])
    return positions, np.array([-1.0, -1.0, 1.0, 1.0])


def allocation_matrix(mixer: np.ndarray) -> np.ndarray:
    """The inverse of eq. (2): (F, τ1, τ2, τ3) to the four rotor lifts.

    Raises ValueError when the layout is singular, e.g. all rotors spinning the same way.
    """
    cond = np.linalg.cond(mixer)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        raise ValueError(f'the mixer of eq. (2) is singular (condition number {cond:.3g}, '
                         f'allowed up to {MAX_CONDITION:g})')
    return np.linalg.inv(mixer)


@njit(cache=True)
def voltage_limiter(lift_n: float, thrust_coefficient: float, kv_rad_s_per_v: float,
                    voltage_max_v: float) -> tuple:
    """One rotor's lift (N) to its motor voltage in [0, V_max] and the rotor speed it targets.

    The propeller model is f = k_f ω² with ω = KV·V in steady state (Section 3). A lift that is
    negative or not finite cannot be produced and maps to 0 V, so no NaN reaches a motor.
    """
    if not lift_n > 0.0:
        return 0.0, 0.0
    voltage = min(math.sqrt(lift_n / thrust_coefficient) / kv_rad_s_per_v, voltage_max_v)
    return voltage, voltage * kv_rad_s_per_v
