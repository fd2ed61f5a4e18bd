"""``quad eval``: exit codes, outputs, and agreement with the headless runner on its own flight."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped, QuaternionStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_tools import cli, evaluate, plots, report
from quad_tools.bag import BagWriter
from quad_tools.runner import Recording, prepare, simulate
from quad_tools.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
DURATION_S, SETTLE_S = 3.0, 1.0
IMPULSE = {'type': 'impulse', 't_s': 1.5, 'axis': 'x', 'peak_n': 4.7, 'width_s': 0.2}
SIM_T0_NS = 0  # sim time starts at 0, as the sim node's clock does
TYPES = {'/quad_sim/ground_truth': 'nav_msgs/msg/Odometry',
         '/quad_smc/reference': 'geometry_msgs/msg/PoseStamped',
         '/quad_smc/motor_command': 'sensor_msgs/msg/JointState',
         '/quad_smc/wrench': 'geometry_msgs/msg/WrenchStamped',
         '/quad_smc/attitude_setpoint': 'geometry_msgs/msg/QuaternionStamped',
         '/quad_smc/sliding_surfaces': 'sensor_msgs/msg/JointState'}
SURFACE_NAMES = ['s_x', 's_y', 's_z', 's_theta', 's_phi', 's_psi']

# rclpy's type support imports rosidl_parser, whose lark imports sre_parse.
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')


@pytest.fixture(autouse=True)
def config_dir(monkeypatch):
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(CONFIG))


@pytest.fixture
def no_plots(monkeypatch):
    """Skip the figures where the test is about something else."""
    monkeypatch.setattr(plots, 'write_plots', lambda rec, folder: [])


# --- a Recording as the node suite's topics ------------------------------------------------------

def _header(msg, stamp: int, frame: str = 'world'):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
    msg.header.frame_id = frame
    return msg


def _xyz(v, values) -> None:
    v.x, v.y, v.z = (float(c) for c in values)


def _quat(q, roll: float, pitch: float, yaw: float) -> None:
    q.w, q.x, q.y, q.z = quat_from_euler(float(roll), float(pitch), float(yaw))


def step_messages(rec: Recording, k: int, stamp: int) -> dict[str, object]:
    """The topic contract's messages of control step k."""
    state, cmd = rec.state[k], rec.command[k]
    odom = _header(Odometry(), stamp)
    odom.child_frame_id = 'base_link'
    _xyz(odom.pose.pose.position, state['position'])
    _quat(odom.pose.pose.orientation, *state['euler'])
    _xyz(odom.twist.twist.linear, state['velocity'])
    _xyz(odom.twist.twist.angular, body_rates_from_euler(*state['euler'][:2],
                                                         *state['euler_rate']))
    ref = _header(PoseStamped(), stamp)
    _xyz(ref.pose.position, rec.ref_position[k])
    _quat(ref.pose.orientation, 0.0, 0.0, rec.ref_yaw[k])
    motor = _header(JointState(name=[f'rotor_{i}' for i in range(1, 5)],
                               effort=[float(v) for v in cmd['voltage']],
                               velocity=[float(v) for v in cmd['rotor_speed']]), stamp, '')
    wrench = _header(WrenchStamped(), stamp, 'base_link')
    tau1, tau2, tau3 = (float(v) for v in cmd['torque'])
    wrench.wrench.force.z, wrench.wrench.torque.y = float(cmd['thrust']), tau1
    wrench.wrench.torque.x, wrench.wrench.torque.z = tau2, tau3
    attitude = _header(QuaternionStamped(), stamp)
    _quat(attitude.quaternion, *cmd['attitude_setpoint'])
    surfaces = _header(JointState(name=SURFACE_NAMES, position=[
        float(v) for v in (*cmd['position_surface'], *cmd['attitude_surface'])]), stamp, '')
    return dict(zip(TYPES, (odom, ref, motor, wrench, attitude, surfaces)))


def recording_to_bag(rec: Recording, bag: Path, t0_ns: int = SIM_T0_NS,
                     topics: tuple[str, ...] = tuple(TYPES)) -> Path:
    """Write a Recording as the node suite would publish it, stamped with sim time."""
    with BagWriter(bag) as w:
        for topic in topics:
            w.add_topic(topic, TYPES[topic])
        for k, t in enumerate(rec.t):
            stamp = t0_ns + round(float(t) * 1e9)
            for topic, msg in step_messages(rec, k, stamp).items():
                if topic in topics:
                    w.write(topic, serialize_message(msg), stamp)
    return bag


