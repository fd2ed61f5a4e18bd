"""The mocap + IMU state estimator against the true plant: accuracy on a maneuver, latency
compensation, dropouts and staleness, rejection of bad inputs, Euler rates, batching."""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quad_core.airframe import Airframe, load_airframe
from quad_core.config import ConfigError, parse
from quad_core.mixer import allocation_matrix
from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_core.types import VehicleState
from quad_sim import params
from quad_sim.plant import ROTOR, Plant
from quad_sim.sensors import (
    ImuConfig,
    MocapConfig,
    MocapDropout,
    Sensing,
    SensorSuite,
    true_imu,
    true_pose,
)
from quad_smc.estimator import REJECTIONS, EstimatorConfig, StateEstimator, rotor_model

PELICAN = load_airframe('pelican')  # config.config_root() finds config/
RATE_HZ = 500.0
STEP_S = 1e-3
SUBSTEPS = round(1 / RATE_HZ / STEP_S)
NOISELESS = Sensing(mode='realistic',
                    imu=ImuConfig(gyro_noise_rad_s=0, gyro_bias_rad_s=0, gyro_bias_walk_rad_s2=0,
                                  accel_noise_m_s2=0, accel_bias_m_s2=0, accel_bias_walk_m_s3=0),
                    mocap=MocapConfig(position_noise_m=0, attitude_noise_rad=0))
REALISTIC = Sensing(mode='realistic', seed=7)


def make_plant(n: int = 1, model: str = 'rigid_body', airframe: Airframe = PELICAN) -> Plant:
    return Plant(model, params.pack([airframe] * n), np.zeros((0, 6)), STEP_S, False)


class Maneuver:
    """Open-loop attitude sweeps (roll and pitch ±0.25 rad, a yaw turn) held by a PD attitude
    loop and an altitude loop on the true state: a few m/s and several m/s² laterally."""

    def __init__(self, plant: Plant, airframe: Airframe = PELICAN) -> None:
        self.plant, self.af = plant, airframe
        self.alloc = allocation_matrix(airframe.mixer)
        self.J = np.array(airframe.inertia_kg_m2)

    def voltage(self, t: float, x: np.ndarray) -> np.ndarray:
        s = self.plant.observe(x)
        w = 2 * np.pi * np.array([0.7, 0.45, 0.1])
        ref = np.array([0.25, 0.25, 1.0]) * np.sin(w * t)
        dref = np.array([0.25, 0.25, 1.0]) * w * np.cos(w * t)
        err, derr = ref - s.euler, dref - s.euler_rate
        acc = 150.0 * err + 25.0 * derr  # (φ̈, θ̈, ψ̈) wanted
        roll, pitch = s.euler[:, 0], s.euler[:, 1]
        fz = self.af.mass_kg * (self.af.gravity_m_s2 + 4.0 * (1.0 - s.position[:, 2])
                                - 3.0 * s.velocity[:, 2])
        wrench = np.stack([fz / (np.cos(roll) * np.cos(pitch)), self.J[1] * acc[:, 1],
                           self.J[0] * acc[:, 0], self.J[2] * acc[:, 2]], axis=1)
        lift = np.clip(wrench @ self.alloc.T, 0.0, None)
        prop = self.af.propulsion
        return np.sqrt(lift / prop.thrust_coefficient) / prop.kv_rad_s_per_v


@dataclass
class Flight:
    """Truth and estimate at every control step (after the step's samples are applied)."""

    t: np.ndarray
    truth: np.ndarray  # (T, N, 12)
    estimate: np.ndarray  # (T, N, 12)
    stale: np.ndarray  # (T, N)
    age: np.ndarray  # (T, N)
    estimator: StateEstimator
    delivered: list  # (arrival t, stamp) of every delivered frame

    def rmse(self, cols: slice, after: float = 1.0) -> float:
        pick = self.t >= after
        err = self.estimate[pick, :, cols] - self.truth[pick, :, cols]
        return float(np.sqrt(np.mean(np.sum(err ** 2, axis=-1))))


DEFAULT = EstimatorConfig()
#: The reasons that count rejected inputs (the others count re-anchorings and resets).
INPUTS = tuple(r for r in REJECTIONS if r not in ('imu_reanchored', 'mocap_reset'))


def pelican_rotors(time_constant_s: float | None = None) -> np.ndarray:
    prop = PELICAN.propulsion
    lag = prop.time_constant_s if time_constant_s is None else time_constant_s
    return rotor_model(PELICAN.inertia_kg_m2, PELICAN.mass_kg, lag, PELICAN.mixer,
                       prop.thrust_coefficient)


def fly(sensing: Sensing = REALISTIC, config: EstimatorConfig = DEFAULT,
        duration: float = 5.0, model: str = 'rigid_body', n: int = 1,
        rotors: bool = False) -> Flight:
    """The maneuver flown with the sensing; ``rotors``: the estimator has the rotor model
    and is told the rotor speeds."""
    plant = make_plant(n, model)
    x = plant.initial_state(np.array([0.0, 0.0, 1.0]), hovering=True)
    pilot = Maneuver(plant)
    suite = SensorSuite(sensing, plant, RATE_HZ)
    est = StateEstimator(config, n, PELICAN.gravity_m_s2, 0.0, plant.observe(x),
                         pelican_rotors() if rotors else None)
    times = np.arange(round(duration * RATE_HZ)) / RATE_HZ
    truth, estimate = np.empty((len(times), n, 12)), np.empty((len(times), n, 12))
    stale, age, delivered = np.empty((len(times), n), bool), np.empty((len(times), n)), []
    for k, t in enumerate(times):
        readings = suite.step(t, x)
        for s in readings.imu:
            est.imu(s.t, s.gyro, s.accel, x[:, ROTOR:ROTOR + 4] if rotors else None)
        for m in readings.mocap:
            est.mocap(m.stamp, m.position, m.quaternion, m.valid)
            delivered.append((t, m.stamp))
        truth[k], estimate[k] = _rows(plant.observe(x)), _rows(est.state())
        stale[k], age[k] = est.stale, est.pose_age_s
        plant.advance(x, pilot.voltage(t, x), t, SUBSTEPS)
    return Flight(times, truth, estimate, stale, age, est, delivered)


