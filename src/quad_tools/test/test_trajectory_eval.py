"""``quad eval`` of an estimate against a ground truth, on bags and files written here: a rosbag2
sqlite3 bag, a ROS 1 bag, an MCAP bag without metadata.yaml, a cut one, EuRoC and TUM files;
every pose type; the numbers checked against evo reading the same bags and files itself."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics, sync
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Reader as Ros2Reader
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from quad_tools import cli

# rosbags' message parser (lark) imports sre_parse.
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')
ROS2, ROS1 = get_typestore(Stores.ROS2_JAZZY), get_typestore(Stores.ROS1_NOETIC)
T0_NS = 1_403_715_273_262_142_976   # a EuRoC-like Unix stamp
AGREE = 1e-6
UNITS = {'f': metrics.Unit.frames, 'm': metrics.Unit.meters}
#: The estimate's frame: turned, moved and (for sim3) scaled from the world.
TURN, SHIFT, SCALE = Rotation.from_euler('zyx', [0.8, 0.05, -0.03]), np.array([2.0, -1.0, 0.3]), 1.0


# --- the two trajectories ------------------------------------------------------------------------

def truth(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A smooth flight: a wobbly ellipse at 1-2 m/s, climbing, yawing along."""
    position = np.column_stack([2.0 * np.cos(0.6 * t) + 0.2 * np.sin(2.1 * t),
                                1.2 * np.sin(0.6 * t), 1.0 + 0.3 * np.sin(0.4 * t)])
    euler = np.column_stack([0.1 * np.sin(1.3 * t), 0.1 * np.cos(1.1 * t), 0.6 * t + 0.5])
    return position, Rotation.from_euler('xyz', euler).as_quat()[:, [3, 0, 1, 2]]


@pytest.fixture(scope='module')
def flight():
    """Ground truth at 100 Hz for 8 s; an estimate at about 40 Hz, 3 ms late, drifting and
    noisy, in the odometry frame (turned and moved)."""
    rng = np.random.default_rng(4)
    t_true = np.arange(800) * 0.01
    t_est = np.sort(rng.choice(t_true, 320, replace=False)) + 0.003
    p_true, q_true = truth(t_true)
    p, q = truth(t_est - 0.003)
    drift = np.column_stack([0.01 * t_est, -0.005 * t_est, 0.0 * t_est])
    p = SCALE * TURN.apply(p + drift + rng.normal(0, 0.01, p.shape)) + SHIFT
    r = TURN * Rotation.from_quat(q[:, [1, 2, 3, 0]]) * Rotation.from_rotvec(
        rng.normal(0, 0.01, (len(q), 3)))
    return (t_true, p_true, q_true), (t_est, p, r.as_quat()[:, [3, 0, 1, 2]])


def stamp_ns(t: float) -> int:
    return T0_NS + round(t * 1e9)


# --- messages, built from rosbags' own classes ---------------------------------------------------

def _header(store, t: float, frame: str):
    time = store.types['builtin_interfaces/msg/Time'](*divmod(stamp_ns(t), 10**9))
    header = store.types['std_msgs/msg/Header']
    return header(seq=0, stamp=time, frame_id=frame) if store is ROS1 else \
        header(stamp=time, frame_id=frame)


def _pose(store, p, q):
    g = store.types
    return g['geometry_msgs/msg/Pose'](g['geometry_msgs/msg/Point'](*map(float, p)),
                                       g['geometry_msgs/msg/Quaternion'](*map(float, q[1:]),
                                                                         float(q[0])))


def _transform(store, t, parent, child, p, q):
    g = store.types
    transform = g['geometry_msgs/msg/Transform'](
        g['geometry_msgs/msg/Vector3'](*map(float, p)),
        g['geometry_msgs/msg/Quaternion'](*map(float, q[1:]), float(q[0])))
    return g['geometry_msgs/msg/TransformStamped'](_header(store, t, parent), child, transform)


