"""Attitude conventions (rotation.py) and the signal distributor, allocation and voltage limiter
stages (mixer.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_core.airframe import Propulsion
from quad_core.mixer import (
    allocation,
    allocation_matrix,
    limiter,
    mixer_matrix,
    plus_layout,
    rotor_params,
)
from quad_core.rotation import (
    body_rates_from_euler,
    euler_from_quat,
    euler_rates_from_body,
    quat_from_euler,
    wrap_angle,
)

PI = math.pi
KF, KV, VMAX = 1.0e-5, 102.6, 11.1
ROTORS = rotor_params(mixer_matrix(*plus_layout(0.35), 0.035),
                      Propulsion(thrust_coefficient=KF, kv_rad_s_per_v=KV, time_constant_s=0.02,
                                 voltage_max_v=VMAX))[0]


def voltage_limiter(lift: float) -> tuple[float, float]:
    """Rotor 1's voltage and target speed for the same lift on every rotor: the thrust 4·lift
    through the allocation stage's speed and the limiter."""
    rotors = allocation(ROTORS, 4.0 * lift, (0.0, 0.0, 0.0))
    motors = limiter(ROTORS, rotors.rotor_speed)
    return motors.voltage[0], motors.rotor_speed[0]


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(ψ)·Ry(θ)·Rx(φ), built independently of the code under test."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def quat_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# --- wrap_angle ----------------------------------------------------------------------------------

def test_wrap_angle_keeps_pi():
    assert wrap_angle(PI) == PI


def test_wrap_angle_maps_minus_pi_to_pi():
    assert wrap_angle(-PI) == PI


@pytest.mark.parametrize('k', [3, -3, 5, -5])
def test_wrap_angle_odd_multiples_of_pi_map_to_pi(k):
    assert wrap_angle(k * PI) == pytest.approx(PI, abs=1e-12)
    assert wrap_angle(k * PI) > 0.0


@pytest.mark.parametrize('k', [0, 2, -2, 4, -4])
def test_wrap_angle_even_multiples_of_pi_map_to_zero(k):
    assert wrap_angle(k * PI) == pytest.approx(0.0, abs=1e-12)


def test_wrap_angle_random_values_land_in_range_and_stay_congruent():
    rng = np.random.default_rng(1)
    angles = rng.uniform(-60.0, 60.0, 20000)
    wrapped = wrap_angle(angles)
    assert np.all(wrapped > -PI)
    assert np.all(wrapped <= PI)
    turns = (angles - wrapped) / (2 * PI)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)


def test_wrap_angle_leaves_angles_inside_the_range_unchanged():
    inside = np.random.default_rng(2).uniform(-PI + 1e-9, PI - 1e-9, 1000)
    np.testing.assert_array_equal(wrap_angle(inside), inside)


# --- quaternions and Euler angles ----------------------------------------------------------------

def random_attitudes(n: int, seed: int, max_pitch: float = PI / 2 - 0.05) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-PI + 1e-6, PI - 1e-6, n),
                            rng.uniform(-max_pitch, max_pitch, n),
                            rng.uniform(-PI + 1e-6, PI - 1e-6, n)])


