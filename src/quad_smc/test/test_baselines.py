"""Controller files tagged by type, and the baselines: the PX4-style cascaded PID and RotorPy's
SE3Control behind the common controller interface, flown on the plant."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from quad_core.airframe import load_airframe
from quad_core.config import ConfigError
from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_core.types import ReferenceSample, VehicleState
from quad_sim.disturbance import Impulse
from quad_sim.scenario import TrueParams
from quad_sim.sensors import Sensing
from quad_smc import se3
from quad_smc.controller import SmcPreset
from quad_smc.controllers import KINDS, load_controller
from quad_smc.trajectory import HelixConfig, HoverConfig
from quad_tools.runner import prepare, simulate
from quad_tools.scenario import load_scenario

CONFIG = Path(__file__).resolve().parents[3] / 'config'
PELICAN = load_airframe(CONFIG / 'airframes' / 'pelican.yaml')


def hover_scenario(controller: str, duration_s: float = 4.0, **changes):
    """The Pelican hovering at 1 m on the true state (ideal sensing), with a 4.7 N x impulse
    at 1 s; the other keys of demo.yaml do not matter here."""
    base, _ = load_scenario(CONFIG / 'scenarios' / 'demo.yaml')
    fields = dict(airframe=str(CONFIG / 'airframes' / 'pelican.yaml'), plant='rigid_body',
                  sensing=Sensing(), ground_contact=True, plant_step_s=1e-3,
                  control_rate_hz=500.0,
                  controller=str(CONFIG / 'controllers' / f'{controller}.yaml'),
                  duration_s=duration_s, settle_s=0.5, true_params=TrueParams(),
                  trajectory=HoverConfig(position=(0.0, 0.0, 1.0)),
                  disturbances=(Impulse(t_s=1.0, axis='x', peak_n=4.7, width_s=0.2),))
    fields.update(changes)
    return dataclasses.replace(base, **fields)


def fly(scenario):
    setup = prepare(scenario)
    metrics, rec = simulate(setup, [setup.nominal], record=True)
    return setup, metrics, rec


def one_state(position, velocity, euler, rates) -> VehicleState:
    return VehicleState(*(np.atleast_2d(np.asarray(v, dtype=float)).copy()
                          for v in (position, velocity, euler, rates)))


def reference(position=(0.0, 0.0, 1.0), velocity=(0.0,) * 3, acceleration=(0.0,) * 3,
              yaw: float = 0.0, yaw_rate: float = 0.0) -> ReferenceSample:
    return ReferenceSample(np.array(position, dtype=float), np.array(velocity, dtype=float),
                           np.array(acceleration, dtype=float), np.array(yaw),
                           np.array(yaw_rate), np.array(0.0))


def update(ctrl, t: float, state: VehicleState, ref: ReferenceSample) -> np.ndarray:
    """One step of every vehicle on the same reference, motors on: (N,) COMMAND records."""
    n = state.position.shape[0]
    return ctrl.update(t, state, ref.records(n), np.ones(n, bool))


# --- controller files ----------------------------------------------------------------------------

def test_every_controller_file_loads_as_its_type():
    files = sorted((CONFIG / 'controllers').glob('*.yaml'))
    kinds = {load_controller(f).__class__ for f in files}
    assert kinds == set(KINDS.values())
    # Files without a type tag are SMC presets, as before the tag existed.
    assert isinstance(load_controller(CONFIG / 'controllers' / 'paper_table1.yaml'), SmcPreset)


def test_unknown_controller_type_names_the_file_and_key(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('type: lqr\nname: bad\n')
    with pytest.raises(ConfigError, match=r'bad\.yaml: type: must be one of smc, pid, se3'):
        load_controller(path)
    path.write_text('type: pid\nname: bad\nposition_p: [1, 1]\n')
    with pytest.raises(ConfigError, match=r'bad\.yaml: position_p: must be a list of 3'):
        load_controller(path)


@pytest.mark.parametrize('name', ['paper_robust', 'pelican_pid', 'pelican_se3'])
def test_prepare_builds_any_type_behind_the_interface(name):
    setup = prepare(hover_scenario(name))
    controller = setup.controller
    controller.reset(2)
    z = np.zeros((2, 3))
    cmd = update(controller, 0.0, VehicleState(z + [0.0, 0.0, 1.0], z, z, z), reference())
    assert cmd['voltage'].shape == (2, 4) and np.all(np.isfinite(cmd['voltage']))
    hover_v = np.sqrt(PELICAN.mass_kg * PELICAN.gravity_m_s2 / 4
                      / PELICAN.propulsion.thrust_coefficient) / PELICAN.propulsion.kv_rad_s_per_v
    np.testing.assert_allclose(cmd['voltage'], hover_v, rtol=1e-6)
    # Every stage's output is named the same for every type; only the SMC has surfaces.
    weight = PELICAN.mass_kg * PELICAN.gravity_m_s2
    np.testing.assert_allclose(cmd['thrust'], weight, rtol=1e-6)
    np.testing.assert_allclose(cmd['force'], [[0.0, 0.0, weight]] * 2, atol=1e-6 * weight)
    np.testing.assert_allclose(cmd['torque'], 0.0, atol=1e-9)
    np.testing.assert_allclose(cmd['body_rate'], 0.0, atol=1e-9)
    is_smc = name.startswith('paper')
    assert hasattr(controller, 'gain_check') == is_smc
    for field in ('position_surface', 'attitude_surface'):
        assert np.isnan(cmd[field]).all() != is_smc


# --- the cascaded PID ----------------------------------------------------------------------------

def test_pid_rejects_the_impulse_and_returns_to_hover():
    _, metrics, rec = fly(hover_scenario('pelican_pid'))
    err = rec.error
    assert not metrics.diverged[0]
    assert err[rec.t < 1.0].max() < 1e-3  # starts on the reference, nothing to correct
    assert 0.03 < err.max() < 0.2
    assert err[rec.t > 3.0].max() < 0.02
    assert np.all((rec.voltage >= 0.0) & (rec.voltage <= PELICAN.propulsion.voltage_max_v))


def test_pid_tracks_a_helix():
    helix = HelixConfig(radius_m=1.0, angular_rate_rad_s=0.6, altitude_m=1.0,
                        climb_rate_m_s=0.1, yaw_rad=0.5)
    _, metrics, rec = fly(hover_scenario('pelican_pid', duration_s=8.0, trajectory=helix,
                                         disturbances=()))
    assert not metrics.diverged[0]
    assert rec.error[rec.t > 3.0].max() < 0.05
    assert np.abs(rec.yaw_error).max() < 0.02


def test_pid_batch_rows_are_independent():
    ctrl = prepare(hover_scenario('pelican_pid')).controller
    rng = np.random.default_rng(1)
    states = [one_state(rng.normal(0, 0.3, 3) + [0, 0, 1], rng.normal(0, 0.3, 3),
                        rng.normal(0, 0.1, 3), rng.normal(0, 0.2, 3)) for _ in range(3)]
    batch = VehicleState(*(np.vstack([getattr(s, f.name) for s in states])
                           for f in dataclasses.fields(VehicleState)))
    ctrl.reset(3)
    for k in range(3):
        together = update(ctrl, k * 0.002, batch, reference()).copy()
    for i, s in enumerate(states):
        ctrl.reset(1)
        for k in range(3):
            alone = update(ctrl, k * 0.002, s, reference())
        np.testing.assert_allclose(together['voltage'][i], alone['voltage'][0], rtol=1e-12)


def test_pid_anti_windup_holds_the_integrals_while_saturated():
    ctrl = prepare(hover_scenario('pelican_pid')).controller
    ctrl.reset(1)
    far = one_state([10.0, 0.0, 1.0], [0.0] * 3, [0.0] * 3, [0.0] * 3)
    for k in range(500):  # 1 s asking for far more tilt than the 0.6 rad limit
        update(ctrl, k * 0.002, far, reference())
    np.testing.assert_array_equal(ctrl.memory['velocity_integral'][0], 0.0)
    spin = one_state([0.0, 0.0, 1.0], [0.0] * 3, [0.0] * 3, [0.0, 0.0, 3.0])
    for k in range(500, 2500):
        update(ctrl, k * 0.002, spin, reference())
    limit = load_controller(CONFIG / 'controllers' / 'pelican_pid.yaml').rate_integral_max_rad_s2
    assert np.all(np.abs(ctrl.memory['rate_integral'][0]) <= np.array(limit))


def test_pid_non_finite_state_gives_zero_volts_and_keeps_its_state():
    ctrl = prepare(hover_scenario('pelican_pid')).controller
    ctrl.reset(1)
    update(ctrl, 0.0, one_state([0.1, 0, 1], [0.1, 0, 0], [0] * 3, [0] * 3), reference())
    before = ctrl.memory.copy()
    cmd = update(ctrl, 0.002, one_state([np.nan, 0, 1], [0] * 3, [0] * 3, [0] * 3), reference())
    np.testing.assert_array_equal(cmd['voltage'], 0.0)
    np.testing.assert_array_equal(ctrl.memory, before)


# --- RotorPy's SE3Control ------------------------------------------------------------------------

def test_se3_adapter_matches_rotorpy_for_a_given_state():
    from rotorpy.controllers.quadrotor_control import SE3Control
    cfg = load_controller(CONFIG / 'controllers' / 'pelican_se3.yaml')
    ours = se3.build_se3(cfg, PELICAN)
    theirs = SE3Control(se3.rotorpy_params(PELICAN, cfg))
    euler, euler_rate = np.array([0.01, -0.008, 0.31]), np.array([0.02, -0.03, 0.05])
    pos, vel = np.array([0.02, -0.01, 1.03]), np.array([0.05, 0.02, -0.04])
    ref = reference((0.0, 0.0, 1.0), (0.1, 0.0, 0.0), (0.0, 0.2, 0.0), yaw=0.3, yaw_rate=0.1)
    cmd = update(ours, 0.0, one_state(pos, vel, euler, euler_rate), ref)[0]
    w, x, y, z = quat_from_euler(*euler)
    state = {'x': pos, 'v': vel, 'q': np.array([x, y, z, w]),
             'w': np.array(body_rates_from_euler(*euler[:2], *euler_rate))}
    flat = {'x': ref.position, 'x_dot': ref.velocity, 'x_ddot': ref.acceleration,
            'x_dddot': np.zeros(3), 'x_ddddot': np.zeros(3), 'yaw': 0.3, 'yaw_dot': 0.1}
    # RotorPy's own position gains are its constructor's; the config holds those defaults.
    out = theirs.update(0.0, state, flat)
    moment = out['cmd_moment']
    assert cmd['thrust'] == pytest.approx(out['cmd_thrust'], rel=1e-12)
    np.testing.assert_allclose(cmd['torque'], [moment[1], moment[0], moment[2]], rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(cmd['force'], PELICAN.mass_kg * out['cmd_acc'], rtol=1e-12)
    np.testing.assert_allclose(cmd['body_rate'], out['cmd_w'], rtol=1e-12)
    assert np.all((cmd['voltage'] > 0.0) & (cmd['voltage'] < PELICAN.propulsion.voltage_max_v))
    np.testing.assert_allclose(cmd['rotor_speed'], out['cmd_motor_speeds'], rtol=1e-9)


def test_se3_rejects_the_impulse_on_the_plant():
    _, metrics, rec = fly(hover_scenario('pelican_se3', duration_s=3.0))
    assert not metrics.diverged[0]
    assert 0.03 < rec.error.max() < 0.2
    assert rec.error[rec.t > 2.5].max() < 0.02


def test_se3_without_rotorpy_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, 'rotorpy.controllers.quadrotor_control', None)
    cfg = load_controller(CONFIG / 'controllers' / 'pelican_se3.yaml')
    with pytest.raises(ValueError, match=r'needs RotorPy.*pip install rotorpy'):
        se3.build_se3(cfg, PELICAN)