def short_scenario(folder: Path, base: str, name: str, **changes) -> Path:
    data = yaml.safe_load((CONFIG / 'scenarios' / f'{base}.yaml').read_text())
    data.update({'duration_s': DURATION_S, 'settle_s': SETTLE_S, **changes})
    path = folder / f'{name}.yaml'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def headless(path: Path) -> tuple[dict, Recording]:
    """What ``quad sim`` computes for a scenario: its report (as written) and its Recording."""
    scenario, _ = load_scenario(path)
    setup = prepare(scenario)
    metrics, rec = simulate(setup, [scenario.true_params.apply(setup.nominal)], record=True)
    result = report.build_report(setup, path.stem, report.vehicle_summary(metrics, 0), rec, None)
    return json.loads(json.dumps(report._jsonable(result))), rec


@pytest.fixture(scope='module')
def flown(tmp_path_factory):
    """The demo (robust SMC, heavier vehicle, an impulse) shortened, flown headless and bagged."""
    folder = tmp_path_factory.mktemp('flown')
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv('QUAD_CONFIG_DIR', str(CONFIG))
        path = short_scenario(folder, 'demo', 'short_demo', disturbances=[IMPULSE])
        expected, rec = headless(path)
    return path, expected, rec, recording_to_bag(rec, folder / 'sim_flight')


def read_report(out: Path) -> dict:
    def reject(token: str):
        raise AssertionError(f'non-JSON token {token}')
    return json.loads((out / 'report.json').read_text(), parse_constant=reject)


# --- agreement with the headless runner ----------------------------------------------------------

def test_eval_computes_what_the_runner_computes(flown, tmp_path, capsys):
    path, expected, _, bag = flown
    out = tmp_path / 'eval'
    assert cli.main(['eval', str(bag), '--out', str(out), '--scenario', str(path)]) == 0
    got = read_report(out)
    assert list(got) == list(expected)
    for key in ('rmse_m', 'max_error_m', 'yaw_max_error_rad'):
        assert got[key] == pytest.approx(expected[key], abs=1e-9), key
    assert expected['disturbances'] and expected['rmse_m'] > 1e-4  # a non-trivial flight
    for mine, theirs in zip(got['disturbances'], expected['disturbances']):
        assert mine['peak_error_m'] == pytest.approx(theirs['peak_error_m'], abs=1e-9)
        assert mine['recovery_s'] == pytest.approx(theirs['recovery_s'], abs=1e-9)
        assert (mine['t'], mine['axis'], mine['peak_n']) == (theirs['t'], theirs['axis'],
                                                             theirs['peak_n'])
    for key in ('scenario', 'controller', 'diverged', 'gain_check', 'duration_s', 'settle_s'):
        assert got[key] == expected[key], key
    assert got['controller'] == 'paper_robust'
    assert (got['plant'], got['sensing']) == ('recorded', {'mode': 'recorded'})
    assert 'RMSE' in capsys.readouterr().out
    for name in ('tracking', 'path_3d', 'control_inputs', 'sliding_surfaces', 'tracking_errors'):
        assert (out / 'plots' / f'{name}.png').is_file(), name


def test_the_bag_round_trips_the_recording(flown):
    _, _, rec, bag = flown
    got, _, notes = evaluate.load_recording(bag)
    assert notes == []
    np.testing.assert_allclose(got.t, rec.t, rtol=0, atol=1e-9)
    for name, _ in evaluate.STATE_FIELDS:
        np.testing.assert_allclose(got.state[name], rec.state[name], rtol=0, atol=1e-9)
    for name, _ in (f for fields in evaluate.COMMAND_FIELDS.values() for f in fields):
        np.testing.assert_allclose(got.command[name], rec.command[name], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.ref_position, rec.ref_position)


def test_timeseries_matches_the_runners(flown, tmp_path, no_plots):
    path, _, rec, bag = flown
    out = tmp_path / 'eval'
    assert cli.main(['eval', str(bag), '--out', str(out), '--scenario', str(path)]) == 0
    report.write_timeseries(rec, tmp_path / 'headless.csv')
    mine = np.loadtxt(out / 'timeseries.csv', delimiter=',', skiprows=1)
    theirs = np.loadtxt(tmp_path / 'headless.csv', delimiter=',', skiprows=1)
    assert mine.shape == theirs.shape == (round(DURATION_S * 500), 32)
    np.testing.assert_allclose(mine, theirs, rtol=1e-8, atol=1e-9)


# --- without a scenario, and options -------------------------------------------------------------

