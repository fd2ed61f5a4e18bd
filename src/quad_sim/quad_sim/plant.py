"""The two plants of errata item 10 (docs/errata.md), integrated with fixed-step RK4, batched
over vehicles.

State rows have 17 entries, shared by both models:
- 0–2 position (m) and 3–5 velocity (m/s) in the world ENU frame;
- ``rigid_body``: 6–9 attitude quaternion (w, x, y, z), 10–12 body rates (p, q, r) in rad/s;
- ``paper``: 6–8 Euler angles (φ, θ, ψ), 9 unused, 10–12 Euler rates (φ̇, θ̇, ψ̇) in rad/s;
- 13–16 rotor speeds Ω in rad/s.

The propeller group is common to both (Section 3, Fig. 2): a voltage in [0, V_max] sets the
steady rotor speed KV·V, reached through a first-order lag; each rotor lifts k_f·Ω² and the
corrected mixer of eq. (2) turns the lifts into (F, τ1, τ2, τ3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import prange

from quad_core.config import spec
from quad_core.jit import inlined, serial_and_parallel
from quad_core.rotation import euler_from_quat, euler_rates_from_body, quat_from_euler
from quad_core.types import VehicleState
from quad_sim import params as prm
from quad_sim.disturbance import force_at

RIGID_BODY, PAPER = 0, 1
MODELS = {'rigid_body': RIGID_BODY, 'paper': PAPER}
STATE_SIZE = 17
POS, VEL, ATT, RATE, ROTOR = 0, 3, 6, 10, 13


@inlined
def rotor_wrench(x: np.ndarray, p: np.ndarray) -> tuple:
    """(F, τ1, τ2, τ3) of eq. (2) from the rotor speeds in state x."""
    f0 = f1 = f2 = f3 = 0.0
    for i in range(4):
        lift = p[prm.KF] * x[ROTOR + i] ** 2
        f0 += p[prm.MIXER + i] * lift
        f1 += p[prm.MIXER + 4 + i] * lift
        f2 += p[prm.MIXER + 8 + i] * lift
        f3 += p[prm.MIXER + 12 + i] * lift
    return f0, f1, f2, f3


@inlined
def _translation(dx: np.ndarray, x: np.ndarray, p: np.ndarray, thrust: float, zb: tuple,
                 ext: tuple) -> None:
    """Eq. (1a)–(1c): thrust along body z, linear drag k_i, gravity, external force."""
    for a in range(3):
        dx[POS + a] = x[VEL + a]
        dx[VEL + a] = (thrust * zb[a] - p[prm.KX + a] * x[VEL + a] + ext[a]) / p[prm.MASS]
    dx[VEL + 2] -= p[prm.GRAVITY]


@inlined
def _rigid_body(dx: np.ndarray, x: np.ndarray, p: np.ndarray, wrench: tuple,
                ext: tuple) -> None:
    """Quaternion kinematics and I ω̇ = τ − ω × I ω in the body frame."""
    qw, qx, qy, qz = x[ATT], x[ATT + 1], x[ATT + 2], x[ATT + 3]
    zb = (2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
    _translation(dx, x, p, wrench[0], zb, ext)
    wx, wy, wz = x[RATE], x[RATE + 1], x[RATE + 2]
    dx[ATT] = -0.5 * (qx * wx + qy * wy + qz * wz)
    dx[ATT + 1] = 0.5 * (qw * wx + qy * wz - qz * wy)
    dx[ATT + 2] = 0.5 * (qw * wy - qx * wz + qz * wx)
    dx[ATT + 3] = 0.5 * (qw * wz + qx * wy - qy * wx)
    ix, iy, iz = p[prm.IX], p[prm.IY], p[prm.IZ]
    # Body torque (x, y, z) is (τ2, τ1, τ3): τ1 pitches about y, τ2 rolls about x.
    dx[RATE] = (wrench[2] - (iz - iy) * wy * wz) / ix
    dx[RATE + 1] = (wrench[1] - (ix - iz) * wz * wx) / iy
    dx[RATE + 2] = (wrench[3] - (iy - ix) * wx * wy) / iz


@inlined
def _paper(dx: np.ndarray, x: np.ndarray, p: np.ndarray, wrench: tuple, ext: tuple) -> None:
    """Eq. (1) exactly: Euler angles driven as if they were body rates (near hover)."""
    phi, theta, psi = x[ATT], x[ATT + 1], x[ATT + 2]
    dphi, dtheta, dpsi = x[RATE], x[RATE + 1], x[RATE + 2]
    cphi, sphi = math.cos(phi), math.sin(phi)
    zb = (math.cos(psi) * math.sin(theta) * cphi + math.sin(psi) * sphi,
          math.sin(psi) * math.sin(theta) * cphi - sphi * math.cos(psi),
          math.cos(theta) * cphi)
    _translation(dx, x, p, wrench[0], zb, ext)
    ix, iy, iz = p[prm.IX], p[prm.IY], p[prm.IZ]
    dx[ATT], dx[ATT + 1], dx[ATT + 2], dx[ATT + 3] = dphi, dtheta, dpsi, 0.0
    dx[RATE + 1] = (wrench[1] + (iz - ix) * dphi * dpsi) / iy  # eq. (1d)
    dx[RATE] = (wrench[2] + (iy - iz) * dtheta * dpsi) / ix  # eq. (1e)
    dx[RATE + 2] = (wrench[3] + (ix - iy) * dphi * dtheta) / iz  # eq. (1f)


@inlined
def derivative(dx: np.ndarray, x: np.ndarray, voltage: np.ndarray, p: np.ndarray,
               sched: np.ndarray, t: float, model: int) -> None:
    """ẋ of one vehicle: rigid body or eq. (1), plus the motor lag."""
    wrench = rotor_wrench(x, p)
    ext = force_at(sched, t)
    if model == RIGID_BODY:
        _rigid_body(dx, x, p, wrench, ext)
    else:
        _paper(dx, x, p, wrench, ext)
    for i in range(4):
        target = p[prm.KV] * min(max(voltage[i], 0.0), p[prm.VMAX])  # the voltage limiter
        dx[ROTOR + i] = (target - x[ROTOR + i]) / p[prm.TAU]


@inlined
def rk4_step(x: np.ndarray, voltage: np.ndarray, p: np.ndarray, sched: np.ndarray, t: float,
             dt: float, model: int, k: np.ndarray) -> None:
    """One classic RK4 step of one vehicle, in place, with the voltage held (zero-order hold).

    ``k`` is (5, 17) scratch space for the four stages and the trial state.
    """
    k1, k2, k3, k4, trial = k[0], k[1], k[2], k[3], k[4]
    derivative(k1, x, voltage, p, sched, t, model)
    for j in range(STATE_SIZE):
        trial[j] = x[j] + 0.5 * dt * k1[j]
    derivative(k2, trial, voltage, p, sched, t + 0.5 * dt, model)
    for j in range(STATE_SIZE):
        trial[j] = x[j] + 0.5 * dt * k2[j]
    derivative(k3, trial, voltage, p, sched, t + 0.5 * dt, model)
    for j in range(STATE_SIZE):
        trial[j] = x[j] + dt * k3[j]
    derivative(k4, trial, voltage, p, sched, t + dt, model)
    for j in range(STATE_SIZE):
        x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    if model == RIGID_BODY:
        norm = math.sqrt(x[ATT] ** 2 + x[ATT + 1] ** 2 + x[ATT + 2] ** 2 + x[ATT + 3] ** 2)
        for j in range(ATT, ATT + 4):
            x[j] /= norm


@inlined
def ground_contact(x: np.ndarray, model: int, impulse: np.ndarray, landing: bool) -> None:
    """Rest on z = 0: the landing gear stops the vehicle, levels it and keeps its yaw. When
    ``landing`` (it comes from the air), the velocity it takes away is added to ``impulse``
    (3,), m/s, for the IMU to feel; resting, the IMU already feels the ground's support."""
    if x[POS + 2] >= 0.0:
        return
    x[POS + 2] = 0.0
    for a in range(3):
        impulse[a] -= x[VEL + a] if landing else 0.0
    x[VEL:VEL + 3] = 0.0
    x[RATE:RATE + 3] = 0.0
    if model == RIGID_BODY:
        yaw = euler_from_quat(x[ATT], x[ATT + 1], x[ATT + 2], x[ATT + 3])[2]
        x[ATT], x[ATT + 1], x[ATT + 2], x[ATT + 3] = quat_from_euler(0.0, 0.0, yaw)
    else:
        x[ATT] = x[ATT + 1] = 0.0


