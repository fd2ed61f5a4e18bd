"""Onboard state estimate from a motion-capture pose and an IMU, batched over vehicles.

- Translation: a linear (time-varying) Kalman filter with state (p, v, b): world position and
  velocity and the accelerometer bias in the body frame, a slow random walk. The accelerometer
  rotated to the world with the current attitude, a = R (f − b) + g with g = (0, 0, −g), is the
  process input (trapezoidal between samples) and the mocap position the measurement. The bias
  lives in the body frame because that is where it is constant: a world-frame bias per axis
  cannot follow it through attitude changes.
- Attitude: the gyro integrated on the quaternion (trapezoidal rate), pulled towards each mocap
  attitude by a complementary filter that also estimates the gyro bias (Mahony et al., IEEE TAC
  2008: q̇ = ½ q ⊗ (ω − b̂ + k_p e), b̂̇ = −k_i e, e the attitude error, its length capped at
  ``BIAS_LEARN_RAD`` for the bias).
- Euler rates: W(φ, θ)⁻¹ (ω − b̂) (:func:`quad_core.rotation.euler_rates_from_body`).
- Latency: every IMU step is kept in a ring buffer; a pose is applied at its capture time and the
  buffer re-propagated to now with the stored IMU samples, so a late pose costs no lag.

Trust (every rejection is counted in :attr:`StateEstimator.rejected`, by reason):

- Plausibility: an IMU sample beyond the IMU's full scale (per IMU model, the ADIS16448's
  ±1000 °/s and ±18 g by default) and a pose outside the configured bounds (the geofence plus a
  margin) or with a non-unit quaternion are rejected, as are non-finite values.
- Time: the estimator's clock is the newest accepted IMU stamp (or the known start state's).
  An IMU sample up to ``max_future_s`` ahead of it is a step, so dropped samples cost nothing; one
  further ahead, or at or before it, is held, not taken. ``reanchor_samples`` held samples in a
  row that are consistent with each other (each a step of at most ``max_future_s`` after the
  last) re-anchor the clock on them: ahead, as a gap that passed (integrated over at most
  ``stale_timeout_s``); behind, as a clock that went back (the pose age is carried over). So a
  lone future or past stamp never becomes "now", and neither a real gap nor a restarted clock
  locks the stream out. A pose stamped beyond ``max_future_s`` of the clock is rejected; one
  stamped after the clock counts as taken at it, so the pose age never goes negative and no
  later genuine pose is "out of order" because of it.
- Innovation gating: each pose is tested against the estimate it is applied to: the position
  innovation ν with its covariance S = P_pp + R by the chi-square test νᵀ S⁻¹ ν ≤
  ``position_gate_chi2`` (3 degrees of freedom; PX4's EKF2 gates external vision alike), and the
  attitude innovation angle by ``attitude_gate_rad``. A gated pose does not touch the state.
- Reset: ``reset_poses`` gated poses in a row that agree with each other (a plausible speed and
  turn rate between them) mean the estimate, not the poses, is wrong: the state is reset to the
  newest (position, attitude, the velocity between the first and the last), counted and logged.
- Stuck IMU: a gyro (or accelerometer) that repeats its sample bit for bit
  ``stuck_imu_repeats`` times in a row has stopped (a real one's noise never repeats three
  axes at once: the ADIS16448's 7.6 mrad/s against its 0.3 mrad/s step). Given the rotor model
  (:func:`rotor_model`), its samples are then replaced, counted as ``imu_stuck``: the rates by
  I ω̇ = τ − ω × I ω with τ from the commanded rotor speeds through the motor lag and eq. (2),
  the specific force by the rotors' thrust over the mass (only while they lift at least half
  the weight: below, the ground may be carrying it and the held sample is the better guess).
  While the sensors work, what the model misses is learnt over ``disturbance_learn_s``: the
  angular acceleration (a weak motor, an inertia error) from the gyro's change, the specific
  force (a thrust error, the accelerometer's bias) from the accelerometer. Once the gyro is
  stuck, each pose corrects the attitude, the rate and that angular acceleration with the
  attitude innovation, a third-order observer (no gyro-bias learning meanwhile). Without a model
  the stuck sample is taken as it is.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from quad_core.config import spec
from quad_core.rotation import (
    body_rates_from_euler,
    euler_from_quat,
    euler_rates_from_body,
    quat_from_euler,
)
from quad_core.types import VehicleState

#: State row: KF state (position, velocity, body accelerometer bias), its 9×9 covariance,
#: the attitude quaternion and the gyro bias.
POS, VEL, ABIAS, COV, QUAT, GBIAS, SIZE = 0, 3, 6, 9, 90, 94, 97
#: Packed constants of the kernels (C_PMIN and C_PMAX: three each).
(C_ACCEL, C_WALK, C_POS, C_KP, C_KI, C_G, C_TIMEOUT, C_V0, C_B0, C_LAG, C_FUTURE, C_GYRO_FS,
 C_ACCEL_FS, C_GATE_POS, C_GATE_ATT, C_SPEED, C_STUCK_KP, C_STUCK_KW, C_STUCK_KD, C_LEARN,
 C_PMIN, C_PMAX, C_SIZE) = (*range(20), 20, 23, 26)
#: The rotor model of a stuck IMU's stand-in (:func:`rotor_model`): the inertia (Ix, Iy, Iz),
#: the mass, the motor time constant, k_f and the (3, 4) map from squared rotor speeds to
#: body torques.
M_INERTIA, M_MASS, M_LAG, M_KF, M_TORQUE, M_SIZE = 0, 3, 4, 5, 6, 18
#: Columns of :attr:`StateEstimator.rejected`: inputs rejected by reason, then the re-anchorings
#: of the IMU clock and the resets to the mocap pose.
REJECTIONS = ('imu_invalid', 'imu_out_of_order', 'mocap_invalid', 'mocap_out_of_order',
              'mocap_too_old', 'imu_future', 'imu_out_of_range', 'mocap_future',
              'mocap_out_of_range', 'mocap_before_imu', 'mocap_position_gate',
              'mocap_attitude_gate', 'imu_reanchored', 'mocap_reset', 'imu_stuck')
(IMU_INVALID, IMU_ORDER, MOCAP_INVALID, MOCAP_ORDER, MOCAP_OLD, IMU_FUTURE, IMU_RANGE,
 MOCAP_FUTURE, MOCAP_RANGE, MOCAP_NO_IMU, MOCAP_POS_GATE, MOCAP_ATT_GATE, IMU_REANCHOR,
 MOCAP_RESET, IMU_STUCK) = range(15)
#: Stamps closer than this are the same instant, s.
TIME_EPS = 1e-9
#: A pose quaternion's norm may differ from 1 by this (a float32 round trip is far inside).
QUAT_NORM_TOL = 0.01
#: Gated poses agree with each other within a plausible motion plus this many position noise σ
#: and this angle (mocap attitude noise and the turn between frames).
AGREE_SIGMA, AGREE_RAD = 6.0, 0.05
STANDARD_GRAVITY = 9.80665
#: The gyro bias learns from at most this attitude error: a bias is slow and small (the
#: ADIS16448's turn-on bias is 8.7 mrad/s, 2 mrad of error at k_p = 5/s; genuine poses err by
#: at most 19 mrad), so a larger error is a transient (say, after bad IMU samples) that must not
#: be integrated into the bias.
BIAS_LEARN_RAD = 0.02
#: A stuck accelerometer is stood in for (and the thrust model's miss learnt) only while the
#: rotors lift at least this share of the weight.
SUPPORTED_THRUST = 0.5

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model, filter gains, staleness and lag compensation of :class:`StateEstimator`."""

    #: Accelerometer error driving the KF, per IMU sample (sensor noise plus tilt error).
    accel_noise_m_s2: float = spec(0.1, low=0.0, low_open=True, high=100.0, unit='m/s²')
    #: Random walk of the accelerometer bias state; 0 with estimate_accel_bias false.
    accel_bias_walk_m_s3: float = spec(0.01, low=0.0, high=100.0, unit='m/s²/√s')
    estimate_accel_bias: bool = spec(True)
    #: Mocap position noise, standard deviation per frame.
    position_noise_m: float = spec(1e-3, low=0.0, low_open=True, high=10.0, unit='m')
    #: Complementary-filter k_p: a pose Δt after the last one corrects min(1, k_p Δt) of the error.
    attitude_gain_per_s: float = spec(5.0, low=0.0, high=1e9, unit='1/s')
    #: Complementary-filter k_i of the gyro bias; 0 disables bias estimation.
    gyro_bias_gain_per_s2: float = spec(5.0, low=0.0, high=1e6, unit='1/s²')
    #: A pose older than this makes the estimate stale.
    stale_timeout_s: float = spec(0.1, low=0.0, low_open=True, high=100.0, unit='s')
    #: IMU steps kept for latency compensation; must cover the mocap latency.
    history_length: int = spec(64, low=2, high=100000)
    latency_compensation: bool = spec(True)
    #: Initial standard deviations when starting from the first pose.
    initial_velocity_std_m_s: float = spec(1.0, low=0.0, high=1e3, unit='m/s')
    initial_accel_bias_std_m_s2: float = spec(0.3, low=0.0, high=1e3, unit='m/s²')
    #: A sample (or pose) stamped further ahead of the estimator's clock is not taken as a step.
    max_future_s: float = spec(0.05, low=0.0, low_open=True, high=10.0, unit='s')
    #: Held IMU samples in a row, consistent with each other, that re-anchor the clock.
    reanchor_samples: int = spec(5, low=2, high=1000)
    #: The IMU's full scale (defaults: the ADIS16448 of the default sensing); beyond is a lie.
    gyro_range_deg_s: float = spec(1000.0, low=0.0, low_open=True, high=1e5, unit='°/s')
    accel_range_g: float = spec(18.0, low=0.0, low_open=True, high=1e4, unit='g')
    #: Plausible pose positions: the flight's geofence plus a margin (the default geofence is
    #: (−50, −50, −1) to (50, 50, 50) m).
    pose_min_m: tuple[float, ...] = spec((-100.0, -100.0, -10.0), low=-1e6, high=1e6, length=3,
                                         unit='m')
    pose_max_m: tuple[float, ...] = spec((100.0, 100.0, 100.0), low=-1e6, high=1e6, length=3,
                                         unit='m')
    #: Chi-square gate on the position innovation, 3 degrees of freedom (p ≈ 1e-10 for a
    #: consistent filter; genuine streams measured at most 5.9, 21 at twice the noise, 40 ms
    #: latency and ±8 N impulses).
    position_gate_chi2: float = spec(50.0, low=0.0, low_open=True)
    #: Gate on the attitude innovation angle (genuine streams: at most 10 mrad, 19 stressed).
    attitude_gate_rad: float = spec(0.1, low=0.0, low_open=True, high=math.pi, unit='rad')
    #: Gated poses in a row, agreeing with each other, after which the state resets to them.
    reset_poses: int = spec(5, low=2, high=1000)
    #: The fastest the vehicle moves, for gated poses to agree with each other.
    max_speed_m_s: float = spec(20.0, low=0.0, low_open=True, high=1000.0, unit='m/s')
    #: Samples in a row of the gyro (or the accelerometer) equal, bit for bit, to the one
    #: before, that mean it is stuck.
    stuck_imu_repeats: int = spec(2, low=1, high=1000)
    #: While the gyro is stuck, per radian of a pose's attitude innovation and per second:
    #: the share taken into the attitude, the rate and the disturbance correction (a
    #: third-order observer, s³ + k_a s² + k_w s + k_d = (s + 10)³ at the defaults).
    stuck_attitude_gain_per_s: float = spec(30.0, low=0.0, high=1e6, unit='1/s')
    stuck_rate_gain_per_s2: float = spec(300.0, low=0.0, high=1e9, unit='1/s²')
    stuck_disturbance_gain_per_s3: float = spec(1000.0, low=0.0, high=1e12, unit='1/s³')
    #: While the sensors work: the time constant over which what the rotor model misses (the
    #: angular acceleration of a weak motor, a thrust error) is learnt, for a stand-in to
    #: start from.
    disturbance_learn_s: float = spec(0.5, low=0.0, low_open=True, high=1e3, unit='s')

    def __post_init__(self) -> None:
        for axis, (low, high) in enumerate(zip(self.pose_min_m, self.pose_max_m)):
            if low >= high:
                raise ValueError(f'pose_max_m[{axis}]: must be above pose_min_m[{axis}] '
                                 f'({low:g}), got {high:g}')