def test_quat_euler_round_trip():
    for roll, pitch, yaw in random_attitudes(300, 3):
        q = quat_from_euler(roll, pitch, yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        back = euler_from_quat(*q)
        np.testing.assert_allclose(wrap_angle(np.array(back) - (roll, pitch, yaw)), 0.0,
                                   atol=1e-9)


def test_quaternion_is_the_zyx_rotation_of_eq_1():
    for roll, pitch, yaw in random_attitudes(100, 4):
        R = quat_matrix(*quat_from_euler(roll, pitch, yaw))
        np.testing.assert_allclose(R, zyx(roll, pitch, yaw), atol=1e-12)
        # The thrust direction R·e3 is the bracket of eq. (1a)–(1c).
        cph, sph, cth, sth = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        cps, sps = math.cos(yaw), math.sin(yaw)
        np.testing.assert_allclose(R[:, 2], [cps * sth * cph + sps * sph,
                                             sps * sth * cph - sph * cps, cth * cph], atol=1e-12)


def test_euler_from_quat_of_a_flipped_sign_quaternion_is_the_same_attitude():
    q = np.array(quat_from_euler(0.3, -0.4, 2.0))
    np.testing.assert_allclose(euler_from_quat(*(-q)), (0.3, -0.4, 2.0), atol=1e-12)


# --- Euler rates and body rates ------------------------------------------------------------------

def test_euler_rates_from_body_inverts_body_rates_from_euler():
    rng = np.random.default_rng(5)
    for roll, pitch, _ in random_attitudes(300, 6, max_pitch=1.4):
        rates = rng.normal(0.0, 2.0, 3)
        body = body_rates_from_euler(roll, pitch, *rates)
        np.testing.assert_allclose(euler_rates_from_body(roll, pitch, *body), rates,
                                   rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(body_rates_from_euler(roll, pitch,
                                                         *euler_rates_from_body(roll, pitch,
                                                                                *rates)),
                                   rates, rtol=1e-10, atol=1e-10)


def test_body_rates_equal_euler_rates_when_level():
    np.testing.assert_allclose(body_rates_from_euler(0.0, 0.0, 0.1, -0.2, 0.3),
                               (0.1, -0.2, 0.3), atol=1e-15)


def test_body_rates_match_the_derivative_of_the_rotation_matrix():
    """ω_body = vee(Rᵀ Ṙ), with Ṙ by central differences of R(φ(t), θ(t), ψ(t))."""
    rng = np.random.default_rng(7)
    h = 1e-6
    for roll, pitch, yaw in random_attitudes(50, 8, max_pitch=1.2):
        rates = rng.normal(0.0, 1.0, 3)
        angles = np.array([roll, pitch, yaw])
        dR = (zyx(*(angles + h * rates)) - zyx(*(angles - h * rates))) / (2 * h)
        omega = zyx(*angles).T @ dR
        vee = (omega[2, 1], omega[0, 2], omega[1, 0])
        np.testing.assert_allclose(body_rates_from_euler(roll, pitch, *rates), vee, atol=1e-7)


# --- voltage limiter -----------------------------------------------------------------------------

def test_voltage_limiter_inverts_the_propeller_model_inside_the_range():
    for lift in np.linspace(0.1, 12.0, 25):
        voltage, speed = voltage_limiter(lift)
        assert 0.0 < voltage < VMAX
        assert speed == pytest.approx(KV * voltage, rel=1e-12)
        assert KF * speed**2 == pytest.approx(lift, rel=1e-12)


@pytest.mark.parametrize('lift', [1e3, 1e9, math.inf])
def test_voltage_limiter_clamps_at_the_voltage_limit(lift):
    voltage, speed = voltage_limiter(lift)
    assert voltage == VMAX
    assert speed == pytest.approx(KV * VMAX, rel=1e-12)


@pytest.mark.parametrize('lift', [0.0, -1e-12, -5.0, -math.inf, math.nan])
def test_voltage_limiter_maps_impossible_lift_to_zero_volts(lift):
    voltage, speed = voltage_limiter(lift)
    assert voltage == 0.0
    assert speed == 0.0


def test_voltage_limiter_output_always_in_range():
    rng = np.random.default_rng(9)
    lifts = np.concatenate([rng.normal(0.0, 30.0, 500), [math.nan, math.inf, -math.inf]])
    for lift in lifts:
        voltage, speed = voltage_limiter(float(lift))
        assert 0.0 <= voltage <= VMAX
        assert speed == pytest.approx(KV * voltage, rel=1e-12)


# --- mixer and allocation ------------------------------------------------------------------------

def test_allocation_inverts_the_plus_mixer():
    M = mixer_matrix(*plus_layout(0.35), 0.035)
    A = allocation_matrix(M)
    np.testing.assert_allclose(A @ M, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(M @ A, np.eye(4), atol=1e-12)


def test_allocation_matrix_raises_when_every_rotor_spins_the_same_way():
    positions, _ = plus_layout(0.35)
    with pytest.raises(ValueError, match='singular'):
        allocation_matrix(mixer_matrix(positions, -np.ones(4), 0.035))


def test_allocation_matrix_raises_when_no_rotor_is_off_the_x_axis():
    positions = np.array([[0.3, 0.0], [-0.3, 0.0], [0.1, 0.0], [-0.1, 0.0]])
    with pytest.raises(ValueError, match='singular'):
        allocation_matrix(mixer_matrix(positions, np.array([-1.0, -1.0, 1.0, 1.0]), 0.035))


def test_allocation_matrix_raises_on_a_non_finite_mixer():
    M = mixer_matrix(*plus_layout(0.35), 0.035)
    M[1, 1] = math.nan
    with pytest.raises(ValueError):
        allocation_matrix(M)


def test_the_allocation_stage_inverts_eq_2_and_names_what_it_returns():
    M = mixer_matrix(*plus_layout(0.35), 0.035)
    rng = np.random.default_rng(4)
    for thrust, *torque in zip(rng.uniform(5, 30, 20), *rng.normal(0, 0.5, (3, 20))):
        rotors = allocation(ROTORS, thrust, tuple(torque))
        np.testing.assert_allclose(M @ np.array(rotors.lift), [thrust, *torque], atol=1e-12)
        for lift, speed in zip(rotors.lift, rotors.rotor_speed):
            assert speed == (pytest.approx(math.sqrt(lift / KF), rel=1e-14) if lift > 0 else 0.0)
