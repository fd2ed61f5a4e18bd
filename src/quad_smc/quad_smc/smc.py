"""The control law of Section 2 as stages, one vehicle at a time, as numba kernels (the errata
items cited below: docs/errata.md).

Each stage reads named records and returns a named record (a NamedTuple, or a
:data:`quad_core.types.COMMAND` field set), so any prefix of the chain can be used alone:

1. :func:`position_smc`, eq. (6), (7a)–(7c), (9), (11a)–(11c): state and reference → the
   forces (Fx, Fy, Fz) in the world frame (:class:`PositionOut`);
2. :func:`converter`, eq. (4) with (4c) as corrected in errata item 2: forces and ψ → thrust F and
   attitude setpoint (φ_d, θ_d, ψ_d) (:class:`AttitudeSetpoint`);
3. :func:`attitude_smc`, errata item 8's command filter, eq. (6), (7d)–(7f), (10), (11d)–(11f):
   → torques (τ1, τ2, τ3) and the body-rate setpoint on the sliding surfaces
   (:class:`AttitudeOut`);
4. :func:`quad_core.mixer.allocation`, the inverse of eq. (2): → rotor lifts and speeds;
5. :func:`quad_core.mixer.limiter`: → motor voltages.

The parameters are one :data:`PARAMS` record; per-channel gains are indexed by the channel
names :data:`X` … :data:`PSI` in the paper's order (x, y, z, θ, φ, ψ). Each vehicle's filters and
integrals are one :data:`MEMORY` record, advanced over the time since its previous call
(:func:`quad_core.jit.control_dt`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from quad_core.jit import control_dt, finite_state, inlined, motors_off, serial_and_parallel
from quad_core.mixer import allocation, limiter, write_rotors
from quad_core.rotation import body_rates_from_euler, wrap_angle
from quad_smc import differentiator
from quad_smc.flight import changes, commanded, vehicle_step
from quad_smc.reaching import SUPER_TWISTING, sign, switching_term

F8 = np.float64
#: The six channels, in the paper's order: λ1 … λ6 and β1 … β6 are ``lam[X]`` … ``lam[PSI]``.
X, Y, Z, THETA, PHI, PSI = range(6)

#: The law's parameters: the nominal model (hats in the paper), eq. (7) and (11), the command
#: filter and the converter's guards.
PARAMS = np.dtype([
    ('mass', F8),  # m̂, kg
    ('gravity', F8),  # g, m/s²
    ('inertia', F8, 3),  # (Î_x, Î_y, Î_z), kg·m²
    ('drag', F8, 3),  # (k̂_x, k̂_y, k̂_z), N·s/m
    ('lam', F8, 6),  # λ of eq. (7) per channel, 1/s
    ('beta', F8, 6),  # β of eq. (11) per channel: N for x, y, z; N·m for θ, φ, ψ
    ('shape', F8, 6),  # the reaching law's Φ, k or α per channel (quad_smc.reaching)
    ('law', np.int64),  # the reaching law, quad_smc.reaching.LAWS
    ('filter_frequency', F8),  # ω_n of the command filter (errata item 8), rad/s
    ('filter_damping', F8),  # ζ
    ('tilt_max', F8),  # limit on θ_d and φ_d, rad
    ('fz_min', F8),  # floor on Fz in eq. (4), N
    ('max_step', F8),  # longest step integrated; longer is a gap (control_dt), s
])

#: One vehicle's state between calls.
MEMORY = np.dtype([
    ('t', F8),  # time of the previous call, s
    ('started', np.bool_),
    ('theta_c', F8), ('dtheta_c', F8),  # the command filter at t (errata item 8)
    ('phi_c', F8), ('dphi_c', F8),
    ('theta_d', F8), ('phi_d', F8),  # its inputs, held since t
    ('integral', F8, 6),  # the super-twisting w per channel
    ('surface', F8, 6),  # s per channel at t: what w integrates until the next call
    ('phi_dt', F8), ('phi', F8, 4),  # the command filter's last dt > 0 (0: none) and Φ(dt)
])


class PositionOut(NamedTuple):
    """The position stage: (Fx, Fy, Fz) of eq. (11a)–(11c) in N and (s_x, s_y, s_z)."""

    force: tuple
    surface: tuple


class AttitudeSetpoint(NamedTuple):
    """The converter: thrust F (4a), N; (φ_d, θ_d) of (4c), (4b) and ψ_d, rad."""

    thrust: float
    roll: float
    pitch: float
    yaw: float


class AttitudeOut(NamedTuple):
    """The attitude stage: (τ1, τ2, τ3) of eq. (11d)–(11f) in N·m, the body-rate setpoint
    (p, q, r) in rad/s and (s_θ, s_φ, s_ψ)."""

    torque: tuple
    body_rate: tuple
    surface: tuple


@inlined
def sliding_surface(e: float, de: float, lam: float) -> float:
    """Eq. (7): s = ė + λ e."""
    return de + lam * e


@inlined
def nominal_force(p, axis: int, accel_d: float, de: float, vel: float) -> float:
    """Eq. (9a)–(9c): F̂ = m̂ (ẍ_d − λ ė) + k̂ ẋ, with g added on z."""
    g = p.gravity if axis == Z else 0.0  # x: eq. (9a), y: eq. (9b), z: eq. (9c)
    return p.mass * (g + accel_d - p.lam[axis] * de) + p.drag[axis] * vel


@inlined
def nominal_torque(p, channel: int, accel_d: float, de: float, rates) -> float:
    """Eq. (10a)–(10c) for channel THETA (τ1), PHI (τ2) or PSI (τ3); rates are (φ̇, θ̇, ψ̇)."""
    dphi, dtheta, dpsi = rates[0], rates[1], rates[2]
    ix, iy, iz = p.inertia[0], p.inertia[1], p.inertia[2]
    lam = p.lam[channel]
    if channel == THETA:
        return iy * (accel_d - lam * de) + (ix - iz) * dphi * dpsi  # eq. (10a)
    if channel == PHI:
        return ix * (accel_d - lam * de) + (iz - iy) * dtheta * dpsi  # eq. (10b)
    return iz * (accel_d - lam * de) + (iy - ix) * dphi * dtheta  # eq. (10c)


@inlined
def switch(p, mem, channel: int, s: float, dt: float) -> float:
    """Eq. (11)'s switching term u_sw for one channel, F = F̂ − u_sw. The super-twisting
    integral first advances over dt with the sign held since the previous call (exact for
    ẇ = β sign(s) with s sampled and held), then s is kept for the next call."""
    if p.law == SUPER_TWISTING:
        mem.integral[channel] += p.beta[channel] * sign(mem.surface[channel]) * dt
    mem.surface[channel] = s
    return switching_term(s, p.beta[channel], p.law, p.shape[channel], mem.integral[channel])


@inlined
def _position_axis(p, mem, a: int, pos, vel, ref, dt: float) -> tuple:
    """Errors (6), surface (7a)–(7c) and force (11a)–(11c) on axis a: (F, s)."""
    e, de = pos[a] - ref.position[a], vel[a] - ref.velocity[a]  # eq. (6): e1 … e6
    s = sliding_surface(e, de, p.lam[a])  # x, y, z: eq. (7a), eq. (7b), eq. (7c)
    # F = F̂ − u_sw: eq. (11a), eq. (11b), eq. (11c)
    return nominal_force(p, a, ref.acceleration[a], de, vel[a]) - switch(p, mem, a, s, dt), s


@inlined
def position_smc(p, mem, pos, vel, ref, dt: float) -> PositionOut:
    """The position stage: eq. (6), (7a)–(7c), (9a)–(9c) and (11a)–(11c) per world axis."""
    fx, sx = _position_axis(p, mem, X, pos, vel, ref, dt)
    fy, sy = _position_axis(p, mem, Y, pos, vel, ref, dt)
    fz, sz = _position_axis(p, mem, Z, pos, vel, ref, dt)
    return PositionOut((fx, fy, fz), (sx, sy, sz))


@inlined
def converter(p, force: tuple, psi: float, yaw_d: float) -> AttitudeSetpoint:
    """Eq. (4), with (4c) as corrected in errata item 2: (F, θ_d, φ_d) from (Fx, Fy, Fz).

    ψ is the measured yaw. Fz is held above a floor so that the vehicle never asks for a zero
    or downward vertical force, and θ_d, φ_d are limited to the tilt limit.
    """
    fx, fy, fz = force[0], force[1], max(force[2], p.fz_min)
    theta = math.atan((fx * math.cos(psi) + fy * math.sin(psi)) / fz)  # eq. (4b)
    theta = min(max(theta, -p.tilt_max), p.tilt_max)
    phi = math.atan(math.cos(theta) * (fx * math.sin(psi) - fy * math.cos(psi)) / fz)  # eq. (4c)
    phi = min(max(phi, -p.tilt_max), p.tilt_max)
    return AttitudeSetpoint(fz / (math.cos(theta) * math.cos(phi)), phi, theta, yaw_d)  # eq. (4a)


@inlined
def command_filter(p, mem, sp: AttitudeSetpoint, dt: float, restart: bool,
                   phi: tuple) -> tuple:
    """Errata item 8: (θ_c, θ̇_c, θ̈_c) and (φ_c, φ̇_c, φ̈_c) now. The filter advances over dt
    with the previous θ_d, φ_d held (Φ = Φ(dt)); a restart puts it at rest on the new ones."""
    if restart:
        mem.theta_c, mem.dtheta_c, mem.phi_c, mem.dphi_c = sp.pitch, 0.0, sp.roll, 0.0
    elif dt > 0.0:
        mem.theta_c, mem.dtheta_c = differentiator.advance(phi, mem.theta_c, mem.dtheta_c,
                                                           mem.theta_d)
        mem.phi_c, mem.dphi_c = differentiator.advance(phi, mem.phi_c, mem.dphi_c, mem.phi_d)
    mem.theta_d, mem.phi_d = sp.pitch, sp.roll
    wn, zeta = p.filter_frequency, p.filter_damping
    return (differentiator.output(wn, zeta, mem.theta_c, mem.dtheta_c, sp.pitch),
            differentiator.output(wn, zeta, mem.phi_c, mem.dphi_c, sp.roll))


@inlined
def attitude_smc(p, mem, euler, rates, sp: AttitudeSetpoint, ref, dt: float, restart: bool,
                 phi: tuple) -> AttitudeOut:
    """The filtered commands (errata item 8), errors (6) with e7, e8 on θ and e9, e10 on φ
    (errata item 3) and e11 wrapped to (−π, π], surfaces (7d)–(7f), torques (10) and
    (11d)–(11f). The body-rate setpoint is the rate that puts each surface at zero,
    θ̇ = θ̇_c − λ4 e7 (and so on), in body axes."""
    theta, roll = command_filter(p, mem, sp, dt, restart, phi)
    e_theta, e_phi = euler[1] - theta.value, euler[0] - roll.value
    e_psi = wrap_angle(euler[2] - sp.yaw)
    t1, s_theta = _attitude_channel(p, mem, THETA, e_theta, rates[1] - theta.rate,
                                    theta.acceleration, rates, dt)
    t2, s_phi = _attitude_channel(p, mem, PHI, e_phi, rates[0] - roll.rate, roll.acceleration,
                                  rates, dt)
    t3, s_psi = _attitude_channel(p, mem, PSI, e_psi, rates[2] - ref.yaw_rate,
                                  ref.yaw_acceleration, rates, dt)
    rate_sp = body_rates_from_euler(euler[0], euler[1], roll.rate - p.lam[PHI] * e_phi,
                                    theta.rate - p.lam[THETA] * e_theta,
                                    ref.yaw_rate - p.lam[PSI] * e_psi)
    return AttitudeOut((t1, t2, t3), rate_sp, (s_theta, s_phi, s_psi))


@inlined
def _attitude_channel(p, mem, ch: int, e: float, de: float, accel_d: float, rates,
                      dt: float) -> tuple:
    """Surface (7d)–(7f) and torque (10), (11d)–(11f) of one attitude channel: (τ, s)."""
    s = sliding_surface(e, de, p.lam[ch])  # θ, φ, ψ: eq. (7d), eq. (7e), eq. (7f)
    # τ = τ̂ − u_sw: eq. (11d), eq. (11e), eq. (11f)
    return nominal_torque(p, ch, accel_d, de, rates) - switch(p, mem, ch, s, dt), s


@inlined
def filter_transition(p, mem, dt: float) -> tuple:
    """Φ(dt) of the command filter, computed again only when dt changes: at a steady rate,
    once (an exponential and a rotation, the dearest part of the step otherwise). A step
    that advances nothing (dt = 0) leaves the memory as it is."""
    if dt <= 0.0:
        return differentiator.transition(p.filter_frequency, p.filter_damping, 0.0)
    if dt != mem.phi_dt:
        mem.phi[0], mem.phi[1], mem.phi[2], mem.phi[3] = differentiator.transition(
            p.filter_frequency, p.filter_damping, dt)
        mem.phi_dt = dt
    return mem.phi[0], mem.phi[1], mem.phi[2], mem.phi[3]


@njit(cache=True)
def control_step(p, rotors, t: float, pos, vel, euler, rates, ref, mem, out,
                 active: bool) -> None:
    """One vehicle at time t through the five stages into its COMMAND record ``out``.

    An inactive vehicle (motors off by the flight manager) or a non-finite state stops the
    motors and leaves the memory untouched, so one bad sample does not poison the commands
    that follow it.
    """
    if not (active and finite_state(pos, vel, euler, rates)):
        motors_off(out)
        return
    dt, restart = control_dt(mem.t, mem.started, t, p.max_step)
    if not mem.started:
        mem.integral[:] = 0.0
        mem.surface[:] = 0.0
    phi = filter_transition(p, mem, dt)
    forces = position_smc(p, mem, pos, vel, ref, dt)
    sp = converter(p, forces.force, euler[2], ref.yaw)
    att = attitude_smc(p, mem, euler, rates, sp, ref, dt, restart, phi)
    rot = allocation(rotors, sp.thrust, att.torque)
    write_rotors(out, rot, limiter(rotors, rot.rotor_speed))
    for a in range(3):
        out.force[a], out.position_surface[a] = forces.force[a], forces.surface[a]
        out.torque[a], out.body_rate[a] = att.torque[a], att.body_rate[a]
        out.attitude_surface[a] = att.surface[a]
    out.thrust = sp.thrust
    out.attitude_setpoint[0], out.attitude_setpoint[1], out.attitude_setpoint[2] = (
        sp.roll, sp.pitch, sp.yaw)
    mem.t, mem.started = max(mem.t, t) if mem.started else t, True


@njit(cache=True)
def fly_vehicle(fp, fmem, table, rows, t: float, pos, vel, euler, rates, pose_age: float, ref,
                log, p, rotors, mem, out) -> bool:
    """One vehicle's flight-manager step (quad_smc.flight.vehicle_step), then the law into
    ``out``; whether its motors run (the compiled headless loop, quad_tools.compiled_loop)."""
    active = vehicle_step(fp, fmem, table, rows, t, pos, vel, euler, rates, pose_age, ref, log)
    # No Φ shared with other vehicles: control_step computes it for the step that passed.
    control_step(p, rotors, t, pos, vel, euler, rates, ref, mem, out, active)
    commanded(fmem, out.thrust, active)
    return active


def _control_batch(p, rotors, t: float, pos, vel, euler, rates, ref, active, mem, out) -> None:
    """Every vehicle of a batch on its reference; inactive ones (motors off by the flight
    manager) keep their memory."""
    for i in prange(pos.shape[0]):  # records are taken inside: numba's parfors copy them wrongly
        control_step(p[0], rotors[0], t, pos[i], vel[i], euler[i], rates[i], ref[i], mem[i],
                     out[i], active[i])


def _fly_batch(fp, fmem, table, rows, t: float, pos, vel, euler, rates, pose_age, ref, active,
               log, p, rotors, mem, out) -> int:
    """The flight manager's step (quad_smc.flight.vehicle_step) and then the law, for every
    vehicle, in one call; how many changes of flight state were logged."""
    count = 0
    for i in prange(pos.shape[0]):
        active[i] = vehicle_step(fp[0], fmem[i], table, rows, t, pos[i], vel[i], euler[i],
                                 rates[i], pose_age[i], ref[i], log[i])
        count += changes(log[i])
        control_step(p[0], rotors[0], t, pos[i], vel[i], euler[i], rates[i], ref[i], mem[i],
                     out[i], active[i])
        commanded(fmem[i], out[i].thrust, active[i])
    return count


control_serial, control_parallel = serial_and_parallel(_control_batch)
fly_serial, fly_parallel = serial_and_parallel(_fly_batch)