def message(store, type_name: str, t: float, p, q, frame: str = 'world', child: str = ''):
    g = store.types
    cov = np.zeros(36)
    if type_name == 'nav_msgs/msg/Odometry':
        twist = g['geometry_msgs/msg/Twist'](g['geometry_msgs/msg/Vector3'](0.0, 0.0, 0.0),
                                            g['geometry_msgs/msg/Vector3'](0.0, 0.0, 0.0))
        return g[type_name](_header(store, t, frame), child or 'base_link',
                            g['geometry_msgs/msg/PoseWithCovariance'](_pose(store, p, q), cov),
                            g['geometry_msgs/msg/TwistWithCovariance'](twist, cov))
    if type_name == 'geometry_msgs/msg/PoseWithCovarianceStamped':
        return g[type_name](_header(store, t, frame),
                            g['geometry_msgs/msg/PoseWithCovariance'](_pose(store, p, q), cov))
    if type_name == 'geometry_msgs/msg/PoseStamped':
        return g[type_name](_header(store, t, frame), _pose(store, p, q))
    if type_name == 'geometry_msgs/msg/TransformStamped':
        return _transform(store, t, frame, child, p, q)
    raise AssertionError(type_name)


def write_rosbag2(path: Path, topics: dict[str, tuple], plugin: StoragePlugin) -> Path:
    """A rosbag2 bag written by rosbags (sqlite3 or MCAP), messages in stamp order."""
    with Ros2Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {topic: writer.add_connection(topic, spec[0], typestore=ROS2)
                 for topic, spec in topics.items()}
        for t_ns, topic, msg in _in_order(ROS2, topics):
            writer.write(conns[topic], t_ns, ROS2.serialize_cdr(msg, topics[topic][0]))
    return path


def write_ros1(path: Path, topics: dict[str, tuple]) -> Path:
    with Ros1Writer(path) as writer:
        conns = {topic: writer.add_connection(topic, spec[0], typestore=ROS1)
                 for topic, spec in topics.items()}
        for t_ns, topic, msg in _in_order(ROS1, topics):
            writer.write(conns[topic], t_ns, ROS1.serialize_ros1(msg, topics[topic][0]))
    return path


def _in_order(store, topics: dict[str, tuple]):
    """(log time, topic, message) of every topic's series, by time."""
    out = []
    for topic, (type_name, series, frames) in topics.items():
        for t, p, q in zip(*series):
            out.append((stamp_ns(t), topic, message(store, type_name, t, p, q, **frames)))
    return sorted(out, key=lambda item: item[0])


# --- what evo says -------------------------------------------------------------------------------

def evo_stats(traj_ref: PoseTrajectory3D, traj_est: PoseTrajectory3D, align: str,
              max_diff: float, offset: float, delta: float, unit: str) -> dict:
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=max_diff,
                                                     offset_2=offset)
    if align != 'none':
        traj_est.align(traj_ref, correct_scale=align == 'sim3')
    out = {'pairs': traj_ref.num_poses}
    relations = {'translation_m': metrics.PoseRelation.translation_part,
                 'rotation_rad': metrics.PoseRelation.rotation_angle_rad}
    for name, relation in relations.items():
        ape = metrics.APE(relation)
        ape.process_data((traj_ref, traj_est))
        rpe = metrics.RPE(relation, delta, UNITS[unit])
        rpe.process_data((traj_ref, traj_est))
        out[f'ape_{name}'], out[f'rpe_{name}'] = ape.get_all_statistics(), \
            rpe.get_all_statistics()
    return out


def assert_agrees(report: dict, evo: dict) -> None:
    assert report['association']['pairs'] == evo['pairs']
    for kind in ('ape', 'rpe'):
        for name in ('translation_m', 'rotation_rad'):
            ours, theirs = report[kind][name], evo[f'{kind}_{name}']
            for key, value in theirs.items():
                assert ours[key] == pytest.approx(value, abs=AGREE), (kind, name, key)