@inlined
def advance_vehicle(x: np.ndarray, voltage: np.ndarray, p: np.ndarray, sched: np.ndarray,
                    t: float, dt: float, steps: int, model: int, ground: bool,
                    impulse: np.ndarray, scratch: np.ndarray) -> None:
    """``steps`` RK4 steps of one vehicle from time t, in place, holding its voltages, with
    ground contact; ``scratch`` is :func:`rk4_step`'s."""
    for k in range(steps):
        landing = x[POS + 2] > 0.0
        rk4_step(x, voltage, p, sched, t + k * dt, dt, model, scratch)
        if ground:
            ground_contact(x, model, impulse, landing)


def _advance(x: np.ndarray, voltage: np.ndarray, p: np.ndarray, forces: np.ndarray, t: float,
             dt: float, steps: int, model: int, ground: bool, impulse: np.ndarray) -> None:
    # Not named `sched`: numba's parallel lowering reserves that name.
    for i in prange(x.shape[0]):
        advance_vehicle(x[i], voltage[i], p[i], forces, t, dt, steps, model, ground,
                        impulse[i], np.empty((5, STATE_SIZE)))


_advance_serial, _advance_parallel = serial_and_parallel(_advance)
#: Batches at least this large run on all cores.
PARALLEL_FROM = 64


