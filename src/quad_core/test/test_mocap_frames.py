"""Mocap units and frames against values worked out by hand (and rotation matrices built
independently, axis by axis)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_core.mocap_frames import (
    angle_scale,
    euler_xyz_from_quat,
    length_scale,
    quat_from_euler_xyz,
    quat_from_rotation_vector,
    quat_multiply,
    to_enu,
)

H = math.sqrt(0.5)


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def matrix(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_units():
    assert length_scale('mm') * 1234.5 == pytest.approx(1.2345, abs=1e-15)
    assert length_scale('Meters') == 1.0 and length_scale('cm') == 0.01
    assert angle_scale('deg') * 90 == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="'inch'"):
        length_scale('inch')
    with pytest.raises(ValueError, match="'grad'"):
        angle_scale('grad')


@pytest.mark.parametrize('angles, expected', [
    ((math.pi / 2, 0, 0), (H, H, 0, 0)),          # 90° about x
    ((0, math.pi / 2, 0), (H, 0, H, 0)),
    ((0, 0, -math.pi / 2), (H, 0, 0, -H)),
    # Rx(90°)·Ry(90°)·Rz(90°) = (½, ½, ½, ½) ⊗ (√½, 0, 0, √½) = (0, √½, 0, √½):
    # 180° about (1, 0, 1)/√2.
    ((math.pi / 2, math.pi / 2, math.pi / 2), (0, H, 0, H)),
])
def test_vicon_euler_xyz_by_hand(angles, expected):
    np.testing.assert_allclose(quat_from_euler_xyz(angles), expected, atol=1e-15)


def test_vicon_euler_xyz_is_rx_ry_rz_and_inverts():
    rng = np.random.default_rng(1)
    angles = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(200, 3))
    q = quat_from_euler_xyz(angles)
    for a, qi in zip(angles, q):
        np.testing.assert_allclose(matrix(qi), rx(a[0]) @ ry(a[1]) @ rz(a[2]), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(euler_xyz_from_quat(q), angles, atol=1e-12)


def test_helical_angles():
    np.testing.assert_allclose(quat_from_rotation_vector([0, 0, math.pi / 2]), [H, 0, 0, H],
                               atol=1e-15)
    np.testing.assert_allclose(quat_from_rotation_vector([0, 0, 0]), [1, 0, 0, 0])
    v = np.array([0.3, -0.4, 1.2])  # 1.3 rad about (3, −4, 12)/13
    q = quat_from_rotation_vector(v)
    np.testing.assert_allclose(q, [math.cos(0.65), *(math.sin(0.65) * v / 1.3)], atol=1e-15)
    np.testing.assert_allclose(quat_from_rotation_vector([1e-10, 0, 0]), [1, 5e-11, 0, 0],
                               atol=1e-20)


def test_quat_multiply_composes_rotations():
    a, b = quat_from_euler_xyz([0.3, 0, 0]), quat_from_euler_xyz([0, 0.5, 0])
    np.testing.assert_allclose(matrix(quat_multiply(a, b)), rx(0.3) @ ry(0.5), atol=1e-15)


def test_z_up_is_unchanged_and_y_up_turns_to_enu():
    p, q = np.array([1.0, 2.0, 3.0]), np.array([H, 0, H, 0])
    assert to_enu(p, q, 'z')[0] is p
    # Y-up (x, y = up, z): ENU x = x, y = −z, z = y.
    pe, qe = to_enu(p, [1.0, 0, 0, 0], 'y')
    np.testing.assert_array_equal(pe, [1.0, -3.0, 2.0])
    np.testing.assert_array_equal(qe, [1.0, 0, 0, 0])  # aligned with the world stays so
    # A yaw of 90° about the Y-up vertical (y) is a yaw of 90° about ENU z.
    _, qe = to_enu(p, q, 'y')
    np.testing.assert_allclose(qe, [H, 0, 0, H], atol=1e-16)
    # In general R_enu = C·R·Cᵀ with C = Rx(90°).
    qa = quat_from_euler_xyz([0.2, -0.7, 1.1])
    c = rx(math.pi / 2)
    np.testing.assert_allclose(matrix(to_enu(p, qa, 'y')[1]), c @ matrix(qa) @ c.T, atol=1e-15)
    with pytest.raises(ValueError, match="'x'"):
        to_enu(p, q, 'x')
