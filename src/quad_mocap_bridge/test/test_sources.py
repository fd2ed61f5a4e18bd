"""File readers: Nexus Segments, Motive, EuRoC, UDP captures and bags, each against values known
from the fixture; occlusion reported as gaps; every malformed file named by file, line, column."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from quad_core.vicon_stream import ViconObject, encode
from quad_mocap_bridge import capture, sources
from quad_mocap_bridge.replay import map_body
from quad_mocap_bridge.sources import MocapFileError

DATA = Path(__file__).parent / 'data'
NEXUS, MOTIVE, EUROC = DATA / 'nexus_segments.csv', DATA / 'motive_1.21_head.csv', \
    DATA / 'euroc_vicon0.csv'
H = math.sqrt(0.5)


def yaw_quat(a: float) -> list[float]:
    return [math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)]


def test_nexus_segments_units_rotation_and_gaps():
    rec = sources.read(NEXUS)
    assert rec.format == 'nexus' and rec.time_kind == 'relative'
    assert rec.bodies == ('quad', 'lid')
    assert len(rec.frames) == 20  # the Segments rows only; Trajectories and Devices skipped
    assert [(g.body, g.line) for g in rec.gaps] == [('quad', 22), ('lid', 29)]
    frame = rec.frames[2]  # frame 3: RZ 9°, T (1030, −485, 1200) mm
    assert frame.frame_number == 3 and frame.t == pytest.approx(0.02)
    quad, lid = frame.poses
    np.testing.assert_allclose(quad.position, [1.03, -0.485, 1.2], atol=1e-12)
    np.testing.assert_allclose(quad.quaternion, yaw_quat(math.radians(9)), atol=1e-12)
    np.testing.assert_allclose(lid.quaternion, [H, H, 0, 0], atol=1e-12)
    assert [p.body for p in rec.frames[7].poses] == ['lid']  # quad occluded in frame 8


def test_nexus_euler_option_and_radians(tmp_path):
    text = NEXUS.read_text().replace('deg,deg,deg,mm', 'rad,rad,rad,mm')
    (tmp_path / 'rad.csv').write_text(text)
    rec = sources.read_nexus(tmp_path / 'rad.csv', rotation='euler_xyz')
    np.testing.assert_allclose(rec.frames[0].poses[1].quaternion,  # RX = 90 rad
                               [math.cos(45), math.sin(45), 0, 0], atol=1e-12)


def test_motive_quaternion_xyzw_metres_and_y_up():
    rec = sources.read(MOTIVE)
    assert rec.format == 'motive' and rec.bodies == ('Rigid_Body_1',)
    assert len(rec.frames) == 30 and rec.gaps == ()
    first = rec.frames[0]
    assert (first.frame_number, first.t) == (0, 0.0)
    # Row 8: rotation x y z w = 0.000035 0.000016 -0.000030 -1, position 0.060002 0.019150
    # 0.076611 m, Y-up: ENU (x, −z, y).
    pose = first.poses[0]
    np.testing.assert_allclose(pose.position, [0.060002, -0.076611, 0.019150])
    q = np.array([-1.0, 0.000035, 0.000030, 0.000016])
    np.testing.assert_allclose(pose.quaternion, q)
    assert rec.frames[1].t == pytest.approx(1 / 120, abs=1e-6)
    z_up = sources.read_motive(MOTIVE, up='z').frames[0].poses[0]
    np.testing.assert_allclose(z_up.position, [0.060002, 0.019150, 0.076611])


def test_motive_occluded_cells_are_gaps(tmp_path):
    lines = MOTIVE.read_text().splitlines()
    cells = lines[10].split(',')
    cells[2:9] = [''] * 7
    lines[10] = ','.join(cells)
    (tmp_path / 'occluded.csv').write_text('\n'.join(lines) + '\n')
    rec = sources.read(tmp_path / 'occluded.csv')
    assert [(g.body, g.line) for g in rec.gaps] == [('Rigid_Body_1', 11)]
    assert len(rec.frames) == 30 and rec.poses() == 29


def test_euroc_ns_stamps_and_w_first():
    rec = sources.read(EUROC)
    assert rec.format == 'euroc' and rec.time_kind == 'capture'
    assert [(g.body, g.line) for g in rec.gaps] == [('vicon0', 8)]
    assert len(rec.frames) == 11
    assert rec.frames[1].t_ns == 1403715273267142976
    pose = rec.frames[1].poses[0]
    np.testing.assert_allclose(pose.position, [0.801, 2.1, -0.498])
    np.testing.assert_allclose(pose.quaternion, yaw_quat(0.01), atol=1e-9)


def test_capture_round_trip_counts_and_a_cut_file(tmp_path):
    path = tmp_path / 'stream.vcap'
    quad = ViconObject('quad', (1000.0, 0.0, 500.0), (0.0, 0.0, math.pi / 2))
    with capture.CaptureWriter(path) as out:
        out.write(1_000_000_000, encode(5, [quad]))
        out.write(1_010_000_000, b'\x01\x02')  # truncated header
        out.write(1_020_000_000, encode(5, [quad]))  # repeated frame
        out.write(1_030_000_000, encode(7, [quad, ViconObject('box', (0, 0, 0), (0, 0, 0))]))
    rec = sources.read(path)
    assert rec.format == 'capture' and rec.time_kind == 'receive'
    assert [(f.frame_number, f.t_ns, [p.body for p in f.poses]) for f in rec.frames] == [
        (5, 1_000_000_000, ['quad']), (7, 1_030_000_000, ['quad', 'box'])]
    np.testing.assert_allclose(rec.frames[0].poses[0].position, [1.0, 0.0, 0.5])
    np.testing.assert_allclose(rec.frames[0].poses[0].quaternion, [H, 0, 0, H], atol=1e-15)
    assert "{'truncated_header': 1}" in rec.notes[0] and '1 repeated' in rec.notes[0]
    data = path.read_bytes()
    (tmp_path / 'cut.vcap').write_bytes(data[:-10])
    cut = sources.read(tmp_path / 'cut.vcap')
    assert len(cut.frames) == 1 and 'cut short' in cut.notes[0]
    (tmp_path / 'bad.vcap').write_bytes(b'NOTACAPT' + data[8:])
    with pytest.raises(MocapFileError, match='bad.vcap: offset 0'):
        capture.read_capture(tmp_path / 'bad.vcap')


POSE_DEF = '''std_msgs/Header header
geometry_msgs/Pose pose
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1'''


def test_bag_pose_topics(tmp_path):
    from mcap_ros2.writer import Writer

    bag = tmp_path / 'bag'
    bag.mkdir()
    with open(bag / 'bag_0.mcap', 'wb') as f:
        writer = Writer(f)
        schema = writer.register_msgdef('geometry_msgs/msg/PoseStamped', POSE_DEF)
        for k in range(3):
            msg = {'header': {'stamp': {'sec': 100, 'nanosec': 10_000_000 * k},
                              'frame_id': 'world'},
                   'pose': {'position': {'x': 0.1 * k, 'y': 0.0, 'z': 1.0},
                            'orientation': {'x': 0.0, 'y': 0.0, 'z': H, 'w': H}}}
            writer.write_message('/vrpn_mocap/cf1/pose', schema, msg, log_time=k, publish_time=k)
            writer.write_message('/reference', schema, msg, log_time=k, publish_time=k)
        writer.finish()
    rec = sources.read(bag)
    assert rec.format == 'bag' and rec.bodies == ('cf1',) and rec.time_kind == 'capture'
    assert [f.t_ns for f in rec.frames] == [100_000_000_000, 100_010_000_000, 100_020_000_000]
    np.testing.assert_allclose(rec.frames[2].poses[0].position, [0.2, 0.0, 1.0])
    np.testing.assert_allclose(rec.frames[2].poses[0].quaternion, [H, 0, 0, H])
    assert sources.read(bag, topics=('/reference',)).bodies == ('reference',)


def _edit(tmp_path: Path, source: Path, line: int, old: str, new: str) -> Path:
    lines = source.read_text().splitlines()
    assert old in lines[line - 1], lines[line - 1]
    lines[line - 1] = lines[line - 1].replace(old, new, 1)
    out = tmp_path / source.name
    out.write_text('\n'.join(lines) + '\n')
    return out


@pytest.mark.parametrize('source, line, old, new, where, what', [
    (NEXUS, 16, '1020', '1O20', ':16:6:', 'not a number'),
    (NEXUS, 16, ',500', '', ':16:14:', 'wrong column count'),
    (NEXUS, 14, 'mm,mm,mm,deg', 'in,mm,mm,deg', ':14:6:', "unknown length unit 'in'"),
    (NEXUS, 14, 'deg,deg,deg,mm', 'grad,deg,deg,mm', ':14:3:', "unknown angle unit 'grad'"),
    (NEXUS, 13, 'RX,RY,RZ,TX', 'RX,RY,TX,RZ', ':13:3:', 'expected RX,RY,RZ,TX,TY,TZ'),
    (NEXUS, 10, 'Segments', 'Segment', ':1:', 'no Segments section'),
    (MOTIVE, 1, 'Meters', 'Furlongs', ':1:18:', "unknown length unit 'Furlongs'"),
    (MOTIVE, 1, 'Quaternion', 'XYZ', ':1:16:', 'Rotation Type must be Quaternion'),
    (MOTIVE, 9, '0.008333', 'soon', ':9:2:', 'Time: not a number'),
    (MOTIVE, 9, '0.060004', 'nan', ':9:7:', 'not finite'),
    (EUROC, 3, '0.801000', 'x', ':3:2:', 'not a number'),
    (EUROC, 4, ',0.000000000,', ',', ':4:8:', 'wrong column count'),
    (EUROC, 1, 'q_RS_w []', 'q_RS_x []', ':1:5:', 'expected the header'),
])
def test_malformed_files_name_file_line_and_column(tmp_path, source, line, old, new, where,
                                                   what):
    path = _edit(tmp_path, source, line, old, new)
    with pytest.raises(MocapFileError) as err:
        sources.read(path)
    assert str(err.value).startswith(f'{path}{where}'), err.value
    assert what in str(err.value)


@pytest.mark.parametrize('source, keep, where', [
    (NEXUS, 12, ':13:'),   # the Segments section ends after its names row
    (MOTIVE, 4, ':5:'),    # no ID, Rotation/Position or label rows
    (EUROC, 0, ':1:'),
])
def test_missing_header_rows(tmp_path, source, keep, where):
    path = tmp_path / source.name
    path.write_text('\n'.join(source.read_text().splitlines()[:keep]) + ('\n' if keep else ''))
    with pytest.raises(MocapFileError, match='missing header row') as err:
        sources.read(path, fmt={'nexus_segments.csv': 'nexus', 'motive_1.21_head.csv':
                                'motive'}.get(source.name, 'euroc'))
    assert str(err.value).startswith(f'{path}{where}'), err.value


def test_unknown_format_and_body_names(tmp_path):
    shutil.copy(EUROC, tmp_path / 'x.txt')
    (tmp_path / 'x.txt').write_text('hello,world\n')
    with pytest.raises(MocapFileError, match='x.txt:1:1: unknown mocap file format'):
        sources.read(tmp_path / 'x.txt')
    assert sources.body_name('Rigid Body 1') == 'Rigid_Body_1'
    assert sources.body_name('3dm') == '_3dm'
    assert sources.topic_body('/vrpn_mocap/cf1/pose') == 'cf1'


def test_recorder_captures_live_datagrams(tmp_path):
    import socket
    import threading

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    out, count = tmp_path / 'live.vcap', []
    thread = threading.Thread(target=lambda: count.append(
        capture.record(out, '127.0.0.1', port, 1.0)))
    thread.start()
    quad = ViconObject('quad', (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
        for n in range(1, 4):
            threading.Event().wait(0.1)
            sender.sendto(encode(n, [quad]), ('127.0.0.1', port))
    thread.join()
    assert count == [3]
    assert [f.frame_number for f in sources.read(out).frames] == [1, 2, 3]


# --- EuRoC ground truth, and whose body a file is -------------------------------------------

GROUNDTRUTH_HEADER = (
    '#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], '
    'q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], '
    'b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], '
    'b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]')


def groundtruth_file(path: Path, n: int = 6, occluded: int | None = None) -> Path:
    """``state_groundtruth_estimate0/data.csv``: 200 Hz, 1 cm/sample in x, yawing 0.01 rad per
    sample, velocity and biases after the pose, as EuRoC writes them (', ' separated)."""
    rows = [GROUNDTRUTH_HEADER]
    for k in range(n):
        pose = [0.8 + 0.01 * k, 2.1, -0.5, *yaw_quat(0.01 * k)]
        cells = [str(1403715273262142976 + k * 5_000_000)] + [f'{v:.9f}' for v in pose] + \
            ['2.0', '0.0', '0.0', '-0.002', '0.021', '0.076', '-0.025', '0.136', '0.076']
        if k == occluded:
            cells[1:8] = [''] * 7
        rows.append(', '.join(cells))
    path.write_text('\n'.join(rows) + '\n')
    return path


def test_euroc_groundtruth_17_columns(tmp_path):
    path = groundtruth_file(tmp_path / 'data.csv', occluded=3)
    rec = sources.read(path)
    assert rec.format == 'euroc_groundtruth' and rec.time_kind == 'capture'
    assert rec.bodies == ('vicon0',) and len(rec.frames) == 5
    assert [(g.body, g.line) for g in rec.gaps] == [('vicon0', 5)]
    assert rec.frames[4].t_ns == 1403715273262142976 + 5 * 5_000_000  # exact, as in the file
    np.testing.assert_allclose(rec.frames[4].poses[0].position, [0.85, 2.1, -0.5], atol=1e-12)
    np.testing.assert_allclose(rec.frames[4].poses[0].quaternion, yaw_quat(0.05), atol=1e-9)
    assert sources.read(path, fmt='euroc_groundtruth').format == 'euroc_groundtruth'
    with pytest.raises(MocapFileError, match='17 columns'):
        sources.read(EUROC, fmt='euroc_groundtruth')
    bad = _edit(tmp_path, path, 1, 'v_RS_R_y [m s^-1]', 'v_y')
    with pytest.raises(MocapFileError, match=r':1:10: expected the header'):
        sources.read(bad)


def test_a_single_body_is_replayed_as_the_bridges_and_said_so():
    rec = sources.read(EUROC)
    mapped, note = map_body(rec, 'quad')
    assert mapped.bodies == ('quad',) and {g.body for g in mapped.gaps} == {'quad'}
    assert [f.poses[0].position.tolist() for f in mapped.frames] == [
        f.poses[0].position.tolist() for f in rec.frames]  # bit for bit
    assert [f.t_ns for f in mapped.frames] == [f.t_ns for f in rec.frames]
    assert 'names its body vicon0; replayed as the bridge\'s body quad' in note
    assert map_body(rec, 'vicon0') == (rec, None)


def test_several_bodies_none_of_them_ours_are_refused_naming_both():
    rec = sources.read(NEXUS)
    with pytest.raises(ValueError, match='the bodies quad, lid, not the bridge\'s body drone'):
        map_body(rec, 'drone')
    assert map_body(rec, 'lid') == (rec, None)  # one of them: the others keep their topics
