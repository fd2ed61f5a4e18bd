"""``trajectory: {type: file}``: the smoothing fit, its continuity, the time scaling against the
airframe's limits, the report block, and every bad config named on load."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quad_core.airframe import load_airframe
from quad_core.config import ConfigError, config_root, parse
from quad_smc.controllers import load_controller
from quad_smc.trajectory import FileConfig, build_trajectory
from quad_smc.trajectory_file import ReferenceLimits, demand

RATE_HZ = 200


def pelican() -> ReferenceLimits:
    return ReferenceLimits.of(load_airframe(config_root() / 'airframes' / 'pelican.yaml'),
                              load_controller(config_root() / 'controllers' /
                                              'pelican_robust.yaml'))


def circle_csv(path: Path, speed: float, seconds: float = 20.0, noise: float = 0.5e-3,
               radius: float = 2.0) -> Path:
    """A horizontal circle at ``speed`` m/s with Vicon-class noise, as a plain CSV with yaw."""
    rng = np.random.default_rng(1)
    t = np.arange(int(seconds * RATE_HZ)) / RATE_HZ
    w = speed / radius
    x, y = radius * np.cos(w * t), radius * np.sin(w * t)
    p = np.column_stack([x, y, np.full_like(t, 1.5)]) + rng.normal(0, noise, (len(t), 3))
    yaw = np.angle(np.exp(1j * (w * t + math.pi / 2)))   # along the path, wrapped
    rows = ['t,x,y,z,yaw'] + [f'{tk:.4f},{a:.6f},{b:.6f},{c:.6f},{d:.6f}'
                              for tk, (a, b, c), d in zip(t, p, yaw)]
    path.write_text('\n'.join(rows) + '\n')
    return path


def config(path: Path, **keys) -> FileConfig:
    return parse(FileConfig, {'path': str(path), **keys}, 'scenario.yaml', 'trajectory')


def test_the_fit_is_smooth_and_close_to_the_path(tmp_path):
    traj = build_trajectory(config(circle_csv(tmp_path / 'c.csv', 2.0)), pelican())
    t = np.linspace(1.0, 19.0, 20001)
    ref = traj.sample(t)
    w = 2.0 / 2.0
    np.testing.assert_allclose(ref.position[:, 0], 2.0 * np.cos(w * t), atol=1e-3)
    np.testing.assert_allclose(ref.velocity[:, 1], 2.0 * np.cos(w * t), atol=0.02)
    np.testing.assert_allclose(ref.acceleration[:, 0], -2.0 * np.cos(w * t), atol=0.1)
    # continuous velocity and acceleration: between neighbouring instants they change at
    # most at the rate of a bounded jerk (the circle's own is 2 m/s³)
    dt = t[1] - t[0]
    assert np.max(np.abs(np.diff(ref.velocity, axis=0))) / dt < 3.0
    assert np.max(np.abs(np.diff(ref.acceleration, axis=0))) / dt < 5.0
    np.testing.assert_allclose(np.unwrap(ref.yaw), np.unwrap(w * t + math.pi / 2), atol=0.01)
    np.testing.assert_allclose(ref.yaw_rate, w, atol=0.02)
    d = traj.describe()
    # worst at the ends, where a cubic smoothing spline's acceleration goes to zero: this
    # circle is cut mid-flight at 2 m/s²
    assert d['fit_rms_m'] < 1.5e-3 and d['fit_max_m'] < 0.02 and d['samples'] == 4000
    assert d['time_scale'] == 1.0 and d['time_scale_limited_by'] == []


def test_holds_before_and_after_and_takes_an_offset_and_a_fixed_yaw(tmp_path):
    traj = build_trajectory(config(circle_csv(tmp_path / 'c.csv', 1.0), offset=[1, 2, 3],
                                   yaw='fixed', yaw_rad=0.5, start_s=2.0, end_s=12.0))
    assert traj.duration_s == pytest.approx(10.0)
    ref = traj.sample(np.array([-1.0, 0.0, 25.0]))
    np.testing.assert_allclose(ref.position[0], ref.position[1])
    np.testing.assert_allclose(ref.position[0], [2.0 * math.cos(1.0) + 1, 2.0 * math.sin(1.0) + 2,
                                                 4.5], atol=3e-3)
    assert np.all(ref.velocity[[0, 2]] == 0) and np.all(ref.acceleration[[0, 2]] == 0)
    assert np.all(ref.yaw == 0.5) and np.all(ref.yaw_rate == 0)


@pytest.mark.parametrize('speed, limit', [(9.0, 'speed'), (6.0, 'tilt')])
def test_too_fast_a_path_is_slowed_to_the_airframe(tmp_path, speed, limit):
    """9 m/s on a 4 m circle asks for more than 5 m/s; 6 m/s on a 1.5 m one for 24 m/s²,
    tilting 1.2 rad, past 0.8 × the Pelican controller's 0.6 rad."""
    radius = 4.0 if limit == 'speed' else 1.5
    cfg = config(circle_csv(tmp_path / 'c.csv', speed, radius=radius))
    limits = pelican()
    traj = build_trajectory(cfg, limits)
    d = traj.describe()
    assert limit in d['time_scale_limited_by'] and d['time_scale'] > 1.0
    assert d['peak']['speed_m_s'] <= 5.0 + 1e-6
    assert d['peak']['tilt_rad'] <= 0.8 * limits.tilt_max_rad + 1e-6
    assert d['peak']['thrust_fraction'] <= 0.8 + 1e-6
    assert d['duration_s'] == pytest.approx(d['time_scale'] * d['recorded_duration_s'])
    # the smallest such scale: 1 % faster breaks a limit
    from quad_smc.trajectory_file import Bounds
    tau = traj.fit.samples.t
    _, v, a = traj.fit.state(tau)
    b = Bounds(5.0, None, 0.8 * limits.tilt_max_rad, 0.8)
    assert b.exceeded(demand(v, a, d['time_scale'] / 1.01, limits))
    # flown slower, the reference is the same path: speeds divided by the scale
    t = np.linspace(0.0, traj.duration_s, 500)
    ref = traj.sample(t)
    assert np.max(np.linalg.norm(ref.velocity, axis=1)) == pytest.approx(
        d['peak']['speed_m_s'], rel=0.02)
    # a larger requested scale is kept as it is
    slow = build_trajectory(config(tmp_path / 'c.csv', time_scale=2 * d['time_scale']), limits)
    assert slow.scale == 2 * d['time_scale'] and slow.describe()['time_scale_limited_by'] == []


