"""Every controller advances over the time that really passed between two calls, from their
stamps: exactly for any step, with a clamp and a restart past ``max_step``, nothing for a
repeated or out-of-order stamp (quad_core.jit.control_dt)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.lib.recfunctions import structured_to_unstructured

from quad_core.airframe import load_airframe
from quad_core.jit import control_dt
from quad_core.types import ReferenceSample, VehicleState
from quad_smc.controller import build_smc
from quad_smc.controllers import load_controller
from quad_smc.differentiator import transition
from quad_smc.gains import Uncertainty
from quad_smc.pid import build_pid

CONFIG = Path(__file__).resolve().parents[3] / 'config'
PELICAN = load_airframe(CONFIG / 'airframes' / 'pelican.yaml')
MAX_STEP = 0.05
REF = ReferenceSample(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), np.array(0.2),
                      np.array(0.0), np.array(0.0)).records(1)
ON = np.ones(1, bool)


def smc_controller(law: str = 'super_twisting'):
    preset = load_controller(CONFIG / 'controllers' / 'pelican_robust.yaml')
    preset = dataclasses.replace(preset, reaching_law=law)
    zero = np.zeros(3)
    return build_smc(preset, PELICAN, Uncertainty(), zero, zero, MAX_STEP)


def pid_controller():
    return build_pid(load_controller(CONFIG / 'controllers' / 'pelican_pid.yaml'), PELICAN,
                     MAX_STEP)


def state(offset: float) -> VehicleState:
    """A vehicle off the hover point, tilted and turning (offset scales everything)."""
    rows = ([0.3, -0.2, 1.1], [0.2, 0.1, -0.1], [0.05, -0.04, 0.2], [0.1, 0.2, -0.1])
    return VehicleState(*(np.array([row]) * offset for row in rows))


def test_control_dt_states_what_happens_for_each_kind_of_step():
    assert control_dt(0.0, False, 5.0, MAX_STEP) == (0.0, True)  # first call: a fresh start
    assert control_dt(1.0, True, 1.002, MAX_STEP) == pytest.approx((0.002, False))
    assert control_dt(1.0, True, 1.3, MAX_STEP) == (MAX_STEP, True)  # a gap: clamp, restart
    assert control_dt(1.0, True, 1.0, MAX_STEP) == (0.0, False)  # repeated stamp
    assert control_dt(1.0, True, 0.9, MAX_STEP) == (0.0, False)  # out of order


@pytest.mark.parametrize('law, fields', [
    ('sat', ('theta_c', 'dtheta_c', 'phi_c', 'dphi_c')),  # the command filter (errata item 8)
    # w of x, y, z: their s depends on the state alone (θ_d and s_θ move with w and θ_c).
    ('super_twisting', ('integral',)),
])
def test_one_long_step_is_exactly_many_short_ones_with_the_input_held(law, fields):
    """The command filter and the super-twisting integral are exact for a held input: one
    20 ms step equals ten 2 ms steps that see the same state (a fixed-step law would advance
    2 ms in the first case)."""
    one, many = smc_controller(law), smc_controller(law)
    for ctrl in (one, many):
        ctrl.update(0.0, state(0.0), REF, ON)
        ctrl.update(0.002, state(1.0), REF, ON)  # a new target: the filter moves
    for k in range(2, 11):
        many.update(0.002 * k, state(1.0), REF, ON)
    final_one = one.update(0.022, state(0.5), REF, ON).copy()
    final_many = many.update(0.022, state(0.5), REF, ON)
    for field in fields:
        got, want = one.memory[field][..., :3], many.memory[field][..., :3]
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)
        assert np.all(got != 0.0)  # it did move
    if law == 'sat':
        np.testing.assert_allclose(final_one['torque'], final_many['torque'], rtol=1e-9)


def test_a_repeated_or_out_of_order_stamp_advances_nothing():
    for ctrl in (smc_controller(), pid_controller()):
        ctrl.update(0.0, state(0.0), REF, ON)
        first = ctrl.update(0.004, state(1.0), REF, ON).copy()
        memory = ctrl.memory.copy()
        again = ctrl.update(0.004, state(1.0), REF, ON).copy()
        older = ctrl.update(0.003, state(1.0), REF, ON).copy()
        for later in (again, older):
            np.testing.assert_array_equal(structured_to_unstructured(later),
                                          structured_to_unstructured(first))
        np.testing.assert_array_equal(ctrl.memory, memory)


def test_a_gap_clamps_the_integral_and_restarts_the_command_filter():
    ctrl = smc_controller()
    ctrl.update(0.0, state(1.0), REF, ON)
    surface = ctrl.memory['surface'][0].copy()
    out = ctrl.update(3.0, state(-1.0), REF, ON)  # 3 s without a sample
    beta = ctrl.params['beta'][0]
    np.testing.assert_allclose(ctrl.memory['integral'][0], beta * np.sign(surface) * MAX_STEP,
                               rtol=1e-12)
    m = ctrl.memory[0]
    # At rest on the new setpoints: no derivative kick from the lost time.
    assert (m['theta_c'], m['phi_c']) == (m['theta_d'], m['phi_d'])
    assert m['dtheta_c'] == m['dphi_c'] == 0.0
    assert (out['attitude_setpoint'][0, 1], out['attitude_setpoint'][0, 0]) == (m['theta_d'],
                                                                                 m['phi_d'])


def test_the_pid_integrates_the_held_error_over_each_real_step():
    ctrl = pid_controller()
    stamps = [0.0, 0.0013, 0.0041, 0.0049, 0.0112, 0.0135]  # jittered, with a lost sample
    expected = np.zeros(3)
    gain, limit = ctrl.params['velocity_i'][0], ctrl.params['velocity_integral_max'][0]
    near = VehicleState(np.array([[0.05, -0.03, 0.98]]), np.array([[0.02, 0.01, -0.01]]),
                        np.zeros((1, 3)), np.zeros((1, 3)))
    for k, t in enumerate(stamps):
        if k:
            assert not ctrl.memory['velocity_hold'][0]  # not limited: it integrates
            held = ctrl.memory['velocity_error'][0].copy()
            expected = np.clip(expected + gain * held * (t - stamps[k - 1]), -limit, limit)
        ctrl.update(t, near, REF, ON)
        np.testing.assert_allclose(ctrl.memory['velocity_integral'][0], expected, rtol=1e-12,
                                   atol=1e-15)
    assert np.any(expected != 0.0)


def test_the_pid_derivative_starts_and_restarts_without_a_kick():
    ctrl = pid_controller()
    ctrl.update(0.0, state(1.0), REF, ON)
    np.testing.assert_array_equal(ctrl.memory['velocity_dot'][0], 0.0)
    ctrl.update(0.002, state(2.0), REF, ON)
    assert np.all(ctrl.memory['velocity_dot'][0] != 0.0)
    ctrl.update(1.0, state(-3.0), REF, ON)  # after a gap
    np.testing.assert_array_equal(ctrl.memory['velocity_dot'][0], 0.0)
    np.testing.assert_array_equal(ctrl.memory['rate_dot'][0], 0.0)


def test_an_inactive_vehicle_keeps_its_memory_and_gets_its_motors_off():
    ctrl = smc_controller()
    ctrl.reset(2)
    both = VehicleState(*(np.vstack([v, v]) for v in (state(1.0).position, state(1.0).velocity,
                                                      state(1.0).euler, state(1.0).euler_rate)))
    refs = np.concatenate([REF, REF])
    ctrl.update(0.0, both, refs, np.ones(2, bool))
    kept = ctrl.memory[1].copy()
    out = ctrl.update(0.002, both, refs, np.array([True, False]))
    assert ctrl.memory[1] == kept
    np.testing.assert_array_equal(out['voltage'][1], 0.0)
    assert np.isnan(out['thrust'][1]) and out['thrust'][0] > 0.0
    # A restart starts the filters afresh at the next step.
    ctrl.restart(np.array([True, False]))
    assert not ctrl.memory['started'][0] and ctrl.memory['started'][1]


def test_the_command_filter_uses_the_transition_of_the_step_that_passed():
    """Φ(dt) is kept between calls and computed again when dt changes: a jittery sequence of
    steps gives, call by call, the commands of a controller made to compute it every time,
    and the Φ kept is the last step's."""
    kept, fresh = smc_controller('sat'), smc_controller('sat')
    wn, zeta = (float(kept.params[0][k]) for k in ('filter_frequency', 'filter_damping'))
    stamps = (0.0, 0.002, 0.004, 0.0065, 0.0085, 0.0105, 0.011, 0.013)
    for before, t in zip((None, *stamps), stamps):
        fresh.memory['phi_dt'] = 0.0  # none kept: computed for this step
        got = kept.update(t, state(1.0 + t), REF, ON).copy()
        want = fresh.update(t, state(1.0 + t), REF, ON).copy()
        np.testing.assert_array_equal(structured_to_unstructured(got),
                                      structured_to_unstructured(want))
        if before is not None:
            assert tuple(kept.memory['phi'][0]) == transition(wn, zeta, t - before)