def _constants(cfg: EstimatorConfig, gravity: float) -> np.ndarray:
    c = np.zeros(C_SIZE)
    bias = cfg.estimate_accel_bias
    c[C_ACCEL], c[C_POS] = cfg.accel_noise_m_s2, cfg.position_noise_m
    c[C_WALK] = cfg.accel_bias_walk_m_s3 if bias else 0.0
    c[C_B0] = cfg.initial_accel_bias_std_m_s2 if bias else 0.0
    c[C_KP], c[C_KI] = cfg.attitude_gain_per_s, cfg.gyro_bias_gain_per_s2
    c[C_G], c[C_TIMEOUT], c[C_V0] = gravity, cfg.stale_timeout_s, cfg.initial_velocity_std_m_s
    c[C_LAG] = 1.0 if cfg.latency_compensation else 0.0
    c[C_FUTURE], c[C_SPEED] = cfg.max_future_s, cfg.max_speed_m_s
    c[C_GYRO_FS] = math.radians(cfg.gyro_range_deg_s)
    c[C_ACCEL_FS] = cfg.accel_range_g * STANDARD_GRAVITY
    c[C_GATE_POS], c[C_GATE_ATT] = cfg.position_gate_chi2, cfg.attitude_gate_rad
    c[C_STUCK_KP], c[C_STUCK_KW] = cfg.stuck_attitude_gain_per_s, cfg.stuck_rate_gain_per_s2
    c[C_STUCK_KD], c[C_LEARN] = cfg.stuck_disturbance_gain_per_s3, cfg.disturbance_learn_s
    c[C_PMIN:C_PMIN + 3], c[C_PMAX:C_PMAX + 3] = cfg.pose_min_m, cfg.pose_max_m
    return c