def run_eval(tmp_path: Path, bag: Path, *args: str) -> dict:
    out = tmp_path / 'eval'
    assert cli.main(['eval', str(bag), '--out', str(out), *args]) == 0
    assert (out / 'trajectory.csv').is_file() and (out / 'plots' / 'trajectory.png').is_file()
    return json.loads((out / 'report.json').read_text())


# --- bags ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('align', ['none', 'se3', 'sim3'])
def test_sqlite3_bag_odometry_against_amcl_pose(tmp_path, flight, align):
    """The robot bag: /odom (Odometry) evaluated against /amcl_pose (PoseWithCovariance)."""
    reference, estimate = flight
    bag = write_rosbag2(tmp_path / 'robot', {
        '/odom': ('nav_msgs/msg/Odometry', estimate, {'frame': 'odom'}),
        '/amcl_pose': ('geometry_msgs/msg/PoseWithCovarianceStamped', reference, {})},
        StoragePlugin.SQLITE3)
    assert any(bag.glob('*.db3'))
    r = run_eval(tmp_path, bag, '--pose-topic', '/odom', '--reference-topic', '/amcl_pose',
                 '--align', align, '--max-diff', '0.004', '--offset', '-0.003', '--delta', '4')
    with Ros2Reader(bag) as reader:
        traj_ref = file_interface.read_bag_trajectory(reader, '/amcl_pose')
        traj_est = file_interface.read_bag_trajectory(reader, '/odom')
    assert_agrees(r, evo_stats(traj_ref, traj_est, align, 0.004, -0.003, 4, 'f'))
    assert r['report'] == 'trajectory' and r['estimate']['poses'] == 320
    assert r['association']['pairs'] == 320  # the offset undoes the 3 ms delay
    if align == 'none':   # in the odometry frame: off by the frame's 2.2 m and more
        assert r['ape']['translation_m']['min'] > 1.0
    else:                 # aligned: the noise and the drift
        assert r['ape']['translation_m']['rmse'] < 0.1
    if align == 'sim3':
        assert r['alignment']['scale'] == pytest.approx(1.0, abs=0.02)


def test_ros1_bag_against_a_transform_stamped_topic(tmp_path, flight):
    reference, estimate = flight
    bag = write_ros1(tmp_path / 'robot.bag', {
        '/odom': ('nav_msgs/msg/Odometry', estimate, {'frame': 'odom'}),
        '/vicon/body': ('geometry_msgs/msg/TransformStamped', reference,
                        {'frame': 'world', 'child': 'body'})})
    r = run_eval(tmp_path, bag, '--pose-topic', '/odom', '--reference-topic', '/vicon/body',
                 '--align', 'se3', '--delta', '1.0', '--delta-unit', 'meters')
    with Ros1Reader(bag) as reader:
        traj_ref = file_interface.read_bag_trajectory(reader, '/vicon/body')
        traj_est = file_interface.read_bag_trajectory(reader, '/odom')
    assert_agrees(r, evo_stats(traj_ref, traj_est, 'se3', 0.01, 0.0, 1.0, 'm'))
    assert r['association']['pairs'] == 320 and r['rpe']['delta_unit'] == 'meters'


