"""Onboard state estimate from a motion-capture pose and an IMU, batched over vehicles.

- Translation: a linear (time-varying) Kalman filter with state (p, v, b): world position and
  velocity and the accelerometer bias in the body frame, a slow random walk. The accelerometer
  rotated to the world with the current attitude, a = R (f − b) + g with g = (0, 0, −g), is the
  process input (trapezoidal between samples) and the mocap position the measurement. The bias
  lives in the body frame because that is where it is constant: a world-frame bias per axis
  cannot follow it through attitude changes.
- Attitude: the gyro integrated on the quaternion (trapezoidal rate), pulled towards each mocap
  attitude by a complementary filter that also estimates the gyro bias (Mahony et al., IEEE TAC
  2008: q̇ = ½ q ⊗ (ω − b̂ + k_p e), b̂̇ = −k_i e, e the attitude error).
- Euler rates: W(φ, θ)⁻¹ (ω − b̂) (:func:`quad_core.rotation.euler_rates_from_body`).
- Latency: every IMU step is kept in a ring buffer; a pose is applied at its capture time and the
  buffer re-propagated to now with the stored IMU samples, so a late pose costs no lag.

Inputs that are non-finite, out of order or older than the buffer are rejected and counted; the
state is never touched by them.
"""

from __future__ import annotations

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
#: Packed constants of the kernels.
(C_ACCEL, C_WALK, C_POS, C_KP, C_KI, C_G, C_TIMEOUT, C_V0, C_B0, C_LAG, C_SIZE) = range(11)
#: Columns of :attr:`StateEstimator.rejected`.
REJECTIONS = ('imu_invalid', 'imu_out_of_order', 'mocap_invalid', 'mocap_out_of_order',
              'mocap_too_old')
IMU_INVALID, IMU_ORDER, MOCAP_INVALID, MOCAP_ORDER, MOCAP_OLD = range(5)
#: Stamps closer than this are the same instant, s.
TIME_EPS = 1e-9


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


def _constants(cfg: EstimatorConfig, gravity: float) -> np.ndarray:
    c = np.zeros(C_SIZE)
    bias = cfg.estimate_accel_bias
    c[C_ACCEL], c[C_POS] = cfg.accel_noise_m_s2, cfg.position_noise_m
    c[C_WALK] = cfg.accel_bias_walk_m_s3 if bias else 0.0
    c[C_B0] = cfg.initial_accel_bias_std_m_s2 if bias else 0.0
    c[C_KP], c[C_KI] = cfg.attitude_gain_per_s, cfg.gyro_bias_gain_per_s2
    c[C_G], c[C_TIMEOUT], c[C_V0] = gravity, cfg.stale_timeout_s, cfg.initial_velocity_std_m_s
    c[C_LAG] = 1.0 if cfg.latency_compensation else 0.0
    return c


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
def _kf_correct(s: np.ndarray, z: np.ndarray, r: float) -> None:
    """The position update, H = [I 0 0]: K = P Hᵀ (H P Hᵀ + r I)⁻¹, P ← P − K H P."""
    P = s[COV:COV + 81].reshape(9, 9)
    S = P[0:3, 0:3] + r * np.eye(3)
    Si = np.empty((3, 3))  # the inverse by cofactors (S is symmetric positive definite)
    for i in range(3):
        for j in range(3):
            i1, i2, j1, j2 = (j + 1) % 3, (j + 2) % 3, (i + 1) % 3, (i + 2) % 3
            Si[i, j] = S[i1, j1] * S[i2, j2] - S[i1, j2] * S[i2, j1]
    Si /= S[0, 0] * Si[0, 0] + S[0, 1] * Si[1, 0] + S[0, 2] * Si[2, 0]
    K = _mul(P[:, 0:3], Si)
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
def _correct(s: np.ndarray, z: np.ndarray, qm: np.ndarray, since: float, c: np.ndarray) -> None:
    """Apply one pose: KF position update, complementary attitude and gyro-bias update."""
    _kf_correct(s, z, c[C_POS] ** 2)
    q = _quat(s)
    e = _qlog(_qmul((q[0], -q[1], -q[2], -q[3]), (qm[0], qm[1], qm[2], qm[3])))
    dt = min(since, c[C_TIMEOUT])
    k = min(1.0, c[C_KP] * dt)
    _set_quat(s, _qmul(q, _qexp(k * e[0], k * e[1], k * e[2])))
    for j in range(3):
        s[GBIAS + j] -= c[C_KI] * dt * e[j]


# --- batch kernels --------------------------------------------------------------------------------

@njit(cache=True)
def _finite(v: np.ndarray) -> bool:
    for x in v:
        if not math.isfinite(x):
            return False
    return True


@njit(cache=True)
def _imu_step(t: float, samples: np.ndarray, hist_t: np.ndarray, hist_u: np.ndarray,
              hist_s: np.ndarray, head: np.ndarray, count: np.ndarray, has_imu: np.ndarray,
              now: np.ndarray, c: np.ndarray, rejected: np.ndarray, scratch: np.ndarray) -> None:
    size = hist_t.shape[1]
    for i in range(samples.shape[0]):
        u, h = samples[i], head[i]
        if not (math.isfinite(t) and _finite(u)):
            rejected[i, IMU_INVALID] += 1
            continue
        dt = t - hist_t[i, h]
        if dt < -TIME_EPS or (has_imu[i] and dt <= TIME_EPS):
            rejected[i, IMU_ORDER] += 1
            continue
        u_prev = hist_u[i, h] if has_imu[i] else u
        if dt <= TIME_EPS:  # the first sample, at the start time
            hist_u[i, h, :] = u
            has_imu[i] = True
            continue
        _propagate(hist_s[i, h], u_prev, u, dt, c, scratch)
        if not _finite(scratch):
            rejected[i, IMU_INVALID] += 1
            continue
        h = (h + 1) % size
        hist_t[i, h] = t
        hist_u[i, h, :] = u
        hist_s[i, h, :] = scratch
        head[i], count[i], has_imu[i], now[i] = h, min(count[i] + 1, size), True, t