def rotor_model(inertia_kg_m2: tuple[float, ...], mass_kg: float, time_constant_s: float,
                mixer: np.ndarray, thrust_coefficient: float) -> np.ndarray:
    """The rotor model a stuck IMU's stand-in flies on: the body inertia and mass, the motor
    lag, k_f and the torques (about body x, y, z) of squared rotor speeds, from eq. (2)'s
    mixer rows (F, τ1 about y, τ2 about x, τ3)."""
    model = np.zeros(M_SIZE)
    model[M_INERTIA:M_INERTIA + 3] = inertia_kg_m2
    model[M_MASS], model[M_LAG], model[M_KF] = mass_kg, time_constant_s, thrust_coefficient
    torque = thrust_coefficient * np.asarray(mixer, dtype=float)[[2, 1, 3]]
    model[M_TORQUE:M_SIZE] = torque.ravel()
    return model


# --- quaternion and filter kernels ----------------------------------------------------------------

@njit(cache=True)
def _qmul(a: tuple, b: tuple) -> tuple:
    return (a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0])


@njit(cache=True)
def _qexp(vx: float, vy: float, vz: float) -> tuple:
    """The unit quaternion of the rotation vector v."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    s = 0.5 - angle * angle / 48.0 if angle < 1e-6 else math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), s * vx, s * vy, s * vz)


@njit(cache=True)
def _qlog(q: tuple) -> tuple:
    """The rotation vector of q (shortest way round)."""
    w, x, y, z = q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])
    norm = math.sqrt(x * x + y * y + z * z)
    k = 2.0 / w if norm < 1e-12 else 2.0 * math.atan2(norm, w) / norm
    return (k * x, k * y, k * z)


@njit(cache=True)
def _set_quat(s: np.ndarray, q: tuple) -> None:
    norm = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    for k in range(4):
        s[QUAT + k] = q[k] / norm


@njit(cache=True)
def _quat(s: np.ndarray) -> tuple:
    return (s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3])


@njit(cache=True)
def _matrix(q: tuple) -> np.ndarray:
    """R of the unit quaternion q, body to world."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@njit(cache=True)
def _kf_predict(s: np.ndarray, acc: tuple, Rm: np.ndarray, dt: float, c: np.ndarray) -> None:
    """x ← F x + G u, P ← F P Fᵀ + Q for (p, v, b) with a = acc − Rm b (white acceleration).

    F = [[I, dt I, −h Rm], [0, I, −dt Rm], [0, 0, I]] with h = dt²/2.
    """
    h = 0.5 * dt * dt
    for a in range(3):
        rb = Rm[a, 0] * s[ABIAS] + Rm[a, 1] * s[ABIAS + 1] + Rm[a, 2] * s[ABIAS + 2]
        s[POS + a] += dt * s[VEL + a] + h * (acc[a] - rb)
        s[VEL + a] += dt * (acc[a] - rb)
    P = s[COV:COV + 81].reshape(9, 9)
    for j in range(9):  # rows of F P
        for a in range(3):
            rb = Rm[a, 0] * P[ABIAS, j] + Rm[a, 1] * P[ABIAS + 1, j] + Rm[a, 2] * P[ABIAS + 2, j]
            P[POS + a, j] += dt * P[VEL + a, j] - h * rb
            P[VEL + a, j] -= dt * rb
    for i in range(9):  # columns of (F P) Fᵀ
        for a in range(3):
            rb = Rm[a, 0] * P[i, ABIAS] + Rm[a, 1] * P[i, ABIAS + 1] + Rm[a, 2] * P[i, ABIAS + 2]
            P[i, POS + a] += dt * P[i, VEL + a] - h * rb
            P[i, VEL + a] -= dt * rb
    q_a, q_b = c[C_ACCEL] ** 2, c[C_WALK] ** 2 * dt
    for a in range(3):
        P[POS + a, POS + a] += q_a * h * h
        P[POS + a, VEL + a] += q_a * h * dt
        P[VEL + a, POS + a] += q_a * h * dt
        P[VEL + a, VEL + a] += q_a * dt * dt
        P[ABIAS + a, ABIAS + a] += q_b


@njit(cache=True)
def _innovation_inverse(s: np.ndarray, r: float) -> np.ndarray:
    """S⁻¹ of the position innovation, S = H P Hᵀ + r I, by cofactors (S is symmetric positive
    definite)."""
    S = s[COV:COV + 81].reshape(9, 9)[0:3, 0:3] + r * np.eye(3)
    Si = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            i1, i2, j1, j2 = (j + 1) % 3, (j + 2) % 3, (i + 1) % 3, (i + 2) % 3
            Si[i, j] = S[i1, j1] * S[i2, j2] - S[i1, j2] * S[i2, j1]
    return Si / (S[0, 0] * Si[0, 0] + S[0, 1] * Si[1, 0] + S[0, 2] * Si[2, 0])


