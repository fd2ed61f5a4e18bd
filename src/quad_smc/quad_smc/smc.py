"""The control law of Section 2, one vehicle at a time, as numba kernels.

Channel order everywhere is (x, y, z, θ, φ, ψ). ``c`` is the packed controller row built by
:mod:`quad_smc.controller`; its layout is the constants below.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from quad_core.jit import finite_state, serial_and_parallel
from quad_core.mixer import voltage_limiter
from quad_core.rotation import wrap_angle
from quad_smc.reaching import SUPER_TWISTING, sign, switching_term

# Packed controller row: nominal model, λ, β, law shape, law, command filter, limits, allocation.
MASS, GRAVITY, IX, IY, IZ, KX, KY, KZ = range(8)
LAMBDA, BETA, SHAPE, LAW = 8, 14, 20, 26
#: [A_d | B_d] row-major (6 entries), then ω_n² and 2ζω_n.
FILTER = 27
TILT_MAX, FZ_MIN, KF, KV, VMAX, DT = 35, 36, 37, 38, 39, 40
#: The 4×4 inverse of eq. (2), row-major.
ALLOC = 41
SIZE = ALLOC + 16
#: Filter state per vehicle: θ_c, θ̇_c, φ_c, φ̇_c, then a started flag.
FILTER_STATE = 5


@njit(cache=True)
def sliding_surface(e: float, de: float, lam: float) -> float:
    """Eq. (7): s = ė + λ e."""
    return de + lam * e


@njit(cache=True)
def nominal_force(c: np.ndarray, axis: int, accel_d: float, de: float, vel: float) -> float:
    """Eq. (9a)–(9c): F̂ = m̂ (ẍ_d − λ ė) + k̂ ẋ, with g added on z."""
    g = c[GRAVITY] if axis == 2 else 0.0
    return c[MASS] * (g + accel_d - c[LAMBDA + axis] * de) + c[KX + axis] * vel


@njit(cache=True)
def nominal_torque(c: np.ndarray, channel: int, accel_d: float, de: float,
                   rates: np.ndarray) -> float:
    """Eq. (10a)–(10c) for channel 3 (θ, τ1), 4 (φ, τ2) or 5 (ψ, τ3)."""
    dphi, dtheta, dpsi = rates[0], rates[1], rates[2]
    ix, iy, iz = c[IX], c[IY], c[IZ]
    lam = c[LAMBDA + channel]
    if channel == 3:
        return iy * (accel_d - lam * de) + (ix - iz) * dphi * dpsi
    if channel == 4:
        return ix * (accel_d - lam * de) + (iz - iy) * dtheta * dpsi
    return iz * (accel_d - lam * de) + (iy - ix) * dphi * dtheta


@njit(cache=True)
def coordinate_converter(c: np.ndarray, fx: float, fy: float, fz: float, psi: float) -> tuple:
    """Eq. (4), with (4c) as corrected in errata item 2: (F, θ_d, φ_d) from (Fx, Fy, Fz).

    ψ is the measured yaw. Fz is held above a floor so that the vehicle never asks for a zero
    or downward vertical force, and θ_d, φ_d are limited to the tilt limit.
    """
    fz = max(fz, c[FZ_MIN])
    theta = math.atan((fx * math.cos(psi) + fy * math.sin(psi)) / fz)  # (4b)
    theta = min(max(theta, -c[TILT_MAX]), c[TILT_MAX])
    phi = math.atan(math.cos(theta) * (fx * math.sin(psi) - fy * math.cos(psi)) / fz)  # (4c)
    phi = min(max(phi, -c[TILT_MAX]), c[TILT_MAX])
    return fz / (math.cos(theta) * math.cos(phi)), theta, phi  # (4a)


@njit(cache=True)
def command_filter_step(c: np.ndarray, f: np.ndarray, j: int, target: float) -> tuple:
    """Errata item 8: (θ_c, θ̇_c, θ̈_c) now, then advance the filter by one control period."""
    if f[4] == 0.0:
        f[j], f[j + 1] = target, 0.0
    pos, vel = f[j], f[j + 1]
    acc = c[FILTER + 6] * (target - pos) - c[FILTER + 7] * vel
    f[j] = c[FILTER] * pos + c[FILTER + 1] * vel + c[FILTER + 2] * target
    f[j + 1] = c[FILTER + 3] * pos + c[FILTER + 4] * vel + c[FILTER + 5] * target
    return pos, vel, acc


@njit(cache=True)
def _switch(c: np.ndarray, channel: int, s: float, integral: np.ndarray) -> float:
    """Eq. (11)'s switching term for one channel, advancing the super-twisting integral."""
    law = int(c[LAW])
    u = switching_term(s, c[BETA + channel], law, c[SHAPE + channel], integral[channel])
    if law == SUPER_TWISTING:
        integral[channel] += c[BETA + channel] * sign(s) * c[DT]
    return u


