"""The rigid-body plant against an independent multibody engine, MuJoCo (errata item 10).

The paper checked its Simulink model against Universal Mechanism; this checks the ``rigid_body``
plant against MuJoCo the same way. MuJoCo gets a free body with the same mass and diagonal
inertia, gravity (0, 0, −g), no contacts and its own RK4 integrator at the plant's step. Both are
driven by the same body wrench (F, τ1, τ2, τ3), held constant over each step:

- in MuJoCo, four motors on a site at the body origin push along body z and twist about body
  x, y, z. MuJoCo re-evaluates them in the current body frame at every RK4 stage;
- in the plant, the rotor speeds are set before each step to √(f_i/k_f), with the lifts f_i from
  the inverse of the mixer (2), and the voltages to Ω_i/KV, so that the motor lag's derivative
  is zero and the rotors deliver exactly that wrench at every stage.

The linear drag −k_i v_i of the plant's eq. (1a)–(1c) is applied to MuJoCo through its passive
force callback, so that it too is evaluated at every RK4 stage. The wrench itself comes from an
attitude PD law on the plant's state, only to keep the flight aggressive yet bounded: roll and
pitch swing through ±30–45° while the yaw spins (two turns in 10 s for the small vehicle) and
the vehicle travels over 100 m. MuJoCo receives the same numbers open loop, so nothing pulls
its trajectory back to the plant's.

Tolerances. Both sides integrate the same ODE with RK4 at the same step; they differ only in how
the attitude is stepped (the plant integrates the quaternion's components and renormalises,
MuJoCo steps it on the unit sphere with the stages' averaged body rate) and in rounding. Over
10 s, with ~140 m travelled, that was measured at ~1e-12 m, ~1e-13 (quaternion) and ~1e-13 rad/s.
The bounds, 1e-6 m, 1e-8 and 1e-8 rad/s, leave four orders of margin for other platforms' maths
libraries and stage orderings, and lie well below what a modelling slip gives: leaving the drag
out (~1 m in 3 s), holding it over a step instead of evaluating it per stage (~6e-4 m), or
swapping the roll and pitch axes (~20 m). The last tests show each of them failing the check.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
import pytest

from quad_core.airframe import Airframe, Propulsion, load_airframe
from quad_core.rotation import euler_from_quat, euler_rates_from_body, wrap_angle
from quad_sim.params import pack
from quad_sim.plant import ATT, POS, RATE, ROTOR, Plant, rotor_wrench

STEP = 1e-3
DURATION = 10.0
POSITION_TOL = 1e-6
QUAT_TOL = 1e-8
RATE_TOL = 1e-8

#: A realistic small vehicle: Section 4's mass and arm, a Pelican-like inertia and propeller.
SMALL = Airframe(
    name='small', mass_kg=1.63, inertia_kg_m2=(0.02, 0.02, 0.04), drag_n_s_m=(0.1, 0.1, 0.1),
    arm_m=0.225, torque_coefficient_m=0.018,
    propulsion=Propulsion(thrust_coefficient=1e-5, kv_rad_s_per_v=75.5, time_constant_s=0.02,
                          voltage_max_v=11.1))


@dataclass(frozen=True)
class Manoeuvre:
    """Desired roll φ = A_φ sin(w_φ t), pitch θ = A_θ sin(w_θ t + 0.5), a yaw spin-up to r, and
    the PD gains (per unit inertia) that make the plant follow them."""

    roll_rad: float
    roll_w: float
    pitch_rad: float
    pitch_w: float
    yaw_rate: float
    yaw_rise_s: float
    kp: float
    kd: float

    def desired(self, t: float) -> tuple:
        """(φ, θ, ψ) and their rates at t."""
        rise = self.yaw_rise_s
        return (self.roll_rad * math.sin(self.roll_w * t),
                self.pitch_rad * math.sin(self.pitch_w * t + 0.5),
                self.yaw_rate * (t - rise * (1.0 - math.exp(-t / rise))),
                self.roll_rad * self.roll_w * math.cos(self.roll_w * t),
                self.pitch_rad * self.pitch_w * math.cos(self.pitch_w * t + 0.5),
                self.yaw_rate * (1.0 - math.exp(-t / rise)))


FAST = Manoeuvre(roll_rad=0.7, roll_w=1.3, pitch_rad=0.6, pitch_w=0.9, yaw_rate=1.5,
                 yaw_rise_s=1.0, kp=30.0, kd=10.0)
#: Table 1's inertia is 60x larger, its rotors only a little stronger: a slower manoeuvre.
SLOW = Manoeuvre(roll_rad=0.6, roll_w=0.5, pitch_rad=0.5, pitch_w=0.4, yaw_rate=0.3,
                 yaw_rise_s=3.0, kp=2.0, kd=3.0)


def pd_wrench(airframe: Airframe, manoeuvre: Manoeuvre) -> Callable:
    """(F, τ1, τ2, τ3) from the plant's state: PD on the Euler angles, thrust near the weight."""
    ix, iy, iz = airframe.inertia_kg_m2
    weight = airframe.mass_kg * airframe.gravity_m_s2

    def wrench(t: float, x: np.ndarray) -> np.ndarray:
        roll, pitch, yaw = euler_from_quat(x[ATT], x[ATT + 1], x[ATT + 2], x[ATT + 3])
        rates = euler_rates_from_body(roll, pitch, x[RATE], x[RATE + 1], x[RATE + 2])
        d = manoeuvre.desired(t)
        errors = (d[0] - roll, d[1] - pitch, wrap_angle(d[2] - yaw))
        acc = [manoeuvre.kp * e + manoeuvre.kd * (d[3 + a] - rates[a])
               for a, e in enumerate(errors)]
        thrust = weight * (1.0 + 0.15 * math.sin(0.7 * t))
        return np.array([thrust, iy * acc[1], ix * acc[0], iz * acc[2]])

    return wrench