def _rows(s: VehicleState) -> np.ndarray:
    return np.hstack([s.position, s.velocity, s.euler, s.euler_rate])


POS, VEL, EUL, RATE = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


@pytest.fixture(scope='module')
def realistic() -> Flight:
    return fly()


# --- accuracy -----------------------------------------------------------------------------------

def test_maneuver_is_aggressive_enough(realistic):
    """The test trajectory moves: lateral speed above 1 m/s and attitude swings of 0.2 rad."""
    speed = np.linalg.norm(realistic.truth[:, 0, 3:5], axis=1)
    assert speed.max() > 1.0
    assert np.abs(realistic.truth[:, 0, 6:8]).max() > 0.2
    assert np.abs(realistic.truth[:, 0, 9:11]).max() > 0.5


def test_velocity_rmse_with_realistic_sensors(realistic):
    """Default Vicon + ADIS16448 noise and biases, 10 ms latency, after the first second:
    velocity RMSE (3D) measured 0.0036 m/s (0.0030-0.0038 over seeds 0-4), bound 0.008 m/s;
    position 0.39 mm (bound 1 mm); Euler angles 0.97 mrad (bound 2 mrad). Differencing the
    mocap positions alone would give about 0.5 mm·√2 / 10 ms = 0.07 m/s."""
    vel = realistic.rmse(VEL)
    assert vel < 0.008, f'velocity RMSE {vel:.4f} m/s'
    assert realistic.rmse(POS) < 1e-3, f'position RMSE {realistic.rmse(POS):.2e} m'
    assert realistic.rmse(EUL) < 2e-3, f'attitude RMSE {realistic.rmse(EUL):.2e} rad'
    assert np.all(np.isfinite(realistic.estimate))
    assert not realistic.stale[1:].any()
    assert all(v.sum() == 0 for v in realistic.estimator.rejected.values())


def test_euler_rates_from_gyro_are_close_with_noise(realistic):
    """Gyro noise 7.6 mrad/s per sample (13.2 mrad/s in 3D) and a bias being learned: Euler
    rate RMSE measured 13.4 mrad/s, bound 0.02 rad/s."""
    assert realistic.rmse(RATE) < 0.02, f'Euler rate RMSE {realistic.rmse(RATE):.4f} rad/s'


def test_biases_are_learned():
    """Held level at hover for 6 s, the body-frame accelerometer bias and the gyro bias
    estimates reach the drawn biases (0.41, 0.18, 0.13 m/s² and 5, 13, 4 mrad/s): measured
    within 0.015 m/s² and 0.6 mrad/s; bounds 0.04 m/s² and 1.5 mrad/s."""
    plant = make_plant()
    x = plant.initial_state(np.array([0.0, 0.0, 1.0]), hovering=True)
    hold = x[:, ROTOR:] / PELICAN.propulsion.kv_rad_s_per_v
    suite = SensorSuite(REALISTIC, plant, RATE_HZ)
    est = StateEstimator(DEFAULT, 1, PELICAN.gravity_m_s2, 0.0, plant.observe(x))
    for t in np.arange(3000) / RATE_HZ:
        _feed(est, suite.step(t, x))
        plant.advance(x, hold, t, SUBSTEPS)
    assert np.abs(suite.accel_bias).max() > 0.3 and np.abs(suite.gyro_bias).max() > 0.01
    np.testing.assert_allclose(est.accel_bias, suite.accel_bias, rtol=0, atol=0.04)
    np.testing.assert_allclose(est.gyro_bias, suite.gyro_bias, rtol=0, atol=1.5e-3)


def _feed(est: StateEstimator, readings) -> None:
    for s in readings.imu:
        est.imu(s.t, s.gyro, s.accel)
    for m in readings.mocap:
        est.mocap(m.stamp, m.position, m.quaternion, m.valid)


# --- latency ------------------------------------------------------------------------------------

@pytest.mark.parametrize('latency', [0.02, 0.04])
def test_latency_compensation_reduces_error(latency):
    """With a 20 / 40 ms late mocap, applying each pose at its capture time and re-propagating
    cuts the position and velocity errors at least tenfold against applying it on arrival
    (measured at 40 ms: 0.47 mm against 46 mm, 0.0038 m/s against 0.15 m/s; uncompensated, the
    40 ms lag fails the innovation gate on 10 poses, and 2 resets to the poses follow)."""
    sensing = dataclasses.replace(REALISTIC, mocap=MocapConfig(latency_s=latency))
    on = fly(sensing, EstimatorConfig(), duration=3.0)
    off = fly(sensing, EstimatorConfig(latency_compensation=False), duration=3.0)
    for cols in (POS, VEL):
        assert on.rmse(cols) < off.rmse(cols) / 10, (cols, on.rmse(cols), off.rmse(cols))
    assert on.rmse(POS) < 1e-3 and on.rmse(VEL) < 0.008


def test_latency_beyond_the_history_is_rejected_as_too_old():
    """A 50 ms latency with 10 IMU samples (18 ms) of history: every pose is too old to apply,
    counted, and the estimate turns stale once the initial state is 0.1 s old."""
    sensing = dataclasses.replace(NOISELESS, mocap=MocapConfig(latency_s=0.05))
    flight = fly(sensing, EstimatorConfig(history_length=10), duration=0.4)
    rejected = flight.estimator.rejected
    assert rejected['mocap_too_old'][0] == len(flight.delivered) > 0
    assert rejected['mocap_too_old'][0] == sum(rejected[k][0] for k in REJECTIONS)
    np.testing.assert_array_equal(flight.stale[:, 0], flight.t > 0.1 + 1e-9)


# --- dropouts and staleness ---------------------------------------------------------------------

