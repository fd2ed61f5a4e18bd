"""The plants of errata item 10: equilibria, analytic solutions, ground, motors, disturbances,
the mixer's moments (errata item 1) and batching."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_core.airframe import Airframe, Propulsion
from quad_core.rotation import quat_from_euler
from quad_sim.disturbance import ConstantForce, Impulse, schedule
from quad_sim.params import pack
from quad_sim.plant import ATT, PARALLEL_FROM, POS, RATE, ROTOR, VEL, Plant, rotor_wrench

STEP = 1e-3
MODELS = ('rigid_body', 'paper')
NO_DISTURBANCE = np.zeros((0, 6))

#: A realistic small vehicle (Section 4's mass and arm; Pelican-like inertia and propeller).
SMALL = Airframe(
    name='small', mass_kg=1.63, inertia_kg_m2=(0.02, 0.02, 0.04), drag_n_s_m=(0.1, 0.1, 0.1),
    arm_m=0.225, torque_coefficient_m=0.018,
    propulsion=Propulsion(thrust_coefficient=1e-5, kv_rad_s_per_v=75.5, time_constant_s=0.02,
                          voltage_max_v=11.1))
NO_DRAG = SMALL.scaled(drag=0.0)
PROP = SMALL.propulsion
KV, TAU, VMAX, KF = (PROP.kv_rad_s_per_v, PROP.time_constant_s, PROP.voltage_max_v,
                     PROP.thrust_coefficient)


def make(model: str, airframe: Airframe = SMALL, disturbances=NO_DISTURBANCE,
         ground: bool = True) -> Plant:
    return Plant(model, pack([airframe]), disturbances, step_s=STEP, ground_contact=ground)


def holding(x: np.ndarray) -> np.ndarray:
    """The voltages whose steady rotor speed is the current one: the lag derivative is zero."""
    return x[:, ROTOR:] / KV


def hover_speed(airframe: Airframe = SMALL) -> float:
    return math.sqrt(airframe.mass_kg * airframe.gravity_m_s2 / 4 / KF)


# --- Equilibrium and analytic solutions ---------------------------------------------------------

@pytest.mark.parametrize('model', MODELS)
def test_hover_is_an_equilibrium(model):
    """Rotors at the hover speed, fed the hover voltage: stays put to 1e-9 over 5 s."""
    plant = make(model)
    start = np.array([1.0, -2.0, 3.0])
    x = plant.initial_state(start, yaw=0.7, hovering=True)
    np.testing.assert_allclose(x[0, ROTOR:], hover_speed(), rtol=1e-15)
    x0 = x.copy()
    plant.advance(x, holding(x), 0.0, 5000)
    np.testing.assert_allclose(x[0, POS:POS + 3], start, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x, x0, rtol=0, atol=1e-9)
    seen = plant.observe(x)
    np.testing.assert_allclose(seen.euler[0], [0.0, 0.0, 0.7], atol=1e-12)


@pytest.mark.parametrize('model', MODELS)
def test_free_fall_without_drag(model):
    """Rotors stopped, 0 V, no drag: z = z0 − g t²/2 (RK4 is exact on it) to 1e-9."""
    plant = make(model, NO_DRAG, ground=False)
    x = plant.initial_state(np.array([0.0, 0.0, 100.0]), velocity=np.array([0.5, -0.3, 0.0]))
    g = NO_DRAG.gravity_m_s2
    for k in range(1, 4):
        plant.advance(x, np.zeros((1, 4)), (k - 1) * 1.0, 1000)
        t = float(k)
        np.testing.assert_allclose(x[0, POS:POS + 3], [0.5 * t, -0.3 * t, 100.0 - g * t * t / 2],
                                   rtol=0, atol=1e-9)
        np.testing.assert_allclose(x[0, VEL:VEL + 3], [0.5, -0.3, -g * t], rtol=0, atol=1e-9)
    assert np.all(x[0, ROTOR:] == 0.0)


@pytest.mark.parametrize('model', MODELS)
def test_free_fall_with_linear_drag(model):
    """m v̇ = −m g − k v: v = v∞ + (v0 − v∞) e^(−kt/m), v∞ = (0, 0, −mg/k), per axis."""
    airframe = SMALL.scaled(drag=5.0)  # k/m ≈ 0.3/s: the exponential is well visible in 3 s
    plant = make(model, airframe, ground=False)
    v0 = np.array([2.0, -1.0, 1.5])
    x = plant.initial_state(np.array([0.0, 0.0, 100.0]), velocity=v0)
    m, g = airframe.mass_kg, airframe.gravity_m_s2
    k = np.array(airframe.drag_n_s_m)
    v_inf = np.array([0.0, 0.0, -m * g / k[2]])
    t = 3.0
    plant.advance(x, np.zeros((1, 4)), 0.0, round(t / STEP))
    decay = np.exp(-k * t / m)
    velocity = v_inf + (v0 - v_inf) * decay
    position = np.array([0.0, 0.0, 100.0]) + v_inf * t + (v0 - v_inf) * m / k * (1 - decay)
    assert np.abs(x[0, VEL + 2]) > 0.5 * g * t  # drag matters: far from the drag-free 29 m/s
    np.testing.assert_allclose(x[0, VEL:VEL + 3], velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x[0, POS:POS + 3], position, rtol=0, atol=1e-9)


# --- Ground contact -----------------------------------------------------------------------------

@pytest.mark.parametrize('model', MODELS)
def test_rests_on_the_ground(model):
    """At rest on z = 0 with rotors stopped: never below the ground, never moving."""
    plant = make(model)
    x = plant.initial_state(np.array([1.0, 2.0, 0.0]), yaw=-1.2)
    x0 = x.copy()
    for k in range(200):
        plant.advance(x, np.zeros((1, 4)), k * 0.01, 10)
        assert x[0, POS + 2] == 0.0
    # Unmoved; the attitude only picks up rounding from re-levelling the quaternion.
    np.testing.assert_allclose(x, x0, rtol=0, atol=1e-15)


@pytest.mark.parametrize('model', MODELS)
def test_dropped_vehicle_lands_level_with_its_yaw(model):
    """Dropped tilted from 1 m: ends at z = 0, at rest, level, with the yaw it fell with."""
    plant = make(model)
    x = plant.initial_state(np.array([0.0, 0.0, 1.0]))
    roll, pitch, yaw = 0.2, -0.15, 0.8
    if model == 'rigid_body':
        x[0, ATT:ATT + 4] = quat_from_euler(roll, pitch, yaw)
    else:
        x[0, ATT:ATT + 3] = roll, pitch, yaw
    lowest = np.inf
    for k in range(100):
        plant.advance(x, np.zeros((1, 4)), k * 0.01, 10)
        lowest = min(lowest, x[0, POS + 2])
    assert lowest == 0.0
    np.testing.assert_array_equal(x[0, VEL:VEL + 3], 0.0)
    np.testing.assert_array_equal(x[0, RATE:RATE + 3], 0.0)
    seen = plant.observe(x)
    assert seen.position[0, 2] == 0.0
    np.testing.assert_allclose(seen.euler[0], [0.0, 0.0, yaw], atol=1e-12)


@pytest.mark.parametrize('model', MODELS)
def test_takes_off_only_when_thrust_exceeds_weight(model):
    """From the ground, 0.95 × weight stays down; 1.2 × weight climbs at about 0.2 g."""
    for ratio, climbs in ((0.95, False), (1.2, True)):
        plant = make(model, NO_DRAG)
        x = plant.initial_state(np.zeros(3))
        voltage = np.full((1, 4), hover_speed(NO_DRAG) * math.sqrt(ratio) / KV)
        plant.advance(x, voltage, 0.0, 1000)
        if not climbs:
            assert x[0, POS + 2] == 0.0
            continue
        # z = a t²/2 with a = 0.2 g, less the spin-up: the thrust passes the weight only after
        # τ ln(1/(1 − √(1/1.2))) ≈ 2.4 τ, and reaches a about 2 τ later.
        a = (ratio - 1.0) * NO_DRAG.gravity_m_s2
        assert a * (1.0 - 5 * TAU) ** 2 / 2 < x[0, POS + 2] < a * (1.0 - 2 * TAU) ** 2 / 2
        assert x[0, VEL + 2] > 0.9 * a


# --- Motors -------------------------------------------------------------------------------------

@pytest.mark.parametrize('model', MODELS)
def test_motor_lag_time_constant(model):
    """Ω approaches KV·V first order: 63.2 % after one τ, 95.0 % after three (to RK4's
    truncation error at h = τ/20, ~5e-8)."""
    plant = make(model, ground=False)
    x = plant.initial_state(np.array([0.0, 0.0, 50.0]))
    volts = np.array([[3.0, 4.0, 5.0, 6.0]])
    steps_per_tau = round(TAU / STEP)
    for k, share in ((1, 1 - math.exp(-1)), (3, 1 - math.exp(-3))):
        plant.advance(x, volts, 0.0, steps_per_tau if k == 1 else 2 * steps_per_tau)
        np.testing.assert_allclose(x[0, ROTOR:], KV * volts[0] * share, rtol=1e-7)
    assert abs((1 - math.exp(-1)) - 0.632) < 1e-3


@pytest.mark.parametrize('model', MODELS)
def test_voltage_limiter_inside_the_plant(model):
    """Voltages above V_max drive the rotors to KV·V_max, and below 0 to rest (not backwards)."""
    plant = make(model, ground=False)
    x = plant.initial_state(np.array([0.0, 0.0, 50.0]))
    x[0, ROTOR:] = 0.0, 0.0, 500.0, 500.0
    volts = np.array([[20.0, VMAX, -5.0, 0.0]])
    steps = round(TAU / STEP)
    plant.advance(x, volts, 0.0, steps)
    # After one τ: the same speeds as at V_max, and the same decay as at 0 V.
    top = KV * VMAX * (1 - math.exp(-1))
    np.testing.assert_allclose(x[0, ROTOR:], [top, top, 500 * math.exp(-1), 500 * math.exp(-1)],
                               rtol=1e-7)
    plant.advance(x, volts, TAU, 30 * steps)
    np.testing.assert_allclose(x[0, ROTOR:2 + ROTOR], KV * VMAX, rtol=1e-9)
    assert np.all(x[0, ROTOR + 2:] >= 0.0) and np.all(x[0, ROTOR + 2:] < 1e-9)


# --- Disturbances -------------------------------------------------------------------------------

@pytest.mark.parametrize('model', MODELS)
@pytest.mark.parametrize('axis', ['x', 'y', 'z'])
def test_impulse_changes_momentum_by_its_integral(model, axis):
    """A half-sine pulse of peak P and width w on a hovering vehicle: Δ(m v) = 2 P w / π."""
    peak, width, t0 = 4.7, 0.1, 0.5
    plant = make(model, NO_DRAG, schedule([Impulse(t_s=t0, axis=axis, peak_n=peak,
                                                   width_s=width)]))
    x = plant.initial_state(np.array([0.0, 0.0, 5.0]), hovering=True)
    volts = holding(x)
    plant.advance(x, volts, 0.0, round(t0 / STEP))
    np.testing.assert_allclose(x[0, VEL:VEL + 3], 0.0, atol=1e-12)  # nothing before t0
    plant.advance(x, volts, t0, round(1.0 / STEP))
    expected = np.zeros(3)
    expected['xyz'.index(axis)] = 2 * peak * width / math.pi / NO_DRAG.mass_kg
    np.testing.assert_allclose(x[0, VEL:VEL + 3], expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize('model', MODELS)
def test_constant_force_gives_constant_acceleration(model):
    """A constant world force F from t = 0: v = F t/m and p = p0 + F t²/(2m), to 1e-9."""
    force = np.array([1.0, -2.0, 0.5])
    plant = make(model, NO_DRAG, schedule([ConstantForce(force_n=tuple(force))]))
    start = np.array([0.0, 0.0, 5.0])
    x = plant.initial_state(start, hovering=True)
    volts = holding(x)
    acc = force / NO_DRAG.mass_kg
    for k in range(1, 4):
        plant.advance(x, volts, (k - 1) * 0.5, 500)
        t = 0.5 * k
        np.testing.assert_allclose(x[0, VEL:VEL + 3], acc * t, rtol=0, atol=1e-9)
        np.testing.assert_allclose(x[0, POS:POS + 3], start + acc * t ** 2 / 2, rtol=0,
                                   atol=1e-9)


@pytest.mark.parametrize('model', MODELS)
def test_constant_force_switched_on_later(model):
    """From t_s = 0.2 s on: nothing before, then a constant acceleration F/m.

    The force is a step in time. RK4 evaluates its last stage of the step that ends at t_s at
    t_s itself, where the force is already on, so that step picks up F·h/6 of spurious impulse:
    v = F/m (t − t_s + h/6) afterwards. This pins that (inherent, O(h)) onset behaviour.
    """
    force, t_s = np.array([1.0, -2.0, 0.5]), 0.2
    plant = make(model, NO_DRAG, schedule([ConstantForce(force_n=tuple(force), t_s=t_s)]))
    x = plant.initial_state(np.array([0.0, 0.0, 5.0]), hovering=True)
    volts = holding(x)
    acc = force / NO_DRAG.mass_kg
    plant.advance(x, volts, 0.0, 199)
    np.testing.assert_array_equal(x[0, VEL:VEL + 3], 0.0)
    plant.advance(x, volts, 0.199, 1)
    np.testing.assert_allclose(x[0, VEL:VEL + 3], acc * STEP / 6, rtol=1e-9)
    v_on = x[0, VEL:VEL + 3].copy()
    plant.advance(x, volts, t_s, 1000)
    np.testing.assert_allclose(x[0, VEL:VEL + 3] - v_on, acc * 1.0, rtol=0, atol=1e-9)


# --- The mixer's moments (errata item 1) --------------------------------------------------------

def spun(model: str, lifts: tuple, seconds: float = 0.3) -> tuple:
    """A level vehicle with its rotors held at the given lifts: (wrench, state, observed)."""
    plant = make(model, ground=False)
    x = plant.initial_state(np.array([0.0, 0.0, 50.0]))
    x[0, ROTOR:] = np.sqrt(np.asarray(lifts) / KF)
    wrench = rotor_wrench(x[0], plant.params[0])
    plant.advance(x, holding(x), 0.0, round(seconds / STEP))
    return wrench, x[0], plant.observe(x)


def body_axes(q: np.ndarray) -> tuple:
    """World z components of the body x (nose) and y (left) axes of quaternion q."""
    w, x, y, z = q
    return 2 * (x * z - w * y), 2 * (y * z + w * x)


HOVER_LIFT = SMALL.mass_kg * SMALL.gravity_m_s2 / 4
L, C_TAU = SMALL.arm_m, SMALL.torque_coefficient_m


@pytest.mark.parametrize('model', MODELS)
def test_rotor_1_lifting_more_pitches_nose_up(model):
    """τ1 = l(f2 − f1) about body y: rotor 1 at (+l, 0) lifting more raises the nose (θ < 0)."""
    f = (HOVER_LIFT + 0.2, HOVER_LIFT - 0.2, HOVER_LIFT, HOVER_LIFT)
    (_, tau1, tau2, tau3), x, seen = spun(model, f)
    assert tau1 == pytest.approx(L * (f[1] - f[0]), rel=1e-9) and tau1 < 0
    assert tau2 == 0.0 and tau3 == pytest.approx(0.0, abs=1e-15)
    assert seen.euler[0, 1] < -0.05 and abs(seen.euler[0, 0]) < 1e-9
    if model == 'rigid_body':
        assert x[RATE + 1] < 0 and body_axes(x[ATT:ATT + 4])[0] > 0  # the nose points up


@pytest.mark.parametrize('model', MODELS)
def test_rotor_4_lifting_more_rolls_left_side_up(model):
    """τ2 = l(f4 − f3) about body x: rotor 4 at (0, +l) lifting more raises the left (φ > 0)."""
    f = (HOVER_LIFT, HOVER_LIFT, HOVER_LIFT - 0.2, HOVER_LIFT + 0.2)
    (_, tau1, tau2, tau3), x, seen = spun(model, f)
    assert tau2 == pytest.approx(L * (f[3] - f[2]), rel=1e-9) and tau2 > 0
    assert tau1 == 0.0 and tau3 == pytest.approx(0.0, abs=1e-15)
    assert seen.euler[0, 0] > 0.05 and abs(seen.euler[0, 1]) < 1e-9
    if model == 'rigid_body':
        assert x[RATE] > 0 and body_axes(x[ATT:ATT + 4])[1] > 0  # the left side points up


@pytest.mark.parametrize('model', MODELS)
def test_counter_clockwise_rotors_yaw_the_body_clockwise(model):
    """τ3 = cτ(−f1 − f2 + f3 + f4): rotors 1, 2 spin counter-clockwise, so their drag turns the
    body clockwise seen from above when they lift more (ψ decreases), with no roll or pitch."""
    f = (HOVER_LIFT + 0.5, HOVER_LIFT + 0.5, HOVER_LIFT - 0.5, HOVER_LIFT - 0.5)
    (thrust, tau1, tau2, tau3), x, seen = spun(model, f)
    assert tau3 == pytest.approx(C_TAU * (-f[0] - f[1] + f[2] + f[3]), rel=1e-9) and tau3 < 0
    assert thrust == pytest.approx(sum(f), rel=1e-12) and tau1 == 0.0 and tau2 == 0.0
    assert seen.euler[0, 2] < 0
    # No roll or pitch, so ṙ = τ3/Iz exactly: ψ = τ3 t²/(2 Iz).
    assert seen.euler[0, 2] == pytest.approx(tau3 * 0.3 ** 2 / 2 / SMALL.inertia_kg_m2[2],
                                             rel=1e-9)
    np.testing.assert_allclose(seen.euler[0, :2], 0.0, atol=1e-12)
    if model == 'rigid_body':
        assert x[RATE + 2] < 0


# --- Batching -----------------------------------------------------------------------------------

@pytest.mark.parametrize('model', MODELS)
@pytest.mark.parametrize('n', [5, PARALLEL_FROM + 6])
def test_batch_matches_each_vehicle_alone(model, n):
    """N vehicles of different masses in one Plant advance as each does alone, for both the
    serial (N < PARALLEL_FROM) and the parallel kernel, ground contact and disturbances on."""
    rng = np.random.default_rng(n)
    airframes = [SMALL.scaled(mass=m, inertia=i, drag=d)
                 for m, i, d in rng.uniform([0.8, 0.7, 0.0], [1.3, 1.5, 2.0], size=(n, 3))]
    params = pack(airframes)
    sched = schedule([Impulse(t_s=0.1, axis='x', peak_n=3.0, width_s=0.2),
                      ConstantForce(force_n=(0.0, 0.5, -1.0), t_s=0.3)])
    batch = Plant(model, params, sched, step_s=STEP)
    x = batch.initial_state(np.zeros(3), yaw=0.3)
    # Vehicle 0 stays on the ground, the others take off with roll, pitch and yaw torques.
    volts = rng.uniform(8.0, 11.5, size=(n, 4))
    volts[0] = 0.0
    x0 = x.copy()
    batch.advance(x, volts, 0.0, 300)
    batch.advance(x, volts[:, ::-1], 0.3, 300)
    assert np.any(x[:, POS + 2] > 0.01) and np.any(x[:, POS + 2] == 0.0)
    bitwise = True
    for i in range(n):
        alone = Plant(model, params[i:i + 1], sched, step_s=STEP)
        xi = x0[i:i + 1].copy()
        alone.advance(xi, volts[i:i + 1], 0.0, 300)
        alone.advance(xi, volts[i:i + 1, ::-1], 0.3, 300)
        np.testing.assert_allclose(x[i], xi[0], rtol=0, atol=1e-12)
        bitwise &= bool(np.array_equal(x[i], xi[0]))
    print(f'{model} N={n}: bitwise identical: {bitwise}')