@njit(cache=True)
def _kf_correct(s: np.ndarray, z: np.ndarray, r: float) -> None:
    """The position update, H = [I 0 0]: K = P Hᵀ (H P Hᵀ + r I)⁻¹, P ← P − K H P."""
    P = s[COV:COV + 81].reshape(9, 9)
    K = _mul(P[:, 0:3], _innovation_inverse(s, r))
    innovation = z - s[POS:POS + 3]
    HP = P[0:3, :].copy()
    for i in range(9):
        s[i] += K[i, 0] * innovation[0] + K[i, 1] * innovation[1] + K[i, 2] * innovation[2]
        for j in range(9):
            P[i, j] -= K[i, 0] * HP[0, j] + K[i, 1] * HP[1, j] + K[i, 2] * HP[2, j]
    for i in range(9):
        for j in range(i):
            P[i, j] = P[j, i] = 0.5 * (P[i, j] + P[j, i])


@njit(cache=True)
def _mul(A: np.ndarray, B3: np.ndarray) -> np.ndarray:
    """A (n×3) times B3 (3×3), without BLAS."""
    out = np.empty((A.shape[0], 3))
    for i in range(A.shape[0]):
        for j in range(3):
            out[i, j] = A[i, 0] * B3[0, j] + A[i, 1] * B3[1, j] + A[i, 2] * B3[2, j]
    return out


@njit(cache=True)
def _propagate(prev: np.ndarray, u_prev: np.ndarray, u: np.ndarray, dt: float, c: np.ndarray,
               out: np.ndarray) -> None:
    """One IMU step from state ``prev`` (sample u_prev) to ``out`` (sample u), trapezoidal."""
    out[:] = prev
    b = prev[GBIAS:GBIAS + 3]
    q0 = _quat(prev)
    dq = _qexp((0.5 * (u_prev[0] + u[0]) - b[0]) * dt, (0.5 * (u_prev[1] + u[1]) - b[1]) * dt,
               (0.5 * (u_prev[2] + u[2]) - b[2]) * dt)
    _set_quat(out, _qmul(q0, dq))
    R0, R1 = _matrix(q0), _matrix(_quat(out))
    acc = [0.0, 0.0, -c[C_G]]
    for a in range(3):
        for k in range(3):
            acc[a] += 0.5 * (R0[a, k] * u_prev[3 + k] + R1[a, k] * u[3 + k])
    _kf_predict(out, (acc[0], acc[1], acc[2]), 0.5 * (R0 + R1), dt, c)


@njit(cache=True)
def _start(s: np.ndarray, z: np.ndarray, qm: np.ndarray, c: np.ndarray) -> None:
    """The state at the first pose: at rest there, unknown biases."""
    s[:] = 0.0
    s[POS:POS + 3] = z
    P = s[COV:COV + 81].reshape(9, 9)
    for a in range(3):
        P[POS + a, POS + a] = c[C_POS] ** 2
        P[VEL + a, VEL + a] = c[C_V0] ** 2
        P[ABIAS + a, ABIAS + a] = c[C_B0] ** 2
    _set_quat(s, (qm[0], qm[1], qm[2], qm[3]))


@njit(cache=True)
def _correct(s: np.ndarray, z: np.ndarray, qm: np.ndarray, dt: float, c: np.ndarray,
             stuck: bool) -> tuple:
    """Apply one pose dt after the last: KF position update, complementary attitude and
    gyro-bias update (with a stuck gyro: the observer's attitude gain, no bias learning).
    Returns the attitude innovation, a body-frame rotation vector."""
    _kf_correct(s, z, c[C_POS] ** 2)
    q = _quat(s)
    e = _qlog(_qmul((q[0], -q[1], -q[2], -q[3]), (qm[0], qm[1], qm[2], qm[3])))
    k = min(1.0, (c[C_STUCK_KP] if stuck else c[C_KP]) * dt)
    _set_quat(s, _qmul(q, _qexp(k * e[0], k * e[1], k * e[2])))
    if not stuck:
        angle = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
        learn = min(1.0, BIAS_LEARN_RAD / angle) if angle > 0.0 else 1.0
        for j in range(3):
            s[GBIAS + j] -= c[C_KI] * dt * learn * e[j]
    return e


@njit(cache=True)
def _gate(s: np.ndarray, z: np.ndarray, qm: np.ndarray, c: np.ndarray) -> int:
    """-1 if the pose passes both innovation gates at state s, else the rejection reason."""
    nu = z - s[POS:POS + 3]
    Si = _innovation_inverse(s, c[C_POS] ** 2)
    d2 = 0.0
    for a in range(3):
        for b in range(3):
            d2 += nu[a] * Si[a, b] * nu[b]
    if not d2 <= c[C_GATE_POS]:  # NaN fails too
        return MOCAP_POS_GATE
    q = _quat(s)
    e = _qlog(_qmul((q[0], -q[1], -q[2], -q[3]), (qm[0], qm[1], qm[2], qm[3])))
    if not math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2) <= c[C_GATE_ATT]:
        return MOCAP_ATT_GATE
    return -1


@njit(cache=True)
def _reset(s: np.ndarray, t: np.ndarray, z: np.ndarray, q: np.ndarray, n: int,
           c: np.ndarray) -> None:
    """The state at the newest of n poses that agree with each other: its position and
    attitude, the velocity from the first to the last, the biases kept."""
    ab, gb = s[ABIAS:ABIAS + 3].copy(), s[GBIAS:GBIAS + 3].copy()
    _start(s, z[n - 1], q[n - 1], c)
    s[VEL:VEL + 3] = (z[n - 1] - z[0]) / (t[n - 1] - t[0])
    s[ABIAS:ABIAS + 3], s[GBIAS:GBIAS + 3] = ab, gb


@njit(cache=True)
def _agrees(t0: float, z0: np.ndarray, q0: np.ndarray, t: float, z: np.ndarray, q: np.ndarray,
            c: np.ndarray) -> bool:
    """Whether pose (t, z, q) follows (t0, z0, q0) as a vehicle can move."""
    dt = t - t0
    step = math.sqrt((z[0] - z0[0]) ** 2 + (z[1] - z0[1]) ** 2 + (z[2] - z0[2]) ** 2)
    e = _qlog(_qmul((q0[0], -q0[1], -q0[2], -q0[3]), (q[0], q[1], q[2], q[3])))
    turn = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
    return (dt > TIME_EPS and step <= c[C_SPEED] * dt + AGREE_SIGMA * math.sqrt(2.0) * c[C_POS]
            and turn <= c[C_GYRO_FS] * dt + AGREE_RAD)