def test_dropout_keeps_predicting_and_flags_stale_after_the_timeout():
    """A 0.3 s mocap outage mid-maneuver: the IMU carries the estimate (position drift under
    5 mm, measured 1.5 mm; velocity error under 0.02 m/s, measured 0.006), `stale` is set
    exactly when the newest pose is older than the 0.1 s timeout, and clears with the first
    pose after the outage."""
    mocap = MocapConfig(dropouts=(MocapDropout(start_s=2.0, duration_s=0.3),))
    flight = fly(dataclasses.replace(REALISTIC, mocap=mocap), duration=3.0)
    stamps = np.array([s for _, s in flight.delivered])
    assert not np.any((stamps >= 2.0 - 1e-9) & (stamps < 2.3 - 1e-9))
    # The newest delivered capture at each step (the initial state counts as one at t = 0).
    arrivals = np.array([a for a, _ in flight.delivered])
    newest = np.array([stamps[arrivals <= t + 1e-9].max(initial=0.0) for t in flight.t])
    np.testing.assert_allclose(flight.age[:, 0], flight.t - newest, atol=1e-9)
    np.testing.assert_array_equal(flight.stale[:, 0], flight.t - newest > 0.1 + 1e-9)
    gap = (flight.t > 2.0) & (flight.t < 2.31)
    assert flight.stale[gap, 0].any() and not flight.stale[~gap, 0].any()
    err = flight.estimate[gap, 0] - flight.truth[gap, 0]
    assert np.linalg.norm(err[:, POS], axis=1).max() < 5e-3
    assert np.linalg.norm(err[:, VEL], axis=1).max() < 0.02
    assert flight.rmse(VEL, after=2.5) < 0.008


