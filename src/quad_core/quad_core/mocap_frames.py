"""Units and frames of motion-capture sources, to REP-103 (world ENU, metres, quaternions).

Quaternions are (w, x, y, z) Hamilton, rotating body vectors into the world, as everywhere in the
suite. Every function takes arrays with any leading shape, so a whole file converts in one call.

- Vicon angles are Euler XYZ, R = Rx(rx)·Ry(ry)·Rz(rz) (docs/vicon.md), not the Z-Y-X angles of
  :mod:`quad_core.rotation`.
- A Y-up source (OptiTrack Motive's default) is turned into Z-up by +90° about x: its
  (x, y, z) is ENU (x, −z, y). The same rotation is applied to the body axes, so a body
  aligned with the Y-up world is aligned with ENU (identity) after the conversion.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Metres per unit of length, by the spellings the exporters write.
LENGTH_UNITS = {'mm': 1e-3, 'millimeters': 1e-3, 'cm': 1e-2, 'centimeters': 1e-2,
                'm': 1.0, 'meters': 1.0}
#: Radians per unit of angle.
ANGLE_UNITS = {'rad': 1.0, 'radians': 1.0, 'deg': math.pi / 180.0, 'degrees': math.pi / 180.0}
UP_AXES = ('z', 'y')


def length_scale(unit: str) -> float:
    """Metres per ``unit`` (case-insensitive); ValueError naming the unit if unknown."""
    try:
        return LENGTH_UNITS[unit.strip().lower()]
    except KeyError:
        raise ValueError(f'unknown length unit {unit!r} (known: mm, cm, m)') from None


def angle_scale(unit: str) -> float:
    """Radians per ``unit`` (case-insensitive); ValueError naming the unit if unknown."""
    try:
        return ANGLE_UNITS[unit.strip().lower()]
    except KeyError:
        raise ValueError(f'unknown angle unit {unit!r} (known: deg, rad)') from None


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (…, 4) quaternions (w, x, y, z)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


@njit(cache=True)
def quat_xyz(rx: float, ry: float, rz: float) -> tuple:
    """Quaternion (w, x, y, z) of Vicon's Euler XYZ angles (rad): qx ⊗ qy ⊗ qz written out.

    A scalar numba kernel: a datagram's pose costs microseconds, not numpy's per-call overhead.
    """
    cx, sx = math.cos(rx / 2), math.sin(rx / 2)
    cy, sy = math.cos(ry / 2), math.sin(ry / 2)
    cz, sz = math.cos(rz / 2), math.sin(rz / 2)
    return (cx * cy * cz - sx * sy * sz, sx * cy * cz + cx * sy * sz,
            cx * sy * cz - sx * cy * sz, cx * cy * sz + sx * sy * cz)


@njit(cache=True)
def euler_xyz(w: float, x: float, y: float, z: float) -> tuple:
    """Euler XYZ angles (rx, ry, rz), rad, ry in [−π/2, π/2], of a unit quaternion."""
    r02 = 2 * (x * z + w * y)
    return (math.atan2(-2 * (y * z - w * x), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, r02))),
            math.atan2(-2 * (x * y - w * z), 1 - 2 * (y * y + z * z)))


@njit(cache=True)
def _quat_rows(angles: np.ndarray, out: np.ndarray) -> None:
    for i in range(angles.shape[0]):
        out[i] = quat_xyz(angles[i, 0], angles[i, 1], angles[i, 2])


@njit(cache=True)
def _euler_rows(q: np.ndarray, out: np.ndarray) -> None:
    for i in range(q.shape[0]):
        out[i] = euler_xyz(q[i, 0], q[i, 1], q[i, 2], q[i, 3])


def quat_from_euler_xyz(angles: np.ndarray) -> np.ndarray:
    """(…, 4) quaternions of Vicon's (…, 3) Euler XYZ angles (rad): R = Rx·Ry·Rz."""
    angles = np.asarray(angles, dtype=float)
    out = np.empty(angles.shape[:-1] + (4,))
    _quat_rows(angles.reshape(-1, 3), out.reshape(-1, 4))
    return out


def euler_xyz_from_quat(q: np.ndarray) -> np.ndarray:
    """(…, 3) Euler XYZ angles (rad, ry in [−π/2, π/2]) of (…, 4) unit quaternions."""
    q = np.asarray(q, dtype=float)
    out = np.empty(q.shape[:-1] + (3,))
    _euler_rows(q.reshape(-1, 4), out.reshape(-1, 3))
    return out


def quat_from_rotation_vector(v: np.ndarray) -> np.ndarray:
    """(…, 4) quaternion of (…, 3) rotation vectors (axis × angle, rad): Vicon's helical angles."""
    v = np.asarray(v, dtype=float)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    # sin(θ/2)/θ → 1/2 as θ → 0; the Taylor term keeps tiny rotations exact.
    k = np.where(angle > 1e-8, np.sin(angle / 2) / np.where(angle > 0, angle, 1.0),
                 0.5 - angle**2 / 48)
    return np.concatenate([np.cos(angle / 2), k * v], axis=-1)


def to_enu(position: np.ndarray, quaternion: np.ndarray, up: str) -> tuple[np.ndarray,
                                                                         np.ndarray]:
    """(position, quaternion) of a source whose vertical axis is ``up`` ('z' or 'y'), in ENU."""
    position = np.asarray(position, dtype=float)
    quaternion = np.asarray(quaternion, dtype=float)
    if up == 'z':
        return position, quaternion
    if up != 'y':
        raise ValueError(f"up axis must be one of {', '.join(UP_AXES)}, got {up!r}")
    # R' = C·R·Cᵀ with C = +90° about x: the vector part of q maps like a position.
    x, y, z = np.moveaxis(position, -1, 0)
    w, qx, qy, qz = np.moveaxis(quaternion, -1, 0)
    return np.stack([x, -z, y], axis=-1), np.stack([w, qx, -qz, qy], axis=-1)
