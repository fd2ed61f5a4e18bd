"""Time as it really passes: the controllers integrate over the stamps' time, so an IMU that
jitters, drops samples and stalls flies as well as one at a fixed rate.

Each scenario is flown on realistic sensing with the controller answering every IMU sample at
its stamp (as ``smc_node`` with ``trigger: sample``), once at a fixed IMU rate and once with
±30 % jitter, 5 % of the samples lost and 20 ms stalls (8 a second: the loop stalled 16 % of the
time), at 500 Hz and at 1 kHz. The plant steps at 0.1 ms in both, so a sample can fall between
the nominal instants.

The sensors are noise-free here (the IMU and the mocap keep their rates and the mocap its
latency), so the comparison measures timing alone: with noise, losing samples changes how much
noise the controller is fed, which moves these metrics by more than timing does (README, "Time").
Main's fixed-step kernels fail this test: pelican_disturbance_x's RMSE rises by 48 % at 500 Hz
and 28 % at 1 kHz.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest

from quad_tools.runner import prepare, simulate
from quad_tools.scenario import Scenario, load_scenario

CONFIG = Path(__file__).resolve().parents[1] / 'config'
#: What a busy companion computer does to its IMU stream.
JITTERY = {'jitter': 0.3, 'drop_probability': 0.05, 'bursts_per_s': 8.0,
           'burst_duration_s': 0.02}
NOISE_FREE_IMU = {'gyro_noise_rad_s': 0.0, 'gyro_bias_rad_s': 0.0, 'gyro_bias_walk_rad_s2': 0.0,
                  'accel_noise_m_s2': 0.0, 'accel_bias_m_s2': 0.0, 'accel_bias_walk_m_s3': 0.0}
#: How far the jittered flight's metrics may be from the fixed-rate flight's.
TOLERANCE = 0.10
#: Seconds flown: the helix's start and its steady turn; the Pelican's impulse at 15 s.
FLIGHTS = {'paper_helix_robust': 10.0, 'pelican_disturbance_x': 20.0}


@pytest.fixture(autouse=True)
def config_dir(monkeypatch):
    monkeypatch.setenv('QUAD_CONFIG_DIR', os.environ.get('QUAD_CONFIG_DIR', str(CONFIG)))


def scenario_at(name: str, rate_hz: float, **timing) -> Scenario:
    """The scenario on noise-free realistic sensing with the IMU (and the nominal control
    rate) at ``rate_hz`` and the given IMU timing."""
    scenario, _ = load_scenario(CONFIG / 'scenarios' / f'{name}.yaml')
    imu = dataclasses.replace(scenario.sensing.imu, rate_hz=rate_hz, **NOISE_FREE_IMU, **timing)
    mocap = dataclasses.replace(scenario.sensing.mocap, position_noise_m=0.0,
                                attitude_noise_rad=0.0)
    sensing = dataclasses.replace(scenario.sensing, mode='realistic', imu=imu, mocap=mocap)
    duration = FLIGHTS[name]
    return dataclasses.replace(scenario, sensing=sensing, control_rate_hz=rate_hz,
                               plant_step_s=1e-4, duration_s=duration,
                               settle_s=min(scenario.settle_s, duration / 2))


def fly(scenario: Scenario) -> dict[str, float]:
    """report.json's error metrics of one flight: RMSE, and the maximum error after settle, m."""
    setup = prepare(scenario)
    metrics, _ = simulate(setup, [scenario.true_params.apply(setup.nominal)])
    assert not metrics.diverged[0]
    return {'rmse_m': float(metrics.rmse[0]), 'max_error_m': float(metrics.max_error[0])}


@pytest.mark.parametrize('rate_hz', [500.0, 1000.0])
@pytest.mark.parametrize('name', list(FLIGHTS))
def test_a_jittery_imu_flies_as_well_as_a_fixed_rate_one(name, rate_hz):
    fixed = fly(scenario_at(name, rate_hz))
    jittery = fly(scenario_at(name, rate_hz, **JITTERY))
    print(f'{name} at {rate_hz:g} Hz: fixed {fixed}, jittery {jittery}')
    for key, value in fixed.items():
        assert abs(jittery[key] - value) <= TOLERANCE * value, (key, fixed, jittery)