# --- batch kernels --------------------------------------------------------------------------------

@njit(cache=True)
def _finite(v: np.ndarray) -> bool:
    for x in v:
        if not math.isfinite(x):
            return False
    return True


@njit(cache=True)
def _in_range(u: np.ndarray, c: np.ndarray) -> bool:
    """Within the IMU's full scale: gyro (rad/s) then accelerometer (m/s²)."""
    for k in range(3):
        if abs(u[k]) > c[C_GYRO_FS] or abs(u[3 + k]) > c[C_ACCEL_FS]:
            return False
    return True


@njit(cache=True)
def _in_bounds(z: np.ndarray, c: np.ndarray) -> bool:
    for a in range(3):
        if not c[C_PMIN + a] <= z[a] <= c[C_PMAX + a]:
            return False
    return True


@njit(cache=True)
def _restart(i: int, t: float, u: np.ndarray, hist: tuple) -> None:
    """The IMU chain starts over at (t, u) from the newest state, with no history before it."""
    hist_t, hist_u, hist_s, head, count, has_imu, now = hist
    hist_t[i, head[i]] = t
    hist_u[i, head[i], :] = u
    count[i], has_imu[i], now[i] = 1, True, t


@njit(cache=True)
def _advance(i: int, t: float, u: np.ndarray, dt: float, hist: tuple, c: np.ndarray,
             scratch: np.ndarray) -> bool:
    """One IMU step of dt from the newest entry to a new one at (t, u); False (nothing changed)
    if the step gives a non-finite state."""
    hist_t, hist_u, hist_s, head, count, has_imu, now = hist
    h = head[i]
    _propagate(hist_s[i, h], hist_u[i, h] if has_imu[i] else u, u, dt, c, scratch)
    if not _finite(scratch):
        return False
    size = hist_t.shape[1]
    h = (h + 1) % size
    hist_t[i, h] = t
    hist_u[i, h, :] = u
    hist_s[i, h, :] = scratch
    head[i], count[i], has_imu[i], now[i] = h, min(count[i] + 1, size), True, t
    return True


@njit(cache=True)
def _drop_run(i: int, run_t: np.ndarray, run_n: np.ndarray, now: np.ndarray,
              rejected: np.ndarray) -> None:
    """The held samples were not a new time base after all: count them rejected."""
    if run_n[i] > 0:
        rejected[i, IMU_FUTURE if run_t[i, 0] > now[i] else IMU_ORDER] += run_n[i]
        run_n[i] = 0


@njit(cache=True)
def _reanchor(i: int, hist: tuple, run_t: np.ndarray, run_u: np.ndarray, pose_t: np.ndarray,
              order_t: np.ndarray, c: np.ndarray, rejected: np.ndarray,
              scratch: np.ndarray) -> None:
    """Take the held run as the clock: ahead, a gap that passed; behind, the clock went back."""
    now = hist[6]
    t0, u0 = run_t[i, 0], run_u[i, 0]
    if t0 > now[i]:
        if not _advance(i, t0, u0, min(t0 - now[i], c[C_TIMEOUT]), hist, c, scratch):
            _restart(i, t0, u0, hist)
    else:
        shift = t0 - now[i]  # the pose age is carried over to the new clock
        pose_t[i] += shift
        order_t[i] += shift
        _restart(i, t0, u0, hist)
    for k in range(1, run_t.shape[1]):
        if not _advance(i, run_t[i, k], run_u[i, k], run_t[i, k] - run_t[i, k - 1], hist, c,
                        scratch):
            rejected[i, IMU_INVALID] += 1
    rejected[i, IMU_REANCHOR] += 1


@njit(cache=True)
def _repeats(i: int, u: np.ndarray, sensor: int, watch: tuple) -> bool:
    """Count sensor's (0 gyro, 1 accelerometer) repeats of its last sample, bit for bit;
    whether it is stuck."""
    raw, repeats = watch[0], watch[1]
    k = 3 * sensor
    same = u[k] == raw[i, k] and u[k + 1] == raw[i, k + 1] and u[k + 2] == raw[i, k + 2]
    raw[i, k:k + 3] = u[k:k + 3]
    repeats[i, sensor] = repeats[i, sensor] + 1 if same else 0
    return repeats[i, sensor] >= watch[3]


@njit(cache=True)
def _watch_imu(i: int, u: np.ndarray, dt: float, hist: tuple, command: np.ndarray,
               watch: tuple, model: np.ndarray, c: np.ndarray,
               rejected: np.ndarray) -> np.ndarray:
    """The sample u dt after the newest, or, with a stuck gyro or accelerometer, u with the
    rotor model's rates or specific force in its place (see the module docstring).
    ``command``: the rotor speeds commanded over the step, rad/s."""
    if not watch[4]:  # no model: a stuck value is taken as it is
        return u
    rotor = watch[2]
    keep = math.exp(-dt / model[M_LAG]) if model[M_LAG] > 0.0 else 0.0
    lift = 0.0
    for r in range(4):  # the motors' first-order lag
        w = command[r] if math.isfinite(command[r]) else 0.0
        rotor[i, r] = w + keep * (rotor[i, r] - w)
        lift += model[M_KF] * rotor[i, r] ** 2
    gyro, accel = _repeats(i, u, 0, watch), _repeats(i, u, 1, watch)
    prev, s = hist[1][i, hist[3][i]], hist[2][i, hist[3][i]]
    alpha = _model_acceleration(prev, s, rotor[i], model)
    disturbance, force_miss = watch[5][i], watch[6][i]
    k = min(1.0, dt / c[C_LEARN])
    if not gyro:  # learn what the model misses: the gyro's change less the model's
        for a in range(3):
            disturbance[a] += k * ((u[a] - prev[a]) / dt - alpha[a] - disturbance[a])
    # Only a thrust that could carry the vehicle says what it feels: below, the ground may
    # carry it, and the held sample is the better guess.
    flying = lift >= SUPPORTED_THRUST * model[M_MASS] * c[C_G]
    accel = accel and flying
    if flying and not accel:  # the sensor's reading less the thrust's, bias included
        for a in range(3):
            force_miss[a] += k * (u[3 + a] - (lift / model[M_MASS] if a == 2 else 0.0)
                                  - force_miss[a])
    if not (gyro or accel):
        return u
    rejected[i, IMU_STUCK] += 1
    out = u.copy()
    if accel:  # thrust along body z, and what the model was seen to miss
        out[3], out[4] = force_miss[0], force_miss[1]
        out[5] = lift / model[M_MASS] + force_miss[2]
    if gyro:
        for a in range(3):
            out[a] = prev[a] + dt * (alpha[a] + disturbance[a])
    return out