def mjcf(airframe: Airframe, step: float, torque_axes: tuple = (1, 0, 2)) -> str:
    """A free body like the airframe; motors 0–3 apply F along body z and τ1, τ2, τ3.

    ``torque_axes`` are the body axes (x 0, y 1, z 2) of τ1, τ2, τ3: (1, 0, 2) is right, since τ1
    pitches about y and τ2 rolls about x.
    """
    ix, iy, iz = airframe.inertia_kg_m2
    gears = ['0 0 1 0 0 0']
    for axis in torque_axes:
        gear = ['0'] * 6
        gear[3 + axis] = '1'
        gears.append(' '.join(gear))
    motors = '\n'.join(f'<motor site="origin" gear="{g}"/>' for g in gears)
    return f'''
<mujoco model="quadrotor">
  <option timestep="{step!r}" integrator="RK4" gravity="0 0 {-airframe.gravity_m_s2!r}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="vehicle">
      <freejoint/>
      <inertial pos="0 0 0" mass="{airframe.mass_kg!r}" diaginertia="{ix!r} {iy!r} {iz!r}"/>
      <site name="origin"/>
    </body>
  </worldbody>
  <actuator>
    {motors}
  </actuator>
</mujoco>'''


@pytest.fixture
def passive():
    """Installs a MuJoCo passive-force callback; restores the previous one afterwards."""
    previous = mujoco.get_mjcb_passive()
    yield mujoco.set_mjcb_passive
    mujoco.set_mjcb_passive(previous)


