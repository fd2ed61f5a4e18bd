"""The bridge's udp and replay sources over real Fast DDS, the bridge in its own process:
several bodies per datagram, frame gaps, bad and refused datagrams, occlusion, a capture file
made live; a CSV replayed and the same data sent as UDP publish the same poses; replay timing,
loops, and a malformed file refused at start naming its line and column."""

from __future__ import annotations

import os
import pickle
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import test_bridge_node as tb
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from test_bridge_node import START_S, Probe, kill, params, start_bridge, stop, wait_for_bridge

from quad_core import wire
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
    wire.subscribe(probe.node, wire.MOCAP, got.append, qos=DEEP_BEST_EFFORT,
                   name=wire.mocap_topic(body))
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
    stamps = np.array([wire.stamp_ns(p.header.stamp) for p in msgs], dtype=np.int64)
    rows = np.array([np.concatenate(wire.decode_pose(p)[1:]) for p in msgs])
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

    # Frame stamps are exact where the frames are on the bridge's clock: simulation time, as
    # the simulator's stream in lockstep; /clock is published here at each frame's time.
    rec, port = sources.read(csv), free_port()
    probe.diagnostics.clear()
    bridge = start_bridge(env, *params(body='quad', source='udp', diagnostics_period_s=0.1,
                                       use_sim_time='true',
                                       **{'udp.address': '127.0.0.1', 'udp.port': port,
                                          'udp.stamp': 'frame',
                                          'udp.frame_period_s': 0.01,
                                          'udp.repeat_is_occlusion': 'false',
                                          'udp.bodies': ['lid']}))
    udp_quad, udp_lid = listen(probe, 'quad'), listen(probe, 'lid')
    clock = wire.advertise(probe.node, wire.CLOCK)
    out = sender()
    try:
        wait_for_bridge(probe, 'quad')
        assert probe.spin_until(lambda: probe.node.count_publishers(wire.mocap_topic('lid')) > 0,
                                START_S)  # udp.bodies: published from the start
        assert probe.spin_until(lambda: clock.get_subscription_count() > 0, START_S)
        probe.spin_until(lambda: False, 0.5)
        for frame in rec.frames:
            clock.publish(wire.encode_clock(frame.frame_number * 0.01))
            objects = [object_of(p.body, p.position, p.quaternion) for p in frame.poses]
            out.sendto(encode(frame.frame_number, objects), ('127.0.0.1', port))
            probe.spin_until(lambda: False, 0.01)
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
    """As fast as possible, too: a replay's stamps run ahead of the clock, which max_future_s
    must not refuse (it is for live sources)."""
    bridge = start_bridge(env, *params(body='quad', source='replay', diagnostics_period_s=0.1,
                                       **{'replay.path': str(DATA / 'nexus_segments.csv'),
                                          'replay.wait_subscribers': 1,
                                          'replay.rate_factor': 0.0}))
    quad = listen(probe, 'quad')
    try:
        # The file's other body has its publisher before its first pose, so a subscriber can match.
        assert probe.spin_until(lambda: probe.node.count_publishers(wire.mocap_topic('lid')) > 0,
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
    replay = last_status(probe, 'replay')
    assert (replay['frames_sent'], replay['poses_published']) == ('20', '38')


def test_replay_at_recorded_timing_looped_and_a_bad_file_refused(tmp_path, env, probe):
    csv = DATA / 'euroc_vicon0.csv'  # 11 poses over 55 ms
    bridge = start_bridge(env, *params(body='vicon0', source='replay',
                                       **{'replay.path': str(csv), 'replay.rate_factor': 0.25,
                                          'replay.loop': 'true'}))
    arrived: list[float] = []
    wire.subscribe(probe.node, wire.MOCAP, lambda msg: (probe.poses.append(msg),
                                                        arrived.append(time.monotonic())),
                   qos_profile_sensor_data, name=wire.mocap_topic('vicon0'))
    try:
        wait_for_bridge(probe, 'vicon0')
        assert probe.spin_until(lambda: len(probe.poses) >= 25, 10.0)
        code, err = stop(bridge)
    finally:
        kill(bridge)
    assert code == 0, err
    stamps = [wire.stamp_ns(p.header.stamp) for p in probe.poses]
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


def counts_of(status: dict, *keys: str) -> dict[str, int]:
    return {k: int(status.get(k, -1)) for k in keys}


#: Sends a schedule of datagrams (and signals to a process) at their times, from its own
#: process; real-time priority if the system allows it (it tells which), so that a busy machine
#: delays the bridge, not the sender: a Tracker sends each frame as it takes it.
SENDER = r"""
import os, pickle, signal, socket, sys, time
schedule = pickle.load(open(sys.argv[1], 'rb'))
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    print('realtime', flush=True)
except (AttributeError, OSError):
    print('normal', flush=True)
socks = {}
start = time.monotonic() + 0.2
for due, what, arg in schedule:
    while time.monotonic() < start + due:
        time.sleep(0.0002)
    if what == 'signal':
        os.kill(*arg)
        continue
    source, port, data = arg
    if source not in socks:
        socks[source] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        socks[source].bind((source, 0))
    socks[source].sendto(data, ('127.0.0.1', port))
print('sent', len(schedule), flush=True)
"""


def send(tmp_path: Path, env: dict, schedule: list) -> subprocess.Popen:
    """Start the sender on ``schedule``: (due s, 'send', (source, port, bytes)) or (due s,
    'signal', (pid, signal)); it prints 'realtime' or 'normal', then 'sent N'."""
    (tmp_path / 'schedule.pkl').write_bytes(pickle.dumps(schedule))
    (tmp_path / 'sender.py').write_text(SENDER)
    return subprocess.Popen([sys.executable, str(tmp_path / 'sender.py'),
                             str(tmp_path / 'schedule.pkl')], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def helix(t: float, speed: float = 4.0, radius: float = 2.0) -> np.ndarray:
    """A flight: a helix of ``radius`` m flown at ``speed`` m/s, climbing 0.1 m/s."""
    w = speed / radius
    return np.array([radius * np.cos(w * t), radius * np.sin(w * t), 1.0 + 0.1 * t])


def test_udp_faults_leave_the_genuine_stream_flowing(tmp_path, env, probe, body):
    """Frame stamps, 100 Hz, from one allowed sender, through: a first pose at 1e6 m and a
    wrong first pose at 150 m (finding 2), one datagram 2^24 frames ahead (finding 1), a flood
    of garbage, of repeated frames carrying new names and of datagrams from a refused sender,
    with more names in the genuine datagrams (finding 5), and a Vicon restart (finding 7).
    Every genuine pose from the third after the wrong first one is published, and each
    refusal is counted by its reason only."""
    port, ticks, restart = free_port(), 100, 60
    bridge = start_bridge(env, *params(body=body, source='udp', diagnostics_period_s=0.2, **{
        'udp.address': '127.0.0.1', 'udp.port': port, 'udp.allow': "['127.0.0.1']",
        'udp.stamp': 'frame', 'udp.frame_period_s': 0.01}))
    got = listen(probe, body)
    rng = np.random.default_rng(7)
    q = (1.0, 0.0, 0.0, 0.0)
    sent, schedule = {}, []

    def at(due: float, data: bytes, source: str = '127.0.0.1') -> None:
        schedule.append((due, 'send', (source, port, data)))

    for k in range(ticks):
        frame = 5000 + k if k < restart else k - restart  # the Tracker restarted at tick 60
        sent[k] = {0: np.array([1e6, 0.0, 1.0]), 1: np.array([150.0, 0.0, 1.0])}.get(
            k, helix(k * 0.01))
        objects = [object_of(body, sent[k], q)]
        if 30 <= k < 50:
            objects += [object_of(f'k{k}_{i}', sent[k], q) for i in range(2)]
        at(k * 0.01, encode(frame, objects))
        if k == 20:
            at(k * 0.01 + 0.001, encode(frame + 2**24, [object_of(body, (9.0, 9.0, 9.0), q)]))
        if 30 <= k < 50:
            for i in range(50):
                size = int(rng.choice([256, 512, 1024, 100, 1025]))
                at(k * 0.01 + 0.001, rng.bytes(size))
                at(k * 0.01 + 0.001, encode(frame, [
                    ViconObject(f'n{k}_{i}_{j}', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
                    for j in range(3)]))
            at(k * 0.01 + 0.002, encode(frame + 1, [object_of(body, (5.0, 5.0, 5.0), q)]),
               '127.0.0.2')
    source = None
    try:
        wait_for_bridge(probe, body)
        probe.spin_until(lambda: False, 0.5)
        source = send(tmp_path, env, schedule)
        done = lambda: last_status(probe, body).get('received') == str(ticks)  # noqa: E731
        assert probe.spin_until(done, START_S), last_status(probe, body)
        out, _ = source.communicate(timeout=START_S)
        probe.spin_until(lambda: len(got) >= ticks - 3, 2.0)  # best effort: some may be lost
        topics = {name for name, _ in probe.node.get_topic_names_and_types()}
        code, err = stop(bridge)
    finally:
        kill(bridge, *([source] if source else []))
    assert code == 0, err
    assert f'sent {len(schedule)}' in out, out
    track, udp = last_status(probe, body), last_status(probe, 'udp')
    assert counts_of(track, 'received', 'published', 'out_of_range', 'outliers', 'reacquired',
                     'out_of_order', 'future', 'non_finite') == {
        'received': ticks, 'published': ticks - 3, 'out_of_range': 1, 'outliers': 2,
        'reacquired': 1, 'out_of_order': 0, 'future': 0, 'non_finite': 0}
    assert counts_of(udp, 'packets', 'frame_jumps', 'restarts', 'stale_frames',
                     'dropped_frames', 'bad_packets', 'refused_sources', 'unknown_objects',
                     'bodies') == {
        'packets': ticks + 1 + 1000, 'frame_jumps': 1, 'restarts': 1, 'stale_frames': 1000,
        'dropped_frames': 0, 'bad_packets': 1000, 'refused_sources': 20,
        'unknown_objects': 40, 'bodies': 1}
    # What the probe got (best effort may lose some) is the genuine stream, in order.
    expected = [sent[1]] + [sent[k] for k in range(4, ticks)]
    rows = [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in got]
    matched = [next(i for i, e in enumerate(expected) if np.allclose(r, e, rtol=0, atol=1e-9))
               for r in rows]
    assert len(got) >= ticks // 2 and matched == sorted(set(matched))
    stamps = [wire.stamp_ns(p.header.stamp) for p in got]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert not [t for t in topics if t.startswith(('/vrpn_mocap/k', '/vrpn_mocap/n'))]
    assert 'further ahead than the receive clock allows' in err and 'restarted' in err


@pytest.fixture
def busy_loops():
    """Two busy loops (``yes > /dev/null``) beside the test, one per core of a 2-core machine."""
    procs = [subprocess.Popen(['yes'], stdout=subprocess.DEVNULL) for _ in range(2)]
    try:
        yield procs
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def test_kernel_stamps_keep_the_spacing_of_a_backlog(tmp_path, env, probe, busy_loops):
    """Finding 6: stamped when the executor drained the socket, a backlog squeezed 5 ms spacing
    to 0.4 ms and the speed gate rejected real poses. A 200 Hz, 4 m/s flight replayed at 1×
    beside two busy loops, the bridge stopped for 40 frames (SIGSTOP) so that a backlog forms
    whatever the machine's speed: every pose is received and none is rejected. (Where the
    sender cannot have real-time priority, the loops are niced instead, so that they delay the
    bridge and not the sender.)"""
    port, frames = free_port(), 800
    bridge = start_bridge(env, *params(body='quad', source='udp', diagnostics_period_s=0.2, **{
        'udp.address': '127.0.0.1', 'udp.port': port, 'udp.allow': "['127.0.0.1']"}))
    q = (1.0, 0.0, 0.0, 0.0)
    schedule = [(k / 200.0, 'send', ('127.0.0.1', port,
                                     encode(k, [object_of('quad', helix(k / 200.0), q)])))
                for k in range(frames)]
    schedule.insert(340, (339.5 / 200.0, 'signal', (bridge.pid, signal.SIGCONT)))
    schedule.insert(300, (299.5 / 200.0, 'signal', (bridge.pid, signal.SIGSTOP)))
    source = None
    try:
        wait_for_bridge(probe, 'quad')
        probe.spin_until(lambda: False, 0.5)
        source = send(tmp_path, env, schedule)
        if source.stdout.readline().strip() != 'realtime':
            for loop in busy_loops:
                os.setpriority(os.PRIO_PROCESS, loop.pid, 19)
        done = lambda: last_status(probe, 'quad').get('received') == str(frames)  # noqa: E731
        assert probe.spin_until(done, START_S), last_status(probe, 'quad')
        out, _ = source.communicate(timeout=START_S)
        code, err = stop(bridge)
    finally:
        bridge.send_signal(signal.SIGCONT)
        kill(bridge, *([source] if source else []))
    assert code == 0, err
    assert f'sent {len(schedule)}' in out, out
    track = last_status(probe, 'quad')
    assert counts_of(track, 'received', 'published', 'outliers', 'out_of_order') == {
        'received': frames, 'published': frames, 'outliers': 0, 'out_of_order': 0}
    assert last_status(probe, 'udp')['packets'] == str(frames)


@pytest.mark.parametrize('address, allow, starts', [
    ('0.0.0.0', '', False), ('0.0.0.0', 'udp.allow_any:=true', True),
    ('127.0.0.1', '', True)])
def test_an_open_bind_needs_an_allow_list_or_allow_any(env, address, allow, starts):
    """Finding 5: with the default empty allow-list any sender on the network was taken."""
    args = ['-p', 'source:=udp', '-p', f'udp.address:={address}', '-p',
            f'udp.port:={free_port()}', *(['-p', allow] if allow else [])]
    bridge = start_bridge(env, *args)
    try:
        if not starts:
            _, err = bridge.communicate(timeout=START_S)
            assert bridge.returncode == 2, err
            assert 'udp.allow' in err and 'udp.allow_any' in err and 'Traceback' not in err
            return
        deadline, line = time.monotonic() + START_S, ''
        while 'No pose received' not in line and time.monotonic() < deadline:  # spinning
            line = bridge.stderr.readline()
        code, err = stop(bridge)
        assert 'No pose received' in line and code == 0, line + err
    finally:
        kill(bridge)


def test_on_simulation_time_a_lagging_clock_refuses_no_genuine_frame(env, probe, body):
    """A real-time simulated flight: the bridge learns simulation time from /clock, which lags
    the simulator's frames (here by 0.1 to 0.2 s). Judged on the wall clock, no genuine frame is
    refused; a frame an hour ahead still is, and the stream goes on."""
    port, frames = free_port(), 200
    bridge = start_bridge(env, *params(body=body, source='udp', use_sim_time='true',
                                       diagnostics_period_s=0.1, **{
                                           'udp.address': '127.0.0.1', 'udp.port': port,
                                           'udp.allow': "['127.0.0.1']", 'udp.stamp': 'frame',
                                           'udp.frame_period_s': 0.002}))
    clock = wire.advertise(probe.node, wire.CLOCK)
    out = sender()
    q = (1.0, 0.0, 0.0, 0.0)
    try:
        wait_for_bridge(probe, body)
        probe.spin_until(lambda: clock.get_subscription_count() > 0, START_S)
        clock.publish(wire.encode_clock(9.8))
        probe.spin_until(lambda: False, 0.5)
        for k in range(frames):  # 100 Hz poses, every 5th frame of 2 ms
            t = 10.0 + 0.01 * k
            if k % 10 == 0:
                clock.publish(wire.encode_clock(t - 0.1))
            out.sendto(encode(5000 + 5 * k, [object_of(body, helix(t), q)]), ('127.0.0.1', port))
            if k == 100:
                out.sendto(encode(5000 + 5 * k + 1_800_000, [object_of(body, helix(t), q)]),
                           ('127.0.0.1', port))
            probe.spin_until(lambda: False, 0.01)
        done = lambda: last_status(probe, body).get('received') == str(frames)  # noqa: E731
        assert probe.spin_until(done, START_S), last_status(probe, body)
        code, err = stop(bridge)
    finally:
        out.close()
        kill(bridge)
    assert code == 0, err
    assert counts_of(last_status(probe, body), 'received', 'published', 'future') == {
        'received': frames, 'published': frames, 'future': 0}
    assert counts_of(last_status(probe, 'udp'), 'frame_jumps', 'reanchors') == {
        'frame_jumps': 1, 'reanchors': 0}
