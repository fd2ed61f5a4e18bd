"""Sensor models: a strapdown IMU and a motion-capture (Vicon) pose stream, batched over vehicles.

The IMU measures body rates ω (gyro) and the specific force f = Rᵀ (a − g) in the body frame
(accelerometer; g = (0, 0, −g), so a vehicle at rest reads +g on body z), each with white noise
and a bias drawn per vehicle at start plus an optional random walk. The mocap system captures
position and attitude with white noise and delivers each frame ``latency_s`` after its capture;
a dropped frame is never delivered. Defaults are those of a Vicon room and of the ADIS16448 IMU
that RotorS' Pelican model carries (``rotors_gazebo_plugins/gazebo_imu_plugin.h``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from quad_core.config import spec
from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_sim import params as prm
from quad_sim.plant import ATT, MODELS, PAPER, POS, RATE, STATE_SIZE, VEL, Plant, derivative

#: Stamps closer than this are the same instant, s.
TIME_EPS = 1e-9
#: The landing gear's give: the IMU feels a touchdown's stop spread over about this time, s.
CONTACT_S = 0.02


# --- configuration -------------------------------------------------------------------------------

@dataclass(frozen=True)
class ImuConfig:
    """A MEMS IMU; noise is the per-sample standard deviation at ``rate_hz``.

    Defaults: ADIS16448 (RotorS) densities 3.39e-4 rad/s/√Hz and 4.0e-3 m/s²/√Hz times √500 Hz;
    turn-on bias σ 8.7e-3 rad/s and 0.196 m/s²; bias random walks 3.88e-5 rad/s²/√Hz and
    6.0e-3 m/s³/√Hz.
    """

    rate_hz: float = spec(500.0, low=1.0, high=10000.0, unit='Hz')
    gyro_noise_rad_s: float = spec(7.6e-3, low=0.0, high=10.0, unit='rad/s')
    gyro_bias_rad_s: float = spec(8.7e-3, low=0.0, high=10.0, unit='rad/s')
    gyro_bias_walk_rad_s2: float = spec(3.88e-5, low=0.0, high=10.0, unit='rad/s/√s')
    accel_noise_m_s2: float = spec(8.9e-2, low=0.0, high=100.0, unit='m/s²')
    accel_bias_m_s2: float = spec(0.196, low=0.0, high=100.0, unit='m/s²')
    accel_bias_walk_m_s3: float = spec(6.0e-3, low=0.0, high=100.0, unit='m/s²/√s')
    #: Timing, as on a companion computer (one timing for the whole batch). Each sample's
    #: instant is offset from its nominal one by a uniform draw within ±``jitter`` periods.
    jitter: float = spec(0.0, low=0.0, high=0.45)
    #: Each sample is lost with this probability.
    drop_probability: float = spec(0.0, low=0.0, high=0.5)
    #: Stalls per second, at random (Poisson): the samples captured during a stall of
    #: ``burst_duration_s`` are delivered together at its end, as a busy computer's queue does.
    bursts_per_s: float = spec(0.0, low=0.0, high=100.0, unit='1/s')
    burst_duration_s: float = spec(0.02, low=1e-4, high=1.0, unit='s')

    @property
    def nominal_timing(self) -> bool:
        """Samples at exact instants, none lost, none held back."""
        return self.jitter == 0.0 and self.drop_probability == 0.0 and self.bursts_per_s == 0.0


@dataclass(frozen=True)
class MocapDropout:
    """A burst of lost frames: those captured in [start_s, start_s + duration_s)."""

    start_s: float = spec(low=0.0, unit='s')
    duration_s: float = spec(low=0.0, low_open=True, high=1e5, unit='s')


@dataclass(frozen=True)
class MocapConfig:
    """A Vicon-class motion-capture pose stream (sub-millimetre, a few mrad, 10 ms late)."""

    rate_hz: float = spec(100.0, low=1.0, high=10000.0, unit='Hz')
    latency_s: float = spec(0.01, low=0.0, high=1.0, unit='s')
    position_noise_m: float = spec(0.5e-3, low=0.0, high=1.0, unit='m')
    attitude_noise_rad: float = spec(2e-3, low=0.0, high=1.0, unit='rad')
    #: Each frame of each vehicle is lost with this probability.
    dropout_probability: float = spec(0.0, low=0.0, high=1.0)
    dropouts: tuple[MocapDropout, ...] = spec(())


#: Offsets a fault may add; ±1e300 is a finite lie too.
_LIE = {'low': -1e300, 'high': 1e300}


@dataclass(frozen=True)
class SensorFault:
    """A fault of one sensor on the samples captured in [start_s, start_s + duration_s):
    ``offset`` adds to them (an IMU spike or a gyro bias step, a mocap jump or a pose stamped
    ahead), ``freeze`` repeats, bit for bit, the first sample in the window (a stuck IMU, a
    mocap that repeats its last frame). Faults of one sensor that overlap add up."""

    sensor: str = spec(choices=('imu', 'mocap'))
    start_s: float = spec(low=0.0, high=1e5, unit='s')
    duration_s: float = spec(low=0.0, low_open=True, high=1e5, unit='s')
    kind: str = spec('offset', choices=('offset', 'freeze'))
    gyro_rad_s: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3, unit='rad/s', **_LIE)
    accel_m_s2: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3, unit='m/s²', **_LIE)
    position_m: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3, unit='m', **_LIE)
    #: Added to the pose's capture stamp, s.
    stamp_s: float = spec(0.0, unit='s', **_LIE)

    def __post_init__(self) -> None:
        own = ('gyro_rad_s', 'accel_m_s2') if self.sensor == 'imu' else ('position_m', 'stamp_s')
        for name in ('gyro_rad_s', 'accel_m_s2', 'position_m', 'stamp_s'):
            value = np.asarray(getattr(self, name))
            if value.any() and (self.kind == 'freeze' or name not in own):
                raise ValueError(f'{name}: an offset of the {self.sensor} '
                                 f'{"freeze" if self.kind == "freeze" else "fault"} must be 0, '
                                 f'got {getattr(self, name)}')

    def active(self, t: float) -> bool:
        """Whether a sample captured at t is faulty."""
        return self.start_s - TIME_EPS <= t < self.start_s + self.duration_s - TIME_EPS

    def offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """What it adds to an IMU sample (gyro, accel) or a pose (position, quaternion)."""
        if self.sensor == 'imu':
            return np.asarray(self.gyro_rad_s), np.asarray(self.accel_m_s2)
        return np.asarray(self.position_m), np.zeros(4)


@dataclass(frozen=True)
class Sensing:
    """What the controller sees: the true state ('ideal') or estimated from sensors."""

    #: A plain string sets the mode alone: ``sensing: realistic``.
    SHORTHAND: ClassVar[str] = 'mode'
    mode: str = spec('ideal', choices=('ideal', 'realistic'))
    imu: ImuConfig = spec(ImuConfig())
    mocap: MocapConfig = spec(MocapConfig())
    seed: int = spec(0, low=0, high=2**63 - 1)
    #: Injected sensor faults (the fault matrix, ``./quad faults``).
    faults: tuple[SensorFault, ...] = spec(())


# --- samples -------------------------------------------------------------------------------------

@dataclass
class ImuSample:
    """One IMU sample of N vehicles at time ``t``."""

    t: float
    #: (N, 3) body rates (p, q, r), rad/s.
    gyro: np.ndarray
    #: (N, 3) specific force in the body frame, m/s².
    accel: np.ndarray


@dataclass
class MocapSample:
    """One mocap frame of N vehicles, captured at ``stamp`` and delivered at ``arrival``."""

    stamp: float
    arrival: float
    #: (N, 3) world position, m.
    position: np.ndarray
    #: (N, 4) attitude quaternion (w, x, y, z), body to world.
    quaternion: np.ndarray
    #: (N,) whether each vehicle's frame was delivered (False: dropped).
    valid: np.ndarray


@dataclass
class Readings:
    """The samples due at one control step."""

    imu: list[ImuSample]
    mocap: list[MocapSample]


# --- true signals ---------------------------------------------------------------------------------

@njit(cache=True)
def _rotate_inverse(q: tuple, v: tuple) -> tuple:
    """Rᵀ v for the unit quaternion q = (w, x, y, z) of R."""
    w, x, y, z = q[0], -q[1], -q[2], -q[3]
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (v[0] + w * tx + y * tz - z * ty, v[1] + w * ty + z * tx - x * tz,
            v[2] + w * tz + x * ty - y * tx)


@njit(cache=True)
def _attitude(x: np.ndarray, model: int) -> tuple:
    """The attitude quaternion and body rates (p, q, r) of one 17-entry state row."""
    if model == PAPER:
        roll, pitch = x[ATT], x[ATT + 1]
        q = quat_from_euler(roll, pitch, x[ATT + 2])
        w = body_rates_from_euler(roll, pitch, x[RATE], x[RATE + 1], x[RATE + 2])
        return q, w
    return (x[ATT], x[ATT + 1], x[ATT + 2], x[ATT + 3]), (x[RATE], x[RATE + 1], x[RATE + 2])


@njit(cache=True)
def _true_imu(x: np.ndarray, p: np.ndarray, forces: np.ndarray, t: float, model: int,
              ground: bool, contact: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> None:
    """Body rates and specific force Rᵀ (a − g) from the plant derivative, per vehicle, with
    the (N, 3) world acceleration ``contact`` of the ground stopping it added."""
    dx = np.empty(STATE_SIZE)
    hold = np.zeros(4)  # the rotor lag does not enter the acceleration
    for i in range(x.shape[0]):
        derivative(dx, x[i], hold, p[i], forces, t, model)
        a = (dx[VEL], dx[VEL + 1], dx[VEL + 2])
        if ground and x[i, POS + 2] <= 0.0 and a[2] <= 0.0:
            a = (0.0, 0.0, 0.0)  # resting on the ground: the contact force holds it
        q, w = _attitude(x[i], model)
        f = _rotate_inverse(q, (a[0] + contact[i, 0], a[1] + contact[i, 1],
                                a[2] + contact[i, 2] + p[i, prm.GRAVITY]))
        for k in range(3):
            gyro[i, k] = w[k]
            accel[i, k] = f[k]


@njit(cache=True)
def _true_pose(x: np.ndarray, model: int, position: np.ndarray, quaternion: np.ndarray) -> None:
    for i in range(x.shape[0]):
        q = _attitude(x[i], model)[0]
        for k in range(3):
            position[i, k] = x[i, POS + k]
        for k in range(4):
            quaternion[i, k] = q[k]


def true_imu(plant: Plant, x: np.ndarray, t: float,
             contact: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free (gyro, accel) of the (N, 17) plant state x at time t, each (N, 3), with the
    (N, 3) world acceleration ``contact`` of the ground stopping the vehicle (none if None)."""
    gyro, accel = np.empty((x.shape[0], 3)), np.empty((x.shape[0], 3))
    if contact is None:
        contact = np.zeros((x.shape[0], 3))
    _true_imu(x, plant.params, plant.disturbances, t, MODELS[plant.model], plant.ground_contact,
              contact, gyro, accel)
    return gyro, accel


