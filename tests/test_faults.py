"""The fault matrix (``./quad faults``): every headless row of config/faults.yaml flown and its
verdict asserted; a row that cannot hold reported as failing; the matrix file validated; the
injection hooks (sensor faults, propulsion faults) doing what they say."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from quad_core.config import ConfigError
from quad_sim import params
from quad_sim.disturbance import schedule
from quad_sim.plant import Plant, PropulsionFault
from quad_sim.sensors import MocapConfig, Sensing, SensorFault, SensorSuite
from quad_tools import cli, faults
from quad_tools.runner import prepare
from quad_tools.scenario import load_scenario

MATRIX, SOURCE = faults.load_matrix()
HEADLESS = [r.name for r in MATRIX.rows if not r.suite]


def _row(name: str) -> faults.Row:
    return next(r for r in MATRIX.rows if r.name == name)


@pytest.mark.parametrize('name', HEADLESS)
def test_each_headless_row_holds(name):
    result = faults.fly_row(MATRIX, _row(name), str(SOURCE))
    assert result.checks[0].must.startswith('commands finite')
    failed = [f'{c.must}: {c.observed}' for c in result.checks if not c.ok]
    assert not failed, failed


def test_the_matrix_covers_the_faults_asked_for():
    names = {r.name for r in MATRIX.rows}
    for asked in ('mocap freeze', 'mocap dropout 0.5 s', 'mocap lost', 'future-stamped pose',
                  '100 m jump', '1e300 m pose', 'bad first pose', 'Vicon restart',
                  'garbage flood', 'body-name flood', 'refused sender', 'IMU spike',
                  'stuck IMU', 'gyro bias step', 'one motor at 70 %', 'battery sag to 10 V',
                  'garbage flood (UDP)', 'refused sender (UDP)', 'controller killed',
                  'recorder killed'):
        assert asked in names


def short_matrix(**row) -> faults.Matrix:
    """The base flight cut to 1 s, with one row."""
    base = faults.merged(MATRIX.scenario, {'duration_s': 1.0})
    return faults.Matrix(base, (faults.Row(**{'name': 'r', 'injects': 'x', **row}),))


def test_a_row_that_cannot_hold_fails():
    """The matrix can fail: no fault, yet a hold is asked for and an error of 1 nm."""
    matrix = short_matrix(must=faults.Criteria(hold_within_pose_timeouts=2.0, max_error_m=1e-9,
                                               pose_back_within=1))
    result = faults.fly_row(matrix, matrix.rows[0], 'test')
    verdicts = {c.must: c.ok for c in result.checks}
    assert not result.passed
    assert verdicts == {'commands finite, in [0, 11.1] V': True, 'hold within 0.2 s': False,
                        'error ≤ 1e-09 m': False, 'genuine pose back by frame 1': True}


def test_a_crash_is_a_failing_row_not_the_end_of_the_matrix(monkeypatch):
    matrix = short_matrix()

    def crash(*args, **kwargs):
        raise FloatingPointError('boom')
    monkeypatch.setattr(faults, 'simulate', crash)
    results = faults.run_matrix(matrix, 'test', Path('unused'))
    assert [(c.must, c.ok) for c in results[0].checks] == [('no crash', False)]
    assert 'FloatingPointError: boom' in results[0].checks[0].observed


def test_the_cli_writes_the_matrix_and_exits_1_when_a_row_fails(tmp_path, capsys):
    path = tmp_path / 'm.yaml'
    base = faults.merged(MATRIX.scenario, {'duration_s': 1.0})
    path.write_text(json.dumps({'scenario': base, 'rows': [
        {'name': 'calm', 'injects': 'nothing', 'must': {'stays_in_mission': True}},
        {'name': 'impossible', 'injects': 'nothing', 'must': {'max_error_m': 1e-9}}]}))
    out = tmp_path / 'out'
    assert cli.main(['faults', '--out', str(out), '--matrix', str(path)]) == 1
    rows = json.loads((out / 'faults.json').read_text())['rows']
    assert [(r['name'], r['verdict']) for r in rows] == [('calm', 'pass'),
                                                         ('impossible', 'fail')]
    table = (out / 'faults.md').read_text()
    assert '| calm | nothing |' in table and '**fail**' in table
    assert '[2/2] impossible: FAIL' in capsys.readouterr().err
    # A rerun replaces its own output; a folder that is not one is refused before any flight.
    assert cli.main(['faults', '--out', str(out), '--matrix', str(path)]) == 1
    (tmp_path / 'other').mkdir()
    (tmp_path / 'other' / 'keep.txt').write_text('mine')
    assert cli.main(['faults', '--out', str(tmp_path / 'other'), '--matrix', str(path)]) == 2
    assert 'refusing to replace it' in capsys.readouterr().err
    assert (tmp_path / 'other' / 'keep.txt').read_text() == 'mine'


@pytest.mark.parametrize('row, message', [
    ({'faults': {'sensing': {'faults': [{'sensor': 'mocap', 'start_s': 1.0, 'duration_s': 1.0,
                                         'gyro_rad_s': [1.0, 0.0, 0.0]}]}}},
     'rows: bad: sensing.faults[0]: gyro_rad_s: an offset of the mocap fault must be 0'),
    ({'faults': {'propulsion_faults': [{'t_s': 1.0, 'rotor_efficiency': [1.5, 1, 1, 1]}]}},
     'rows: bad: propulsion_faults[0].rotor_efficiency[0]: must be in [0, 1]'),
    ({'link': {'kind': 'names', 'start_s': 1.0, 'duration_s': 1.0, 'per_frame': 13}},
     'per_frame: a frame holds the body and at most 12 more objects'),
    ({'must': {'hold_within': 2.0}}, 'rows[0].must.hold_within: unknown key'),
])
def test_the_matrix_file_is_validated_naming_the_row(tmp_path, row, message):
    path = tmp_path / 'm.yaml'
    path.write_text(json.dumps({'scenario': MATRIX.scenario,
                                'rows': [{'name': 'bad', 'injects': 'x', **row}]}))
    with pytest.raises(ConfigError) as err:
        faults.load_matrix(path)
    assert str(path) in str(err.value) and message in str(err.value)


# --- the hooks --------------------------------------------------------------------------------

def suite(*fault: SensorFault) -> tuple[SensorSuite, np.ndarray]:
    scenario, _ = load_scenario('pelican_takeoff_mocap_loss')
    true = scenario.true_params.apply(prepare(scenario).nominal)
    plant = Plant('rigid_body', params.pack([true]), schedule(()), 1e-3, True)
    x = plant.initial_state(np.array([0.0, 0.0, 1.0]), hovering=True)
    sensing = Sensing('realistic', mocap=MocapConfig(latency_s=0.0), faults=fault)
    return SensorSuite(sensing, plant, 1000.0), x


def test_sensor_faults_offset_freeze_and_stamp_only_their_window():
    clean, x = suite()
    bad, _ = suite(SensorFault('mocap', 0.02, 0.02, position_m=(100.0, 0, 0), stamp_s=5.0),
                   SensorFault('imu', 0.02, 0.01, kind='freeze'))
    frozen = []
    for t in np.arange(0.0, 0.06, 1e-3):
        x[:, 2] += 1e-3
        good, got = clean.step(t, x), bad.step(t, x)
        for a, b in zip(good.mocap, got.mocap, strict=True):
            faulty = 0.02 - 1e-9 <= a.stamp < 0.04 - 1e-9
            assert b.stamp == a.stamp + (5.0 if faulty else 0.0)
            assert np.array_equal(b.position - a.position,
                                  [[100.0, 0, 0]] if faulty else [[0.0, 0, 0]])
        for a, b in zip(good.imu, got.imu, strict=True):
            if 0.02 - 1e-9 <= a.t < 0.03 - 1e-9:
                frozen.append((a.accel, b.accel))
            else:
                assert np.array_equal(a.accel, b.accel)
    held = frozen[0][1]
    assert len(frozen) == 5 and np.array_equal(frozen[0][0], held)  # the first, as captured
    assert all(np.array_equal(b, held) for _, b in frozen)  # then repeated bit for bit
    assert not any(np.array_equal(a, held) for a, _ in frozen[1:])


def test_a_propulsion_fault_weakens_its_rotor_and_caps_the_voltage_from_its_time():
    scenario, _ = load_scenario('pelican_takeoff_mocap_loss')
    true = scenario.true_params.apply(prepare(scenario).nominal)
    healthy = params.pack([true])
    plant = Plant('rigid_body', healthy.copy(), schedule(()), 1e-3, False,
                  (PropulsionFault(0.0105, (0.7, 1.0, 1.0, 1.0), 10.0),))
    x = plant.initial_state(np.zeros(3), hovering=True)
    plant.advance(x, np.full((1, 4), 8.0), 0.0, 10)
    assert np.array_equal(plant.params, healthy)  # 10 ms: not yet
    plant.advance(x, np.full((1, 4), 8.0), 0.01, 10)
    mixer = plant.params[0, params.MIXER:].reshape(4, 4)
    assert np.allclose(mixer[:, 0], 0.7 * healthy[0, params.MIXER::4])
    assert np.array_equal(mixer[:, 1:], healthy[0, params.MIXER:].reshape(4, 4)[:, 1:])
    assert plant.params[0, params.VMAX] == 10.0
