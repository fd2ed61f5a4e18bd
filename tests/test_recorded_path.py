"""A recorded flight as the reference: a 60 s, 200 Hz Vicon-style flight of a few m/s (a EuRoC
``vicon0`` file written here) flown headless by the Pelican with realistic sensing, through
``quad sim``. Before, the only way was a polyline of ``segments``, which diverged."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from quad_tools import cli

REPO = Path(__file__).resolve().parents[1]
RATE_HZ, DURATION_S = 200, 60.0
T0_NS = 1_403_715_273_262_142_976


def recorded_flight(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth random flight: from a hover, wandering over a 6 m × 4 m room at up to about
    3 m/s between 0.7 and 2.1 m, turning as it goes, back to a hover; seen by a Vicon-class
    system (0.5 mm, 2 mrad noise) at 200 Hz. (t s, position (N, 3), quaternion (N, 4))."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(DURATION_S * RATE_HZ)) / RATE_HZ
    ramp = np.clip(np.minimum(t, DURATION_S - t) / 4.0, 0.0, 1.0)
    window = ramp * ramp * (3 - 2 * ramp)  # smoothstep in and out of the hover
    freq = rng.uniform(0.04, 0.2, (3, 4)) * 2 * np.pi
    phase = rng.uniform(0, 2 * np.pi, (3, 4))
    amp = np.array([[1.6] * 4, [1.0] * 4, [0.16] * 4]) * rng.uniform(0.6, 1.0, (3, 4))
    wander = np.stack([(amp[i] * np.sin(np.outer(t, freq[i]) + phase[i])).sum(axis=1) -
                       (amp[i] * np.sin(phase[i])).sum() for i in range(3)], axis=1)
    position = np.array([0.5, -0.3, 1.4]) + window[:, None] * wander
    yaw = 0.8 * window * np.sin(0.09 * 2 * np.pi * t)
    rotation = Rotation.from_euler('z', yaw[:, None]) * Rotation.from_rotvec(
        rng.normal(0, 2e-3, (len(t), 3)))
    q = rotation.as_quat()[:, [3, 0, 1, 2]]
    return t, position + rng.normal(0, 0.5e-3, position.shape), q


def write_vicon0(path: Path, t: np.ndarray, p: np.ndarray, q: np.ndarray) -> Path:
    rows = ['#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],'
            'q_RS_y [],q_RS_z []']
    rows += [f'{T0_NS + round(tk * 1e9)},' + ','.join(f'{v:.6f}' for v in (*pk, *qk))
             for tk, pk, qk in zip(t, p, q)]
    path.write_text('\n'.join(rows) + '\n')
    return path


@pytest.fixture(scope='module')
def flown(tmp_path_factory):
    folder = tmp_path_factory.mktemp('recorded')
    t, p, q = recorded_flight()
    speed = np.linalg.norm(np.gradient(p, t, axis=0), axis=1)
    assert 2.0 < np.percentile(speed, 99.5) < 4.5  # a few m/s (noise aside)
    data = write_vicon0(folder / 'data.csv', t, p, q)
    scenario = yaml.safe_load((REPO / 'config/scenarios/pelican_mission.yaml').read_text())
    scenario.update(duration_s=DURATION_S, settle_s=2.0, start_on_reference=True,
                    divergence_m=1.0, trajectory={'type': 'file', 'path': str(data),
                                                  'format': 'euroc'})
    scenario.pop('start_position', None)
    scenario.pop('paper', None)
    path = folder / 'recorded_flight.yaml'
    path.write_text(yaml.safe_dump(scenario, sort_keys=False))
    out = folder / 'out'
    assert cli.main(['sim', str(path), '--out', str(out)]) == 0
    return json.loads((out / 'report.json').read_text()), out


def test_a_recorded_flight_is_flown_without_diverging(flown):
    report, out = flown
    assert report['controller'] == 'pelican_robust' and report['sensing']['mode'] == 'realistic'
    assert report['diverged'] is False
    # tracked to centimetres where the polyline of segments was off by 1.67 m RMSE
    assert report['rmse_m'] < 0.05 and report['max_error_m'] < 0.15
    fit = report['trajectory']
    assert fit['type'] == 'file' and fit['format'] == 'euroc' and fit['samples'] == 12000
    assert fit['fit_rms_m'] < 2e-3          # the fit stays within the noise of the samples
    assert fit['time_scale'] == 1.0 and fit['time_scale_limited_by'] == []
    assert 2.0 < fit['peak']['speed_m_s'] < 4.5
    assert fit['peak']['tilt_rad'] <= fit['bounds']['tilt_rad']
    rows = np.loadtxt(out / 'timeseries.csv', delimiter=',', skiprows=1)
    assert len(rows) == DURATION_S * 500 and np.all(np.isfinite(rows[:, 1:4]))
