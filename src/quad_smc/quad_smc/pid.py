"""Baseline: a PX4-style cascaded PID (``type: pid`` in ``config/controllers/``), batched.

The cascade of PX4's ``mc_pos_control`` and ``mc_att_control``/``mc_rate_control``, all at the
control rate:

1. position P: v_sp = v_d + K_p,pos (p_d − p), limited per axis to ``velocity_max_m_s``;
2. velocity PID: a_sp = a_d + K_p,vel e_v + ∫K_i,vel e_v − K_d,vel v̇ (derivative on the
   low-passed measured velocity, as PX4 does), then F = m̂ (a_sp + g e3), its tilt limited and
   its vertical part floored; the collective thrust is |F| (PX4's thrust vector), capped at the
   rotors' total lift;
3. attitude P on the quaternion error q_e = q⁻¹ ⊗ q_d: ω_sp = 2 K_att sign(q_e,w) q_e,xyz plus
   the yaw-rate feedforward, limited to ``rate_max_rad_s``;
4. rate PID: α = K_p,rate e_ω + ∫K_i,rate e_ω − K_d,rate ω̇, τ = Î α + ω × Î ω.

Anti-windup is conditional integration with clamping: the velocity integral holds while the
thrust vector is being limited, the rate integral while any motor is outside [0, max lift],
and each integral is clamped to its ``*_integral_max``. The wrench goes through the same
inverse of eq. (2) and voltage limiter as the SMC. Not modelled from PX4: the mixer's
desaturation (air mode) and the reduced-attitude yaw weighting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from quad_core.airframe import Airframe
from quad_core.config import spec
from quad_core.jit import finite_state, serial_and_parallel
from quad_core.mixer import allocation_matrix, voltage_limiter
from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_core.types import ControlCommand, ReferenceSample, VehicleState

#: Batches at least this large run on all cores.
PARALLEL_FROM = 64

_GAIN = {'low': 0.0, 'high': 1e4, 'length': 3}


@dataclass(frozen=True, kw_only=True)
class PidConfig:
    """Gains of the cascade; position/velocity triples are (x, y, z) in the world frame,
    attitude/rate triples (roll, pitch, yaw) about the body axes."""

    name: str = spec()
    position_p: tuple[float, ...] = spec(**_GAIN, unit='1/s')
    velocity_max_m_s: tuple[float, ...] = spec((5.0, 5.0, 3.0), low=0.0, low_open=True,
                                               high=100.0, length=3, unit='m/s')
    velocity_p: tuple[float, ...] = spec(**_GAIN, unit='1/s')
    velocity_i: tuple[float, ...] = spec(**_GAIN, unit='1/s²')
    velocity_d: tuple[float, ...] = spec((0.0, 0.0, 0.0), **_GAIN)
    #: Clamp on the velocity integral's acceleration, m/s².
    velocity_integral_max_m_s2: tuple[float, ...] = spec((3.0, 3.0, 5.0), **_GAIN,
                                                         unit='m/s²')
    #: Low-pass cutoff of the measured-velocity derivative.
    velocity_derivative_cutoff_hz: float = spec(10.0, low=0.1, high=1000.0, unit='Hz')
    tilt_max_rad: float = spec(0.6, low=0.01, high=1.4, unit='rad')
    #: Floor on the vertical thrust, as a fraction of the nominal weight m̂ g.
    min_vertical_force: float = spec(0.1, low=0.0, high=1.0)
    attitude_p: tuple[float, ...] = spec(**_GAIN, unit='1/s')
    rate_max_rad_s: tuple[float, ...] = spec((3.8, 3.8, 3.5), low=0.0, low_open=True,
                                             high=100.0, length=3, unit='rad/s')
    rate_p: tuple[float, ...] = spec(**_GAIN, unit='1/s')
    rate_i: tuple[float, ...] = spec(**_GAIN, unit='1/s²')
    rate_d: tuple[float, ...] = spec((0.0, 0.0, 0.0), **_GAIN)
    #: Clamp on the rate integral's angular acceleration, rad/s².
    rate_integral_max_rad_s2: tuple[float, ...] = spec((20.0, 20.0, 10.0), **_GAIN,
                                                       unit='rad/s²')
    rate_derivative_cutoff_hz: float = spec(30.0, low=0.1, high=1000.0, unit='Hz')


# Packed parameter row.
MASS, GRAVITY, INERTIA = 0, 1, 2
POS_P, VEL_MAX, VEL_P, VEL_I, VEL_D, VEL_I_MAX = 5, 8, 11, 14, 17, 20
ATT_P, RATE_MAX, RATE_P, RATE_I, RATE_D, RATE_I_MAX = 23, 26, 29, 32, 35, 38
TILT_MAX, FZ_MIN, LIFT_MAX, VEL_ALPHA, RATE_ALPHA, DT, KF, KV, VMAX = range(41, 50)
#: The 4×4 inverse of eq. (2), row-major.
ALLOC = 50
SIZE = ALLOC + 16
# Per-vehicle state: integrals, previous measurement and filtered derivative of velocity and
# body rates, then a started flag.
VEL_INT, RATE_INT, VEL_PREV, VEL_DOT, RATE_PREV, RATE_DOT, STARTED = 0, 3, 6, 9, 12, 15, 18
STATE_SIZE = 19


def pack_row(cfg: PidConfig, nominal: Airframe, control_rate_hz: float) -> np.ndarray:
    """The flat parameter row the kernel reads."""
    dt = 1.0 / control_rate_hz
    prop = nominal.propulsion
    row = np.zeros(SIZE)
    row[MASS], row[GRAVITY] = nominal.mass_kg, nominal.gravity_m_s2
    row[INERTIA:POS_P] = nominal.inertia_kg_m2
    for start, gains in ((POS_P, cfg.position_p), (VEL_MAX, cfg.velocity_max_m_s),
                         (VEL_P, cfg.velocity_p), (VEL_I, cfg.velocity_i),
                         (VEL_D, cfg.velocity_d), (VEL_I_MAX, cfg.velocity_integral_max_m_s2),
                         (ATT_P, cfg.attitude_p), (RATE_MAX, cfg.rate_max_rad_s),
                         (RATE_P, cfg.rate_p), (RATE_I, cfg.rate_i), (RATE_D, cfg.rate_d),
                         (RATE_I_MAX, cfg.rate_integral_max_rad_s2)):
        row[start:start + 3] = gains
    row[TILT_MAX] = cfg.tilt_max_rad
    row[FZ_MIN] = cfg.min_vertical_force * nominal.mass_kg * nominal.gravity_m_s2
    row[LIFT_MAX] = prop.max_lift_n
    # First-order low-pass x_f += α (x − x_f), the exact discretization of the cutoff.
    row[VEL_ALPHA] = 1.0 - math.exp(-2.0 * math.pi * cfg.velocity_derivative_cutoff_hz * dt)
    row[RATE_ALPHA] = 1.0 - math.exp(-2.0 * math.pi * cfg.rate_derivative_cutoff_hz * dt)
    row[DT], row[KF], row[KV], row[VMAX] = (dt, prop.thrust_coefficient, prop.kv_rad_s_per_v,
                                            prop.voltage_max_v)
    row[ALLOC:] = allocation_matrix(nominal.mixer).ravel()
    return row


@njit(cache=True)
def _clamp(x: float, limit: float) -> float:
    return min(max(x, -limit), limit)


@njit(cache=True)
def _filtered_derivative(c: np.ndarray, s: np.ndarray, prev: int, dot: int, a: int,
                         value: float, alpha: float) -> float:
    """Low-passed finite difference of one measured component; updates the state."""
    s[dot + a] += alpha * ((value - s[prev + a]) / c[DT] - s[dot + a])
    s[prev + a] = value
    return s[dot + a]


@njit(cache=True)
def _thrust_vector(c: np.ndarray, pos: np.ndarray, vel: np.ndarray, ref: np.ndarray,
                   s: np.ndarray) -> tuple:
    """Position P and velocity PID to the limited thrust vector F (world, N)."""
    acc = np.empty(3)
    e_v = np.empty(3)
    for a in range(3):
        v_sp = ref[3 + a] + _clamp(c[POS_P + a] * (ref[a] - pos[a]), c[VEL_MAX + a])
        e_v[a] = v_sp - vel[a]
        v_dot = _filtered_derivative(c, s, VEL_PREV, VEL_DOT, a, vel[a], c[VEL_ALPHA])
        acc[a] = (ref[6 + a] + c[VEL_P + a] * e_v[a] + s[VEL_INT + a]
                  - c[VEL_D + a] * v_dot)
    fx, fy = c[MASS] * acc[0], c[MASS] * acc[1]
    fz = c[MASS] * (acc[2] + c[GRAVITY])
    limited = fz < c[FZ_MIN]
    fz = max(fz, c[FZ_MIN])
    horizontal = math.hypot(fx, fy)
    reach = fz * math.tan(c[TILT_MAX])
    if horizontal > reach:
        fx, fy, limited = fx * reach / horizontal, fy * reach / horizontal, True
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm > 4.0 * c[LIFT_MAX]:
        limited = True
    if not limited:  # anti-windup: integrate only while the output is not being limited
        for a in range(3):
            s[VEL_INT + a] = _clamp(s[VEL_INT + a] + c[VEL_I + a] * e_v[a] * c[DT],
                                    c[VEL_I_MAX + a])
    return fx / norm, fy / norm, fz / norm, min(norm, 4.0 * c[LIFT_MAX])


@njit(cache=True)
def _attitude_setpoint(bx: float, by: float, bz: float, yaw: float) -> tuple:
    """(roll, pitch) of the Z-Y-X attitude whose body z is b at heading yaw."""
    a = math.cos(yaw) * bx + math.sin(yaw) * by  # sin θ cos φ
    b = -math.sin(yaw) * bx + math.cos(yaw) * by  # −sin φ
    return math.asin(_clamp(-b, 1.0)), math.atan2(a, bz)


@njit(cache=True)
def _rate_setpoint(c: np.ndarray, euler: np.ndarray, roll_d: float, pitch_d: float,
                   yaw_d: float, yaw_rate_d: float) -> tuple:
    """PX4's attitude P: ω_sp = 2 K_att sign(q_e,w) q_e,xyz, plus the yaw-rate feedforward."""
    w, x, y, z = quat_from_euler(euler[0], euler[1], euler[2])
    dw, dx, dy, dz = quat_from_euler(roll_d, pitch_d, yaw_d)
    # q_e = conj(q) ⊗ q_d
    ew = w * dw + x * dx + y * dy + z * dz
    ex = w * dx - x * dw - y * dz + z * dy
    ey = w * dy + x * dz - y * dw - z * dx
    ez = w * dz - x * dy + y * dx - z * dw
    sgn = 1.0 if ew >= 0.0 else -1.0
    ff = body_rates_from_euler(euler[0], euler[1], 0.0, 0.0, yaw_rate_d)
    return (_clamp(2.0 * c[ATT_P] * sgn * ex + ff[0], c[RATE_MAX]),
            _clamp(2.0 * c[ATT_P + 1] * sgn * ey + ff[1], c[RATE_MAX + 1]),
            _clamp(2.0 * c[ATT_P + 2] * sgn * ez + ff[2], c[RATE_MAX + 2]))