@njit(cache=True)
def _model_acceleration(prev: np.ndarray, s: np.ndarray, rotor: np.ndarray,
                        model: np.ndarray) -> tuple:
    """ω̇ = I⁻¹ (τ − ω × I ω) at the bias-free rates of sample prev and state s."""
    inertia = model[M_INERTIA:M_INERTIA + 3]
    w = (prev[0] - s[GBIAS], prev[1] - s[GBIAS + 1], prev[2] - s[GBIAS + 2])
    jw = (inertia[0] * w[0], inertia[1] * w[1], inertia[2] * w[2])
    cross = (w[1] * jw[2] - w[2] * jw[1], w[2] * jw[0] - w[0] * jw[2],
             w[0] * jw[1] - w[1] * jw[0])
    tau = [0.0, 0.0, 0.0]
    for a in range(3):
        for r in range(4):
            tau[a] += model[M_TORQUE + 4 * a + r] * rotor[r] ** 2
    return ((tau[0] - cross[0]) / inertia[0], (tau[1] - cross[1]) / inertia[1],
            (tau[2] - cross[2]) / inertia[2])


@njit(cache=True)
def _imu_step(t: float, samples: np.ndarray, commands: np.ndarray, hist: tuple,
              clock: np.ndarray, run_t: np.ndarray, run_u: np.ndarray, run_n: np.ndarray,
              pose_t: np.ndarray, order_t: np.ndarray, watch: tuple, model: np.ndarray,
              c: np.ndarray, rejected: np.ndarray, scratch: np.ndarray) -> None:
    hist_t, hist_u, hist_s, head, count, has_imu, now = hist
    for i in range(samples.shape[0]):
        u = samples[i]
        if not (math.isfinite(t) and _finite(u)):
            rejected[i, IMU_INVALID] += 1
            continue
        if not _in_range(u, c):
            rejected[i, IMU_RANGE] += 1
            continue
        if not clock[i]:  # no time base yet: the first sample sets it
            _restart(i, t, u, hist)
            clock[i] = True
            continue
        dt = t - now[i]
        if not has_imu[i] and abs(dt) <= TIME_EPS:  # the first sample, at the start time
            hist_u[i, head[i], :] = u
            has_imu[i] = True
            continue
        if TIME_EPS < dt <= c[C_FUTURE]:
            u = _watch_imu(i, u, dt, hist, commands[i], watch, model, c, rejected)
            if _advance(i, t, u, dt, hist, c, scratch):
                _drop_run(i, run_t, run_n, now, rejected)
            else:
                rejected[i, IMU_INVALID] += 1
            continue
        # Not a step on this clock: held, until it proves a new time base or is dropped.
        n = run_n[i]
        if n > 0 and not TIME_EPS < t - run_t[i, n - 1] <= c[C_FUTURE]:
            _drop_run(i, run_t, run_n, now, rejected)
            n = 0
        run_t[i, n] = t
        run_u[i, n, :] = u
        run_n[i] = n + 1
        if run_n[i] == run_t.shape[1]:
            _reanchor(i, hist, run_t, run_u, pose_t, order_t, c, rejected, scratch)
            run_n[i] = 0


@njit(cache=True)
def _find(hist_t: np.ndarray, i: int, head: int, count: int, stamp: float) -> int:
    """How many steps back from the head the latest entry at or before stamp is; −1: none."""
    size = hist_t.shape[1]
    for back in range(count):
        if hist_t[i, (head - back) % size] <= stamp + TIME_EPS:
            return back
    return -1


@njit(cache=True)
def _plausible_pose(stamp: float, z: np.ndarray, qm: np.ndarray, c: np.ndarray) -> int:
    """-1 for a finite pose in bounds with a unit quaternion, else the rejection reason."""
    norm = math.sqrt(qm[0] ** 2 + qm[1] ** 2 + qm[2] ** 2 + qm[3] ** 2)
    if not (math.isfinite(stamp) and _finite(z) and _finite(qm)
            and abs(norm - 1.0) <= QUAT_NORM_TOL):
        return MOCAP_INVALID
    return -1 if _in_bounds(z, c) else MOCAP_RANGE


@njit(cache=True)
def _hold_pose(i: int, stamp: float, z: np.ndarray, q: np.ndarray, held: tuple,
               c: np.ndarray) -> bool:
    """Hold a gated pose; True once the held poses are a run that agrees, long enough to
    reset to."""
    held_t, held_z, held_q, held_n = held
    n = held_n[i]
    if n > 0 and not _agrees(held_t[i, n - 1], held_z[i, n - 1], held_q[i, n - 1], stamp, z,
                             q, c):
        n = 0
    held_t[i, n] = stamp
    held_z[i, n, :] = z
    held_q[i, n, :] = q
    held_n[i] = n + 1
    return held_n[i] == held_t.shape[1]


@njit(cache=True)
def _entry(i: int, stamp: float, hist: tuple, clock: np.ndarray, order_t: np.ndarray,
           c: np.ndarray) -> tuple:
    """(-1, steps back from the head) of the entry a pose at stamp applies to, or (reason, 0)."""
    hist_t, head, count, now = hist[0], hist[3], hist[4], hist[6]
    if not clock[i]:
        return MOCAP_NO_IMU, 0
    if stamp > now[i] + c[C_FUTURE]:
        return MOCAP_FUTURE, 0
    if stamp <= order_t[i] + TIME_EPS:
        return MOCAP_ORDER, 0
    if c[C_LAG] <= 0.0:
        return -1, 0
    back = _find(hist_t, i, head[i], count[i], stamp)
    return (MOCAP_OLD, 0) if back < 0 else (-1, back)