@dataclass
class Run:
    """Both trajectories, one row per step, and what the inputs did."""

    plant: np.ndarray
    mj_pos: np.ndarray
    mj_quat: np.ndarray
    mj_rate: np.ndarray
    euler: np.ndarray
    lifts: tuple
    rotor_drift: float

    def errors(self) -> tuple:
        """Max position (m), quaternion (up to sign) and body-rate (rad/s) differences."""
        pos = np.abs(self.mj_pos - self.plant[:, POS:POS + 3]).max()
        q = self.plant[:, ATT:ATT + 4]
        quat = np.minimum(np.abs(self.mj_quat - q).max(axis=1),
                          np.abs(self.mj_quat + q).max(axis=1)).max()
        rate = np.abs(self.mj_rate - self.plant[:, RATE:RATE + 3]).max()
        return pos, quat, rate


def fly(airframe: Airframe, manoeuvre: Manoeuvre, set_passive: Callable, duration: float,
        drag: str = 'per_stage', torque_axes: tuple = (1, 0, 2)) -> Run:
    """Fly the plant and MuJoCo side by side.

    ``drag``: 'per_stage' (the passive callback), 'per_step' (a world force frozen over each
    step: wrong), or 'none' (wrong).
    """
    set_passive(None)  # a passive callback left installed makes MuJoCo's model compiler fail
    params = pack([airframe])
    plant = Plant('rigid_body', params, np.zeros((0, 6)), step_s=STEP, ground_contact=False)
    model = mujoco.MjModel.from_xml_string(mjcf(airframe, STEP, torque_axes))
    data = mujoco.MjData(model)
    k = np.array(airframe.drag_n_s_m)

    def drag_force(m, d):
        # Free joint: qvel[:3] is the world-frame linear velocity, so −k_i v_i, per world axis,
        # is the generalised force on those dofs (the body origin is its centre of mass).
        d.qfrc_passive[:3] -= k * d.qvel[:3]

    set_passive(drag_force if drag == 'per_stage' else None)

    x = plant.initial_state(np.zeros(3))
    data.qpos[3:7] = x[0, ATT:ATT + 4]
    mujoco.mj_forward(model, data)
    alloc = np.linalg.inv(airframe.mixer)
    prop = airframe.propulsion
    command = pd_wrench(airframe, manoeuvre)
    n = round(duration / STEP)
    states = np.empty((n + 1, x.shape[1]))
    mj_pos, mj_quat, mj_rate, euler = (np.empty((n + 1, s)) for s in (3, 4, 3, 3))
    lift_min, lift_max, rotor_drift = np.inf, -np.inf, 0.0

    def record(i: int) -> None:
        states[i] = x[0]
        mj_pos[i], mj_quat[i], mj_rate[i] = data.qpos[:3], data.qpos[3:7], data.qvel[3:6]
        euler[i] = euler_from_quat(*x[0, ATT:ATT + 4])

    record(0)
    for i in range(n):
        t = i * STEP
        lifts = alloc @ command(t, x[0])
        lift_min, lift_max = min(lift_min, lifts.min()), max(lift_max, lifts.max())
        speeds = np.sqrt(lifts / prop.thrust_coefficient)
        voltage = speeds / prop.kv_rad_s_per_v
        assert np.all(lifts > 0) and np.all(voltage <= prop.voltage_max_v)
        x[0, ROTOR:] = speeds
        # The plant's own wrench from those speeds, so both sides get the very same numbers.
        thrust, tau1, tau2, tau3 = rotor_wrench(x[0], params[0])
        data.ctrl[:] = thrust, tau1, tau2, tau3
        if drag == 'per_step':
            data.xfrc_applied[1, :3] = -k * data.qvel[:3]
        plant.advance(x, voltage[None], t, 1)
        mujoco.mj_step(model, data)
        rotor_drift = max(rotor_drift, np.abs(x[0, ROTOR:] / speeds - 1.0).max())
        record(i + 1)
    return Run(states, mj_pos, mj_quat, mj_rate, euler, (lift_min, lift_max), rotor_drift)


