"""``./quad compare``: files, columns and the paper's figures; the chattering and saturation
metrics; the Section 4 mission's segments."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from quad_core.airframe import load_airframe
from quad_tools import metrics
from quad_tools.cli import main
from quad_tools.compare import COLUMNS
from quad_tools.runner import prepare_file

CONFIG = Path(__file__).resolve().parents[3] / 'config'


def short_x_impulse(tmp_path: Path) -> Path:
    """pelican_disturbance_x cut to 2.5 s with the impulse at 1 s."""
    data = yaml.safe_load((CONFIG / 'scenarios' / 'pelican_disturbance_x.yaml').read_text())
    data.update(duration_s=2.5, settle_s=0.5, airframe=str(CONFIG / 'airframes' / 'pelican.yaml'),
                controller=str(CONFIG / 'controllers' / 'pelican_robust.yaml'))
    data['disturbances'][0]['t_s'] = 1.0
    path = tmp_path / 'short_x.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


def test_compare_writes_tables_json_and_plots(tmp_path, capsys):
    scenario, out = short_x_impulse(tmp_path), tmp_path / 'cmp'
    names = [str(CONFIG / 'controllers' / f'{n}.yaml') for n in ('pelican_pid', 'pelican_se3')]
    assert main(['compare', str(scenario), '--out', str(out), '--controllers',
                 ','.join(names)]) == 0
    data = json.loads((out / 'compare.json').read_text())
    (entry,) = data['scenarios']
    assert entry['scenario'] == 'short_x'
    assert entry['paper'] == {'source': 'Section 4, horizontal disturbance (Fig. 11)',
                              'peak_error_m': 0.45, 'recovery_s': 1.0}
    assert [r['controller'] for r in entry['results']] == ['pelican_pid', 'pelican_se3']
    for row in entry['results']:
        assert set(COLUMNS) <= set(row)
        assert 0.03 < row['peak_error_m'] < 0.2 and row['recovery_s'] < 1.5
        assert row['tv_v_per_s'] > 0.0 and row['gain_check'] is None
        assert row['segments_rmse_m'] is None
    table = (out / 'compare.md').read_text()
    assert '| controller | ' + ' | '.join(COLUMNS) + ' |' in table
    assert '| paper (Section 4, horizontal disturbance (Fig. 11)) |' in table
    assert (out / 'plots' / 'short_x_error.png').stat().st_size > 10_000
    assert 'short_x pelican_pid: RMSE' in capsys.readouterr().out


def test_compare_bad_controller_is_bad_input(tmp_path, capsys):
    scenario = short_x_impulse(tmp_path)
    code = main(['compare', str(scenario), '--out', str(tmp_path / 'o'), '--controllers',
                 'no_such_controller'])
    assert code == 2
    assert 'no_such_controller: no such controller' in capsys.readouterr().err
    assert not (tmp_path / 'o').exists()


def test_total_variation_and_saturation_by_hand():
    voltage = np.array([[1.0, 2.0, 0.0, 11.1], [2.0, 2.0, 1.0, 11.1], [1.5, 2.0, 1.0, 5.0]])
    # |Δ| sums: motor 1: 1 + 0.5, motor 3: 1, motor 4: 6.1; over 0.5 s.
    assert metrics.total_variation_v_per_s(voltage, 0.5) == pytest.approx(8.6 / 0.5)
    assert metrics.saturation_s(voltage, 11.1, 0.002) == pytest.approx(0.004)
    seg = metrics.rmse_per_segment(np.array([3.0, 4.0, 1.0]), np.array([0, 0, 2]), 3)
    np.testing.assert_allclose(seg, [math.sqrt(12.5), np.nan, 1.0])


def test_mission_is_fig_10_and_continuous():
    setup, _, notes = prepare_file(str(CONFIG / 'scenarios' / 'pelican_mission.yaml'))
    traj = setup.trajectory
    assert traj.segment_names == ['takeoff', 'line', 'line', 'line', 'circle', 'line', 'line',
                                  'line', 'circle', 'line', 'landing']
    assert traj.duration_s <= setup.scenario.duration_s
    edges = traj.breakpoints_s[1:-1]
    for t in edges:  # position and velocity continuous across every junction
        before, after = traj.sample(np.array([t - 1e-7])), traj.sample(np.array([t + 1e-7]))
        np.testing.assert_allclose(before.position, after.position, atol=1e-5)
        np.testing.assert_allclose(before.velocity, after.velocity, atol=1e-4)
    for index, center, radius in ((4, (5.0, 10.0, 15.0), 5.0), (8, (-5.0, 10.0, 10.0), 10.0)):
        t = np.linspace(traj.breakpoints_s[index], traj.breakpoints_s[index + 1], 50)
        ref = traj.sample(t)
        np.testing.assert_allclose(np.linalg.norm(ref.position - center, axis=1), radius,
                                   rtol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(ref.velocity, axis=1), 2.0, rtol=1e-9)
    ends = traj.sample(np.array([0.0, traj.duration_s])).position
    np.testing.assert_allclose(ends[:, 2], 0.0, atol=1e-9)  # from the ground to the ground
    # Within the thrust: the steepest demand leaves most of the Pelican's 28 N.
    pelican = load_airframe(CONFIG / 'airframes' / 'pelican.yaml')
    ref = traj.sample(np.linspace(0.0, traj.duration_s, 20001))
    need = pelican.mass_kg * np.linalg.norm(ref.acceleration + [0, 0, pelican.gravity_m_s2],
                                            axis=1)
    assert need.max() < 0.75 * 4 * pelican.propulsion.max_lift_n
    assert np.linalg.norm(ref.velocity, axis=1).max() < 3.0