def test_starts_stale_and_initialises_on_the_first_pose():
    """Without an initial state: stale with an infinite pose age until the first pose, then
    at that pose (position to noise, attitude exact) and no longer stale."""
    plant = make_plant()
    x = plant.initial_state(np.array([1.0, 2.0, 3.0]), yaw=0.4, hovering=True)
    suite = SensorSuite(NOISELESS, plant, RATE_HZ)
    est = StateEstimator(EstimatorConfig(), 1, PELICAN.gravity_m_s2)
    hold = x[:, ROTOR:] / PELICAN.propulsion.kv_rad_s_per_v
    seen = False
    for t in np.arange(20) / RATE_HZ:
        readings = suite.step(t, x)
        _feed(est, readings)
        seen |= bool(readings.mocap)
        assert est.stale[0] == (not seen)
        assert np.isinf(est.pose_age_s[0]) == (not seen)
        assert np.all(np.isfinite(_rows(est.state())))
        plant.advance(x, hold, t, SUBSTEPS)
    s = est.state()
    np.testing.assert_allclose(s.position[0], [1.0, 2.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(s.euler[0], [0.0, 0.0, 0.4], atol=1e-9)


# --- bad inputs ---------------------------------------------------------------------------------

def _twins() -> tuple[StateEstimator, StateEstimator, Plant, np.ndarray]:
    plant = make_plant()
    x = plant.initial_state(np.array([0.0, 0.0, 1.0]), velocity=np.array([0.5, 0.0, 0.0]),
                            hovering=True)
    init = plant.observe(x)
    a = StateEstimator(EstimatorConfig(), 1, PELICAN.gravity_m_s2, 0.0, init)
    b = StateEstimator(EstimatorConfig(), 1, PELICAN.gravity_m_s2, 0.0, init)
    return a, b, plant, x


def test_non_finite_inputs_are_rejected_and_counted():
    """NaN/inf in gyro, accel, stamp, position or quaternion, or a zero quaternion: counted per
    kind, and the estimate stays bit-identical to a twin that never saw them."""
    clean, dirty, plant, x = _twins()
    pos, quat = true_pose(plant, x)
    gyro, accel = true_imu(plant, x, 0.0)
    nan_gyro, inf_accel = gyro.copy(), accel.copy()
    nan_gyro[0, 1], inf_accel[0, 2] = np.nan, np.inf
    for k in range(1, 60):
        t = k / RATE_HZ
        for est in (clean, dirty):
            est.imu(t, gyro, accel)
            if k % 5 == 0:
                est.mocap(t, pos + 0.01 * t, quat)
        if k == 10:
            dirty.imu(t + 0.5e-3, nan_gyro, accel)
            dirty.imu(t + 0.5e-3, gyro, inf_accel)
            dirty.imu(np.nan, gyro, accel)
        if k == 20:
            bad_pos, bad_quat = pos.copy(), quat.copy()
            bad_pos[0, 0] = np.nan
            bad_quat[0, 3] = np.inf
            dirty.mocap(t + 1e-3, bad_pos, quat)
            dirty.mocap(t + 1e-3, pos, bad_quat)
            dirty.mocap(t + 1e-3, pos, np.zeros((1, 4)))
            dirty.mocap(np.nan, pos, quat)
    rejected = dirty.rejected
    assert rejected['imu_invalid'][0] == 3
    assert rejected['mocap_invalid'][0] == 4
    assert all(v[0] == 0 for v in clean.rejected.values())
    assert sum(v[0] for v in rejected.values()) == 7
    np.testing.assert_array_equal(_rows(dirty.state()), _rows(clean.state()))
    assert np.all(np.isfinite(_rows(dirty.state())))


def test_out_of_order_stamps_are_rejected_and_counted():
    """An IMU sample at or before the newest IMU stamp and a pose at or before the newest pose
    stamp are counted and ignored: the estimate matches a twin that never saw them."""
    clean, dirty, plant, x = _twins()
    pos, quat = true_pose(plant, x)
    gyro, accel = true_imu(plant, x, 0.0)
    for k in range(1, 60):
        t = k / RATE_HZ
        for est in (clean, dirty):
            est.imu(t, gyro, accel)
            if k % 5 == 0:
                est.mocap(t - 0.006, pos + 0.01 * t, quat)
        if k == 30:
            dirty.imu(t, gyro + 1.0, accel)  # a repeated stamp
            dirty.imu(t - 0.004, gyro + 1.0, accel)  # an older one
            dirty.mocap(t - 0.006, pos + 1.0, quat)  # the pose just applied
            dirty.mocap(t - 0.02, pos + 1.0, quat)  # an older one
    rejected = dirty.rejected
    assert rejected['imu_out_of_order'][0] == 2
    assert rejected['mocap_out_of_order'][0] == 2
    assert sum(v[0] for v in rejected.values()) == 4
    np.testing.assert_array_equal(_rows(dirty.state()), _rows(clean.state()))


# --- Euler rates and batching -------------------------------------------------------------------

@pytest.mark.parametrize('model', ['rigid_body', 'paper'])
def test_euler_rates_from_the_gyro_match_the_truth(model):
    """Noise-free sensors, a pose every step with no latency, taken whole: the Euler rates
    W(φ, θ)⁻¹ ω from the gyro equal the plant's to 1e-9 all along the maneuver."""
    sensing = dataclasses.replace(NOISELESS, mocap=MocapConfig(
        rate_hz=RATE_HZ, latency_s=0.0, position_noise_m=0.0, attitude_noise_rad=0.0))
    config = EstimatorConfig(attitude_gain_per_s=1e9, gyro_bias_gain_per_s2=0.0)
    flight = fly(sensing, config, duration=2.0, model=model)
    assert np.abs(flight.truth[:, 0, RATE]).max() > 0.5
    np.testing.assert_allclose(flight.estimate[:, 0, RATE], flight.truth[:, 0, RATE],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(flight.estimate[:, 0, EUL], flight.truth[:, 0, EUL],
                               rtol=0, atol=1e-9)


def test_noise_free_velocity_is_nearly_exact():
    """Noise-free sensors with the default latency: the trapezoidal IMU integration errs by
    under 0.1 mm/s (measured 0.009 mm/s)."""
    flight = fly(NOISELESS, EstimatorConfig(estimate_accel_bias=False), duration=3.0)
    assert flight.rmse(VEL) < 1e-4, flight.rmse(VEL)


def test_batch_rows_match_single_vehicle_runs():
    """Three vehicles in one batch, one of them fed a NaN and its own dropout, give each the
    same estimate as flown alone."""
    rng = np.random.default_rng(3)
    n, steps = 3, 200
    gyro = 0.3 * rng.standard_normal((steps, n, 3))
    accel = np.array([0.0, 0.0, 9.81]) + rng.standard_normal((steps, n, 3))
    pos = np.cumsum(0.01 * rng.standard_normal((steps, n, 3)), axis=0)
    quat = np.array([quat_from_euler(*a) for a in 0.2 * rng.standard_normal((steps * n, 3))])
    quat = quat.reshape(steps, n, 4)
    gyro[50, 1, 0] = np.nan
    valid = np.ones((steps, n), bool)
    valid[100:150, 2] = False
    batch = StateEstimator(EstimatorConfig(), n)
    alone = [StateEstimator(EstimatorConfig(), 1) for _ in range(n)]
    for k in range(steps):
        t = k / RATE_HZ
        batch.imu(t, gyro[k], accel[k])
        if k % 5 == 0:
            batch.mocap(t - 0.01, pos[k], quat[k], valid[k])
        for i, est in enumerate(alone):
            est.imu(t, gyro[k, i:i + 1], accel[k, i:i + 1])
            if k % 5 == 0 and valid[k, i]:
                est.mocap(t - 0.01, pos[k, i:i + 1], quat[k, i:i + 1])
    for i, est in enumerate(alone):
        np.testing.assert_array_equal(_rows(batch.state())[i], _rows(est.state())[0])
        assert batch.pose_age_s[i] == est.pose_age_s[0]
        assert batch.stale[i] == est.stale[0]
        assert {k: v[i] for k, v in batch.rejected.items()} == \
            {k: v[0] for k, v in est.rejected.items()}
    assert list(batch.rejected['imu_invalid']) == [0, 1, 0]


# --- a stuck IMU ---------------------------------------------------------------------------------

def test_a_genuine_noisy_imu_is_never_taken_for_stuck(realistic):
    """With the rotor model, a working IMU's noise never repeats: no sample is stood in for,
    and the estimate is the model-less one, bit for bit."""
    with_model = fly(rotors=True)
    assert with_model.estimator.rejected['imu_stuck'].tolist() == [0]
    np.testing.assert_array_equal(with_model.estimate, realistic.estimate)


#: Rotor speeds (rad/s) about hover with rotor 4 (at +y) faster and rotor 3 (at −y) slower by
#: the same square: a roll torque of 2 l k_f δ only.
HOVER_W2 = PELICAN.mass_kg * PELICAN.gravity_m_s2 / 4 / PELICAN.propulsion.thrust_coefficient
ROLL_W2 = 3000.0
ROLLING = np.sqrt([[HOVER_W2, HOVER_W2, HOVER_W2 - ROLL_W2, HOVER_W2 + ROLL_W2]])
ROLL_ACCEL = 2 * PELICAN.arm_m * PELICAN.propulsion.thrust_coefficient * ROLL_W2 / \
    PELICAN.inertia_kg_m2[0]


def _level(model: np.ndarray | None) -> StateEstimator:
    zero = np.zeros((1, 3))
    return StateEstimator(DEFAULT, 1, PELICAN.gravity_m_s2, 0.0,
                          VehicleState(np.array([[0.0, 0.0, 1.0]]), zero, zero, zero), model)


def _roll_rate(est: StateEstimator) -> float:
    return float(est.state().euler_rate[0, 0])


def _feed_imu(est: StateEstimator, t0: float, n: int, gyro) -> float:
    """n samples at 1 kHz after t0, gyro(t) about x, the hover's specific force with a
    little noise (so the accelerometer works); the last t."""
    t = t0
    for k in range(1, n + 1):
        t = t0 + k * STEP_S
        accel = [[0.0, 0.0, PELICAN.gravity_m_s2 + 1e-6 * (k % 2)]]
        est.imu(t, np.array([[gyro(t), 0.0, 0.0]]), np.array(accel), ROLLING)
    return t


def test_a_stuck_gyro_is_stood_in_for_by_the_rotor_model_and_counted():
    """A gyro repeating 0 bit for bit while the rotors roll the vehicle: from its second repeat
    on, the rate is the model's, I ω̇ = τ, each sample counted; without a model it is the
    stuck 0. A genuine sample is taken again at once."""
    stuck, plain = _level(pelican_rotors(0.0)), _level(None)
    for est in (stuck, plain):
        t = _feed_imu(est, 0.0, 200, lambda t: 0.0)
    assert stuck.rejected['imu_stuck'].tolist() == [198]
    assert plain.rejected['imu_stuck'].tolist() == [0] and _roll_rate(plain) == 0.0
    # the first two samples (not yet stuck) taught the model a little of the missing roll
    assert _roll_rate(stuck) == pytest.approx(ROLL_ACCEL * 198 * STEP_S, rel=0.01)
    _feed_imu(stuck, t, 1, lambda t: 0.123)
    assert _roll_rate(stuck) == pytest.approx(0.123, abs=1e-9)
    assert stuck.rejected['imu_stuck'].tolist() == [198]


def test_what_the_model_misses_is_learnt_while_the_gyro_works():
    """The vehicle rolls faster than the model says (a weaker rotor 3, say): the working gyro
    teaches the difference, and once it sticks the rate goes on rising at the true rate."""
    true_accel = ROLL_ACCEL + 0.5
    est = _level(pelican_rotors(0.0))
    t = _feed_imu(est, 0.0, 2500, lambda t: true_accel * t)  # 5 learning time constants
    frozen = true_accel * t
    start = _roll_rate(est)
    _feed_imu(est, t, 300, lambda _: frozen)
    slope = (_roll_rate(est) - start) / (298 * STEP_S)  # stood in for from the 2nd repeat on
    assert slope == pytest.approx(true_accel, rel=0.02)
    assert abs(ROLL_ACCEL - true_accel) / true_accel > 0.3  # the model alone is far off


def test_a_stuck_accelerometer_is_stood_in_for_only_under_a_thrust_that_could_fly():
    """The accelerometer reads g + 0.3 m/s² for 2.5 s, then sticks at g + 5. On the ground,
    motors off, the rotors' zero lift says nothing: the held sample is kept. At hover thrust
    the thrust over the mass, plus the 0.3 the model was seen to miss, stands in."""
    g = PELICAN.gravity_m_s2
    for rotors, stood_in, force in ((np.zeros((1, 4)), 0, g + 5), (ROLLING, 98, g + 0.3)):
        est = _level(pelican_rotors(0.0))
        for k in range(1, 2601):  # 5 learning time constants, then stuck for 0.1 s
            accel = g + 0.3 + 1e-3 * (k % 2) if k <= 2500 else g + 5
            est.imu(k * STEP_S, np.array([[1e-4 * (k % 3), 0.0, 0.0]]),
                    np.array([[0.0, 0.0, accel]]), rotors)
        assert est.rejected['imu_stuck'].tolist() == [stood_in]
        # (the first repeat, not yet known stuck, is learnt from: 0.01 m/s² of the 4.7)
        assert est.specific_force_z[0] + est.accel_bias[0, 2] == pytest.approx(force, abs=0.03)


def test_wrong_shapes_are_refused():
    """A sample for the wrong number of vehicles is a programming error, not a rejection."""
    est = StateEstimator(DEFAULT, 2)
    with pytest.raises(ValueError, match='imu'):
        est.imu(0.1, np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match='mocap'):
        est.mocap(0.1, np.zeros((2, 3)), np.zeros((2, 3)))


def test_config_is_validated():
    """The config rejects out-of-range values naming the key, and takes YAML mappings."""
    cfg = parse(EstimatorConfig, {'stale_timeout_s': 0.2, 'history_length': 32}, 'est.yaml')
    assert cfg.stale_timeout_s == 0.2 and cfg.history_length == 32
    with pytest.raises(ConfigError, match='history_length'):
        parse(EstimatorConfig, {'history_length': 1}, 'est.yaml')
    with pytest.raises(ConfigError, match='position_noise_m'):
        parse(EstimatorConfig, {'position_noise_m': 0}, 'est.yaml')


# --- hostile inputs: time, plausibility, gating, reset (issue 10) -------------------------------

class Motion:
    """An analytic rigid-body motion with its exact IMU and pose: a 1 m circle at 1 rad/s with
    a climb wobble, rolling ±0.15 rad, pitching ±0.1 rad and turning 0.4 rad/s; noise as the
    default sensors (Vicon 0.5 mm and 2 mrad, ADIS16448 7.6 mrad/s and 0.089 m/s²) when seeded."""

    IMU_HZ, MOCAP_HZ, LATENCY_S = 500.0, 100.0, 0.01

    def __init__(self, seed: int | None = 0) -> None:
        self.rng = np.random.default_rng(seed) if seed is not None else None

    @staticmethod
    def _euler(t: float) -> tuple[np.ndarray, np.ndarray]:
        euler = np.array([0.15 * np.sin(1.3 * t), 0.1 * np.sin(0.9 * t), 0.4 * t])
        rate = np.array([0.15 * 1.3 * np.cos(1.3 * t), 0.1 * 0.9 * np.cos(0.9 * t), 0.4])
        return euler, rate

    def truth(self, t: float) -> np.ndarray:
        """(12,) position, velocity, Euler angles and Euler rates at t."""
        p = np.array([np.cos(t), np.sin(t), 1.0 + 0.2 * np.sin(0.5 * t)])
        v = np.array([-np.sin(t), np.cos(t), 0.1 * np.cos(0.5 * t)])
        euler, rate = self._euler(t)
        return np.hstack([p, v, euler, rate])

    def _noise(self, sigma: float, n: int) -> np.ndarray:
        return np.zeros(n) if self.rng is None else sigma * self.rng.standard_normal(n)

    def imu(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        euler, rate = self._euler(t)
        q = quat_from_euler(*euler)
        a = np.array([-np.cos(t), -np.sin(t), -0.05 * np.sin(0.5 * t)])
        R = _rotation(q)
        gyro = np.array(body_rates_from_euler(*euler[:2], *rate)) + self._noise(7.6e-3, 3)
        accel = R.T @ (a + np.array([0.0, 0.0, PELICAN.gravity_m_s2])) + self._noise(0.089, 3)
        return gyro[None, :], accel[None, :]

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        x = self.truth(t)
        q = np.array(quat_from_euler(*(x[6:9] + self._noise(2e-3, 3))))
        return (x[0:3] + self._noise(5e-4, 3))[None, :], q[None, :]

    def stream(self, duration: float):
        """('imu', t, gyro, accel) and ('pose', stamp, position, quaternion) in arrival order,
        the pose captured at stamp and delivered LATENCY_S later."""
        period = round(self.IMU_HZ / self.MOCAP_HZ)
        lag = round(self.LATENCY_S * self.IMU_HZ)
        for k in range(round(duration * self.IMU_HZ)):
            t = k / self.IMU_HZ
            yield ('imu', t, *self.imu(t))
            if k >= lag and (k - lag) % period == 0:
                stamp = (k - lag) / self.IMU_HZ
                yield ('pose', stamp, *self.pose(stamp))


def _rotation(q: tuple) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _start(motion: Motion, config: EstimatorConfig = DEFAULT) -> StateEstimator:
    x = motion.truth(0.0)
    return StateEstimator(config, 1, PELICAN.gravity_m_s2, 0.0, VehicleState(
        x[None, 0:3], x[None, 3:6], x[None, 6:9], x[None, 9:12]))


def _apply(est: StateEstimator, item: tuple) -> None:
    kind, t, a, b = item
    (est.imu if kind == 'imu' else est.mocap)(t, a, b)


def _error(est: StateEstimator, motion: Motion) -> tuple[float, float, float]:
    """Position (m), velocity (m/s) and attitude (rad) error of the estimate at its time."""
    err = _rows(est.state())[0] - motion.truth(float(est.time_s[0]))
    err[8] = (err[8] + np.pi) % (2 * np.pi) - np.pi
    return (float(np.linalg.norm(err[POS])), float(np.linalg.norm(err[VEL])),
            float(np.linalg.norm(err[EUL])))


@functools.cache
def _genuine(seed: int | None, duration: float) -> tuple:
    return tuple(Motion(seed).stream(duration))


def _fly_with(inject, duration: float = 3.0, config: EstimatorConfig = DEFAULT,
              seed: int | None = 0) -> tuple[StateEstimator, Motion, list]:
    """The genuine stream with ``inject(est, item)`` called before each item (it may feed bad
    inputs and return False to drop the item); (t, age, stale, errors, inputs rejected so far)
    after every IMU item."""
    motion = Motion(seed)
    est, trace = _start(motion, config), []
    for item in _genuine(seed, duration):
        if inject(est, item) is not False:
            _apply(est, item)
        if item[0] == 'imu':
            rejected = est.rejected
            trace.append((item[1], float(est.pose_age_s[0]), bool(est.stale[0]),
                          _error(est, motion), sum(int(rejected[k][0]) for k in INPUTS)))
    return est, motion, trace


def test_the_analytic_motion_is_estimated_to_the_sensor_noise():
    """The fixture of the hostile-input tests: on the clean stream the estimate is within 1 mm,
    10 mm/s and 3 mrad from 0.5 s on (measured 0.7 mm, 6.6 mm/s, 1.3 mrad), nothing rejected."""
    est, _, trace = _fly_with(lambda est, item: None)
    errors = np.array([e for t, *_, e, _ in trace if t >= 0.5])
    assert errors[:, 0].max() < 1e-3 and errors[:, 1].max() < 0.01 and errors[:, 2].max() < 3e-3
    assert all(v[0] == 0 for v in est.rejected.values())


def test_one_future_stamped_imu_sample_is_rejected_and_the_stream_goes_on():
    """One IMU sample stamped +1e6 s (finding 1: every later sample was "out of order", the
    estimate frozen): it is held, dropped when the genuine stream goes on, counted once, and the
    estimate is the one of a twin that never saw it."""
    def inject(est, item):
        if item[0] == 'imu' and item[1] == 1.0:
            est.imu(item[1] + 1e6, *item[2:])
    dirty, motion, trace = _fly_with(inject, seed=None)
    clean, _, _ = _fly_with(lambda est, item: None, seed=None)
    assert dirty.time_s[0] == clean.time_s[0] == 3.0 - 1 / Motion.IMU_HZ
    np.testing.assert_array_equal(_rows(dirty.state()), _rows(clean.state()))
    assert dirty.rejected['imu_future'][0] == 1
    assert sum(v[0] for v in dirty.rejected.values()) == 1


def test_a_burst_of_future_imu_stamps_costs_the_burst_only():
    """Twenty samples stamped each +1e6 s plus its own time (consistent with each other: taken
    as a new clock after five), then the genuine stream: back on its clock after five samples,
    the pose age never negative, and within 1 cm and 0.1 m/s of the truth 0.2 s on."""
    def inject(est, item):
        if item[0] == 'imu' and 1.0 <= item[1] < 1.04:
            est.imu(item[1] + 1e6, *item[2:])
            return False
    est, motion, trace = _fly_with(inject)
    assert est.rejected['imu_reanchored'][0] == 2  # to the bad clock, and back
    assert min(age for _, age, *_ in trace) >= 0.0
    after = [e for t, _, _, e, _ in trace if t >= 1.24]
    assert max(e[0] for e in after) < 0.01 and max(e[1] for e in after) < 0.1
    assert abs(est.time_s[0] - (3.0 - 1 / Motion.IMU_HZ)) < 1e-9


def test_dropped_imu_samples_and_a_real_gap_are_taken():
    """20 ms of lost IMU samples (inside max_future_s) are one step; a 0.2 s IMU outage (poses
    still coming) is taken once five samples after it agree: nothing is lost but the gap, and the
    estimate is back within 1 cm and 0.1 m/s 0.2 s after it. (A pose captured inside the gap is
    applied at the IMU sample before it; the motion in between may fail the gate.)"""
    def short(est, item):
        return not (item[0] == 'imu' and 1.0 < item[1] < 1.02)

    def long(est, item):
        return not (item[0] == 'imu' and 1.0 < item[1] < 1.2)
    est, _, trace = _fly_with(short)
    assert est.rejected['mocap_position_gate'][0] <= 1  # the pose captured at 1.01 s
    assert sum(v[0] for v in est.rejected.values()) == est.rejected['mocap_position_gate'][0]
    assert max(e[0] for t, *_, e, _ in trace if t >= 0.5) < 1e-3
    est, _, trace = _fly_with(long)
    assert est.rejected['imu_reanchored'][0] == 1
    assert est.rejected['imu_future'][0] == 0 and est.rejected['imu_out_of_order'][0] == 0
    after = [e for t, _, _, e, _ in trace if t >= 1.4]
    assert max(e[0] for e in after) < 0.01 and max(e[1] for e in after) < 0.1
    assert not any(stale for t, _, stale, *_ in trace if t >= 1.4)


def test_a_clock_that_goes_back_is_followed():
    """Every stamp (IMU and pose) 100 s earlier from t = 1 s on, as a restarted clock: the
    estimator re-anchors after five samples, carries the pose age over, takes the poses again
    and stays on the truth."""
    def inject(est, item):
        if item[1] >= 1.0:
            _apply(est, (item[0], item[1] - 100.0, *item[2:]))
            return False
    est, motion, trace = _fly_with(inject)
    assert est.rejected['imu_reanchored'][0] == 1
    assert est.time_s[0] == pytest.approx(3.0 - 1 / Motion.IMU_HZ - 100.0)
    assert min(age for _, age, *_ in trace) >= 0.0
    assert not any(stale for _, _, stale, *_ in trace)
    state = _rows(est.state())[0]
    truth = motion.truth(float(est.time_s[0]) + 100.0)
    assert np.linalg.norm(state[POS] - truth[POS]) < 1e-3


def test_a_future_stamped_pose_is_rejected_and_the_pose_age_never_goes_negative():
    """A pose stamped +1 h (finding 1: the age went negative, "stale" never fired): rejected,
    counted, the genuine poses still taken; a pose stamped 20 ms ahead counts as taken now
    (age 0, not −0.02); and when the poses stop, stale fires after stale_timeout_s."""
    def inject(est, item):
        if item[0] == 'pose' and item[1] == 1.0:
            est.mocap(item[1] + 3600.0, *item[2:])
        if item[0] == 'pose' and item[1] >= 2.0:
            return False
    est, motion, trace = _fly_with(inject)
    assert min(age for _, age, *_ in trace) >= 0.0
    stale_from = min(t for t, _, stale, *_ in trace if stale)
    assert stale_from == pytest.approx(1.99 + DEFAULT.stale_timeout_s + 1 / Motion.IMU_HZ,
                                       abs=1e-9)
    assert est.rejected['mocap_future'][0] == 1
    assert sum(v[0] for v in est.rejected.values()) == 1
    ahead = _start(motion)
    ahead.imu(0.002, *motion.imu(0.002))
    ahead.mocap(0.022, *motion.pose(0.002))  # stamped 20 ms ahead
    assert ahead.pose_age_s[0] == 0.0 and ahead.rejected['mocap_future'][0] == 0


@pytest.mark.parametrize('fault, reason', [
    ('accel 1e300', 'imu_out_of_range'), ('accel -19 g', 'imu_out_of_range'),
    ('gyro 1001 deg/s', 'imu_out_of_range'), ('pose at 1e300 m', 'mocap_out_of_range'),
    ('pose 101 m away', 'mocap_out_of_range'), ('quaternion of norm 1.5', 'mocap_invalid'),
    ('pose 0.1 m away', 'mocap_position_gate'), ('pose 50 m away', 'mocap_position_gate'),
    ('attitude 0.5 rad away', 'mocap_attitude_gate')])
def test_finite_absurd_values_never_enter_the_estimate(fault, reason):
    """Finding 3 (one 1e300 m pose left the position at 6e292 m): beyond the IMU's full scale,
    outside the pose bounds, or failing an innovation gate, a finite value is rejected and
    counted, and the estimate is the one of a twin that never saw it."""
    def inject(est, item):
        if item[1] != 1.0:
            return
        kind, t, a, b = item
        a, b = a.copy(), b.copy()
        if (kind == 'imu') != fault.startswith(('accel', 'gyro')):
            return
        if kind == 'imu':
            value = {'accel 1e300': 1e300, 'accel -19 g': -19 * 9.80665,
                     'gyro 1001 deg/s': np.radians(1001)}[fault]
            (b if fault.startswith('accel') else a)[0, 1] = value
            est.imu(t + 1e-3, a, b)
        else:
            if fault == 'quaternion of norm 1.5':
                b *= 1.5
            elif fault == 'attitude 0.5 rad away':
                b = _qmul_np(b[0], quat_from_euler(0.5, 0.0, 0.0))[None, :]
            else:
                a[0, 0] += {'pose at 1e300 m': 1e300, 'pose 101 m away': 101.0,
                            'pose 0.1 m away': 0.1, 'pose 50 m away': 50.0}[fault]
            est.mocap(t + 1e-3, a, b)
    dirty, _, _ = _fly_with(inject, seed=None)
    clean, _, _ = _fly_with(lambda est, item: None, seed=None)
    np.testing.assert_array_equal(_rows(dirty.state()), _rows(clean.state()))
    assert dirty.rejected[reason][0] == 1
    assert sum(v[0] for v in dirty.rejected.values()) == 1


def _qmul_np(a, b) -> np.ndarray:
    return np.array([a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                     a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                     a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                     a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]])


def test_a_bad_first_pose_is_left_after_five_agreeing_poses():
    """Starting from a first pose 40 m off (no start state): the genuine poses fail the gate,
    and the fifth that agree with each other reset the state to them, counted: within 1 cm and
    0.1 m/s of the truth 0.1 s after the first genuine pose."""
    motion = Motion(0)
    est = StateEstimator(DEFAULT, 1, PELICAN.gravity_m_s2)
    first = True
    for item in motion.stream(2.0):
        if item[0] == 'pose' and first:
            position, quaternion = item[2].copy(), item[3]
            position[0, 0] += 40.0
            est.mocap(item[1], position, quaternion)
            first = False
            continue
        _apply(est, item)
        if item[0] == 'imu' and item[1] >= 0.11 + 0.1:
            p, v, _ = _error(est, motion)
            assert p < 0.01 and v < 0.1, (item[1], p, v)
    assert est.rejected['mocap_reset'][0] == 1
    assert est.rejected['mocap_position_gate'][0] == DEFAULT.reset_poses


def test_the_estimate_resets_to_a_jumped_mocap_frame():
    """The mocap frame moves 1 m for good (a re-calibration): after five gated poses that agree
    the state follows the poses, once."""
    def inject(est, item):
        if item[0] == 'pose' and item[1] >= 1.0:
            est.mocap(item[1], item[2] + np.array([1.0, 0.0, 0.0]), item[3])
            return False
    est, motion, _ = _fly_with(inject)
    assert est.rejected['mocap_reset'][0] == 1
    assert est.rejected['mocap_position_gate'][0] == DEFAULT.reset_poses
    shifted = _rows(est.state())[0][POS] - np.array([1.0, 0.0, 0.0])
    assert np.linalg.norm(shifted - motion.truth(float(est.time_s[0]))[POS]) < 2e-3


def test_the_pose_bounds_must_be_a_box():
    with pytest.raises(ConfigError, match=r'pose_max_m\[2\]: must be above pose_min_m\[2\]'):
        parse(EstimatorConfig, {'pose_min_m': [0, 0, 5], 'pose_max_m': [1, 1, 5]}, 'est.yaml')


# --- property: any finite lie, and the genuine stream is followed again -------------------------

#: After the last bad input, no genuine input is rejected from ACCEPTED_S on, and from
#: RECOVERY_S on the estimate is within these of the truth and not stale (README "Trust in its
#: inputs").
ACCEPTED_S, RECOVERY_S, RECOVERED_M, RECOVERED_M_S, RECOVERED_RAD = 0.15, 0.5, 0.01, 0.1, 0.02
EXTREMES = st.one_of(st.sampled_from([1e300, -1e300, 1e6, -1e6, 1e3, -1e3, 30.0, -30.0, 0.0,
                                      5e-324, 1.7976931348623157e308]),
                     st.floats(allow_nan=False, allow_infinity=False))
SHIFTS = st.sampled_from([1e300, -1e300, 1e6, -1e6, 3600.0, -3600.0, 1.0, -1.0, 0.06, -0.06,
                          0.02, 0.0])
FAULT = st.fixed_dictionaries({
    'sensor': st.sampled_from(['imu', 'pose']),
    'start_s': st.floats(1.0, 1.5),
    'count': st.integers(1, 30),  # samples of that sensor in a row
    'replace': st.booleans(),  # instead of the genuine samples, or beside them
    'field': st.integers(0, 6),  # gyro, accel / position, quaternion component
    'value': st.none() | EXTREMES,
    'shift_s': SHIFTS,
    'scatter': st.booleans(),  # the shift grows per sample: stamps inconsistent with each other
})


def _corrupt(item: tuple, fault: dict, k: int) -> tuple:
    kind, t, a, b = item
    a, b = a.copy(), b.copy()
    if fault['value'] is not None:
        field = fault['field'] % (6 if kind == 'imu' else 7)
        target, index = (a, field) if field < 3 else (b, field - 3)
        target[0, index] = fault['value']
    return kind, t + fault['shift_s'] * (k + 1 if fault['scatter'] else 1), a, b


@settings(max_examples=50, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(faults=st.lists(FAULT, min_size=1, max_size=3))
def test_after_any_finite_lie_the_genuine_stream_is_followed_again(faults):
    """Random finite extremes (±1e300, huge and tiny numbers), future and past stamps (one
    clock or scattered), alone or in bursts of up to 30 samples, beside or instead of a genuine
    IMU and pose stream: nothing non-finite, the pose age never negative, no genuine input
    rejected ACCEPTED_S after the last bad one, and from RECOVERY_S on the estimate within
    RECOVERED_M, RECOVERED_M_S and RECOVERED_RAD of the truth and not stale (700 further
    random runs: accepted again within 0.12 s, and at most 6.6 mm, 77 mm/s and 2.2 mrad)."""
    seen = {'imu': 0, 'pose': 0}
    last_bad = [0.0]

    def inject(est, item):
        kind, t = item[0], item[1]
        k = seen[kind]
        seen[kind] += 1
        keep = True
        for fault in faults:
            first = round(fault['start_s'] * (Motion.IMU_HZ if kind == 'imu' else
                                              Motion.MOCAP_HZ))
            if fault['sensor'] == kind and first <= k < first + fault['count']:
                _apply(est, _corrupt(item, fault, k - first))
                last_bad[0] = max(last_bad[0], t)
                keep = keep and not fault['replace']
        return keep

    est, motion, trace = _fly_with(inject, duration=2.4)  # the last bad input at 1.8 s at most
    accepted = [rejected for t, *_, rejected in trace if t >= last_bad[0] + ACCEPTED_S]
    assert accepted[0] == accepted[-1], 'genuine inputs rejected after the bad ones'
    for t, age, stale, (p, v, a), _ in trace:
        assert age >= 0.0, (t, age)
        assert math.isfinite(p) and math.isfinite(v) and math.isfinite(a), t
        if t >= last_bad[0] + RECOVERY_S:
            assert p < RECOVERED_M and v < RECOVERED_M_S and a < RECOVERED_RAD and not stale, \
                (t, last_bad[0], p, v, a, stale, {k: int(x[0]) for k, x in est.rejected.items()})