@njit(cache=True)
def control_step(c: np.ndarray, pos: np.ndarray, vel: np.ndarray, euler: np.ndarray,
                 euler_rate: np.ndarray, ref: np.ndarray, s: np.ndarray,
                 out: np.ndarray) -> None:
    """One vehicle, one control period; ``ref`` and ``out`` are laid out as in
    :func:`quad_smc.smc.control_step` (the surfaces are NaN). A non-finite state gives 0 V and
    leaves the integrals and filters untouched."""
    out[15:21] = np.nan
    if not finite_state(pos, vel, euler, euler_rate):
        out[:8] = 0.0
        out[8:15] = np.nan
        return
    if s[STARTED] == 0.0:  # no derivative kick on the first step
        w0 = body_rates_from_euler(euler[0], euler[1], euler_rate[0], euler_rate[1],
                                   euler_rate[2])
        for a in range(3):
            s[VEL_PREV + a], s[RATE_PREV + a] = vel[a], w0[a]
        s[STARTED] = 1.0
    bx, by, bz, thrust = _thrust_vector(c, pos, vel, ref, s)
    roll_d, pitch_d = _attitude_setpoint(bx, by, bz, ref[9])
    w_sp = _rate_setpoint(c, euler, roll_d, pitch_d, ref[9], ref[10])
    w = body_rates_from_euler(euler[0], euler[1], euler_rate[0], euler_rate[1], euler_rate[2])
    i_body = (c[INERTIA], c[INERTIA + 1], c[INERTIA + 2])
    alpha = np.empty(3)
    for a in range(3):
        w_dot = _filtered_derivative(c, s, RATE_PREV, RATE_DOT, a, w[a], c[RATE_ALPHA])
        alpha[a] = (c[RATE_P + a] * (w_sp[a] - w[a]) + s[RATE_INT + a]
                    - c[RATE_D + a] * w_dot)
    # τ = Î α + ω × Î ω about body (x, y, z); the wrench is (F, τ1 about y, τ2 about x, τ3).
    tau_x = i_body[0] * alpha[0] + (i_body[2] - i_body[1]) * w[1] * w[2]
    tau_y = i_body[1] * alpha[1] + (i_body[0] - i_body[2]) * w[2] * w[0]
    tau_z = i_body[2] * alpha[2] + (i_body[1] - i_body[0]) * w[0] * w[1]
    wrench = out[8:12]
    wrench[0], wrench[1], wrench[2], wrench[3] = thrust, tau_y, tau_x, tau_z
    saturated = False
    for i in range(4):  # the inverse of eq. (2) and the voltage limiter, as the SMC
        lift = 0.0
        for r in range(4):
            lift += c[ALLOC + 4 * i + r] * wrench[r]
        saturated |= not 0.0 <= lift <= c[LIFT_MAX]
        out[i], out[4 + i] = voltage_limiter(lift, c[KF], c[KV], c[VMAX])
    if not saturated:
        for a in range(3):
            s[RATE_INT + a] = _clamp(s[RATE_INT + a] + c[RATE_I + a] * (w_sp[a] - w[a]) * c[DT],
                                     c[RATE_I_MAX + a])
    out[12], out[13], out[14] = roll_d, pitch_d, ref[9]


