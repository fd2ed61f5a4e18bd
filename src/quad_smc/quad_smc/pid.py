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
and each integral is clamped to its ``*_integral_max``. Every integral and derivative filter
advances over the time since the previous call (:func:`quad_core.jit.control_dt`): the
integrals integrate the error held since then, the derivative filters are discretized exactly
for that step, and a first call or a gap restarts the derivatives without a kick.

The stages and their records are the SMC's (:mod:`quad_smc.smc`): the position stage (steps
1–2) gives the thrust vector as the force, the converter its thrust and attitude setpoint, the
attitude stage (3–4) the body-rate setpoint and the torques; the same allocation (inverse of
eq. (2)) and voltage limiter follow. Not modelled from PX4: the mixer's desaturation (air
mode) and the reduced-attitude yaw weighting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from quad_core.airframe import Airframe
from quad_core.config import spec
from quad_core.jit import control_dt, finite_state, motors_off, serial_and_parallel
from quad_core.mixer import allocation, limiter, rotor_params, write_rotors
from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_smc.controller import KernelController
from quad_smc.flight import changes, commanded, vehicle_step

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


F8 = np.float64
#: The cascade's parameters; gain triples are (x, y, z) in the world or (roll, pitch, yaw)
#: about the body axes, as in :class:`PidConfig`.
PARAMS = np.dtype([
    ('mass', F8), ('gravity', F8), ('inertia', F8, 3),  # m̂, g, (Î_x, Î_y, Î_z)
    ('position_p', F8, 3), ('velocity_max', F8, 3),
    ('velocity_p', F8, 3), ('velocity_i', F8, 3), ('velocity_d', F8, 3),
    ('velocity_integral_max', F8, 3), ('velocity_cutoff', F8),  # the derivative's, rad/s
    ('attitude_p', F8, 3), ('rate_max', F8, 3),
    ('rate_p', F8, 3), ('rate_i', F8, 3), ('rate_d', F8, 3),
    ('rate_integral_max', F8, 3), ('rate_cutoff', F8),
    ('tilt_max', F8), ('fz_min', F8), ('thrust_max', F8),  # rad, N, N
    ('max_step', F8),  # longest step integrated; longer is a gap (control_dt), s
])

#: One vehicle's state between calls: the integrals, the derivative filters, and what the
#: integrals integrate until the next call (the errors, and whether the output was limited).
MEMORY = np.dtype([
    ('t', F8), ('started', np.bool_),
    ('velocity_integral', F8, 3), ('rate_integral', F8, 3),
    ('velocity_prev', F8, 3), ('velocity_dot', F8, 3),
    ('rate_prev', F8, 3), ('rate_dot', F8, 3),
    ('velocity_error', F8, 3), ('rate_error', F8, 3),
    ('velocity_hold', np.bool_), ('rate_hold', np.bool_),  # anti-windup: limited at t
])


def pack_params(cfg: PidConfig, nominal: Airframe, max_step_s: float) -> np.ndarray:
    """The (1,) :data:`PARAMS` record the kernel reads."""
    p = np.zeros(1, PARAMS)
    p['mass'], p['gravity'], p['inertia'] = (nominal.mass_kg, nominal.gravity_m_s2,
                                             nominal.inertia_kg_m2)
    for name in ('position_p', 'velocity_p', 'velocity_i', 'velocity_d', 'attitude_p',
                 'rate_p', 'rate_i', 'rate_d'):
        p[name] = getattr(cfg, name)
    p['velocity_max'], p['rate_max'] = cfg.velocity_max_m_s, cfg.rate_max_rad_s
    p['velocity_integral_max'] = cfg.velocity_integral_max_m_s2
    p['rate_integral_max'] = cfg.rate_integral_max_rad_s2
    p['velocity_cutoff'] = 2.0 * math.pi * cfg.velocity_derivative_cutoff_hz
    p['rate_cutoff'] = 2.0 * math.pi * cfg.rate_derivative_cutoff_hz
    p['tilt_max'] = cfg.tilt_max_rad
    p['fz_min'] = cfg.min_vertical_force * nominal.mass_kg * nominal.gravity_m_s2
    p['thrust_max'] = 4.0 * nominal.propulsion.max_lift_n
    p['max_step'] = max_step_s
    return p


class ThrustVector(NamedTuple):
    """The position stage: the limited thrust vector (Fx, Fy, Fz), world, N, and whether it
    was limited (the velocity integral then holds)."""

    force: tuple
    limited: bool


class RateOut(NamedTuple):
    """The attitude stage: torques (τ1 about y, τ2 about x, τ3 about z), N·m, and the body-rate
    setpoint ω_sp (p, q, r), rad/s."""

    torque: tuple
    body_rate: tuple