@njit(cache=True)
def _mocap_step(stamp: float, position: np.ndarray, quaternion: np.ndarray, valid: np.ndarray,
                hist: tuple, clock: np.ndarray, pose_t: np.ndarray, order_t: np.ndarray,
                held: tuple, watch: tuple, c: np.ndarray, rejected: np.ndarray) -> None:
    hist_t, hist_u, hist_s, head, count, has_imu, now = hist
    held_t, held_z, held_q, held_n = held
    size = hist_t.shape[1]
    for i in range(position.shape[0]):
        if not valid[i]:
            continue
        z, qm = position[i], quaternion[i]
        reason, back = _plausible_pose(stamp, z, qm, c), 0
        if reason < 0:
            reason, back = _entry(i, stamp, hist, clock, order_t, c)
        if reason >= 0:
            rejected[i, reason] += 1
            continue
        s = hist_s[i, (head[i] - back) % size]
        q = qm / math.sqrt(qm[0] ** 2 + qm[1] ** 2 + qm[2] ** 2 + qm[3] ** 2)
        if not math.isfinite(pose_t[i]):
            _start(s, z, q, c)
        else:
            gated = _gate(s, z, q, c)
            if gated < 0:
                stuck = watch[1][i, 0] >= watch[3] and watch[4]
                dt = min(stamp - pose_t[i], c[C_TIMEOUT])
                e = _correct(s, z, q, dt, c, stuck)
                if stuck:  # the observer's rate and disturbance corrections
                    for a in range(3):
                        hist_u[i, head[i], a] += c[C_STUCK_KW] * dt * e[a]
                        watch[5][i, a] += c[C_STUCK_KD] * dt * e[a]
                held_n[i] = 0
            else:
                rejected[i, gated] += 1
                if not _hold_pose(i, stamp, z, q, held, c):
                    continue
                _reset(s, held_t[i], held_z[i], held_q[i], held_n[i], c)
                held_n[i] = 0
                rejected[i, MOCAP_RESET] += 1
        # A pose stamped after the clock counts as taken at it: the age is never negative, and
        # it holds no genuine pose off as out of order.
        pose_t[i] = order_t[i] = min(stamp, now[i])
        for k in range(back - 1, -1, -1):
            cur = (head[i] - k) % size
            prev = (cur - 1) % size
            _propagate(hist_s[i, prev], hist_u[i, prev], hist_u[i, cur],
                       hist_t[i, cur] - hist_t[i, prev], c, hist_s[i, cur])


@njit(cache=True)
def _output(hist_s: np.ndarray, hist_u: np.ndarray, head: np.ndarray, out: np.ndarray) -> None:
    """Position, velocity, Euler angles and Euler rates W⁻¹ (ω − b̂) at the newest entry, and
    the specific force along body z less its bias."""
    for i in range(out.shape[0]):
        s, u = hist_s[i, head[i]], hist_u[i, head[i]]
        out[i, 0:6] = s[POS:VEL + 3]
        out[i, 12] = u[5] - s[ABIAS + 2]
        roll, pitch, yaw = euler_from_quat(s[QUAT], s[QUAT + 1], s[QUAT + 2], s[QUAT + 3])
        out[i, 6], out[i, 7], out[i, 8] = roll, pitch, yaw
        out[i, 9], out[i, 10], out[i, 11] = euler_rates_from_body(
            roll, pitch, u[0] - s[GBIAS], u[1] - s[GBIAS + 1], u[2] - s[GBIAS + 2])


@njit(cache=True)
def _initial_rows(state: np.ndarray, c: np.ndarray, hist_s: np.ndarray,
                  hist_u: np.ndarray) -> None:
    """History slot 0 from a known (N, 12) state, with the body rates it implies as the sample."""
    for i in range(state.shape[0]):
        x, s = state[i], hist_s[i, 0]
        _start(s, x[0:3], np.array(quat_from_euler(x[6], x[7], x[8])), c)
        s[VEL:VEL + 3] = x[3:6]
        hist_u[i, 0, 0], hist_u[i, 0, 1], hist_u[i, 0, 2] = body_rates_from_euler(
            x[6], x[7], x[9], x[10], x[11])


# --- the estimator --------------------------------------------------------------------------------

