"""The headless runner with realistic sensing: the controller flies on the estimate."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from quad_tools import sampling
from quad_tools.runner import prepare, simulate
from quad_tools.scenario import load_scenario

CONFIG = Path(__file__).resolve().parents[1] / 'config'


@pytest.fixture(autouse=True)
def config_dir(monkeypatch):
    monkeypatch.setenv('QUAD_CONFIG_DIR', os.environ.get('QUAD_CONFIG_DIR', str(CONFIG)))


def sensed(duration_s: float = 10.0, **sensing):
    scenario, _ = load_scenario(CONFIG / 'scenarios' / 'paper_helix_sensed.yaml')
    changes = {'duration_s': duration_s, 'settle_s': min(5.0, duration_s / 2)}
    if sensing:
        changes['sensing'] = dataclasses.replace(scenario.sensing, **sensing)
    return dataclasses.replace(scenario, **changes)


def test_realistic_sensing_tracks_close_to_ideal():
    scenario = sensed()
    setup = prepare(scenario)
    airframe = [scenario.true_params.apply(setup.nominal)]
    real, rec = simulate(setup, airframe, record=True)
    ideal_scenario = dataclasses.replace(scenario, sensing=dataclasses.replace(
        scenario.sensing, mode='ideal'))
    ideal, _ = simulate(prepare(ideal_scenario), airframe)
    assert not real.diverged[0]
    # Noise, latency and the estimator's start cost a few millimetres on this slow helix.
    assert real.max_error[0] < 0.01
    # Measured: 12 mm against 4.6 mm ideal, most of it while the accelerometer bias converges.
    assert real.rmse[0] < ideal.rmse[0] + 0.01
    assert real.rmse[0] != ideal.rmse[0]  # the estimate, not the truth, was flown
    assert rec.sensing['mode'] == 'realistic'
    assert sum(rec.sensing['rejected'].values()) == 0


def test_dropout_is_reported_as_stale_time():
    # The 0.3 s dropout at t = 30 s is outside this run: move one to t = 3 s.
    scenario = sensed()
    mocap = dataclasses.replace(scenario.sensing.mocap, dropouts=(
        dataclasses.replace(scenario.sensing.mocap.dropouts[0], start_s=3.0),))
    scenario = dataclasses.replace(scenario, sensing=dataclasses.replace(
        scenario.sensing, mocap=mocap))
    setup = prepare(scenario)
    metrics, rec = simulate(setup, [scenario.true_params.apply(setup.nominal)], record=True)
    # Stale from 0.1 s after the last pose until the next one: about 0.2 s.
    assert 0.15 < rec.sensing['stale_s'] < 0.25
    assert not metrics.diverged[0]


def test_same_seed_same_run_and_other_seed_differs():
    scenario = sensed(duration_s=3.0)
    setup = prepare(scenario)
    airframe = [scenario.true_params.apply(setup.nominal)]
    first, _ = simulate(setup, airframe)
    again, _ = simulate(setup, airframe)
    other, _ = simulate(prepare(sensed(duration_s=3.0, seed=7)), airframe)
    assert first.rmse[0] == again.rmse[0]
    assert other.rmse[0] != first.rmse[0]


def test_a_batch_row_rerun_alone_sees_its_batch_noise():
    scenario = sensed(duration_s=3.0)
    setup = prepare(scenario)
    draws = sampling.draw(scenario.uncertainty, 10, seed=3)
    airframes = [d.apply(setup.nominal) for d in draws]
    batch, _ = simulate(setup, airframes)
    alone, _ = simulate(setup, [airframes[6]], sensor_rows=(np.array([6]), 10))
    assert alone.rmse[0] == pytest.approx(batch.rmse[6], rel=1e-9)