def test_an_explicit_acceleration_bound(tmp_path):
    traj = build_trajectory(config(circle_csv(tmp_path / 'c.csv', 2.0), max_accel_m_s2=0.5),
                            pelican())
    d = traj.describe()
    assert d['time_scale_limited_by'] == ['acceleration'] and d['peak']['accel_m_s2'] <= 0.5
    assert d['time_scale'] == pytest.approx(math.sqrt(2.0 / 0.5), rel=0.05)  # a = v²/r


def test_bad_configs_are_named_on_load(tmp_path):
    good = circle_csv(tmp_path / 'c.csv', 1.0)
    cases = [
        ({'path': str(tmp_path / 'nope.csv')}, 'no such file'),
        ({'path': str(good), 'format': 'bag'}, 'topic: a bag needs its pose topic'),
        ({'path': str(good), 'start_s': 5.0, 'end_s': 5.0}, 'end_s: must be after start_s'),
        ({'path': str(good), 'start_s': 19.99}, 'a fit needs 10'),
        ({'path': str(good), 'format': 'tum'}, 'a TUM line has 8 values'),
        ({'path': str(good), 'cutoff_hz': 0}, 'cutoff_hz'),
    ]
    for keys, what in cases:
        with pytest.raises(ConfigError, match=what) as err:
            parse(FileConfig, keys, 'scenario.yaml', 'trajectory')
        assert str(err.value).startswith('scenario.yaml: trajectory'), err.value
    back = tmp_path / 'back.csv'
    back.write_text('t,x,y,z\n0,0,0,0\n1,0,0,0\n0.5,0,0,0\n' + ''.join(
        f'{2 + k},0,0,0\n' for k in range(10)))
    with pytest.raises(ConfigError, match=r'back.csv:4: stamps must increase'):
        config(back)