def _control_batch(c: np.ndarray, pos: np.ndarray, vel: np.ndarray, euler: np.ndarray,
                   rates: np.ndarray, ref: np.ndarray, s: np.ndarray, out: np.ndarray) -> None:
    for i in prange(pos.shape[0]):
        control_step(c, pos[i], vel[i], euler[i], rates[i], ref, s[i], out[i])


control_serial, control_parallel = serial_and_parallel(_control_batch)


def reference_row(ref: ReferenceSample) -> np.ndarray:
    """(x_d, ẋ_d, ẍ_d, ψ_d, ψ̇_d, ψ̈_d) as the 12 values the kernels read."""
    row = np.empty(12)
    row[0:3], row[3:6], row[6:9] = ref.position, ref.velocity, ref.acceleration
    row[9:12] = float(ref.yaw), float(ref.yaw_rate), float(ref.yaw_acceleration)
    return row


class CascadedPid:
    """The cascade for a batch of vehicles sharing one nominal model and one reference."""

    def __init__(self, name: str, row: np.ndarray) -> None:
        self.name = name
        self.row = row
        self.reset(1)

    def reset(self, n: int) -> None:
        """Zero the integrals and derivative filters of n vehicles."""
        self._state = np.zeros((n, STATE_SIZE))
        self._run = control_parallel if n >= PARALLEL_FROM else control_serial

    def update(self, t: float, state: VehicleState, ref: ReferenceSample) -> ControlCommand:
        """One control period."""
        out = np.empty((state.position.shape[0], 21))
        self._run(self.row, state.position, state.velocity, state.euler, state.euler_rate,
                  reference_row(ref), self._state, out)
        return ControlCommand(out[:, :4], out[:, 4:8], out[:, 8:12], out[:, 12:15],
                              out[:, 15:21])


def build_pid(cfg: PidConfig, nominal: Airframe, control_rate_hz: float) -> CascadedPid:
    """The cascade for the nominal airframe at the control rate."""
    return CascadedPid(cfg.name, pack_row(cfg, nominal, control_rate_hz))
