"""Attitude conventions: REP-103 world ENU, body FLU, Z-Y-X Euler angles.

The paper's angles are roll φ about x, pitch θ about y and yaw ψ about z, with
R = Rz(ψ)·Ry(θ)·Rx(φ); its eq. (1a)–(1c) are the columns R·e3. Quaternions are (w, x, y, z).
These are scalar numba kernels so that the plant and the controller can call them in their loops.
"""

from __future__ import annotations

import math

from numba import njit, vectorize

from quad_core.jit import inlined


@vectorize(['float64(float64)'], cache=True)
def wrap_angle(angle: float) -> float:
    """Wrap angles to (−π, π], as the yaw error of eq. (6) needs (a ufunc; kernels call it)."""
    return angle - 2.0 * math.pi * math.ceil((angle - math.pi) / (2.0 * math.pi))


@njit(cache=True)
def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple:
    """Unit quaternion (w, x, y, z) of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@inlined
def euler_from_quat(w: float, x: float, y: float, z: float) -> tuple:
    """(roll, pitch, yaw) of a unit quaternion, Z-Y-X; pitch in [−π/2, π/2]."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


@inlined
def euler_rates_from_body(roll: float, pitch: float, p: float, q: float, r: float) -> tuple:
    """Euler rates (φ̇, θ̇, ψ̇) from body rates (p, q, r): the inverse of W(φ, θ) (errata 10)."""
    sr, cr = math.sin(roll), math.cos(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    return (p + sr * tp * q + cr * tp * r, cr * q - sr * r, (sr * q + cr * r) / cp)


@inlined
def body_rates_from_euler(roll: float, pitch: float, droll: float, dpitch: float,
                          dyaw: float) -> tuple:
    """Body rates (p, q, r) from Euler rates: W(φ, θ)·(φ̇, θ̇, ψ̇)."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (droll - sp * dyaw, cr * dpitch + sr * cp * dyaw, -sr * dpitch + cr * cp * dyaw)