@njit(cache=True)
def _clamp(x: float, limit: float) -> float:
    return min(max(x, -limit), limit)


@njit(cache=True)
def _integrate(integral, error, gain, limit, hold: bool, dt: float) -> None:
    """Clamped integral of the error held since the previous call, unless the output was
    limited then (conditional integration, the anti-windup)."""
    if hold:
        return
    for a in range(3):
        integral[a] = _clamp(integral[a] + gain[a] * error[a] * dt, limit[a])


@njit(cache=True)
def _derivative(prev, dot, value: tuple, cutoff: float, dt: float, restart: bool) -> None:
    """A low-passed finite difference of a measured 3-vector over the time that passed: the
    first-order low-pass at ``cutoff`` discretized exactly for dt, α = 1 − e^{−ω_c dt}. A
    restart (first call, a gap) takes the value as it is, with no derivative kick."""
    alpha = 1.0 - math.exp(-cutoff * dt)
    for a in range(3):
        if restart:
            dot[a] = 0.0
        elif dt > 0.0:
            dot[a] += alpha * ((value[a] - prev[a]) / dt - dot[a])
        prev[a] = value[a]


@njit(cache=True)
def thrust_vector(p, mem, pos, vel, ref, dt: float, restart: bool) -> ThrustVector:
    """Position P and velocity PID to the limited thrust vector (PX4's mc_pos_control)."""
    _integrate(mem.velocity_integral, mem.velocity_error, p.velocity_i,
               p.velocity_integral_max, mem.velocity_hold, dt)
    _derivative(mem.velocity_prev, mem.velocity_dot, (vel[0], vel[1], vel[2]),
                p.velocity_cutoff, dt, restart)
    acc = np.empty(3)
    for a in range(3):
        v_sp = ref.velocity[a] + _clamp(p.position_p[a] * (ref.position[a] - pos[a]),
                                        p.velocity_max[a])
        mem.velocity_error[a] = v_sp - vel[a]
        acc[a] = (ref.acceleration[a] + p.velocity_p[a] * mem.velocity_error[a]
                  + mem.velocity_integral[a] - p.velocity_d[a] * mem.velocity_dot[a])
    fx, fy = p.mass * acc[0], p.mass * acc[1]
    fz = p.mass * (acc[2] + p.gravity)
    limited = fz < p.fz_min
    fz = max(fz, p.fz_min)
    horizontal = math.hypot(fx, fy)
    reach = fz * math.tan(p.tilt_max)
    if horizontal > reach:
        fx, fy, limited = fx * reach / horizontal, fy * reach / horizontal, True
    if math.sqrt(fx * fx + fy * fy + fz * fz) > p.thrust_max:
        limited = True
    mem.velocity_hold = limited
    return ThrustVector((fx, fy, fz), limited)


@njit(cache=True)
def converter(p, force: tuple, yaw: float) -> tuple:
    """Thrust |F| capped at the rotors' total lift (PX4's thrust vector), and the (roll,
    pitch) of the Z-Y-X attitude whose body z is along F at heading yaw."""
    norm = math.sqrt(force[0] ** 2 + force[1] ** 2 + force[2] ** 2)
    bx, by, bz = force[0] / norm, force[1] / norm, force[2] / norm
    a = math.cos(yaw) * bx + math.sin(yaw) * by  # sin θ cos φ
    b = -math.sin(yaw) * bx + math.cos(yaw) * by  # −sin φ
    return min(norm, p.thrust_max), math.asin(_clamp(-b, 1.0)), math.atan2(a, bz)


@njit(cache=True)
def rate_setpoint(p, euler, roll_d: float, pitch_d: float, yaw_d: float,
                  yaw_rate_d: float) -> tuple:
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
    return (_clamp(2.0 * p.attitude_p[0] * sgn * ex + ff[0], p.rate_max[0]),
            _clamp(2.0 * p.attitude_p[1] * sgn * ey + ff[1], p.rate_max[1]),
            _clamp(2.0 * p.attitude_p[2] * sgn * ez + ff[2], p.rate_max[2]))


@njit(cache=True)
def attitude_stage(p, mem, euler, euler_rate, roll_d: float, pitch_d: float, ref, dt: float,
                   restart: bool) -> RateOut:
    """Attitude P to the rate setpoint, rate PID to the torque τ = Î α + ω × Î ω
    (PX4's mc_att_control and mc_rate_control)."""
    w_sp = rate_setpoint(p, euler, roll_d, pitch_d, ref.yaw, ref.yaw_rate)
    w = body_rates_from_euler(euler[0], euler[1], euler_rate[0], euler_rate[1], euler_rate[2])
    _integrate(mem.rate_integral, mem.rate_error, p.rate_i, p.rate_integral_max,
               mem.rate_hold, dt)
    _derivative(mem.rate_prev, mem.rate_dot, w, p.rate_cutoff, dt, restart)
    alpha = np.empty(3)
    for a in range(3):
        mem.rate_error[a] = w_sp[a] - w[a]
        alpha[a] = (p.rate_p[a] * mem.rate_error[a] + mem.rate_integral[a]
                    - p.rate_d[a] * mem.rate_dot[a])
    ix, iy, iz = p.inertia[0], p.inertia[1], p.inertia[2]
    tau_x = ix * alpha[0] + (iz - iy) * w[1] * w[2]
    tau_y = iy * alpha[1] + (ix - iz) * w[2] * w[0]
    tau_z = iz * alpha[2] + (iy - ix) * w[0] * w[1]
    return RateOut((tau_y, tau_x, tau_z), w_sp)