def test_without_scenario(flown, tmp_path, no_plots):
    _, expected, _, bag = flown
    out = tmp_path / 'eval'
    assert cli.main(['eval', str(bag), '--out', str(out), '--settle', str(SETTLE_S)]) == 0
    got = read_report(out)
    assert (got['scenario'], got['controller'], got['gain_check']) == ('sim_flight', 'unknown',
                                                                      None)
    assert got['disturbances'] == [] and got['settle_s'] == SETTLE_S
    assert got['max_error_m'] == pytest.approx(expected['max_error_m'], abs=1e-9)
    assert cli.main(['eval', str(bag), '--out', str(out)]) == 0  # a previous run is replaced
    assert read_report(out)['settle_s'] == 0.0
    assert read_report(out)['max_error_m'] >= expected['max_error_m']


def test_only_the_required_topics(flown, tmp_path, no_plots):
    _, expected, rec, _ = flown
    bag = recording_to_bag(rec, tmp_path / 'bare', topics=('/quad_sim/ground_truth',
                                                           '/quad_smc/reference'))
    out = tmp_path / 'eval'
    assert cli.main(['eval', str(bag), '--out', str(out)]) == 0
    assert read_report(out)['rmse_m'] == pytest.approx(expected['rmse_m'], abs=1e-9)
    header = (out / 'timeseries.csv').read_text().splitlines()[0].split(',')
    body = np.loadtxt(out / 'timeseries.csv', delimiter=',', skiprows=1)
    assert np.all(np.isnan(body[:, header.index('F'):header.index('s_psi') + 1]))


def test_custom_topic_names(flown, tmp_path, no_plots):
    _, _, rec, bag = flown
    out = tmp_path / 'eval'
    args = ['eval', str(bag), '--out', str(out), '--pose-topic', '/quad_sim/ground_truth',
            '--reference-topic', '/quad_smc/reference']
    assert cli.main(args) == 0
    assert cli.main(args[:4] + ['--reference-topic', '/elsewhere']) == 2


# --- bad input -----------------------------------------------------------------------------------

def test_missing_reference_topic_exits_2(flown, tmp_path, capsys):
    _, _, _, bag = flown
    assert cli.main(['eval', str(bag), '--out', str(tmp_path / 'o'),
                     '--reference-topic', '/nope']) == 2
    err = capsys.readouterr().err
    assert str(bag) in err and '/nope' in err and '/quad_smc/reference' in err  # what is there
    assert not (tmp_path / 'o').exists()


def test_missing_pose_topic_exits_2(flown, tmp_path, capsys):
    _, _, _, bag = flown
    assert cli.main(['eval', str(bag), '--out', str(tmp_path / 'o'),
                     '--pose-topic', '/vrpn_mocap/quad/pose']) == 2
    assert '/vrpn_mocap/quad/pose' in capsys.readouterr().err


@pytest.mark.parametrize('make', ['missing', 'empty_dir', 'garbage'])
def test_unreadable_bag_exits_2(tmp_path, capsys, make):
    bag = tmp_path / 'bag'
    if make == 'empty_dir':
        bag.mkdir()
    elif make == 'garbage':
        bag.mkdir()
        (bag / 'bag_0.mcap').write_bytes(b'\0' * 100)
    assert cli.main(['eval', str(bag), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err
    assert 'quad eval: error:' in err and str(bag) in err


def test_bad_scenario_and_settle_exit_2(flown, tmp_path, capsys):
    _, _, _, bag = flown
    assert cli.main(['eval', str(bag), '--out', str(tmp_path / 'o'),
                     '--scenario', 'no_such_scenario']) == 2
    assert 'no_such_scenario' in capsys.readouterr().err
    assert cli.main(['eval', str(bag), '--out', str(tmp_path / 'o'), '--settle', '99']) == 2
    assert 'settle' in capsys.readouterr().err


def test_refuses_to_replace_an_unrelated_folder(flown, tmp_path, capsys):
    _, _, _, bag = flown
    keep = tmp_path / 'keep'
    keep.mkdir()
    (keep / 'precious.txt').write_text('x')
    assert cli.main(['eval', str(bag), '--out', str(keep)]) == 2
    assert (keep / 'precious.txt').is_file() and 'refusing' in capsys.readouterr().err


def test_truncated_bag_exits_0_with_a_warning(flown, tmp_path, capsys, no_plots):
    _, _, rec, _ = flown
    bag = recording_to_bag(rec, tmp_path / 'cut')
    mcap = bag / 'cut_0.mcap'
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size * 2 // 3])
    out = tmp_path / 'eval'
    assert cli.main(['eval', str(bag), '--out', str(out)]) == 0
    err = capsys.readouterr().err
    assert 'warning' in err and 'truncated' in err and 'cut_0.mcap' in err
    rows = len((out / 'timeseries.csv').read_text().splitlines()) - 1
    assert 0 < rows < len(rec.t)
    assert read_report(out)['duration_s'] == pytest.approx(rows / 500, abs=1e-9)