@inlined
def observe_vehicle(x: np.ndarray, model: int, pos: np.ndarray, vel: np.ndarray,
                    euler: np.ndarray, rates: np.ndarray) -> None:
    """One vehicle's true state as a controller sees it, into four 3-vectors."""
    pos[:] = x[POS:POS + 3]
    vel[:] = x[VEL:VEL + 3]
    if model == PAPER:
        euler[:] = x[ATT:ATT + 3]
        rates[:] = x[RATE:RATE + 3]
        return
    roll, pitch, yaw = euler_from_quat(x[ATT], x[ATT + 1], x[ATT + 2], x[ATT + 3])
    euler[0], euler[1], euler[2] = roll, pitch, yaw
    rates[0], rates[1], rates[2] = euler_rates_from_body(roll, pitch, x[RATE], x[RATE + 1],
                                                         x[RATE + 2])


def _observe(x: np.ndarray, model: int, pos: np.ndarray, vel: np.ndarray, euler: np.ndarray,
             rates: np.ndarray) -> None:
    for i in prange(x.shape[0]):
        observe_vehicle(x[i], model, pos[i], vel[i], euler[i], rates[i])


_observe_serial, _observe_parallel = serial_and_parallel(_observe)


@dataclass(frozen=True)
class PropulsionFault:
    """From ``t_s`` on, the propulsion as it is then (the healthy airframe's, changed by this
    fault alone): each rotor's lift and drag torque as a fraction of a healthy one's (a worn
    motor, a chipped propeller), and the highest voltage the battery still gives."""

    t_s: float = spec(low=0.0, high=1e5, unit='s')
    rotor_efficiency: tuple[float, ...] = spec((1.0, 1.0, 1.0, 1.0), low=0.0, high=1.0,
                                               length=4)
    #: None: the airframe's ``voltage_max_v``.
    voltage_max_v: float | None = spec(None, low=0.0, high=1000.0, unit='V')


