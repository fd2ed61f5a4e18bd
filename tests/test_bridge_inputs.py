"""The bridge's udp and replay sources over real Fast DDS, the bridge in its own process:
several bodies per datagram, frame gaps, bad and refused datagrams, occlusion, a capture file
made live; a CSV replayed and the same data sent as UDP publish the same poses; replay timing,
loops, and a malformed file refused at start naming its line and column."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest
import test_bridge_node as tb
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from test_bridge_node import START_S, Probe, kill, params, start_bridge, stop, wait_for_bridge

from quad_core import messages as m
from quad_core.vicon_stream import ViconObject, encode, object_of
from quad_mocap_bridge import sources
from quad_mocap_bridge.replay import span_ns

DATA = Path(__file__).resolve().parents[1] / 'src' / 'quad_mocap_bridge' / 'test' / 'data'
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')
# The bridge tests' fixtures: the test's ROS domain, a body name and the probe node (its
# environment, env, is conftest's).
domain, body, probe = tb.domain, tb.body, tb.probe


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


DEEP_BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


def listen(probe: Probe, body: str) -> list[PoseStamped]:
    got: list[PoseStamped] = []
    # Best effort like SensorDataQoS, but deep: a busy machine can stall this test process
    # longer than 5 poses, and what is checked is what the bridge sent.
    probe.node.create_subscription(PoseStamped, f'/vrpn_mocap/{body}/pose', got.append,
                                   DEEP_BEST_EFFORT)
    return got


def sender(address: str = '127.0.0.1') -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((address, 0))
    return s


def last_status(probe: Probe, name: str) -> dict:
    found = probe.status(name)
    return found[-1] if found else {}


def poses_of(msgs: list[PoseStamped]) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns, rows of position and quaternion w, x, y, z)."""
    stamps = np.array([m.stamp_ns(p.header.stamp) for p in msgs], dtype=np.int64)
    rows = np.array([np.concatenate(m.from_pose(p)[1:]) for p in msgs])
    return stamps, rows


def test_udp_bodies_gaps_bad_refused_occluded_and_captured(tmp_path, env, probe, body):
    port, cap = free_port(), tmp_path / 'live.vcap'
    bridge = start_bridge(env, *params(body=body, source='udp', diagnostics_period_s=0.2,
                                       **{'udp.port': port, 'udp.allow': "['127.0.0.1']",
                                          'udp.capture_path': str(cap),
                                          'udp.bodies': "['lid']"}))
    lid = listen(probe, 'lid')
    good, other = sender(), sender('127.0.0.2')
    try:
        wait_for_bridge(probe, body)
        probe.spin_until(lambda: False, 0.5)
        for n in (1, 2, 3, 6, 7, 8, 9, 10):  # frames 4 and 5 lost
            objects = [ViconObject(body, (10.0 * n, 0.0, 1000.0), (0.0, 0.0, 0.1)),
                       ViconObject('lid', (0.0, 5.0 * n, 0.0), (0.0, 0.0, 0.0))]
            good.sendto(encode(n, objects[:1] if n == 7 else objects), ('127.0.0.1', port))
            if n == 3:
                good.sendto(encode(4, objects)[:60], ('127.0.0.1', port))  # cut short
                other.sendto(encode(4, objects), ('127.0.0.1', port))  # not allowed
            probe.spin_until(lambda: False, 0.01)
        done = lambda: last_status(probe, 'udp').get('packets') == '8' and len(lid) == 7  # noqa
        assert probe.spin_until(done, 10.0), last_status(probe, 'udp')
        probe.spin_until(lambda: False, 0.5)
        code, err = stop(bridge)
    finally:
        good.close()
        other.close()
        kill(bridge)
    assert code == 0, err
    assert len(probe.poses) == 8 and len(lid) == 7
    assert all(p.header.frame_id == 'world' for p in probe.poses + lid)
    assert [round(p.pose.position.x, 9) for p in probe.poses] == [
        0.01 * n for n in (1, 2, 3, 6, 7, 8, 9, 10)]
    assert lid[-1].pose.position.y == pytest.approx(0.05)
    udp = last_status(probe, 'udp')
    assert {k: udp[k] for k in ('dropped_frames', 'bad_packets', 'bad_bad_block_size',
                                'refused_sources', 'missing_objects')} == {
        # Frame 4 came cut short, so it counts as lost with frame 5.
        'dropped_frames': '2', 'bad_packets': '1', 'bad_bad_block_size': '1',
        'refused_sources': '1', 'missing_objects': '1'}
    assert udp['level'] == b'\x01'
    assert last_status(probe, 'lid')['occluded'] == '1'
    captured = sources.read(cap)  # the recorder: every allowed datagram, as received
    assert [f.frame_number for f in captured.frames] == [1, 2, 3, 6, 7, 8, 9, 10]
    assert 'bad_block_size' in captured.notes[0]