class StateEstimator:
    """Mocap + IMU state estimate of N vehicles (see the module docstring).

    Call :meth:`imu` for each IMU sample and :meth:`mocap` for each delivered pose, in arrival
    order, then read :meth:`state`, :attr:`pose_age_s` and :attr:`stale`.
    """

    def __init__(self, config: EstimatorConfig, n: int = 1, gravity_m_s2: float = 9.80665,
                 t0: float = 0.0, initial: VehicleState | None = None,
                 model: np.ndarray | None = None) -> None:
        """``model``: the :func:`rotor_model` a stuck IMU's stand-in flies on; without one a
        stuck sample is taken as it is."""
        self.config = config
        self._c = _constants(config, gravity_m_s2)
        self._model = np.zeros(M_SIZE) if model is None else np.asarray(model, dtype=float)
        self.reset(n, t0, initial)

    def reset(self, n: int, t0: float = 0.0, initial: VehicleState | None = None) -> None:
        """Start over at time t0: from a known state (taken as a pose at t0) or from the first
        pose (stale until then)."""
        size = self.config.history_length
        self._hist_t = np.full((n, size), t0)
        self._hist_u = np.zeros((n, size, 6))
        self._hist_s = np.zeros((n, size, SIZE))
        self._hist_s[:, :, QUAT] = 1.0
        self._head = np.zeros(n, dtype=np.int64)
        self._count = np.ones(n, dtype=np.int64)
        self._has_imu = np.zeros(n, dtype=np.bool_)
        self._now = np.full(n, float(t0))
        self._pose_t = np.full(n, -np.inf)  # the newest pose (or the known initial state)
        self._order_t = np.full(n, -np.inf)  # the newest accepted mocap stamp
        self._rejected = np.zeros((n, len(REJECTIONS)), dtype=np.int64)
        # Re-anchorings, resets and stuck-IMU stand-ins logged.
        self._logged = np.zeros((n, 3), dtype=np.int64)
        self._logged_total = 0
        self._index = np.arange(n)
        self._scratch = np.empty(SIZE)
        self._ones = np.ones(n, dtype=np.bool_)
        self._hist = (self._hist_t, self._hist_u, self._hist_s, self._head, self._count,
                      self._has_imu, self._now)
        # The clock: known from a start state, else set by the first IMU sample.
        self._clock = np.full(n, initial is not None, dtype=np.bool_)
        runs = self.config.reanchor_samples
        self._run_t, self._run_u = np.zeros((n, runs)), np.zeros((n, runs, 6))
        self._run_n = np.zeros(n, dtype=np.int64)
        poses = self.config.reset_poses
        self._held = (np.zeros((n, poses)), np.zeros((n, poses, 3)), np.zeros((n, poses, 4)),
                      np.zeros(n, dtype=np.int64))
        # The stuck-IMU watch: the last raw sample, the gyro's and the accelerometer's
        # bit-for-bit repeats, the rotor speeds through the motor lag, the repeats that mean
        # stuck, whether there is a model to stand in, and the angular acceleration and the
        # specific force it misses.
        self._watch = (np.full((n, 6), np.nan), np.zeros((n, 2), dtype=np.int64),
                       np.zeros((n, 4)), self.config.stuck_imu_repeats,
                       bool(self._model[M_MASS] > 0.0), np.zeros((n, 3)), np.zeros((n, 3)))
        self._no_command = np.zeros((n, 4))
        if initial is not None:
            known = np.hstack([initial.position, initial.velocity, initial.euler,
                               initial.euler_rate]).astype(float)
            _initial_rows(known, self._c, self._hist_s, self._hist_u)
            self._pose_t[:] = t0

    def imu(self, t: float, gyro: np.ndarray, accel: np.ndarray,
            rotor_speed: np.ndarray | None = None) -> None:
        """Propagate to time t with (N, 3) body rates (rad/s) and specific force (m/s²);
        ``rotor_speed``: the (N, 4) rotor speeds commanded since the last sample (rad/s), for
        a stuck IMU's stand-in (none: motors off)."""
        samples = np.concatenate((gyro, accel), axis=1)
        n = self._head.shape[0]
        commands = self._no_command if rotor_speed is None else rotor_speed
        if samples.shape != (n, 6) or np.shape(commands) != (n, 4):
            raise ValueError(f'imu: gyro and accel must be ({n}, 3) and rotor_speed ({n}, 4), '
                             f'got {np.shape(gyro)}, {np.shape(accel)} and '
                             f'{np.shape(commands)}')
        commands = np.ascontiguousarray(commands, dtype=float)  # one compiled layout
        _imu_step(float(t), samples, commands, self._hist, self._clock,
                  self._run_t, self._run_u, self._run_n, self._pose_t, self._order_t,
                  self._watch, self._model, self._c, self._rejected, self._scratch)
        self._log_events()

    def mocap(self, stamp: float, position: np.ndarray, quaternion: np.ndarray,
              valid: np.ndarray | None = None) -> None:
        """Apply a pose captured at ``stamp``: (N, 3) position, (N, 4) quaternion (w, x, y, z);
        rows with ``valid`` false are skipped. With latency compensation it is applied at the
        newest IMU step at or before ``stamp`` and the steps after it are re-propagated."""
        n = self._head.shape[0]
        position = np.asarray(position, dtype=float)
        quaternion = np.asarray(quaternion, dtype=float)
        valid = self._ones if valid is None else np.asarray(valid, dtype=np.bool_)
        if position.shape != (n, 3) or quaternion.shape != (n, 4) or valid.shape != (n,):
            raise ValueError(f'mocap: position, quaternion and valid must be ({n}, 3), ({n}, 4) '
                             f'and ({n},), got {position.shape}, {quaternion.shape}, '
                             f'{valid.shape}')
        _mocap_step(float(stamp), position, quaternion, valid, self._hist, self._clock,
                    self._pose_t, self._order_t, self._held, self._watch, self._c,
                    self._rejected)
        self._log_events()

    def _log_events(self) -> None:
        """Log each re-anchoring of the IMU clock, each reset to the mocap pose and each
        stuck-IMU episode's start."""
        # A view (adjacent columns), and counts only grow: one sum tells whether any changed,
        # at a few µs of the 1 kHz step.
        events = self._rejected[:, IMU_REANCHOR:IMU_STUCK + 1]
        total = int(events.sum())
        if total == self._logged_total:
            return
        changed = events != self._logged
        # A stuck sensor's first stand-in.
        changed[:, 2] &= (self._watch[1] == self.config.stuck_imu_repeats).any(axis=1)
        for column, what in enumerate((
                'IMU clock re-anchored on a run of consistent samples',
                'state reset to a run of agreeing, gated poses',
                'IMU stuck (its sample repeats bit for bit): the rotor model stands in')):
            rows = np.flatnonzero(changed[:, column])
            if len(rows):
                log.warning('estimator: %s at t = %.6f s (vehicles %s; %d so far)', what,
                            float(self._now[rows[0]]), rows[:8].tolist(),
                            int(events[rows, column].sum()))
        self._logged[:] = events
        self._logged_total = total

    def state(self) -> VehicleState:
        """The estimate at the newest IMU time."""
        return self.estimate()[0]

    def estimate(self) -> tuple[VehicleState, np.ndarray]:
        """The estimate at the newest IMU time and :attr:`specific_force_z`, in one compiled
        call (the 1 kHz step reads both)."""
        out = np.empty((self._head.shape[0], 13))
        _output(self._hist_s, self._hist_u, self._head, out)
        return VehicleState(out[:, 0:3], out[:, 3:6], out[:, 6:9], out[:, 9:12]), out[:, 12]

    @property
    def time_s(self) -> np.ndarray:
        """(N,) time of the estimate: the newest accepted IMU stamp (or t0)."""
        return self._now.copy()

    @property
    def pose_age_s(self) -> np.ndarray:
        """(N,) age of the newest accepted pose at :attr:`time_s`; inf before the first."""
        return self._now - self._pose_t

    @property
    def stale(self) -> np.ndarray:
        """(N,) True where the newest pose is older than ``stale_timeout_s`` (or none yet)."""
        return ~(self.pose_age_s <= self.config.stale_timeout_s)

    @property
    def accel_bias(self) -> np.ndarray:
        """(N, 3) estimated accelerometer bias in the body frame, m/s²."""
        return self._newest()[:, ABIAS:ABIAS + 3].copy()

    @property
    def specific_force_z(self) -> np.ndarray:
        """(N,) the newest IMU sample's specific force along body z less its estimated bias,
        m/s² (about g on the ground or in a hover, whatever the pose says)."""
        return self.estimate()[1]

    @property
    def gyro_bias(self) -> np.ndarray:
        """(N, 3) estimated gyro bias, rad/s."""
        return self._newest()[:, GBIAS:GBIAS + 3].copy()

    @property
    def rejected(self) -> dict[str, np.ndarray]:
        """Per reason in :data:`REJECTIONS`, (N,) counts of rejected inputs (an IMU sample held
        as a possible new time base counts once it is dropped), and of the re-anchorings and
        resets."""
        return {name: self._rejected[:, k].copy() for k, name in enumerate(REJECTIONS)}

    def _newest(self) -> np.ndarray:
        return self._hist_s[self._index, self._head]
