"""Campaign files and what each sample is: errors that name the key, draws from (seed, index)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from quad_core.config import ConfigError
from quad_sim.disturbance import ConstantForce, Impulse
from quad_tools.campaign import (
    Conditions,
    batch_conditions,
    batch_scenario,
    load_plan,
    sample_factors,
)
from quad_tools.campaign_config import FACTORS
from quad_tools.scenario import load_scenario

CONFIG = Path(__file__).resolve().parents[3] / 'config'
BASE = {
    'scenario': 'paper_helix_sensed',
    'controllers': ['paper_robust'],
    'samples': 16,
    'seed': 7,
    'batch_size': 8,
    'duration_s': 10.0,
    'success': {'max_error_m': 0.3},
    'sweep': {'mass': 0.2, 'inertia': 0.1, 'c_tau': 0.1, 'drag': 0.5,
              'thrust_coefficient': 0.05, 'kv': 0.05, 'motor_time_constant': 0.2,
              'impulse': {'axes': ['x', 'z'], 'peak_n': [-5.0, 5.0], 't_s': [6.0, 8.0]},
              'noise_scale': [0.5, 2.0], 'mocap_latency_s': [0.0, 0.03]},
}


@pytest.fixture(autouse=True)
def config_dir(monkeypatch):
    monkeypatch.setenv('QUAD_CONFIG_DIR', os.environ.get('QUAD_CONFIG_DIR', str(CONFIG)))


def write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / 'campaign.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


def changed(key: str, value) -> dict:
    """BASE with one (dotted) key set; None deletes it."""
    data = yaml.safe_load(yaml.safe_dump(BASE))
    *parents, last = key.split('.')
    node = data
    for p in parents:
        node = node[p]
    if value is None:
        del node[last]
    else:
        node[last] = value
    return data


@pytest.fixture(scope='module')
def plan(tmp_path_factory):
    return load_plan(str(write(tmp_path_factory.mktemp('plan'), BASE)))


# --- bad files ---------------------------------------------------------------------------------

@pytest.mark.parametrize('key, value, expected', [
    ('samples', 0, 'samples: must be in [1, 1e+07]'),
    ('samples', None, 'samples: required key is missing'),
    ('controllers', [], 'controllers: must list at least one'),
    ('controllers', ['paper_robust', 'paper_robust'], 'paper_robust is listed twice'),
    ('controllers', ['paper_robust', 'no_such_preset'], 'controllers[1]: no_such_preset'),
    ('controllers', [{'name': 'paper_robust', 'max_samples': 0}],
     'controllers[0].max_samples: must be in [1'),
    ('sweep.mass', 1.5, 'sweep.mass: must be in [0, 0.9]'),
    ('sweep.rotor_count', 4, 'sweep.rotor_count: unknown key'),
    ('sweep.impulse.peak_n', [5.0, -5.0], 'sweep.impulse: peak_n: must be [low, high]'),
    ('sweep.impulse.axes', ['w'], 'sweep.impulse.axes[0]: must be one of x, y, z'),
    ('sweep.impulse.t_s', [6.0, 12.0], 'sweep.impulse.t_s: must end before duration_s'),
    ('sweep.noise_scale', [1.0], 'sweep.noise_scale: must be a list of 2 values'),
    ('sweep.mocap_latency_s', [0.0, 0.5], 'sweep.mocap_latency_s: '),
    ('sweep.motor_time_constant', 0.9, 'sweep.motor_time_constant: the fastest motor lag'),
    ('sweep.thrust_coefficient', 0.9, 'sweep: the heaviest, weakest corner cannot hover'),
    ('success.max_error_m', -1.0, 'success.max_error_m: must be in (0, inf] m'),
    ('duration_s', 3.0, 'duration_s: settle_s: must be below duration_s'),
])
def test_bad_campaign_names_file_and_key(tmp_path, key, value, expected):
    path = write(tmp_path, changed(key, value))
    with pytest.raises(ConfigError) as err:
        load_plan(str(path))
    assert str(path) in str(err.value)
    assert expected in str(err.value)


def test_sensing_sweep_needs_realistic_sensing(tmp_path):
    data = changed('scenario', 'paper_helix_robust')
    del data['sweep']['mocap_latency_s']
    with pytest.raises(ConfigError, match=r'sweep\.noise_scale: needs realistic sensing'):
        load_plan(str(write(tmp_path, data)))


def test_unknown_controller_filter_is_refused(tmp_path):
    with pytest.raises(ConfigError, match='--controller pid: not in'):
        load_plan(str(write(tmp_path, BASE)), ['pid'])


# --- what each sample is -------------------------------------------------------------------------

def test_factors_come_from_seed_and_index_alone(plan):
    campaign = plan.campaign
    other_batching = dataclasses.replace(campaign, batch_size=3, samples=1000)
    assert sample_factors(campaign, 5) == sample_factors(other_batching, 5)
    assert sample_factors(campaign, 5) != sample_factors(campaign, 6)
    assert sample_factors(campaign, 5) != sample_factors(
        dataclasses.replace(campaign, seed=8), 5)


def test_factors_cover_their_ranges_and_nothing_else(plan):
    campaign = plan.campaign
    spans = campaign.sweep.spans
    draws = np.array([[sample_factors(campaign, i)[k] for k in FACTORS] for i in range(400)])
    for j, name in enumerate(FACTORS):
        low, high = 1 - spans[name], 1 + spans[name]
        assert draws[:, j].min() >= low and draws[:, j].max() <= high, name
        # 400 uniform draws reach within 3 % of each end of the range.
        assert draws[:, j].min() < low + 0.03 * (high - low), name
        assert draws[:, j].max() > high - 0.03 * (high - low), name
    no_mass = dataclasses.replace(campaign, sweep=dataclasses.replace(campaign.sweep, mass=0.0))
    assert sample_factors(no_mass, 3)['mass'] == 1.0
    assert sample_factors(no_mass, 3)['kv'] == sample_factors(campaign, 3)['kv']


def test_batch_conditions_are_in_range_and_per_batch(plan):
    campaign = plan.campaign
    conds = [batch_conditions(campaign, b) for b in range(200)]
    assert batch_conditions(campaign, 4) == conds[4]
    peaks = np.array([c.impulse.peak_n for c in conds])
    starts = np.array([c.impulse.t_s for c in conds])
    assert -5.0 <= peaks.min() < -4.0 and 4.0 < peaks.max() <= 5.0
    assert 6.0 <= starts.min() and starts.max() <= 8.0
    assert {c.impulse.axis for c in conds} == {'x', 'z'}
    assert all(0.5 <= c.noise_scale <= 2.0 and 0.0 <= c.mocap_latency_s <= 0.03 for c in conds)
    assert len({c.sensor_seed for c in conds}) == 200


def test_batch_scenario_applies_the_draws():
    scenario, _ = load_scenario('demo')
    scenario = dataclasses.replace(scenario, sensing=dataclasses.replace(
        load_scenario('paper_helix_sensed')[0].sensing), disturbances=(
        *scenario.disturbances, ConstantForce(force_n=(0.0, 0.1, 0.0))))
    impulse = Impulse(t_s=12.0, axis='z', peak_n=-3.0)
    out = batch_scenario(scenario, Conditions(impulse, 2.0, 0.025, 99))
    # The swept impulse replaces the scenario's; constant forces stay.
    assert out.disturbances == (scenario.disturbances[1], impulse)
    s0, s1 = scenario.sensing, out.sensing
    assert s1.imu.gyro_noise_rad_s == 2.0 * s0.imu.gyro_noise_rad_s
    assert s1.imu.accel_noise_m_s2 == 2.0 * s0.imu.accel_noise_m_s2
    assert s1.mocap.position_noise_m == 2.0 * s0.mocap.position_noise_m
    assert s1.mocap.attitude_noise_rad == 2.0 * s0.mocap.attitude_noise_rad
    assert s1.imu.gyro_bias_rad_s == s0.imu.gyro_bias_rad_s
    assert (s1.mocap.latency_s, s1.seed) == (0.025, 99)
    kept = batch_scenario(scenario, Conditions(None, 1.0, None, 5))
    assert kept.disturbances == scenario.disturbances
    assert kept.sensing.mocap.latency_s == s0.mocap.latency_s


def test_scaled_airframe_carries_the_motor_factors(plan):
    nominal = plan.setups['paper_robust'].nominal
    a = nominal.scaled(thrust_coefficient=0.9, kv=1.1, motor_time_constant=1.5)
    p0, p1 = nominal.propulsion, a.propulsion
    assert p1.thrust_coefficient == pytest.approx(0.9 * p0.thrust_coefficient)
    assert p1.kv_rad_s_per_v == pytest.approx(1.1 * p0.kv_rad_s_per_v)
    assert p1.time_constant_s == pytest.approx(1.5 * p0.time_constant_s)
    assert p1.voltage_max_v == p0.voltage_max_v and a.mass_kg == nominal.mass_kg


def test_max_samples_spreads_a_shorter_run_over_every_batch(plan):
    entry = dataclasses.replace(plan.campaign.controllers[0], max_samples=11)
    assert plan.campaign.samples_for(entry) == 11
    # The first samples of each batch, so every batch's impulse and sensing are met.
    assert plan.batches(entry) == [(0, 6), (1, 5)]
    assert [i for i in range(16) if plan.flies(entry, i)] == [0, 1, 2, 3, 4, 5, 8, 9, 10, 11, 12]
    assert plan.batches(plan.campaign.controllers[0]) == [(0, 8), (1, 8)]
    one = dataclasses.replace(entry, max_samples=1)
    assert plan.batches(one) == [(0, 1)]


def test_the_default_campaign_loads():
    plan = load_plan('paper_helix')
    assert list(plan.setups) == ['paper_table1', 'paper_robust']
    assert plan.campaign.samples >= 1000
    assert plan.scenario.duration_s == plan.campaign.duration_s


def test_the_pelican_campaign_runs_fewer_se3_samples():
    plan = load_plan('pelican_impulse')
    assert list(plan.setups) == ['pelican_table1', 'pelican_synth', 'pelican_robust',
                                 'pelican_pid', 'pelican_se3']
    runs = {e.name: plan.campaign.samples_for(e) for e in plan.entries()}
    assert runs['pelican_se3'] == 64 and runs['pelican_pid'] == plan.campaign.samples
    se3 = plan.entries()[-1]
    assert sum(n for _, n in plan.batches(se3)) == 64
    assert len(plan.batches(se3)) == len(plan.batches(plan.entries()[0]))
