"""The SMC stages of eq. (7), (9), (10) by hand, hover, NaN safety and batch consistency."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.lib.recfunctions import structured_to_unstructured

from quad_core.airframe import Airframe, Propulsion
from quad_core.types import ReferenceSample, VehicleState
from quad_sim import params
from quad_sim.disturbance import schedule
from quad_sim.plant import Plant
from quad_smc import smc
from quad_smc.controller import PARALLEL_FROM, SmcPreset, build_smc, pack_params
from quad_smc.gains import SynthesisBounds, Uncertainty

#: Distinct values per axis, so a mixed-up index shows.
AIRFRAME = Airframe(
    name='smc_test', mass_kg=1.9, inertia_kg_m2=(1.1, 1.3, 2.4),
    drag_n_s_m=(0.011, 0.013, 0.017), arm_m=0.35, torque_coefficient_m=0.035,
    propulsion=Propulsion(thrust_coefficient=1e-5, kv_rad_s_per_v=102.6, time_constant_s=0.002),
    gravity_m_s2=9.8)
PRESET = SmcPreset(name='smc_preset', lambdas=(0.5, 0.6, 1.0, 0.3, 0.35, 0.4), gains='fixed',
                   beta=(0.1, 0.11, 0.12, 0.13, 0.14, 0.15),
                   synthesis=SynthesisBounds(beta0=(0.05,) * 6))
RATE_HZ = 500.0
MAX_STEP_S = 0.05


def row(preset: SmcPreset = PRESET) -> np.ndarray:
    """The PARAMS record the stages read."""
    return pack_params(preset, AIRFRAME, np.asarray(preset.beta), MAX_STEP_S)[0]


def controller(preset: SmcPreset = PRESET):
    zeros = np.zeros(3)
    return build_smc(preset, AIRFRAME, Uncertainty(), zeros, zeros, MAX_STEP_S)


def update(ctrl, t: float, s: VehicleState, ref: ReferenceSample) -> np.ndarray:
    """One step of every vehicle of the batch on the same reference, motors on."""
    n = s.position.shape[0]
    return ctrl.update(t, s, ref.records(n), np.ones(n, bool))


def hover_reference(position=(0.3, -0.2, 1.5), yaw: float = 0.7) -> ReferenceSample:
    zero = np.zeros(3)
    return ReferenceSample(np.array(position, dtype=float), zero, zero.copy(), np.array(yaw),
                           np.array(0.0), np.array(0.0))


def state(position, velocity, euler, rates) -> VehicleState:
    return VehicleState(*(np.atleast_2d(np.asarray(v, dtype=float)).copy()
                          for v in (position, velocity, euler, rates)))


# --- eq. (7), (9), (10) by hand -----------------------------------------------------------------

def test_sliding_surface_is_eq_7():
    rng = np.random.default_rng(0)
    for e, de, lam in rng.normal(size=(50, 3)):
        assert smc.sliding_surface(e, de, lam) == pytest.approx(de + lam * e, rel=1e-15)


@pytest.mark.parametrize('axis', [0, 1, 2])
def test_nominal_force_is_eq_9(axis):
    c = row()
    m, lam = AIRFRAME.mass_kg, PRESET.lambdas[axis]
    k = AIRFRAME.drag_n_s_m[axis]
    g = AIRFRAME.gravity_m_s2 if axis == 2 else 0.0  # only (9c) carries gravity
    rng = np.random.default_rng(axis)
    for accel_d, de, vel in rng.normal(size=(20, 3)):
        expected = m * (g + accel_d - lam * de) + k * vel  # (9a), (9b), (9c)
        assert smc.nominal_force(c, axis, accel_d, de, vel) == pytest.approx(expected,
                                                                             rel=1e-13)


def test_nominal_torque_is_eq_10():
    c = row()
    ix, iy, iz = AIRFRAME.inertia_kg_m2
    l4, l5, l6 = PRESET.lambdas[3:]
    rng = np.random.default_rng(3)
    for accel_d, de, dphi, dtheta, dpsi in rng.normal(size=(20, 5)):
        rates = np.array([dphi, dtheta, dpsi])
        tau1 = iy * (accel_d - l4 * de) + (ix - iz) * dphi * dpsi  # (10a)
        tau2 = ix * (accel_d - l5 * de) + (iz - iy) * dtheta * dpsi  # (10b)
        tau3 = iz * (accel_d - l6 * de) + (iy - ix) * dphi * dtheta  # (10c)
        for channel, expected in zip((smc.THETA, smc.PHI, smc.PSI), (tau1, tau2, tau3)):
            got = smc.nominal_torque(c, channel, accel_d, de, rates)
            assert got == pytest.approx(expected, rel=1e-12, abs=1e-14), channel


def test_nominal_torque_cancels_the_coupling_of_eq_5():
    """With (10) in (5d)–(5f) of the nominal model, θ̈ = θ̈_d − λ ė exactly."""
    c = row()
    ix, iy, iz = AIRFRAME.inertia_kg_m2
    dphi, dtheta, dpsi = 0.4, -0.7, 1.3
    rates = np.array([dphi, dtheta, dpsi])
    accel_d, de = 0.25, -0.1
    lam = PRESET.lambdas
    theta_dd = (smc.nominal_torque(c, smc.THETA, accel_d, de, rates)
                + (iz - ix) * dphi * dpsi) / iy
    phi_dd = (smc.nominal_torque(c, smc.PHI, accel_d, de, rates) + (iy - iz) * dtheta * dpsi) / ix
    psi_dd = (smc.nominal_torque(c, smc.PSI, accel_d, de, rates) + (ix - iy) * dphi * dtheta) / iz
    np.testing.assert_allclose([theta_dd, phi_dd, psi_dd],
                               [accel_d - lam[3] * de, accel_d - lam[4] * de,
                                accel_d - lam[5] * de], rtol=1e-12)


# --- hover --------------------------------------------------------------------------------------

def test_hover_with_zero_errors_commands_the_weight_and_no_torque():
    ctrl = controller()
    ref = hover_reference()
    cmd = update(ctrl, 0.0, state(ref.position, [0, 0, 0], [0, 0, float(ref.yaw)], [0, 0, 0]),
                 ref)[0]
    weight = AIRFRAME.mass_kg * AIRFRAME.gravity_m_s2
    np.testing.assert_allclose(cmd['force'], [0.0, 0.0, weight], atol=1e-12)
    assert cmd['thrust'] == pytest.approx(weight, rel=1e-14)
    np.testing.assert_allclose(cmd['torque'], 0.0, atol=1e-12)
    np.testing.assert_allclose(cmd['body_rate'], 0.0, atol=1e-15)
    np.testing.assert_allclose(cmd['position_surface'], 0.0, atol=1e-15)
    np.testing.assert_allclose(cmd['attitude_surface'], 0.0, atol=1e-15)
    np.testing.assert_allclose(cmd['attitude_setpoint'], [0.0, 0.0, float(ref.yaw)], atol=1e-15)
    # The voltages produce exactly that wrench through the plant's eq. (2).
    prop = AIRFRAME.propulsion
    assert np.all((cmd['voltage'] > 0) & (cmd['voltage'] < prop.voltage_max_v))
    np.testing.assert_allclose(cmd['rotor_speed'], prop.kv_rad_s_per_v * cmd['voltage'],
                               rtol=1e-12)
    np.testing.assert_allclose(AIRFRAME.mixer @ cmd['lift'], [weight, 0, 0, 0], atol=1e-9)
    lifts = prop.thrust_coefficient * cmd['rotor_speed'] ** 2
    np.testing.assert_allclose(AIRFRAME.mixer @ lifts, [weight, 0, 0, 0], atol=1e-9)


def hover_plant(model: str, ref: ReferenceSample) -> tuple[Plant, np.ndarray]:
    plant = Plant(model, params.pack([AIRFRAME]), schedule(()), 1e-3, False)
    return plant, plant.initial_state(ref.position, np.zeros(3), float(ref.yaw), hovering=True)


@pytest.mark.parametrize('model', ['paper', 'rigid_body'])
def test_hover_voltages_hold_the_nominal_vehicle_in_place(model):
    ref = hover_reference()
    plant, x = hover_plant(model, ref)
    cmd = update(controller(), 0.0, plant.observe(x), ref)
    plant.advance(x, cmd['voltage'].copy(), 0.0, 1000)  # 1 s with the voltages held
    observed = plant.observe(x)
    np.testing.assert_allclose(observed.position[0], ref.position, atol=1e-9)
    np.testing.assert_allclose(observed.velocity[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(observed.euler[0], [0.0, 0.0, float(ref.yaw)], atol=1e-9)


@pytest.mark.parametrize('model', ['paper', 'rigid_body'])
def test_closed_loop_hover_with_a_boundary_layer_stays_put(model):
    # sign() switches on round-off (errata item 7); the boundary layer sat(s/Φ) does not.
    ctrl = controller(dataclasses.replace(PRESET, reaching_law='sat', law_shape=(0.05,) * 6))
    ref = hover_reference()
    plant, x = hover_plant(model, ref)
    period = 1.0 / RATE_HZ
    for k in range(250):  # 0.5 s
        cmd = update(ctrl, k * period, plant.observe(x), ref)
        plant.advance(x, cmd['voltage'].copy(), k * period, round(period / 1e-3))
    observed = plant.observe(x)
    np.testing.assert_allclose(observed.position[0], ref.position, atol=1e-6)
    np.testing.assert_allclose(observed.euler[0], [0.0, 0.0, float(ref.yaw)], atol=1e-6)


# --- NaN safety ---------------------------------------------------------------------------------

@pytest.mark.parametrize('index', range(12))
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_a_non_finite_state_never_gives_a_non_finite_voltage(index, bad):
    ctrl = controller()
    ref = hover_reference()
    values = np.concatenate([ref.position + 0.01, [0.02, -0.01, 0.0], [0.01, -0.02, 0.6],
                             [0.0, 0.05, -0.03]])
    values[index] = bad
    cmd = update(ctrl, 0.0, state(values[0:3], values[3:6], values[6:9], values[9:12]), ref)
    vmax = AIRFRAME.propulsion.voltage_max_v
    assert np.all(np.isfinite(cmd['voltage']))
    assert np.all((cmd['voltage'] >= 0.0) & (cmd['voltage'] <= vmax))
    assert np.all(np.isfinite(cmd['rotor_speed']))


# One non-finite state sample must not poison the command filter: once the state is finite
# again, the motors come back.
def test_one_non_finite_sample_does_not_cut_the_motors_for_good():
    ctrl = controller()
    ref = hover_reference()
    hover = state(ref.position, [0, 0, 0], [0, 0, float(ref.yaw)], [0, 0, 0])
    glitch = state(ref.position, [math.nan, 0, 0], [0, 0, float(ref.yaw)], [0, 0, 0])
    before = update(ctrl, 0.0, hover, ref)['voltage'].copy()
    update(ctrl, 1 / RATE_HZ, glitch, ref)
    after = [update(ctrl, k / RATE_HZ, hover, ref)['voltage'].copy() for k in range(2, 12)]
    assert np.all(before > 0.0)
    assert np.all(np.isfinite(after[-1]))
    assert np.all(after[-1] > 0.0), f'motors still at {after[-1]} V ten steps after the glitch'


# --- batches ------------------------------------------------------------------------------------

def random_states(n: int, steps: int, seed: int) -> list[VehicleState]:
    rng = np.random.default_rng(seed)
    ref = hover_reference()
    out = []
    for _ in range(steps):
        out.append(VehicleState(ref.position + rng.normal(0, 0.2, (n, 3)),
                                rng.normal(0, 0.3, (n, 3)),
                                np.array([0.0, 0.0, float(ref.yaw)]) + rng.normal(0, 0.1, (n, 3)),
                                rng.normal(0, 0.2, (n, 3))))
    return out


def run_batch(preset: SmcPreset, states: list[VehicleState]) -> np.ndarray:
    """(steps, n, values): every field of every command."""
    ctrl = controller(preset)
    ctrl.reset(states[0].position.shape[0])
    ref = hover_reference()
    return np.stack([structured_to_unstructured(update(ctrl, k / RATE_HZ, s, ref)).copy()
                     for k, s in enumerate(states)])


def run_each_alone(preset: SmcPreset, states: list[VehicleState]) -> np.ndarray:
    n = states[0].position.shape[0]
    columns = []
    for i in range(n):
        alone = [VehicleState(s.position[i:i + 1].copy(), s.velocity[i:i + 1].copy(),
                              s.euler[i:i + 1].copy(), s.euler_rate[i:i + 1].copy())
                 for s in states]
        columns.append(run_batch(preset, alone)[:, 0])
    return np.stack(columns, axis=1)


LAW_PRESETS = {
    'sign': PRESET,
    'super_twisting': dataclasses.replace(PRESET, reaching_law='super_twisting',
                                          law_shape=(0.2,) * 6),
    'sat': dataclasses.replace(PRESET, reaching_law='sat', law_shape=(0.05,) * 6),
}


@pytest.mark.parametrize('law', sorted(LAW_PRESETS))
def test_a_batch_equals_each_vehicle_alone(law):
    states = random_states(5, 4, seed=11)
    np.testing.assert_allclose(run_batch(LAW_PRESETS[law], states),
                               run_each_alone(LAW_PRESETS[law], states), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize('law', ['sign', 'super_twisting'])
def test_the_parallel_kernel_agrees_with_the_serial_one(law):
    n = PARALLEL_FROM + 6  # runs on the parallel kernel; each alone on the serial one
    states = random_states(n, 3, seed=12)
    np.testing.assert_allclose(run_batch(LAW_PRESETS[law], states),
                               run_each_alone(LAW_PRESETS[law], states), rtol=1e-13, atol=1e-13)


def test_reset_clears_the_filter_and_integral_state():
    p = LAW_PRESETS['super_twisting']
    states = random_states(2, 3, seed=13)
    ctrl = controller(p)
    ctrl.reset(2)
    ref = hover_reference()
    first = [update(ctrl, k / RATE_HZ, s, ref)['torque'].copy() for k, s in enumerate(states)]
    ctrl.reset(2)
    again = [update(ctrl, k / RATE_HZ, s, ref)['torque'].copy() for k, s in enumerate(states)]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    # The state carries over between steps: the same input later gives a different command.
    assert not np.allclose(first[0], update(ctrl, 3 / RATE_HZ, states[0], ref)['torque'])