def _replay_csv(tmp_path, env, probe, csv: Path) -> tuple[list, list, dict]:
    # At recorded timing: a burst overflows the subscriber's SensorDataQoS history (depth 5).
    probe.diagnostics.clear()  # a previous replay's 'done' must not end this one's wait
    bridge = start_bridge(env, *params(body='quad', source='replay', diagnostics_period_s=0.1,
                                       **{'replay.path': str(csv), 'replay.rate_factor': 1.0,
                                          'replay.wait_subscribers': 1,
                                          'replay.start_delay_s': 0.5}))
    quad, lid = listen(probe, 'quad'), listen(probe, 'lid')
    try:
        wait_for_bridge(probe, 'quad')
        assert probe.spin_until(lambda: last_status(probe, 'replay').get('done') == 'True',
                                10.0), last_status(probe, 'replay')
        probe.spin_until(lambda: False, 0.3)
        code, err = stop(bridge)
    finally:
        kill(bridge)
    assert code == 0, err
    return list(quad), list(lid), last_status(probe, 'replay')


def test_replayed_csv_and_the_same_data_over_udp_publish_the_same_poses(tmp_path, env, probe):
    csv = DATA / 'nexus_segments.csv'
    for _ in range(2):  # best effort: a loaded machine may lose a pose the bridge did send
        quad, lid, replay = _replay_csv(tmp_path, env, probe, csv)
        assert (replay['frames_sent'], replay['gaps'], replay['poses_published']) == (
            '20', '2', '38')
        if len(quad) == len(lid) == 19:
            break
    csv_counts = (last_status(probe, 'quad')['occluded'], last_status(probe, 'lid')['occluded'])

    rec, port = sources.read(csv), free_port()
    probe.diagnostics.clear()
    bridge = start_bridge(env, *params(body='quad', source='udp', diagnostics_period_s=0.1,
                                       **{'udp.address': '127.0.0.1', 'udp.port': port,
                                          'udp.stamp': 'frame',
                                          'udp.frame_period_s': 0.01,
                                          'udp.repeat_is_occlusion': 'false',
                                          'udp.bodies': ['lid']}))
    udp_quad, udp_lid = listen(probe, 'quad'), listen(probe, 'lid')
    out = sender()
    try:
        wait_for_bridge(probe, 'quad')
        assert probe.spin_until(lambda: probe.node.count_publishers('/vrpn_mocap/lid/pose') > 0,
                                START_S)  # udp.bodies: published from the start
        probe.spin_until(lambda: False, 0.5)
        for frame in rec.frames:
            objects = [object_of(p.body, p.position, p.quaternion) for p in frame.poses]
            out.sendto(encode(frame.frame_number, objects), ('127.0.0.1', port))
            probe.spin_until(lambda: False, 0.005)
        assert probe.spin_until(lambda: len(udp_quad) == 19 and len(udp_lid) == 19, 10.0)
        probe.spin_until(lambda: False, 0.3)
        code, err = stop(bridge)
    finally:
        out.close()
        kill(bridge)
    assert code == 0, err
    for a, b in ((quad, udp_quad), (lid, udp_lid)):
        (sa, ra), (sb, rb) = poses_of(a), poses_of(b)
        assert len(a) == len(b) == 19
        np.testing.assert_array_equal(sa - sa[0], sb - sb[0])  # the same frame spacing
        np.testing.assert_allclose(ra, rb, rtol=0, atol=1e-12)
    assert (last_status(probe, 'quad')['occluded'], last_status(probe, 'lid')['occluded']) \
        == csv_counts == ('1', '1')