def tf_bag(folder: Path, flight, name: str = 'tf') -> Path:
    """An MCAP bag in one zstd chunk, as ``ros2 bag record`` with compression writes it: both
    trajectories on /tf (with a third transform beside them, two per message) and the
    estimate also as PoseStamped; metadata.yaml removed, as a crash leaves it."""
    reference, estimate = flight
    rows = []
    for series, parent, child in ((reference, 'world', 'body'), (estimate, 'odom',
                                                                  'base_link')):
        for t, p, q in zip(*series):
            rows.append((stamp_ns(t), _transform(ROS2, t, parent, child, p, q)))
            rows.append((stamp_ns(t), _transform(ROS2, t, 'base_link', 'camera', p * 0, q)))
    rows.sort(key=lambda row: row[0])
    tf, pose = 'tf2_msgs/msg/TFMessage', 'geometry_msgs/msg/PoseStamped'
    bag = folder / name
    writer = Ros2Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conn_tf = writer.add_connection('/tf', tf, typestore=ROS2)
        conn_pose = writer.add_connection('/estimate', pose, typestore=ROS2)
        out = [(rows[k][0], conn_tf, ROS2.serialize_cdr(ROS2.types[tf](
            [r[1] for r in rows[k:k + 2]]), tf)) for k in range(0, len(rows), 2)]
        out += [(stamp_ns(t), conn_pose, ROS2.serialize_cdr(
            message(ROS2, pose, t, p, q, 'odom'), pose)) for t, p, q in zip(*estimate)]
        for t_ns, conn, data in sorted(out, key=lambda row: row[0]):
            writer.write(conn, t_ns, data)
    (bag / 'metadata.yaml').unlink()
    return bag