@dataclass
class Plant:
    """A batch of N vehicles with their own true parameters, sharing one disturbance schedule."""

    #: 'rigid_body' (default) or 'paper' (eq. (1), errata item 10).
    model: str
    #: (N, params.SIZE) true parameters, from :func:`quad_sim.params.pack`.
    params: np.ndarray
    #: (K, 6) disturbance schedule, from :func:`quad_sim.disturbance.schedule`.
    disturbances: np.ndarray
    #: RK4 step, s.
    step_s: float = 1e-3
    #: Whether the vehicle rests on z = 0.
    ground_contact: bool = True
    #: Propulsion faults, applied to ``params`` at their times.
    faults: tuple[PropulsionFault, ...] = ()
    _healthy: np.ndarray = field(init=False, repr=False)
    _pending: list[PropulsionFault] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._healthy = self.params.copy()
        self._pending = sorted(self.faults, key=lambda f: f.t_s)
        #: (N, 3) world velocity the ground has taken away that the IMU has not felt yet, m/s
        #: (:class:`quad_sim.sensors.SensorSuite` spreads it over the landing gear's give).
        self.ground_impulse = np.zeros((self.params.shape[0], 3))

    def initial_state(self, position: np.ndarray, velocity: np.ndarray | None = None,
                      yaw: float = 0.0, hovering: bool = False) -> np.ndarray:
        """(N, 17) level state; rotors stopped, or spinning at each vehicle's hover speed."""
        x = np.zeros((self.params.shape[0], STATE_SIZE))
        x[:, POS:POS + 3] = position
        if velocity is not None:
            x[:, VEL:VEL + 3] = velocity
        if MODELS[self.model] == RIGID_BODY:
            x[:, ATT:ATT + 4] = quat_from_euler(0.0, 0.0, yaw)
        else:
            x[:, ATT + 2] = yaw
        if hovering:
            weight = self.params[:, prm.MASS] * self.params[:, prm.GRAVITY]
            x[:, ROTOR:] = np.sqrt(weight / 4.0 / self.params[:, prm.KF])[:, None]
        return x

    def advance(self, x: np.ndarray, voltage: np.ndarray, t: float, steps: int) -> None:
        """Integrate ``steps`` RK4 steps from time t, in place, holding the motor voltages; a
        propulsion fault takes effect at the first step from its time on."""
        while self._pending and steps > 0:
            due = max(0, math.ceil((self._pending[0].t_s - t) / self.step_s - 1e-6))
            if due >= steps:
                break
            self._integrate(x, voltage, t, due)
            t, steps = t + due * self.step_s, steps - due
            self._apply(self._pending.pop(0))
        self._integrate(x, voltage, t, steps)

    def _apply(self, fault: PropulsionFault) -> None:
        self.params[:] = self._healthy
        for rotor, efficiency in enumerate(fault.rotor_efficiency):
            self.params[:, prm.MIXER + rotor:prm.MIXER + 16:4] *= efficiency  # its mixer column
        if fault.voltage_max_v is not None:
            self.params[:, prm.VMAX] = fault.voltage_max_v

    def _integrate(self, x: np.ndarray, voltage: np.ndarray, t: float, steps: int) -> None:
        run = _advance_parallel if x.shape[0] >= PARALLEL_FROM else _advance_serial
        run(x, np.ascontiguousarray(voltage, dtype=float), self.params, self.disturbances, t,
            self.step_s, steps, MODELS[self.model], self.ground_contact, self.ground_impulse)

    def observe(self, x: np.ndarray) -> VehicleState:
        """The true state as a controller sees it (Euler angles and Euler rates)."""
        out = np.empty((x.shape[0], 12))
        pos, vel, euler, rates = out[:, 0:3], out[:, 3:6], out[:, 6:9], out[:, 9:12]
        run = _observe_parallel if x.shape[0] >= PARALLEL_FROM else _observe_serial
        run(x, MODELS[self.model], pos, vel, euler, rates)
        return VehicleState(pos, vel, euler, rates)
