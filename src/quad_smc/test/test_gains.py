"""Switching gains from eq. (13), corrected as in errata item 5, and the low-gain warning."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
import yaml

from quad_core.airframe import Airframe, Propulsion
from quad_smc.controller import SmcPreset, build_smc, load_preset
from quad_smc.gains import (
    CHANNELS,
    SynthesisBounds,
    Uncertainty,
    gain_check,
    switching_gain_bounds,
    warn_low_gains,
)

#: Distinct values per axis, so a mixed-up index shows.
AIRFRAME = Airframe(
    name='gains_test', mass_kg=1.7, inertia_kg_m2=(0.03, 0.04, 0.07),
    drag_n_s_m=(0.1, 0.2, 0.3), arm_m=0.25, torque_coefficient_m=0.02,
    propulsion=Propulsion(thrust_coefficient=1e-5, kv_rad_s_per_v=100.0, time_constant_s=0.01),
    gravity_m_s2=9.81)
LAMBDAS = np.array([0.5, 0.6, 1.0, 2.0, 2.5, 3.0])
BOUNDS = SynthesisBounds(beta0=(0.11, 0.12, 0.13, 0.014, 0.015, 0.016), velocity_error_m_s=0.2,
                         rate_error_rad_s=0.3, rate_rad_s=0.8, angle_accel_rad_s2=4.0)
V_BAR = np.array([0.4, 0.5, 0.1])
A_BAR = np.array([0.3, 0.2, 0.05])
FULL = Uncertainty(mass=0.2, inertia=0.1, drag=0.3, c_tau=0.1)


def bounds(uncertainty: Uncertainty, synthesis: SynthesisBounds = BOUNDS,
           yaw_accel: float = 0.0) -> np.ndarray:
    return switching_gain_bounds(AIRFRAME, LAMBDAS, uncertainty, synthesis, V_BAR, A_BAR,
                                 yaw_accel)


def preset(**changes) -> SmcPreset:
    base = SmcPreset(name='gains_preset', lambdas=tuple(LAMBDAS), gains='fixed',
                     beta=(10.0,) * 6, synthesis=BOUNDS)
    return dataclasses.replace(base, **changes)


def controller(p: SmcPreset, uncertainty: Uncertainty):
    return build_smc(p, AIRFRAME, uncertainty, V_BAR, A_BAR, 0.05)


# --- the bound ----------------------------------------------------------------------------------

def test_zero_uncertainty_gives_beta0():
    np.testing.assert_allclose(bounds(Uncertainty()), BOUNDS.beta0, rtol=0, atol=1e-15)


@pytest.mark.parametrize('parameter', ['mass', 'inertia', 'drag', 'c_tau'])
def test_bound_is_monotone_in_each_uncertainty(parameter):
    previous = bounds(Uncertainty())
    for delta in (0.05, 0.1, 0.2, 0.4, 0.8):
        current = bounds(Uncertainty(**{parameter: delta}))
        assert np.all(current >= previous - 1e-15), (parameter, delta)
        previous = current


#: Which channels each uncertain parameter must raise, and which it must leave at β0.
AFFECTS = {
    'mass': {'x', 'y', 'z'},
    'drag': {'x', 'y', 'z'},
    'inertia': {'theta', 'phi', 'psi'},
    'c_tau': {'psi'},
}


@pytest.mark.parametrize('parameter', sorted(AFFECTS))
def test_each_uncertainty_raises_exactly_its_channels(parameter):
    grown = bounds(Uncertainty(**{parameter: 0.2}))
    for channel, value, beta0 in zip(CHANNELS, grown, BOUNDS.beta0):
        if channel in AFFECTS[parameter]:
            assert value > beta0, channel
        else:
            assert value == pytest.approx(beta0, abs=1e-15), channel


def test_bound_is_monotone_in_the_error_bounds():
    base = bounds(FULL)
    for field in ('velocity_error_m_s', 'rate_error_rad_s', 'rate_rad_s', 'angle_accel_rad_s2'):
        wider = dataclasses.replace(BOUNDS, **{field: getattr(BOUNDS, field) * 2 + 0.1})
        assert np.all(bounds(FULL, wider) >= base - 1e-15), field
        assert np.any(bounds(FULL, wider) > base), field


def test_yaw_acceleration_bound_raises_psi_only():
    base, more = bounds(FULL), bounds(FULL, yaw_accel=2.0)
    np.testing.assert_array_equal(more[:5], base[:5])
    assert more[5] > base[5]


# --- gain_check and the warning ------------------------------------------------------------------

def test_gain_check_compares_beta_with_its_bound():
    bound = bounds(FULL)
    beta = bound.copy()
    beta[2] -= 1e-6
    beta[4] += 1.0
    check = gain_check(beta, bound)
    assert list(check) == list(CHANNELS)
    for channel, b, lo in zip(CHANNELS, beta, bound):
        assert check[channel] == {'beta': b, 'bound': lo, 'ok': bool(b >= lo)}
    assert [c for c, row in check.items() if not row['ok']] == ['z']


def test_synthesize_uses_the_bound_as_beta_and_every_channel_holds():
    p = preset(gains='synthesize', beta=None)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        ctrl = controller(p, FULL)
    bound = bounds(FULL)
    assert all(row['ok'] for row in ctrl.gain_check.values())
    np.testing.assert_allclose([ctrl.gain_check[c]['beta'] for c in CHANNELS], bound, rtol=1e-15)
    np.testing.assert_allclose(ctrl.params['beta'][0], bound, rtol=1e-15)


def test_synthesize_preset_loads_from_yaml_without_beta(tmp_path):
    path = tmp_path / 'synth.yaml'
    path.write_text(yaml.safe_dump({
        'name': 'synth', 'lambdas': LAMBDAS.tolist(), 'gains': 'synthesize',
        'synthesis': {'beta0': list(BOUNDS.beta0), 'velocity_error_m_s': 0.2}}))
    p = load_preset(path)
    assert p.beta is None
    assert p.synthesis.velocity_error_m_s == 0.2
    ctrl = controller(p, FULL)
    assert all(row['ok'] for row in ctrl.gain_check.values())


def test_fixed_beta_below_the_bound_warns_naming_channel_value_and_bound():
    bound = bounds(FULL)
    beta = (10.0, 10.0, 0.1, 10.0, 10.0, 10.0)
    assert bound[2] > 0.1  # the z bound carries the weight uncertainty
    with pytest.warns(UserWarning) as caught:
        ctrl = controller(preset(beta=beta), FULL)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1, messages
    assert 'beta_z' in messages[0]
    assert f'{0.1:.4g}' in messages[0]
    assert f'{bound[2]:.4g}' in messages[0]
    assert 'gains_preset' in messages[0]
    assert ctrl.gain_check['z']['ok'] is False
    np.testing.assert_allclose(ctrl.params['beta'][0], beta)


def test_one_warning_per_low_channel():
    bound = bounds(FULL)
    beta = np.where(np.arange(6) % 2 == 0, bound * 0.5, bound * 2.0)
    with pytest.warns(UserWarning) as caught:
        warn_low_gains(gain_check(beta, bound), 'p')
    named = sorted(str(w.message).split('beta_')[1].split(' ')[0] for w in caught)
    assert named == sorted(CHANNELS[0::2])


def test_fixed_beta_above_the_bound_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        ctrl = controller(preset(beta=(10.0,) * 6), FULL)
    assert all(row['ok'] for row in ctrl.gain_check.values())
