"""quad_core.pose_files: TUM, CSV and EuRoC files and bag topics, read exactly; bad files named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_core import pose_files
from quad_core.pose_files import PoseFileError


def test_tum_stamps_are_exact_and_the_quaternion_w_first(tmp_path):
    path = tmp_path / 'traj.txt'
    path.write_text('# timestamp tx ty tz qx qy qz qw\n'
                    '1305031102.175304 1.0 2.0 3.0 0.0 0.0 0.7071067811865476 '
                    '0.7071067811865476\n\n'
                    '1305031102.211214 1.5 2.0 3.0 0 0 0 1\n')
    poses = pose_files.read(path)
    assert poses.format == 'tum' and poses.lines == (2, 4)
    assert poses.t_ns.tolist() == [1305031102175304000, 1305031102211214000]
    assert poses.t.tolist() == [1305031102.175304, 1305031102.211214]  # as evo parses them
    np.testing.assert_allclose(poses.quaternion[0], [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    poses.check()
    poses.check_increasing()


def test_csv_with_yaw_with_a_quaternion_and_with_ns(tmp_path):
    yaw = tmp_path / 'yaw.csv'
    yaw.write_text('t,x,y,z,yaw\n0.0,1,2,3,0.5\n0.005,1,2,3,-0.5\n')
    q = pose_files.read(yaw).quaternion
    np.testing.assert_allclose(q[1], [math.cos(-0.25), 0, 0, math.sin(-0.25)])
    full = tmp_path / 'q.csv'
    full.write_text('t_ns,qw,qx,qy,qz,x,y,z\n5,1,0,0,0,1,2,3\n')
    poses = pose_files.read(full)
    assert poses.format == 'csv' and poses.t_ns.tolist() == [5]
    np.testing.assert_array_equal(poses.position, [[1, 2, 3]])
    bare = tmp_path / 'bare.csv'
    bare.write_text('t,x,y,z\n0,0,0,0\n')
    np.testing.assert_array_equal(pose_files.read(bare).quaternion, [[1, 0, 0, 0]])


def test_euroc_vicon0_with_an_occluded_row(tmp_path):
    path = tmp_path / 'data.csv'
    path.write_text('#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],'
                    'q_RS_x [],q_RS_y [],q_RS_z []\n'
                    '1403715273262142976,0.8,2.1,-0.5,1,0,0,0\n'
                    '1403715273267142976,,,,,,,\n'
                    '1403715273272142976,0.81,2.1,-0.5,1,0,0,0\n')
    poses = pose_files.read(path)
    assert poses.format == 'euroc' and poses.velocity is None
    assert poses.gaps == ((1403715273267142976, 3),) and len(poses) == 2
    assert poses.t.tolist() == [1403715273262142976 / 1e9, 1403715273272142976 / 1e9]


@pytest.mark.parametrize('text, fmt, what', [
    ('0 1 2 3 0 0 0\n', 'tum', ':1:8: a TUM line has 8 values'),
    ('x 1 2 3 0 0 0 1\n', 'tum', ':1:1: timestamp: not a number'),
    ('0 1 2 nan 0 0 0 1\n', 'tum', ':1:4: pose: not finite'),
    ('t,x,y\n0,1,2\n', 'csv', ':1: the header must name z'),
    ('t,x,y,z\n0,1,2\n', 'csv', ':2:4: wrong column count'),
    ('#timestamp,p_RS_R_x [m]\n', 'euroc', 'a EuRoC header has 8 columns'),
])
def test_malformed_files_are_named_with_line_and_column(tmp_path, text, fmt, what):
    path = tmp_path / 'bad.txt'
    path.write_text(text)
    with pytest.raises(PoseFileError) as err:
        pose_files.read(path, fmt)
    assert str(err.value).startswith(str(path)) and what in str(err.value), err.value


def test_check_names_the_first_bad_sample(tmp_path):
    path = tmp_path / 'q.txt'
    path.write_text('0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 2\n')
    with pytest.raises(PoseFileError, match=r'q.txt:2: quaternion of norm 2 is not a rotation'):
        pose_files.read(path).check()


def test_a_bag_topic_by_header_stamp(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    g = store.types
    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conn = writer.add_connection('/pose', 'geometry_msgs/msg/PoseStamped', typestore=store)
        for k in range(3):
            header = g['std_msgs/msg/Header'](g['builtin_interfaces/msg/Time'](10 + k, 5), 'w')
            pose = g['geometry_msgs/msg/Pose'](g['geometry_msgs/msg/Point'](k, 0.0, 0.0),
                                               g['geometry_msgs/msg/Quaternion'](0, 0, 0, 1))
            msg = g['geometry_msgs/msg/PoseStamped'](header, pose)
            writer.write(conn, 99 - k, store.serialize_cdr(msg, 'geometry_msgs/msg/PoseStamped'))
    poses = pose_files.read(bag, 'bag', topic='/pose')
    assert sorted(poses.t_ns.tolist()) == [10_000_000_005, 11_000_000_005, 12_000_000_005]
    assert poses.t.tolist() == sorted(poses.t.tolist(), reverse=True)  # bag (log time) order
    with pytest.raises(PoseFileError, match=r'no topic /odom \(topics: /pose '
                                            r'\(geometry_msgs/msg/PoseStamped\)\)'):
        pose_files.read(bag, 'bag', topic='/odom')