def test_replay_publishes_every_body_from_the_start_and_waits_for_each(tmp_path, env, probe):
    bridge = start_bridge(env, *params(body='quad', source='replay', diagnostics_period_s=0.1,
                                       **{'replay.path': str(DATA / 'nexus_segments.csv'),
                                          'replay.wait_subscribers': 1}))
    quad = listen(probe, 'quad')
    try:
        # The file's other body has its publisher before its first pose, so a subscriber can match.
        assert probe.spin_until(lambda: probe.node.count_publishers('/vrpn_mocap/lid/pose') > 0,
                                START_S), 'no publisher for lid'
        assert probe.spin_until(lambda: last_status(probe, 'replay'), 10.0)
        probe.spin_until(lambda: False, 1.0)
        # quad has its subscriber, lid none yet: nothing is sent.
        assert last_status(probe, 'replay')['frames_sent'] == '0' and not quad
        listen(probe, 'lid')
        assert probe.spin_until(lambda: last_status(probe, 'replay').get('done') == 'True', 10.0)
        code, err = stop(bridge)
    finally:
        kill(bridge)
    assert code == 0, err
    assert last_status(probe, 'replay')['frames_sent'] == '20'


def test_replay_at_recorded_timing_looped_and_a_bad_file_refused(tmp_path, env, probe):
    csv = DATA / 'euroc_vicon0.csv'  # 11 poses over 55 ms
    bridge = start_bridge(env, *params(body='vicon0', source='replay',
                                       **{'replay.path': str(csv), 'replay.rate_factor': 0.25,
                                          'replay.loop': 'true'}))
    arrived: list[float] = []
    probe.node.create_subscription(PoseStamped, '/vrpn_mocap/vicon0/pose',
                                   lambda msg: (probe.poses.append(msg),
                                                arrived.append(time.monotonic())),
                                   qos_profile_sensor_data)
    try:
        wait_for_bridge(probe, 'vicon0')
        assert probe.spin_until(lambda: len(probe.poses) >= 25, 10.0)
        code, err = stop(bridge)
    finally:
        kill(bridge)
    assert code == 0, err
    stamps = [m.stamp_ns(p.header.stamp) for p in probe.poses]
    rec = sources.read(csv)
    file_stamps, span = [f.t_ns for f in rec.frames], span_ns(rec)
    # The first loop may go out before this subscriber matched: find the start of a loop.
    start = next(i for i, s in enumerate(stamps) if (s - file_stamps[0]) % span == 0)
    k = (stamps[start] - file_stamps[0]) // span
    assert stamps[start:start + 11] == [s + k * span for s in file_stamps]  # capture stamps
    assert all(b > a for a, b in zip(stamps, stamps[1:]))  # and increasing across loops
    assert arrived[start + 10] - arrived[start] > 0.15  # 55 ms at a quarter speed: 0.22 s

    bad = tmp_path / 'bad.csv'
    bad.write_text(csv.read_text().replace('0.801000', '0.8O1000'))
    proc = start_bridge(env, *params(source='replay', **{'replay.path': str(bad)}))
    try:
        _, err = proc.communicate(timeout=20)
    finally:
        kill(proc)
    assert proc.returncode == 2, err
    assert f'{bad}:3:2: ' in err and 'not a number' in err and 'Traceback' not in err
