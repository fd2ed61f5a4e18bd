"""quad_tools.evaluate on bags written here: known errors, ZOH pose, missing topics, cuts."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, QuaternionStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from quad_core import wire
from quad_core.rotation import euler_rates_from_body, quat_from_euler, wrap_angle
from quad_tools import cli, evaluate
from quad_tools.bag import BagWriter
from quad_tools.evaluate import ODOMETRY, EvalError, Topics
from quad_tools.report import CSV_COLUMNS

T0 = 1_700_000_000 * 10**9
RATE_HZ, N = 100, 400
PERIOD_NS = 10**9 // RATE_HZ
OFFSET_M, YAW_OFFSET = 0.02, 0.05
ROLL, PITCH = 0.01, -0.02
BODY_RATE = (0.1, -0.2, 0.3)
ATTITUDE_SP = (0.05, -0.04, 0.3)
ROTOR_ORDER = [2, 0, 3, 1]  # motor message names in a shuffled order: rotor_3, rotor_1, ...
PLOTS = ('tracking', 'path_3d', 'control_inputs', 'sliding_surfaces', 'tracking_errors')
# rclpy's type support imports rosidl_parser, whose lark imports sre_parse.
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')
POSE = wire.mocap_topic()
TYPES = {**{t.name: t.type_name for t in (wire.TRUTH, wire.REFERENCE, wire.MOTOR, wire.WRENCH,
                                            wire.ATTITUDE, wire.SURFACES)},
         POSE: wire.MOCAP.type_name}


# --- messages ------------------------------------------------------------------------------------

def stamped(msg, stamp: int, frame: str = wire.WORLD):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
    msg.header.frame_id = frame
    return msg


def set_xyz(v, values) -> None:
    v.x, v.y, v.z = (float(c) for c in values)


def set_quat(q, euler) -> None:
    q.w, q.x, q.y, q.z = quat_from_euler(*euler)


def odometry(stamp: int, position, euler, velocity, body_rate) -> Odometry:
    m = stamped(Odometry(), stamp)
    m.child_frame_id = wire.BODY
    set_xyz(m.pose.pose.position, position)
    set_quat(m.pose.pose.orientation, euler)
    set_xyz(m.twist.twist.linear, velocity)
    set_xyz(m.twist.twist.angular, body_rate)
    return m


def pose(stamp: int, position, euler) -> PoseStamped:
    m = stamped(PoseStamped(), stamp)
    set_xyz(m.pose.position, position)
    set_quat(m.pose.orientation, euler)
    return m


def joints(stamp: int, names, **arrays) -> JointState:
    return stamped(JointState(name=list(names), **{k: [float(x) for x in v]
                                                   for k, v in arrays.items()}), stamp)


def wrench(stamp: int, f: float, tau1: float, tau2: float, tau3: float) -> WrenchStamped:
    m = stamped(WrenchStamped(), stamp, wire.BODY)
    m.wrench.force.z, m.wrench.torque.y, m.wrench.torque.x, m.wrench.torque.z = f, tau1, tau2, tau3
    return m


def attitude(stamp: int, euler) -> QuaternionStamped:
    m = stamped(QuaternionStamped(), stamp)
    set_quat(m.quaternion, euler)
    return m


# --- a synthetic flight --------------------------------------------------------------------------

def reference(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A climbing circle; yaw crosses ±π so that errors must be wrapped."""
    position = np.column_stack([np.cos(0.5 * t), np.sin(0.5 * t), 1.0 + 0.1 * t])
    return position, wrap_angle(3.0 + 0.05 * t)


def voltages(k: int) -> np.ndarray:
    return np.array([1.0, 2.0, 3.0, 4.0]) + 0.001 * k


def surfaces(k: int) -> np.ndarray:
    return np.arange(1.0, 7.0) * 0.01 * k