@njit(cache=True)
def control_step(p, rotors, t: float, pos, vel, euler, euler_rate, ref, mem, out,
                 active: bool) -> None:
    """One vehicle, one control step at time t, into its COMMAND record (no sliding surfaces:
    NaN). An inactive vehicle or a non-finite state gives 0 V and leaves the integrals and
    filters untouched."""
    if not (active and finite_state(pos, vel, euler, euler_rate)):
        motors_off(out)
        return
    dt, restart = control_dt(mem.t, mem.started, t, p.max_step)
    if not mem.started:
        for a in range(3):
            mem.velocity_integral[a] = mem.rate_integral[a] = 0.0
    force = thrust_vector(p, mem, pos, vel, ref, dt, restart)
    thrust, roll_d, pitch_d = converter(p, force.force, ref.yaw)
    att = attitude_stage(p, mem, euler, euler_rate, roll_d, pitch_d, ref, dt, restart)
    rot = allocation(rotors, thrust, att.torque)
    saturated = False
    for i in range(4):  # anti-windup of the rate integral: any motor outside [0, max lift]
        saturated |= not 0.0 <= rot.lift[i] <= rotors.lift_max
    mem.rate_hold = saturated
    write_rotors(out, rot, limiter(rotors, rot.rotor_speed))
    for a in range(3):
        out.force[a], out.torque[a], out.body_rate[a] = force.force[a], att.torque[a], \
            att.body_rate[a]
        out.position_surface[a] = out.attitude_surface[a] = np.nan
    out.thrust = thrust
    out.attitude_setpoint[0], out.attitude_setpoint[1], out.attitude_setpoint[2] = (
        roll_d, pitch_d, ref.yaw)
    mem.t, mem.started = max(mem.t, t) if mem.started else t, True


@njit(cache=True)
def fly_vehicle(fp, fmem, table, rows, t: float, pos, vel, euler, rates, pose_age: float, ref,
                log, p, rotors, mem, out) -> bool:
    """One vehicle's flight-manager step, then the cascade into ``out``; whether its motors
    run (the compiled headless loop, quad_tools.compiled_loop)."""
    active = vehicle_step(fp, fmem, table, rows, t, pos, vel, euler, rates, pose_age, ref, log)
    control_step(p, rotors, t, pos, vel, euler, rates, ref, mem, out, active)
    commanded(fmem, out.thrust, active)
    return active


def _control_batch(p, rotors, t: float, pos, vel, euler, rates, ref, active, mem, out) -> None:
    for i in prange(pos.shape[0]):
        control_step(p[0], rotors[0], t, pos[i], vel[i], euler[i], rates[i], ref[i], mem[i],
                     out[i], active[i])


def _fly_batch(fp, fmem, table, rows, t: float, pos, vel, euler, rates, pose_age, ref, active,
               log, p, rotors, mem, out) -> int:
    """The flight manager's step and then the cascade, for every vehicle, in one call."""
    count = 0
    for i in prange(pos.shape[0]):
        active[i] = fly_vehicle(fp[0], fmem[i], table, rows, t, pos[i], vel[i], euler[i],
                                rates[i], pose_age[i], ref[i], log[i], p[0], rotors[0], mem[i],
                                out[i])
        count += changes(log[i])
    return count


control_serial, control_parallel = serial_and_parallel(_control_batch)
fly_serial, fly_parallel = serial_and_parallel(_fly_batch)


class CascadedPid(KernelController):
    """The cascade for a batch of vehicles sharing one nominal model."""

    MEMORY = MEMORY
    CONTROL = (control_serial, control_parallel)
    FLY = (fly_serial, fly_parallel)
    VEHICLE = fly_vehicle


def build_pid(cfg: PidConfig, nominal: Airframe, max_step_s: float) -> CascadedPid:
    """The cascade for the nominal airframe; steps longer than ``max_step_s`` are gaps."""
    return CascadedPid(cfg.name, pack_params(cfg, nominal, max_step_s),
                       rotor_params(nominal.mixer, nominal.propulsion))