@njit(cache=True)
def _position_channel(c: np.ndarray, a: int, pos: np.ndarray, vel: np.ndarray, ref: np.ndarray,
                      s: np.ndarray, integral: np.ndarray) -> float:
    """Errors (6), surface (7a)–(7c) into s[a], and the force (11a)–(11c) on axis a."""
    e, de = pos[a] - ref[a], vel[a] - ref[3 + a]
    s[a] = sliding_surface(e, de, c[LAMBDA + a])
    return nominal_force(c, a, ref[6 + a], de, vel[a]) - _switch(c, a, s[a], integral)


@njit(cache=True)
def control_step(c: np.ndarray, pos: np.ndarray, vel: np.ndarray, euler: np.ndarray,
                 rates: np.ndarray, ref: np.ndarray, filt: np.ndarray, integral: np.ndarray,
                 out: np.ndarray) -> None:
    """One vehicle: eq. (6)–(11), (4) and the inverse of (2); a non-finite state gives 0 V.

    ``ref`` is (x_d, ẋ_d, ẍ_d, ψ_d, ψ̇_d, ψ̈_d) as 12 values. ``out`` receives
    voltage (4), rotor speed (4), wrench (F, τ1, τ2, τ3), attitude setpoint (φ_d, θ_d, ψ_d) and
    the six sliding surfaces: 21 values.
    """
    if not finite_state(pos, vel, euler, rates):
        # Motors off, and the filters and integrals untouched so one bad sample does not
        # poison the commands that follow it.
        out[:8] = 0.0
        out[8:] = np.nan
        return
    s = out[15:21]
    fx = _position_channel(c, 0, pos, vel, ref, s, integral)
    fy = _position_channel(c, 1, pos, vel, ref, s, integral)
    fz = _position_channel(c, 2, pos, vel, ref, s, integral)
    thrust, theta_d, phi_d = coordinate_converter(c, fx, fy, fz, euler[2])
    theta_c, dtheta_c, ddtheta_c = command_filter_step(c, filt, 0, theta_d)
    phi_c, dphi_c, ddphi_c = command_filter_step(c, filt, 2, phi_d)
    filt[4] = 1.0
    # Attitude errors (6): e7, e8 on θ; e9, e10 on φ (errata item 3); e11 wrapped to (−π, π].
    errors = ((euler[1] - theta_c, rates[1] - dtheta_c, ddtheta_c),
              (euler[0] - phi_c, rates[0] - dphi_c, ddphi_c),
              (wrap_angle(euler[2] - ref[9]), rates[2] - ref[10], ref[11]))
    wrench = out[8:12]
    wrench[0] = thrust
    for k in range(3):  # surfaces (7d)–(7f), torques (10) and (11d)–(11f)
        ch = 3 + k
        e, de, acc_d = errors[k]
        s[ch] = sliding_surface(e, de, c[LAMBDA + ch])
        wrench[1 + k] = nominal_torque(c, ch, acc_d, de, rates) - _switch(c, ch, s[ch], integral)
    for i in range(4):  # the signal distributor, inverse of eq. (2), and the voltage limiter
        lift = 0.0
        for r in range(4):
            lift += c[ALLOC + 4 * i + r] * wrench[r]
        out[i], out[4 + i] = voltage_limiter(lift, c[KF], c[KV], c[VMAX])
    out[12], out[13], out[14] = phi_c, theta_c, ref[9]


def _control_batch(c: np.ndarray, pos: np.ndarray, vel: np.ndarray, euler: np.ndarray,
                   rates: np.ndarray, ref_pos: np.ndarray, ref_vel: np.ndarray,
                   ref_acc: np.ndarray, yaw: float, yaw_rate: float, yaw_acc: float,
                   filt: np.ndarray, integral: np.ndarray, out: np.ndarray) -> None:
    ref = np.empty(12)
    ref[0:3], ref[3:6], ref[6:9] = ref_pos, ref_vel, ref_acc
    ref[9], ref[10], ref[11] = yaw, yaw_rate, yaw_acc
    for i in prange(pos.shape[0]):
        control_step(c, pos[i], vel[i], euler[i], rates[i], ref, filt[i], integral[i], out[i])


control_serial, control_parallel = serial_and_parallel(_control_batch)