def command_messages(s: int, k: int) -> dict[str, object]:
    """The controller's messages of step k, stamped s."""
    names = [f'rotor_{i + 1}' for i in ROTOR_ORDER]
    return {wire.MOTOR.name: joints(s, names, effort=voltages(k)[ROTOR_ORDER],
                                              velocity=100 * voltages(k)[ROTOR_ORDER]),
            wire.WRENCH.name: wrench(s, 10.0 + k, 0.1, 0.2, 0.3),
            wire.ATTITUDE.name: attitude(s, ATTITUDE_SP),
            wire.SURFACES.name: joints(s, wire.SURFACE_NAMES, position=surfaces(k))}


def flight_messages(n: int = N, optional: tuple[str, ...] = tuple(TYPES)[2:6],
                    offset_until_s: float = 0.0) -> list[tuple[str, object]]:
    """(topic, message) per control step; pose = reference + 2 cm in x, yaw + 0.05 rad.

    Before ``offset_until_s`` the pose is 0.5 m off in x instead.
    """
    stamps = T0 + np.arange(n) * PERIOD_NS
    t = (stamps - T0) / 1e9
    ref_pos, ref_yaw = reference(t)
    out = []
    for k, s in enumerate(int(v) for v in stamps):
        dx = 0.5 if t[k] < offset_until_s else OFFSET_M
        euler = (ROLL, PITCH, ref_yaw[k] + YAW_OFFSET)
        out.append((wire.TRUTH.name, odometry(s, ref_pos[k] + [dx, 0.0, 0.0], euler,
                                                       [0.1, 0.2, 0.3], BODY_RATE)))
        out.append((wire.REFERENCE.name, pose(s, ref_pos[k], (0.0, 0.0, ref_yaw[k]))))
        streams = command_messages(s, k)
        out += [(topic, streams[topic]) for topic in streams if topic in optional]
    return out