def evo_of(series) -> PoseTrajectory3D:
    """evo's trajectory of our series, stamps as evo computes them from a header."""
    t, p, q = series
    ns = [stamp_ns(v) for v in t]
    return PoseTrajectory3D(p, q, np.array([n // 10**9 + (n % 10**9) * 1e-9 for n in ns]))


def test_tf_frames_and_a_bag_without_metadata(tmp_path, flight):
    reference, estimate = flight
    bag = tf_bag(tmp_path, flight)
    r = run_eval(tmp_path, bag, '--pose-topic', '/tf', '--pose-frames', 'odom', 'base_link',
                 '--reference-topic', '/tf', '--reference-frames', '/world', 'body',
                 '--align', 'se3', '--max-diff', '0.004', '--offset', '-0.003')
    assert r['estimate']['frames'] == ['odom', 'base_link'] and r['estimate']['poses'] == 320
    assert r['reference']['poses'] == 800
    assert_agrees(r, evo_stats(evo_of(reference), evo_of(estimate), 'se3', 0.004, -0.003, 1,
                               'f'))
    # the same estimate as PoseStamped gives the same numbers
    same = run_eval(tmp_path, bag, '--pose-topic', '/estimate', '--reference-topic', '/tf',
                    '--reference-frames', 'world', 'body', '--align', 'se3', '--max-diff',
                    '0.004', '--offset', '-0.003')
    assert same['ape'] == r['ape'] and same['rpe'] == r['rpe']


def test_a_cut_bag_is_said_to_be_cut(tmp_path, flight, capsys):
    bag = tf_bag(tmp_path, flight, 'cut')
    mcap = bag / 'cut.mcap'
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size * 3 // 5])
    r = run_eval(tmp_path, bag, '--pose-topic', '/tf', '--pose-frames', 'odom', 'base_link',
                 '--reference-topic', '/tf', '--reference-frames', 'world', 'body')
    err = capsys.readouterr().err
    assert 'warning' in err and 'truncated' in err and 'cut.mcap' in err
    assert 'inside a zstd chunk: kept its first' in err
    (cut,) = r['truncated']
    assert cut['file'].endswith('cut.mcap') and not cut['data_complete']
    assert cut['cut_chunk']['messages'] > 0
    assert 100 < r['reference']['poses'] < 800
    assert not (bag / 'metadata.yaml').exists()  # the bag itself is left as it was


def test_tf_without_the_frames_names_what_is_there(tmp_path, flight, capsys):
    bag = tf_bag(tmp_path, flight)
    out = str(tmp_path / 'o')
    assert cli.main(['eval', str(bag), '--out', out, '--pose-topic', '/tf', '--pose-frames',
                     'map', 'base_link', '--reference-topic', '/estimate']) == 2
    err = capsys.readouterr().err
    assert 'no transform map -> base_link on /tf' in err and 'odom -> base_link' in err
    assert cli.main(['eval', str(bag), '--out', out, '--pose-topic', '/tf',
                     '--reference-topic', '/estimate']) == 2
    assert 'give its parent and child frames' in capsys.readouterr().err
    assert cli.main(['eval', str(bag), '--out', out, '--pose-topic', '/nope',
                     '--reference-topic', '/estimate']) == 2
    assert 'no topic /nope (topics: /estimate (geometry_msgs/msg/PoseStamped), /tf' in \
        capsys.readouterr().err
    assert not Path(out).exists()


# --- ground-truth files --------------------------------------------------------------------------

def euroc_groundtruth(path: Path, series) -> Path:
    """state_groundtruth_estimate0/data.csv: 17 columns, ', ' separated as EuRoC writes it."""
    t, p, q = series
    head = ('#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], '
            'q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], '
            'b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], '
            'b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]')
    v = np.gradient(p, t, axis=0)
    lines = [head] + [','.join([str(stamp_ns(tk))] + [f'{x:.9f}' for x in (*pk, *qk, *vk)]
                               + ['0.0'] * 6) for tk, pk, qk, vk in zip(t, p, q, v)]
    path.write_text('\n'.join(lines) + '\n')
    return path


def tum(path: Path, series) -> Path:
    t, p, q = series
    lines = ['# timestamp tx ty tz qx qy qz qw'] + [
        f'{stamp_ns(tk) / 1e9:.9f} ' + ' '.join(f'{x:.9f}' for x in (*pk, *qk[1:], qk[0]))
        for tk, pk, qk in zip(t, p, q)]
    path.write_text('\n'.join(lines) + '\n')
    return path


@pytest.mark.parametrize('fmt', ['euroc_groundtruth', 'tum'])
def test_against_a_ground_truth_file(tmp_path, flight, fmt):
    reference, estimate = flight
    bag = write_rosbag2(tmp_path / 'robot', {
        '/odom': ('nav_msgs/msg/Odometry', estimate, {'frame': 'odom'})}, StoragePlugin.MCAP)
    if fmt == 'tum':
        path = tum(tmp_path / 'groundtruth.txt', reference)
        traj_ref = file_interface.read_tum_trajectory_file(path)
    else:
        path = euroc_groundtruth(tmp_path / 'data.csv', reference)
        traj_ref = file_interface.read_euroc_csv_trajectory(path)
    r = run_eval(tmp_path, bag, '--pose-topic', '/odom', '--reference-file', str(path),
                 '--align', 'sim3', '--max-diff', '0.004', '--offset', '-0.003')
    assert r['reference']['format'] == 'auto' and r['reference']['poses'] == 800
    with Ros2Reader(bag) as reader:
        traj_est = file_interface.read_bag_trajectory(reader, '/odom')
    assert_agrees(r, evo_stats(traj_ref, traj_est, 'sim3', 0.004, -0.003, 1, 'f'))


def test_bad_options_exit_2(tmp_path, flight, capsys):
    _, estimate = flight
    bag = write_rosbag2(tmp_path / 'robot', {
        '/odom': ('nav_msgs/msg/Odometry', estimate, {})}, StoragePlugin.SQLITE3)
    out = str(tmp_path / 'o')
    base = ['eval', str(bag), '--out', out, '--pose-topic', '/odom', '--reference-topic', '/odom']
    assert cli.main(base + ['--delta', '1.5']) == 2
    assert 'delta' in capsys.readouterr().err
    assert cli.main(base + ['--settle', '3']) == 2
    assert 'flight report' in capsys.readouterr().err
    assert cli.main(base[:4] + ['--report', 'flight', '--reference-file', str(bag)]) == 2
    assert '--reference-file' in capsys.readouterr().err
    far = tum(tmp_path / 'far.txt', (np.arange(5) + 1000.0, np.zeros((5, 3)),
                                     np.tile([1.0, 0, 0, 0], (5, 1))))
    assert cli.main(base[:6] + ['--reference-file', str(far)]) == 2
    assert 'no matching stamps' in capsys.readouterr().err
    assert not Path(out).exists()
    shutil.rmtree(bag)