def true_pose(plant: Plant, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free world position (N, 3) and attitude quaternion (N, 4) of the plant state x."""
    position, quaternion = np.empty((x.shape[0], 3)), np.empty((x.shape[0], 4))
    _true_pose(x, MODELS[plant.model], position, quaternion)
    return position, quaternion


@njit(cache=True)
def _perturb(quaternion: np.ndarray, noise: np.ndarray) -> None:
    """q ← q ⊗ Exp(n) per row, for a small body-frame rotation vector n, in place."""
    for i in range(quaternion.shape[0]):
        nx, ny, nz = noise[i, 0], noise[i, 1], noise[i, 2]
        angle = math.sqrt(nx * nx + ny * ny + nz * nz)
        c = math.cos(0.5 * angle)
        s = 0.5 if angle < 1e-12 else math.sin(0.5 * angle) / angle
        b0, b1, b2, b3 = c, s * nx, s * ny, s * nz
        a0, a1, a2, a3 = quaternion[i, 0], quaternion[i, 1], quaternion[i, 2], quaternion[i, 3]
        quaternion[i, 0] = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
        quaternion[i, 1] = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
        quaternion[i, 2] = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
        quaternion[i, 3] = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0


@njit(cache=True)
def _corrupt(signal: np.ndarray, bias: np.ndarray, walk_draw: np.ndarray, walk_std: float,
             noise_draw: np.ndarray, noise_std: float) -> None:
    """bias ← bias + walk; signal ← signal + bias + white noise, in place."""
    for i in range(signal.shape[0]):
        for k in range(signal.shape[1]):
            bias[i, k] += walk_std * walk_draw[i, k]
            signal[i, k] += bias[i, k] + noise_std * noise_draw[i, k]


# --- the suite ------------------------------------------------------------------------------------

class _Clock:
    """Sample instants t0 + k·period, taken at the first step at or after each one (instants a
    step passes over are merged into one sample).

    With an IMU's timing (:class:`ImuConfig`), each instant is jittered, some are lost, and a
    sample captured in a stall arrives at the stall's end; the draws are made instant by
    instant, so the schedule does not depend on how finely the caller steps. ``passed`` counts
    the instants (taken or lost) up to the newest sample, so that the sensor noise can be drawn
    per instant: the same instant gets the same noise whatever the timing.
    """

    def __init__(self, rate_hz: float, t0: float, timing: ImuConfig | None = None,
                 rng: np.random.Generator | None = None,
                 bursts: np.random.Generator | None = None) -> None:
        self.period, self.t0, self.k = 1.0 / rate_hz, t0, 0
        self.timing = None if timing is None or timing.nominal_timing else timing
        self._rng, self._bursts = rng, bursts
        self._stall = (-math.inf, -math.inf)
        self.next, self._next_k = self._instant()
        self.passed = 0

    def _instant(self) -> tuple[float, int]:
        """The next sample's instant and index, lost ones skipped."""
        while True:
            k, self.k = self.k, self.k + 1
            if self.timing is None:
                return self.t0 + k * self.period, k
            jitter, lost = self._rng.random(2)
            if lost >= self.timing.drop_probability:
                offset = self.timing.jitter * (2.0 * jitter - 1.0)
                return max(self.t0, self.t0 + (k + offset) * self.period), k

    def due(self, t: float) -> int:
        """How many instants passed with the sample taken at t (0: none is taken)."""
        if t + TIME_EPS < self.next:
            return 0
        before = self.passed
        while self.next <= t + TIME_EPS:
            self.passed = self._next_k + 1
            self.next, self._next_k = self._instant()
        return self.passed - before

    def arrival(self, t: float) -> float:
        """When a sample captured at t is delivered: at t, or at the end of its stall."""
        if self.timing is None or self.timing.bursts_per_s == 0.0:
            return t
        while self._stall[1] <= t:
            start = self._stall[1] if math.isfinite(self._stall[1]) else self.t0
            start += self._bursts.exponential(1.0 / self.timing.bursts_per_s)
            self._stall = (start, start + self.timing.burst_duration_s)
        return self._stall[1] if self._stall[0] <= t else t


class SensorSuite:
    """The IMU and mocap of N vehicles, stepped at the control rate with the true plant state.

    ``batch`` and ``rows`` re-create the noise of rows ``rows`` of a batch of ``batch`` vehicles
    (every draw is made for the whole batch), so one Monte Carlo sample re-run alone sees the
    same noise as in its batch.
    """

    def __init__(self, sensing: Sensing, plant: Plant, step_rate_hz: float, t0: float = 0.0,
                 batch: int | None = None, rows: np.ndarray | None = None) -> None:
        for name, cfg in (('imu', sensing.imu), ('mocap', sensing.mocap)):
            if cfg.rate_hz > step_rate_hz * (1 + 1e-9):
                raise ValueError(f'{name}.rate_hz: must be at most the step rate '
                                 f'{step_rate_hz:g} Hz, got {cfg.rate_hz:g}')
        self.sensing, self.plant = sensing, plant
        n = plant.params.shape[0]
        self.batch = n if batch is None else batch
        self.rows = np.arange(n) if rows is None else np.asarray(rows, dtype=int)
        if self.rows.shape != (n,) or self.rows.min() < 0 or self.rows.max() >= self.batch:
            raise ValueError(f'rows: must be {n} indices into a batch of {self.batch}')
        imu_seed, mocap_seed, timing_seed, burst_seed = np.random.SeedSequence(
            sensing.seed).spawn(4)
        self._imu_rng = np.random.default_rng(imu_seed)
        self._mocap_rng = np.random.default_rng(mocap_seed)
        imu = sensing.imu
        self.gyro_bias = self._draw(self._imu_rng, imu.gyro_bias_rad_s)
        self.accel_bias = self._draw(self._imu_rng, imu.accel_bias_m_s2)
        self._imu_clock = _Clock(imu.rate_hz, t0, imu, np.random.default_rng(timing_seed),
                                 np.random.default_rng(burst_seed))
        self._mocap_clock = _Clock(sensing.mocap.rate_hz, t0)
        self._last_imu_t = t0
        self._imu_queue: deque[tuple[float, ImuSample]] = deque()
        self._queue: deque[MocapSample] = deque()
        #: Per freeze fault (by index): the values it holds.
        self._held: dict[int, tuple[np.ndarray, ...]] = {}

    def _draw(self, rng: np.random.Generator, std: float, size: int = 3) -> np.ndarray:
        """Normal draws for the whole batch, kept for this suite's rows."""
        return std * rng.standard_normal((self.batch, size))[self.rows]

    def next_time(self) -> float:
        """When the next sample is captured or a held one delivered, s."""
        t = min(self._imu_clock.next, self._mocap_clock.next)
        if self._queue:
            t = min(t, self._queue[0].arrival)
        if self._imu_queue:
            t = min(t, self._imu_queue[0][0])
        return t

    def step(self, t: float, x: np.ndarray) -> Readings:
        """The IMU samples and mocap frames delivered by time t (a sample due now is captured
        from the state x at t)."""
        passed = self._imu_clock.due(t)
        if passed:
            self._imu_queue.append((self._imu_clock.arrival(t), self._imu(t, x, passed)))
        if self._mocap_clock.due(t):
            self._capture(t, x)
        imu, delivered = [], []
        while self._imu_queue and self._imu_queue[0][0] <= t + TIME_EPS:
            imu.append(self._imu_queue.popleft()[1])
        while self._queue and self._queue[0].arrival <= t + TIME_EPS:
            delivered.append(self._queue.popleft())
        return Readings(imu, delivered)

    def _imu(self, t: float, x: np.ndarray, passed: int) -> ImuSample:
        cfg = self.sensing.imu
        dt = max(t - self._last_imu_t, 0.0)
        root_dt = math.sqrt(dt)
        self._last_imu_t = t
        # One draw per instant passed, lost ones included: each instant keeps its noise.
        z = self._imu_rng.standard_normal((passed, self.batch, 12))[-1, self.rows]
        gyro, accel = true_imu(self.plant, x, t, self._contact(dt))
        _corrupt(gyro, self.gyro_bias, z[:, 0:3], cfg.gyro_bias_walk_rad_s2 * root_dt,
                 z[:, 6:9], cfg.gyro_noise_rad_s)
        _corrupt(accel, self.accel_bias, z[:, 3:6], cfg.accel_bias_walk_m_s3 * root_dt,
                 z[:, 9:12], cfg.accel_noise_m_s2)
        self._inject('imu', t, (gyro, accel))
        return ImuSample(t, gyro, accel)

    def _contact(self, dt: float) -> np.ndarray:
        """The (N, 3) acceleration of the ground stopping the vehicle felt over the dt since
        the last IMU sample: the impulse the plant's contact imposed at once, spread over the
        landing gear's give (:data:`CONTACT_S`), so it integrates to the velocity it took."""
        impulse = self.plant.ground_impulse
        if dt <= 0.0 or not impulse.any():
            return np.zeros_like(impulse)
        felt = impulse * (1.0 - math.exp(-dt / CONTACT_S))
        impulse -= felt
        return felt / dt

    def _inject(self, sensor: str, t: float, values: tuple[np.ndarray, ...]) -> float:
        """Apply the sensor's faults active at t to a sample's values, in place; the offset
        they add to its stamp."""
        shift = 0.0
        for i, fault in enumerate(self.sensing.faults):
            if fault.sensor != sensor or not fault.active(t):
                continue
            if fault.kind == 'freeze':
                held = self._held.setdefault(i, tuple(v.copy() for v in values))
                for value, old in zip(values, held):
                    value[:] = old
                continue
            for value, offset in zip(values, fault.offsets()):
                value += offset
            shift += fault.stamp_s
        return shift

    def _capture(self, t: float, x: np.ndarray) -> None:
        cfg = self.sensing.mocap
        position, quaternion = true_pose(self.plant, x)
        z = self._mocap_rng.standard_normal((self.batch, 6))[self.rows]
        position += cfg.position_noise_m * z[:, 0:3]
        _perturb(quaternion, cfg.attitude_noise_rad * z[:, 3:6])
        lost = self._mocap_rng.random(self.batch)[self.rows] < cfg.dropout_probability
        lost |= any(d.start_s - TIME_EPS <= t < d.start_s + d.duration_s - TIME_EPS
                    for d in cfg.dropouts)
        if not lost.all():
            shift = self._inject('mocap', t, (position, quaternion))
            self._queue.append(MocapSample(t + shift, t + cfg.latency_s, position, quaternion,
                                           ~lost))