def write_bag(path: Path, messages: list[tuple[str, object]], chunk_size: int = 64 * 1024,
              types: dict[str, str] = TYPES) -> Path:
    """A bag of the messages in the given order, log time = header stamp."""
    with BagWriter(path, chunk_size=chunk_size) as w:
        for topic in dict.fromkeys(t for t, _ in messages):
            w.add_topic(topic, types[topic])
        for topic, msg in messages:
            w.write(topic, serialize_message(msg), T0 if not hasattr(msg, 'header')
                    else msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    return path


@pytest.fixture(scope='module')
def full(tmp_path_factory):
    """The full synthetic flight, evaluated through the CLI with its plots."""
    folder = tmp_path_factory.mktemp('full')
    bag = write_bag(folder / 'circle_flight', flight_messages())
    out = folder / 'out'
    code = cli.main(['eval', str(bag), '--out', str(out)])
    return code, bag, out


# --- a complete bag ------------------------------------------------------------------------------

def test_report_numbers_are_the_known_errors(full):
    code, _, out = full
    assert code == 0
    r = json.loads((out / 'report.json').read_text())
    assert r['scenario'] == 'circle_flight'
    assert (r['controller'], r['plant'], r['gain_check']) == ('unknown', 'recorded', None)
    assert r['duration_s'] == N / RATE_HZ and r['settle_s'] == 0.0
    assert r['rmse_m'] == pytest.approx(OFFSET_M, abs=1e-12)
    assert r['max_error_m'] == pytest.approx(OFFSET_M, abs=1e-12)
    assert r['yaw_max_error_rad'] == pytest.approx(YAW_OFFSET, abs=1e-12)
    assert r['diverged'] is False
    assert r['disturbances'] == [] and r['sensing'] == {'mode': 'recorded'}
    assert r['touchdown_speed_m_s'] is None  # it never came down
    assert list(r) == ['scenario', 'controller', 'plant', 'duration_s', 'settle_s', 'rmse_m',
                       'max_error_m', 'yaw_max_error_rad', 'diverged', 'gain_check',
                       'disturbances', 'sensing', 'touchdown_speed_m_s']


def test_timeseries_has_one_row_per_reference_message(full):
    _, _, out = full
    with open(out / 'timeseries.csv', newline='') as f:
        rows = list(csv.reader(f))
    assert ','.join(rows[0]) == CSV_COLUMNS
    body = np.array(rows[1:], dtype=float)
    assert body.shape == (N, len(rows[0]))
    col = dict(zip(rows[0], body.T))
    np.testing.assert_allclose(col['t'], np.arange(N) / RATE_HZ, atol=1e-12)
    np.testing.assert_allclose(col['error_3d'], OFFSET_M, atol=1e-9)
    np.testing.assert_allclose(col['tau2'], 0.2)
    np.testing.assert_allclose(col['s_psi'], 0.06 * np.arange(N), atol=1e-9)


def test_plots_exist(full):
    _, _, out = full
    for name in PLOTS:
        assert (out / 'plots' / f'{name}.png').read_bytes()[:4] == b'\x89PNG', name


def test_every_column_lands_where_the_runner_keeps_it(full):
    _, bag, _ = full
    rec, stamps, notes = evaluate.load_recording(bag)
    assert notes == []
    np.testing.assert_array_equal(stamps, T0 + np.arange(N) * PERIOD_NS)
    ref_pos, ref_yaw = reference(rec.t)
    np.testing.assert_allclose(rec.position, ref_pos + [OFFSET_M, 0, 0], atol=1e-15)
    np.testing.assert_allclose(rec.ref_yaw, ref_yaw, atol=1e-12)
    np.testing.assert_allclose(rec.velocity, np.tile([0.1, 0.2, 0.3], (N, 1)))
    np.testing.assert_allclose(rec.euler[:, :2], np.tile([ROLL, PITCH], (N, 1)), atol=1e-12)
    np.testing.assert_allclose(rec.state['euler_rate'],
                               np.tile(euler_rates_from_body(ROLL, PITCH, *BODY_RATE), (N, 1)),
                               atol=1e-9)
    k = np.arange(N)[:, None]
    voltage = np.array([1.0, 2.0, 3.0, 4.0]) + 0.001 * k
    np.testing.assert_allclose(rec.voltage, voltage)  # reordered by rotor name
    np.testing.assert_allclose(rec.command['rotor_speed'], 100 * voltage)
    np.testing.assert_allclose(rec.wrench, np.column_stack([10.0 + k[:, 0], *np.tile(
        [[0.1], [0.2], [0.3]], N)]))
    np.testing.assert_allclose(rec.attitude_setpoint, np.tile(ATTITUDE_SP, (N, 1)), atol=1e-12)
    np.testing.assert_allclose(rec.surface, np.arange(1.0, 7.0) * 0.01 * k)
    assert np.all(np.isnan(rec.reference.velocity))  # not on the topic


def test_settle_and_divergence(tmp_path):
    bag = write_bag(tmp_path / 'late', flight_messages(offset_until_s=1.0))
    settled = evaluate.evaluate_bag(bag, settle_s=1.0).report
    expected = np.sqrt((100 * 0.5**2 + (N - 100) * OFFSET_M**2) / N)
    assert settled['rmse_m'] == pytest.approx(expected, abs=1e-12)
    assert settled['max_error_m'] == pytest.approx(OFFSET_M, abs=1e-12)
    assert settled['settle_s'] == 1.0 and settled['diverged'] is False
    assert evaluate.evaluate_bag(bag).report['max_error_m'] == pytest.approx(0.5, abs=1e-12)
    far = write_bag(tmp_path / 'far', [(t, m) for t, m in flight_messages(n=50)])
    rec, _, _ = evaluate.load_recording(far)
    rec.state['position'][20, 0] += 1.5
    assert evaluate.build_eval_report(rec, 'far', 0.5, 0.0, None)['diverged'] is True
    with pytest.raises(EvalError, match='settle_s'):
        evaluate.evaluate_bag(bag, settle_s=N / RATE_HZ)


# --- missing and partial topics ------------------------------------------------------------------

def test_missing_optional_topics_leave_nan_and_still_plot(tmp_path):
    bag = write_bag(tmp_path / 'bare', flight_messages(optional=(wire.WRENCH.name,)))
    ev = evaluate.evaluate_bag(bag)
    assert np.all(np.isnan(ev.recording.voltage)) and np.all(np.isnan(ev.recording.surface))
    assert np.all(np.isnan(ev.recording.attitude_setpoint))
    assert np.all(np.isfinite(ev.recording.wrench))
    assert ev.report['rmse_m'] == pytest.approx(OFFSET_M, abs=1e-12)
    missing = [n for n in ev.notes if 'no messages on' in n]
    assert len(missing) == 3 and any(wire.MOTOR.name in n for n in missing)
    evaluate.write_evaluation(ev, tmp_path / 'out')
    for name in PLOTS:
        assert (tmp_path / 'out' / 'plots' / f'{name}.png').stat().st_size > 1000, name
    rows = (tmp_path / 'out' / 'timeseries.csv').read_text().splitlines()
    assert len(rows) == N + 1 and 'nan' in rows[1]


def test_optional_messages_match_by_exact_stamp_only(tmp_path):
    messages = [(t, m) for t, m in flight_messages(n=40)
                if t != wire.WRENCH.name or m.wrench.force.z % 2 == 0]  # even k only
    moved = next(m for t, m in messages if t == wire.MOTOR.name)
    moved.header.stamp.nanosec += 1  # 1 ns off: no match
    rec, _, _ = evaluate.load_recording(write_bag(tmp_path / 'gaps', messages))
    force = rec.wrench[:, 0]
    np.testing.assert_array_equal(force[0::2], 10.0 + np.arange(0, 40, 2))
    assert np.all(np.isnan(force[1::2]))
    assert np.all(np.isnan(rec.voltage[0])) and np.all(np.isfinite(rec.voltage[1:]))


def test_wrong_optional_type_is_a_note_not_an_error(tmp_path):
    messages = [(t, m) for t, m in flight_messages(n=30, optional=())]
    messages.append((wire.WRENCH.name, pose(T0, [0, 0, 0], (0, 0, 0))))
    types = {**TYPES, wire.WRENCH.name: 'geometry_msgs/msg/PoseStamped'}
    ev = evaluate.evaluate_bag(write_bag(tmp_path / 'odd', messages, types=types))
    about = [n for n in ev.notes if wire.WRENCH.name in n]
    assert len(about) == 1 and about[0].startswith('warning: ')
    assert '/quad_smc/wrench is geometry_msgs/msg/PoseStamped' in about[0]
    assert np.all(np.isnan(ev.recording.wrench))


def test_missing_reference_names_the_bag_and_topic(tmp_path, capsys):
    bag = write_bag(tmp_path / 'no_ref', [(t, m) for t, m in flight_messages(n=20)
                                          if t != wire.REFERENCE.name])
    with pytest.raises(EvalError, match=wire.REFERENCE.name) as info:
        evaluate.load_recording(bag)
    assert str(bag) in str(info.value) and wire.TRUTH.name in str(info.value)
    assert cli.main(['eval', str(bag), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert 'no_ref' in err and wire.REFERENCE.name in err and 'required' in err
    assert not (tmp_path / 'out').exists()


def test_wrong_pose_type_is_an_error(tmp_path):
    bag = write_bag(tmp_path / 'wrong', flight_messages(n=20))
    with pytest.raises(EvalError, match='/quad_smc/motor_command is sensor_msgs/msg/JointState'):
        evaluate.load_recording(bag, Topics(pose=wire.MOTOR.name, motor='/unused'))


# --- the wire contract: a message off it fails loudly, naming the topic and the field -----------

def test_a_renamed_joint_fails_naming_the_topic_and_field(tmp_path, capsys):
    """Before the contract, a surface named otherwise left its column NaN, silently."""
    messages = flight_messages(n=20)
    for topic, msg in messages:
        if topic == wire.SURFACES.name:
            msg.name = [*wire.SURFACE_NAMES[:5], 's_yaw']
    bag = write_bag(tmp_path / 'renamed', messages)
    with pytest.raises(EvalError, match=r'renamed: /quad_smc/sliding_surfaces: name: .*s_yaw'):
        evaluate.load_recording(bag)
    assert cli.main(['eval', str(bag), '--out', str(tmp_path / 'out')]) == 2
    assert '/quad_smc/sliding_surfaces: name: ' in capsys.readouterr().err


def test_a_renamed_field_fails_naming_the_topic_and_field(tmp_path, monkeypatch):
    """rosbags builds its message classes from the bag's own definitions: a motor command whose
    definition calls its voltages ``efforts`` has no ``effort``, and eval says so."""
    real = evaluate.deserialize

    def renamed(reader, data, type_name):
        msg = real(reader, data, type_name)
        if type_name != wire.MOTOR.type_name or 'rotor_1' not in msg.name:
            return msg
        return SimpleNamespace(header=msg.header, name=msg.name, efforts=msg.effort,
                               velocity=msg.velocity)

    monkeypatch.setattr(evaluate, 'deserialize', renamed)
    bag = write_bag(tmp_path / 'efforts', flight_messages(n=20))
    with pytest.raises(EvalError, match='/quad_smc/motor_command: effort: no such field'):
        evaluate.load_recording(bag)


def test_a_wrench_in_another_frame_fails_naming_it(tmp_path):
    messages = flight_messages(n=20)
    for topic, msg in messages:
        if topic == wire.WRENCH.name:
            msg.header.frame_id = wire.WORLD
    with pytest.raises(EvalError, match="/quad_smc/wrench: header.frame_id: expected 'base_link'"):
        evaluate.load_recording(write_bag(tmp_path / 'frames', messages))


def test_a_pose_topic_from_elsewhere_keeps_its_own_frames(tmp_path):
    """A vehicle's Odometry names its frames its own way: only the contract's topics are held
    to the contract's frames."""
    messages = []
    for topic, msg in flight_messages(n=20, optional=()):
        if topic == wire.TRUTH.name:
            topic, msg.header.frame_id, msg.child_frame_id = '/odom', 'odom', 'base_footprint'
        messages.append((topic, msg))
    bag = write_bag(tmp_path / 'odom', messages, types={**TYPES, '/odom': ODOMETRY})
    rec, _, _ = evaluate.load_recording(bag, Topics(pose='/odom'))
    np.testing.assert_allclose(rec.velocity, np.tile([0.1, 0.2, 0.3], (20, 1)))


def test_not_a_bag_is_an_error(tmp_path):
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'junk_0.mcap').write_bytes(b'not an mcap file')
    for bag in (tmp_path / 'junk', tmp_path / 'nowhere'):
        with pytest.raises(EvalError, match='unreadable bag'):
            evaluate.load_recording(bag)


# --- a real vehicle's pose -----------------------------------------------------------------------

def test_pose_stamped_is_held_and_differentiated(tmp_path):
    """120 Hz mocap, 3 ms after the 100 Hz reference: the latest pose at or before each step."""
    pose_ns = T0 + 3_000_000 + np.arange(240) * 8_333_333
    ref_ns = T0 + np.arange(200) * PERIOD_NS
    messages = [(POSE, pose(int(s), [(s - T0) / 1e9, 0.5, 1.0],
                                               (0.0, 0.0, 0.2 * (s - T0) / 1e9)))
                for s in pose_ns]
    messages += [(wire.REFERENCE.name, pose(int(s), [(s - T0) / 1e9, 0.5, 1.0], (0, 0, 0)))
                 for s in ref_ns]
    messages.sort(key=lambda tm: tm[1].header.stamp.sec * 10**9 + tm[1].header.stamp.nanosec)
    bag = write_bag(tmp_path / 'mocap', messages)
    ev = evaluate.evaluate_bag(bag, topics=Topics(pose=POSE))
    rec = ev.recording
    assert any('1 reference samples precede the first pose' in n for n in ev.notes)
    assert len(rec.t) == 199 and rec.t[0] == 0.01  # t still counts from the first reference
    held = pose_ns[np.searchsorted(pose_ns, ref_ns[1:], side='right') - 1]
    np.testing.assert_allclose(rec.position[:, 0], (held - T0) / 1e9, atol=1e-15)
    np.testing.assert_allclose(rec.error, (ref_ns[1:] - held) / 1e9, atol=1e-12)
    np.testing.assert_allclose(rec.velocity, np.tile([1.0, 0.0, 0.0], (199, 1)), atol=1e-9)
    np.testing.assert_allclose(rec.state['euler_rate'], np.tile([0.0, 0.0, 0.2], (199, 1)),
                               atol=1e-9)
    assert ev.report['max_error_m'] == pytest.approx(np.max((ref_ns[1:] - held) / 1e9), abs=1e-12)
    assert ev.report['max_error_m'] < 1 / 120


# --- truncation ----------------------------------------------------------------------------------

def test_truncated_bag_evaluates_the_readable_part(tmp_path, capsys):
    bag = write_bag(tmp_path / 'cut', flight_messages(), chunk_size=8192)
    mcap = bag / 'cut_0.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    ev = evaluate.evaluate_bag(bag)
    assert any('truncated' in n and n.startswith('warning') for n in ev.notes)
    assert 0 < len(ev.recording.t) < N
    assert ev.report['rmse_m'] == pytest.approx(OFFSET_M, abs=1e-12)
    assert ev.report['duration_s'] == len(ev.recording.t) / RATE_HZ
    assert cli.main(['eval', str(bag), '--out', str(tmp_path / 'out')]) == 0
    assert 'truncated' in capsys.readouterr().err
    rows = (tmp_path / 'out' / 'timeseries.csv').read_text().splitlines()
    assert len(rows) == len(ev.recording.t) + 1


def test_hold_is_nan_before_the_first_pose():
    s = evaluate.Series(evaluate.ODOMETRY, np.array([10, 20]), np.arange(24.0).reshape(2, 12))
    state = evaluate.hold(s, np.array([5, 10, 15, 20, 99]))
    assert np.all(np.isnan(state[0]))
    np.testing.assert_array_equal(state[1:, 0], [0.0, 0.0, 12.0, 12.0])


def test_a_gap_on_the_pose_topic_is_noted(tmp_path):
    messages = [(t, m) for k, (t, m) in enumerate(flight_messages(n=100, optional=()))
                if not (t == wire.TRUTH.name and 40 <= k // 2 < 70)]
    ev = evaluate.evaluate_bag(write_bag(tmp_path / 'gap', messages))
    assert any('held up to 0.3 s old' in n for n in ev.notes)
    np.testing.assert_array_equal(ev.recording.position[40:70], ev.recording.position[[39]] *
                                  np.ones((30, 1)))
    assert not any('held' in n for n in evaluate.evaluate_bag(
        write_bag(tmp_path / 'nogap', flight_messages(n=100, optional=()))).notes)


# --- other storage ------------------------------------------------------------------------------

def test_a_sqlite3_bag_gives_the_same_report(full, tmp_path):
    """The same flight written by rosbags into a rosbag2 sqlite3 bag, the pose as a
    PoseWithCovarianceStamped: the report of the MCAP bag, the pose held and differentiated."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    _, mcap_bag, out = full
    expected = json.loads((out / 'report.json').read_text())
    types = {**TYPES, POSE: 'geometry_msgs/msg/PoseWithCovarianceStamped'}
    store = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / 'circle_flight'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {}
        for topic, msg in flight_messages():
            if topic == wire.TRUTH.name:  # the same pose, without the twist
                odom, msg = msg, PoseWithCovarianceStamped(header=msg.header)
                msg.pose.pose = odom.pose.pose
                topic = POSE
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, types[topic], typestore=store)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            writer.write(conns[topic], stamp, serialize_message(msg))
    assert any(bag.glob('*.db3'))
    ev = evaluate.evaluate_bag(bag, topics=Topics(pose=POSE))
    r = json.loads(json.dumps(evaluate.report._jsonable(ev.report)))
    assert r == expected
    t = ev.recording.t[2:-2]
    np.testing.assert_allclose(ev.recording.velocity[2:-2], np.column_stack(
        [-0.5 * np.sin(0.5 * t), 0.5 * np.cos(0.5 * t), np.full(len(t), 0.1)]), atol=1e-3)