@njit(cache=True)
def _find(hist_t: np.ndarray, i: int, head: int, count: int, stamp: float) -> int:
    """How many steps back from the head the latest entry at or before stamp is; −1: none."""
    size = hist_t.shape[1]
    for back in range(count):
        if hist_t[i, (head - back) % size] <= stamp + TIME_EPS:
            return back
    return -1


@njit(cache=True)
def _mocap_step(stamp: float, position: np.ndarray, quaternion: np.ndarray, valid: np.ndarray,
                hist_t: np.ndarray, hist_u: np.ndarray, hist_s: np.ndarray, head: np.ndarray,
                count: np.ndarray, pose_t: np.ndarray, order_t: np.ndarray, c: np.ndarray,
                rejected: np.ndarray) -> None:
    size = hist_t.shape[1]
    for i in range(position.shape[0]):
        if not valid[i]:
            continue
        z, qm = position[i], quaternion[i]
        norm = math.sqrt(qm[0] ** 2 + qm[1] ** 2 + qm[2] ** 2 + qm[3] ** 2)
        if not (math.isfinite(stamp) and _finite(z) and _finite(qm) and 0.5 < norm < 2.0):
            rejected[i, MOCAP_INVALID] += 1
            continue
        if stamp <= order_t[i] + TIME_EPS:
            rejected[i, MOCAP_ORDER] += 1
            continue
        back = _find(hist_t, i, head[i], count[i], stamp) if c[C_LAG] > 0.0 else 0
        if back < 0:
            rejected[i, MOCAP_OLD] += 1
            continue
        j = (head[i] - back) % size
        if math.isfinite(pose_t[i]):
            _correct(hist_s[i, j], z, qm / norm, stamp - pose_t[i], c)
        else:
            _start(hist_s[i, j], z, qm / norm, c)
        pose_t[i] = order_t[i] = stamp
        for k in range(back - 1, -1, -1):
            cur = (head[i] - k) % size
            prev = (cur - 1) % size
            _propagate(hist_s[i, prev], hist_u[i, prev], hist_u[i, cur],
                       hist_t[i, cur] - hist_t[i, prev], c, hist_s[i, cur])


@njit(cache=True)
def _output(hist_s: np.ndarray, hist_u: np.ndarray, head: np.ndarray, out: np.ndarray) -> None:
    """Position, velocity, Euler angles and Euler rates W⁻¹ (ω − b̂) at the newest entry."""
    for i in range(out.shape[0]):
        s, u = hist_s[i, head[i]], hist_u[i, head[i]]
        out[i, 0:6] = s[POS:VEL + 3]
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
                 t0: float = 0.0, initial: VehicleState | None = None) -> None:
        self.config = config
        self._c = _constants(config, gravity_m_s2)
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
        self._scratch = np.empty(SIZE)
        self._ones = np.ones(n, dtype=np.bool_)
        if initial is not None:
            known = np.hstack([initial.position, initial.velocity, initial.euler,
                               initial.euler_rate]).astype(float)
            _initial_rows(known, self._c, self._hist_s, self._hist_u)
            self._pose_t[:] = t0

    def imu(self, t: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Propagate to time t with (N, 3) body rates (rad/s) and specific force (m/s²)."""
        samples = np.concatenate((gyro, accel), axis=1)
        if samples.shape != (self._head.shape[0], 6):
            raise ValueError(f'imu: gyro and accel must be ({self._head.shape[0]}, 3), got '
                             f'{np.shape(gyro)} and {np.shape(accel)}')
        _imu_step(float(t), samples, self._hist_t, self._hist_u, self._hist_s, self._head,
                  self._count, self._has_imu, self._now, self._c, self._rejected, self._scratch)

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
        _mocap_step(float(stamp), position, quaternion, valid,
                    self._hist_t, self._hist_u, self._hist_s, self._head, self._count,
                    self._pose_t, self._order_t, self._c, self._rejected)

    def state(self) -> VehicleState:
        """The estimate at the newest IMU time."""
        out = np.empty((self._head.shape[0], 12))
        _output(self._hist_s, self._hist_u, self._head, out)
        return VehicleState(out[:, 0:3], out[:, 3:6], out[:, 6:9], out[:, 9:12])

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
    def gyro_bias(self) -> np.ndarray:
        """(N, 3) estimated gyro bias, rad/s."""
        return self._newest()[:, GBIAS:GBIAS + 3].copy()

    @property
    def rejected(self) -> dict[str, np.ndarray]:
        """Per reason in :data:`REJECTIONS`, (N,) counts of rejected inputs."""
        return {name: self._rejected[:, k].copy() for k, name in enumerate(REJECTIONS)}

    def _newest(self) -> np.ndarray:
        return self._hist_s[np.arange(self._head.shape[0]), self._head]
