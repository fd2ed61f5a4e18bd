"""The signal distributor of eq. (2), as corrected in errata item 1, and its inverse
(docs/errata.md).

Rows are (F, τ1, τ2, τ3): total thrust, pitch torque about body y, roll torque about body x and
yaw torque. With rotor i at body (x_i, y_i) and spin s_i (−1 counter-clockwise seen from above,
+1 clockwise), a lift f_i along body z gives τ1 = −x_i f_i, τ2 = y_i f_i and τ3 = c_τ s_i f_i.
The paper's "+" layout puts rotors 1, 2 at (±l, 0) and 3, 4 at (0, ∓l).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from quad_core.jit import inlined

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


#: The allocation and the limiter's parameters, shared by every controller.
ROTORS = np.dtype([
    ('allocation', np.float64, (4, 4)),  # the inverse of eq. (2), (F, τ1, τ2, τ3) → lifts
    ('thrust_coefficient', np.float64),  # k_f, N/(rad/s)²
    ('kv', np.float64),  # rad/s per V
    ('voltage_max', np.float64),  # V
    ('lift_max', np.float64),  # one rotor's lift at V_max, N
])


class Allocation(NamedTuple):
    """The allocation stage's output: per rotor, the lift of the inverse of eq. (2), N, and
    the speed that lifts it, rad/s (0 where the lift is negative or not finite)."""

    lift: tuple
    rotor_speed: tuple


class Motors(NamedTuple):
    """The limiter's output: per motor, the voltage in [0, V_max] and the rotor speed it
    targets."""

    voltage: tuple
    rotor_speed: tuple


def rotor_params(mixer: np.ndarray, propulsion) -> np.ndarray:
    """The (1,) :data:`ROTORS` record of an airframe's mixer (eq. (2)) and its
    :class:`quad_core.airframe.Propulsion`."""
    p = np.zeros(1, ROTORS)
    p['allocation'] = allocation_matrix(mixer)
    p['thrust_coefficient'] = propulsion.thrust_coefficient
    p['kv'], p['voltage_max'] = propulsion.kv_rad_s_per_v, propulsion.voltage_max_v
    p['lift_max'] = propulsion.max_lift_n
    return p


@inlined
def allocation(p, thrust: float, torque: tuple) -> Allocation:
    """The signal distributor, the inverse of eq. (2): (F, τ1, τ2, τ3) to the rotor lifts and
    the speeds f = k_f ω² asks for (Section 3). A lift that is negative or not finite cannot be
    produced and asks for 0 rad/s."""
    a = p.allocation
    lift = (a[0, 0] * thrust + a[0, 1] * torque[0] + a[0, 2] * torque[1] + a[0, 3] * torque[2],
            a[1, 0] * thrust + a[1, 1] * torque[0] + a[1, 2] * torque[1] + a[1, 3] * torque[2],
            a[2, 0] * thrust + a[2, 1] * torque[0] + a[2, 2] * torque[1] + a[2, 3] * torque[2],
            a[3, 0] * thrust + a[3, 1] * torque[0] + a[3, 2] * torque[1] + a[3, 3] * torque[2])
    kf = p.thrust_coefficient
    return Allocation(lift, (_speed(lift[0], kf), _speed(lift[1], kf), _speed(lift[2], kf),
                             _speed(lift[3], kf)))


@inlined
def _speed(lift: float, kf: float) -> float:
    return math.sqrt(lift / kf) if lift > 0.0 else 0.0


@inlined
def limiter(p, rotor_speed: tuple) -> Motors:
    """The voltage limiter: the steady rotor speed is KV·V (Section 3), so each motor gets
    ω/KV clamped to [0, V_max]; no NaN reaches a motor."""
    v = (_volts(rotor_speed[0], p), _volts(rotor_speed[1], p), _volts(rotor_speed[2], p),
         _volts(rotor_speed[3], p))
    return Motors(v, (v[0] * p.kv, v[1] * p.kv, v[2] * p.kv, v[3] * p.kv))


@inlined
def _volts(speed: float, p) -> float:
    return min(speed / p.kv, p.voltage_max) if speed > 0.0 else 0.0


@inlined
def write_rotors(out, rotors: Allocation, motors: Motors) -> None:
    """The allocation's and the limiter's outputs into a COMMAND record."""
    for i in range(4):
        out.lift[i] = rotors.lift[i]
        out.voltage[i] = motors.voltage[i]
        out.rotor_speed[i] = motors.rotor_speed[i]