def test_free_joint_velocity_convention():
    """MuJoCo's free joint: qvel[:3] is linear velocity in the world frame, qvel[3:] the angular
    velocity in the body frame (so it compares with the plant's (p, q, r) directly)."""
    model = mujoco.MjModel.from_xml_string(mjcf(SMALL, STEP).replace(
        f'gravity="0 0 {-SMALL.gravity_m_s2!r}"', 'gravity="0 0 0"'))
    data = mujoco.MjData(model)
    data.qpos[3:7] = math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)  # yawed 90°
    data.qvel[:] = 1.0, 0.0, 0.0, 1.0, 0.0, 0.0
    mujoco.mj_step(model, data)
    # It moved along world x, although the body's x axis points along world y.
    np.testing.assert_allclose(data.qpos[:3], [STEP, 0.0, 0.0], atol=1e-15)
    world = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, 1, world, 0)
    # Angular velocity about body x is about world y: (rot, lin) = (0, 1, 0, 1, 0, 0).
    np.testing.assert_allclose(world, [0, 1, 0, 1, 0, 0], atol=1e-6)


def test_passive_callback_runs_at_every_rk4_stage(passive):
    """The drag callback is evaluated 4 times per RK4 step (and once more to start a run)."""
    model = mujoco.MjModel.from_xml_string(mjcf(SMALL, STEP))
    data = mujoco.MjData(model)
    calls = []
    passive(lambda m, d: calls.append(d.time))
    for _ in range(5):
        mujoco.mj_step(model, data)
    assert len(calls) == 4 * 5
    np.testing.assert_allclose(calls[:4], [0.0, STEP / 2, STEP / 2, STEP], atol=1e-15)


@pytest.mark.parametrize('name', ['small', 'paper_table1'])
def test_rigid_body_plant_matches_mujoco(passive, name):
    """10 s of aggressive flight: positions within 1e-6 m, attitude and rates within 1e-8."""
    airframe, manoeuvre = (SMALL, FAST) if name == 'small' else (
        load_airframe('paper_table1'), SLOW)
    run = fly(airframe, manoeuvre, passive, DURATION)
    pos_err, quat_err, rate_err = run.errors()
    print(f'{name}: max |Δpos| {pos_err:.2e} m, |Δq| {quat_err:.2e}, |Δω| {rate_err:.2e} rad/s, '
          f'lifts {run.lifts[0]:.2f}–{run.lifts[1]:.2f} N')
    assert pos_err < POSITION_TOL
    assert quat_err < QUAT_TOL
    assert rate_err < RATE_TOL
    # The lag was irrelevant: the rotors stayed at the speeds set before each step.
    assert run.rotor_drift < 1e-12
    # Non-trivial agreement: large tilts, several yaw turns, metres travelled.
    tilt = np.degrees(np.abs(run.euler[:, :2]).max(axis=0))
    assert np.all(tilt > 25.0) and np.all(tilt < 60.0), tilt
    turns = np.abs(np.unwrap(run.euler[:, 2])[-1]) / (2 * math.pi)
    assert turns > (2.0 if name == 'small' else 0.3), turns
    travel = np.linalg.norm(run.plant[:, :3] - run.plant[0, :3], axis=1).max()
    assert travel > 3.0, travel


CHECK_S = 3.0


@pytest.mark.parametrize('variant', ['no_drag', 'drag_per_step', 'roll_pitch_swapped'])
def test_crosscheck_catches_modelling_errors(passive, variant):
    """The check can fail: each of these modelling slips breaks the 1e-6 m agreement."""
    options = {'no_drag': {'drag': 'none'}, 'drag_per_step': {'drag': 'per_step'},
               'roll_pitch_swapped': {'torque_axes': (0, 1, 2)}}[variant]
    run = fly(SMALL, FAST, passive, CHECK_S, **options)
    pos_err = run.errors()[0]
    print(f'{variant}: max |Δpos| {pos_err:.2e} m over {CHECK_S:g} s')
    assert pos_err > 100 * POSITION_TOL
