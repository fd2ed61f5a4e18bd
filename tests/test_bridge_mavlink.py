"""The bridge node's MAVLink link over real DDS and real UDP: this process publishes mocap poses
and the controller's thrust and attitude setpoint; the bridge runs as its own process; a
pymavlink autopilot (src/quad_mocap_bridge/test/mavlink_peer.py) in a third process receives
what the bridge forwards, signed, and checks it, the pose stamps mapped onto its own clock
through TIMESYNC as PX4 maps them, for live and for replayed poses; the setpoints at each
output level the controller announces. A bad key file fails the node at start."""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from quad_core import wire
from quad_core.airframe import load_airframe
from quad_core.rotation import quat_from_euler

ROOT = Path(__file__).resolve().parents[1]
PEER = ROOT / 'src/quad_mocap_bridge/test/mavlink_peer.py'
BRIDGE = 'quad_mocap_bridge'
SENSOR_DATA = wire.SENSOR_QOS['sensor_data']
F32 = 1e-6
LATENCY_NS = 10_000_000
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')


def start_bridge(env: dict[str, str], **values: object) -> subprocess.Popen:
    args = [a for k, v in values.items() for a in ('-p', f'{k}:={v}')]
    return subprocess.Popen([sys.executable, '-m', 'quad_mocap_bridge.bridge_node',
                             '--ros-args', *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def start_peer(key: Path) -> tuple[subprocess.Popen, str]:
    peer = subprocess.Popen([sys.executable, str(PEER), '--key', str(key)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([peer.stdout], [], [], 10.0)
    line = peer.stdout.readline() if ready else ''
    assert line.startswith('PORT '), (line, peer.kill(), peer.communicate())
    return peer, f'udpout:127.0.0.1:{int(line.split()[1])}'


@contextlib.contextmanager
def probe(env: dict[str, str], name: str, *procs: subprocess.Popen
          ) -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """A node of this process on the test's domain; on the way out, ``procs`` still running
    are killed."""
    context = Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def finish(bridge: subprocess.Popen, peer: subprocess.Popen) -> tuple[str, dict]:
    """Stop the bridge (SIGINT) and the peer (its stdin closed): (the bridge's stderr, the
    peer's result); both must exit 0."""
    bridge.send_signal(signal.SIGINT)
    _, err = bridge.communicate(timeout=10)
    out, peer_err = peer.communicate(input='', timeout=10)
    assert bridge.returncode == 0, err
    assert peer.returncode == 0, peer_err
    return err, json.loads(out)


def test_bridge_forwards_mocap_and_setpoints_to_a_signed_autopilot(tmp_path, env,
                                                                   monkeypatch):
    key = tmp_path / 'link.key'
    key.write_bytes(os.urandom(32))
    peer, url = start_peer(key)
    body = f'quad_{os.getpid()}'
    bridge = start_bridge(env, body=body, diagnostics_period_s=0.2, **{
        'mavlink.url': url, 'mavlink.signing_key_file': str(key),
        'mavlink.require_signing': 'true', 'mavlink.setpoints': 'true',
        'mavlink.warmup_s': 0.5, 'mavlink.mode_request': 'px4_offboard'})
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with probe(env, 'mavlink_test_source', bridge, peer) as (node, executor):
        statuses, captured, err, result = _fly_live(node, executor, bridge, peer)
    records = result['records']

    assert records and all(r['signature_block'] and r['verified'] for r in records)

    frames = [r for r in records if r['type'] == 'VISION_POSITION_ESTIMATE']
    forwarded = [r['fields'] for r in frames]
    ks = [round((f['y'] - 1.0) / 0.01) for f in forwarded]
    span_s = (captured[ks[-1]] - captured[ks[0]]) * 1e-9  # the poses are stamped as sent
    assert len(ks) >= 60 and ks == sorted(set(ks)) and len(ks) <= span_s * 50 + 2  # ≤ 50 Hz
    slack = result['timesync']['rtt_ns'] // 2 + 2_000_000  # the mapping, two clock readings
    for k, frame in zip(ks, frames):  # the capture time, on the autopilot's clock
        mapped = frame['fields']['usec'] * 1000 - result['timesync']['offset_ns']
        assert captured[k] - slack <= mapped <= frame['t_ns'] + slack, (k, mapped - captured[k])
    for k, f in zip(ks, forwarded):
        assert [f['x'], f['y'], f['z']] == pytest.approx([2.0, 1.0 + 0.01 * k, -3.0], abs=F32)
        assert [f['roll'], f['pitch'], f['yaw']] == pytest.approx(
            [0.1, -0.2, math.pi / 2 - 0.3], abs=F32)

    targets = [r['fields'] for r in records if r['type'] == 'SET_ATTITUDE_TARGET']
    assert len(targets) >= 50  # 50 Hz for about 1.5 s
    assert all(t['thrust'] == pytest.approx(0.5, abs=F32) and t['type_mask'] == 7 and
               t['q'] == pytest.approx(quat_from_euler(0.05, 0.1, math.pi / 2 - 0.4), abs=F32)
               for t in targets)
    modes = [r['fields'] for r in records if r['type'] == 'COMMAND_LONG']
    assert [(c['command'], c['param2']) for c in modes] == [(176, 6.0)]
    syncs = [r['fields'] for r in records if r['type'] == 'TIMESYNC']  # on the link's clock
    assert [s['ts1'] for s in syncs] == [result['timesync']['ts1']]
    assert abs(result['timesync']['offset_ns']) <= result['timesync']['rtt_ns']  # monotonic

    link = [s for s in statuses if s['name'] == f'{BRIDGE}: mavlink']
    assert link, statuses[-3:]
    last = link[-1]
    assert int(last['poses_sent']) == len(forwarded)
    assert int(last['setpoints_sent']) == len(targets)
    assert last['link_up'] == 'True' and last['phase'] == 'stopped'
    assert int(last['stream_stops']) == 1 and int(last['mode_refused']) == 0
    assert int(last['timesync_replies']) == 1 and int(last['pose_stamps_rebased']) == 0
    assert int(last['signature_rejected']) == result['sent']['unsigned'] > 0
    assert any(s['level'] == b'\x01' and 'signature_rejected' in s['message'] for s in link)


def _fly_live(node: Node, executor: SingleThreadedExecutor, bridge: subprocess.Popen,
              peer: subprocess.Popen) -> tuple[list[dict], list[int], str, dict]:
    """Live poses, stamped 10 ms before they are sent, and setpoints, 1.5 s at 100 Hz: (the
    diagnostics, each pose's capture time on the monotonic clock, the bridge's stderr, the
    peer's result)."""
    statuses: list[dict] = []

    def on_diagnostics(msg: object) -> None:
        statuses.extend({'name': s.name, 'level': s.level, 'message': s.message,
                         **{kv.key: kv.value for kv in s.values}} for s in msg.status)

    wire.subscribe(node, wire.DIAGNOSTICS, on_diagnostics, qos=wire.RELIABLE)
    poses = wire.advertise(node, wire.SIM_MOCAP, SENSOR_DATA)
    wrench = wire.advertise(node, wire.WRENCH)
    attitude = wire.advertise(node, wire.ATTITUDE)
    announce(node, 'attitude_thrust')
    frame = load_airframe('paper_table1')
    p = frame.propulsion
    f_max = 4 * p.thrust_coefficient * (p.kv_rad_s_per_v * p.voltage_max_v) ** 2
    q_pose, q_set = quat_from_euler(0.1, 0.2, 0.3), quat_from_euler(0.05, -0.1, 0.4)

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.005)

    captured = []  # when each pose was captured, on this machine's monotonic clock (ns)
    # only a bound for a bridge that never comes; a busy machine may take its time
    deadline = time.monotonic() + 60.0
    # (the setpoint topics once the bridge has heard the level)
    while min(pub.get_subscription_count() for pub in (poses, wrench, attitude)) == 0:
        assert bridge.poll() is None, bridge.communicate()
        assert time.monotonic() < deadline, 'the bridge did not subscribe in 60 s'
        spin(0.05)
    spin(0.3)  # let the matches settle on the bridge's side too
    for k in range(150):  # 1.5 s at 100 Hz
        t = 1000.0 + 0.01 * k
        # a live pose: stamped on the node clock 10 ms before it is sent, as a mocap
        # system's capture stamp is
        wall, mono = node.get_clock().now().nanoseconds, time.monotonic_ns()
        captured.append(mono - LATENCY_NS)
        poses.publish(wire.encode_pose((wall - LATENCY_NS) * 1e-9, [1.0 + 0.01 * k, 2.0, 3.0],
                                       q_pose))
        # before its thrust: the bridge pairs them by stamp
        attitude.publish(wire.encode_attitude(t, q_set))
        wrench.publish(wire.encode_wrench(t, 0.5 * f_max, np.zeros(3)))
        spin(0.01)
    def final() -> bool:
        """The stream has stopped (no setpoint for 0.2 s), and a report came after: its
        counters are the final ones."""
        link = [st for st in statuses if st['name'] == f'{BRIDGE}: mavlink']
        first = next((k for k, st in enumerate(link) if st['phase'] == 'stopped'), None)
        return first is not None and first + 1 < len(link)

    while not final():
        assert time.monotonic() < deadline + 60.0, 'the setpoint stream did not stop'
        spin(0.05)
    return (statuses, captured, *finish(bridge, peer))


def announce(node: Node, level: str):
    """The controller's output level, latched as smc_node publishes it."""
    pub = wire.advertise(node, wire.OUTPUT_LEVEL)
    pub.publish(wire.encode_text(level))
    return pub


def test_bad_signing_key_file_fails_the_node_naming_it(tmp_path, env):
    key = tmp_path / 'short.key'
    key.write_bytes(b'0123456789')
    bridge = start_bridge(env, **{'mavlink.url': 'udpout:127.0.0.1:9',
                                  'mavlink.signing_key_file': str(key)})
    try:
        _, err = bridge.communicate(timeout=15)
    finally:
        if bridge.poll() is None:
            bridge.kill()
            bridge.communicate()
    assert bridge.returncode == 2, err
    assert f'{key}: a signing key must be 32 raw bytes or 64 hex digits, got 10 bytes' in err
    assert 'Traceback' not in err


def groundtruth_csv(path: Path, n: int) -> Path:
    """A EuRoC ``state_groundtruth_estimate0/data.csv`` of 2014 (its body is vicon0): 200 Hz,
    1 cm per sample in x, then velocity and IMU biases."""
    head = ['#timestamp', 'p_RS_R_x [m]', 'p_RS_R_y [m]', 'p_RS_R_z [m]', 'q_RS_w []',
            'q_RS_x []', 'q_RS_y []', 'q_RS_z []', 'v_RS_R_x [m s^-1]', 'v_RS_R_y [m s^-1]',
            'v_RS_R_z [m s^-1]', 'b_w_RS_S_x [rad s^-1]', 'b_w_RS_S_y [rad s^-1]',
            'b_w_RS_S_z [rad s^-1]', 'b_a_RS_S_x [m s^-2]', 'b_a_RS_S_y [m s^-2]',
            'b_a_RS_S_z [m s^-2]']
    rows = [', '.join(head)] + [
        f'{1403715273262142976 + k * 5_000_000}, {1.0 + 0.01 * k:.6f}, 2.0, 1.0, 1.0, 0.0, '
        f'0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0' for k in range(n)]
    path.write_text('\n'.join(rows) + '\n')
    return path


def test_a_replayed_file_of_another_body_and_epoch_goes_out_on_the_link_clock(tmp_path, env,
                                                                              monkeypatch):
    """EuRoC ground truth names vicon0 and dates from 2014: the bridge replays it as its own
    body, says so, starts once that topic has its subscriber, and the autopilot gets the poses
    stamped when they were sent, on the clock it synchronized with; before, it got nothing
    (no pose of the bridge's body) and the replay never started (waiting on vicon0)."""
    key = tmp_path / 'link.key'
    key.write_bytes(os.urandom(32))
    peer, url = start_peer(key)
    body, n = f'quad_{os.getpid()}', 300
    started = time.monotonic_ns()
    bridge = start_bridge(env, body=body, source='replay', diagnostics_period_s=0.2, **{
        'replay.path': str(groundtruth_csv(tmp_path / 'data.csv', n)),
        'replay.wait_subscribers': 1, 'mavlink.url': url,
        'mavlink.signing_key_file': str(key), 'mavlink.require_signing': 'true'})
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    received, statuses = [], {}
    with probe(env, 'mavlink_replay_probe', bridge, peer) as (node, executor):
        wire.subscribe(node, wire.MOCAP, received.append, SENSOR_DATA,
                       name=wire.mocap_topic(body))
        wire.subscribe(node, wire.DIAGNOSTICS, lambda msg: statuses.update(
            {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}),
                       qos=wire.RELIABLE)
        deadline = time.monotonic() + 60.0
        while statuses.get(f'{BRIDGE}: replay', {}).get('done') != 'True':
            assert time.monotonic() < deadline and bridge.poll() is None, statuses
            executor.spin_once(timeout_sec=0.05)
        last = statuses[f'{BRIDGE}: mavlink']
        sent_before = int(last['poses_sent'])
        while int(statuses[f'{BRIDGE}: mavlink']['poses_sent']) == sent_before and \
                time.monotonic() < deadline:  # one more report, after the last pose went
            executor.spin_once(timeout_sec=0.05)
        err, result = finish(bridge, peer)
    assert f"names its body vicon0; replayed as the bridge's body {body}" in err
    replay, link = statuses[f'{BRIDGE}: replay'], statuses[f'{BRIDGE}: mavlink']
    assert int(replay['poses_published']) == n and received
    assert received[0].header.stamp.sec == 1403715273  # the topic keeps the file's stamps
    frames = [r for r in result['records'] if r['type'] == 'VISION_POSITION_ESTIMATE']
    assert len(frames) == int(link['poses_sent']) >= n // 4 * 0.8  # 50 Hz of 200 Hz
    assert int(link['pose_stamps_rebased']) >= len(frames)
    slack = result['timesync']['rtt_ns'] // 2 + 2_000_000
    for frame in frames:  # since the bridge started, and not after it reached the autopilot
        mapped = frame['fields']['usec'] * 1000 - result['timesync']['offset_ns']
        assert started - slack <= mapped <= frame['t_ns'] + slack, mapped - started
    xs = [f['fields']['y'] for f in frames]  # ENU x is NED y
    assert xs == sorted(xs) and xs[0] == pytest.approx(1.0, abs=F32)


#: What this test's controller sends at each level (paper_table1), and what the autopilot must
#: get: V / V_max; thrust F / F_max with torques over the frame's most (l·f, l·f, 2 c_τ f), FRD;
#: body rates in FRD with the attitude ignored.
VOLTAGES = [3.0, 4.0, 5.0, 6.0]
TORQUE = (0.2, -0.3, 0.05)  # N·m about body x, y, z (FLU)
BODY_RATES = (0.1, 0.2, -0.3)  # rad/s, FLU
#: Step 30 of each level's stream is hostile: why the link drops it.
HOSTILE = {'voltages': 'voltages: malformed motor command',
           'thrust_torques': 'thrust_torques: not finite',
           'rates_thrust': 'rates_thrust: body rate beyond 34.9 rad/s'}


def expected_frame(level: str) -> tuple[str, dict]:
    p = load_airframe('paper_table1').propulsion
    f = p.thrust_coefficient * (p.kv_rad_s_per_v * p.voltage_max_v) ** 2
    if level == 'voltages':
        return 'SET_ACTUATOR_CONTROL_TARGET', {
            'group_mlx': 1, 'controls': [v / p.voltage_max_v for v in VOLTAGES] + [0.0] * 4}
    if level == 'thrust_torques':
        x, y, z = (t / m_ for t, m_ in zip(TORQUE, (0.35 * f, 0.35 * f, 2 * 0.035 * f)))
        return 'SET_ACTUATOR_CONTROL_TARGET', {
            'group_mlx': 0, 'controls': [x, -y, -z, 0.5] + [0.0] * 4}
    return 'SET_ATTITUDE_TARGET', {
        'type_mask': 128, 'thrust': 0.5, 'q': [1.0, 0.0, 0.0, 0.0], 'body_roll_rate': 0.1,
        'body_pitch_rate': -0.2, 'body_yaw_rate': 0.3}


@pytest.mark.parametrize('level', ['voltages', 'thrust_torques', 'rates_thrust'])
def test_the_bridge_sends_the_level_the_controller_announces(tmp_path, env, monkeypatch,
                                                              level):
    """The controller announces its level (latched) and publishes that level's topics; the
    autopilot gets that level's message, type_mask and values, and nothing of another level;
    one hostile setpoint is dropped and counted, the genuine stream taken again at once; a
    second announcement of another level is refused and reported."""
    key = tmp_path / 'link.key'
    key.write_bytes(os.urandom(32))
    peer, url = start_peer(key)
    bridge = start_bridge(env, body=f'quad_{os.getpid()}', diagnostics_period_s=0.2, **{
        'mavlink.url': url, 'mavlink.signing_key_file': str(key), 'mavlink.setpoints': 'true',
        'mavlink.forward': 'none'})
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with probe(env, 'mavlink_level_probe', bridge, peer) as (node, executor):
        statuses, err, result = _fly_level(node, executor, bridge, peer, level)
    message, fields = expected_frame(level)
    frames = [r['fields'] for r in result['records'] if r['type'] in (
        'SET_ACTUATOR_CONTROL_TARGET', 'SET_ATTITUDE_TARGET')]
    assert len(frames) >= 25 and {r['type'] for r in result['records']} - {
        'HEARTBEAT', 'TIMESYNC'} == {message}
    for frame in frames:
        for name, value in fields.items():
            assert frame[name] == pytest.approx(value, abs=F32), name
    last = statuses[-1]
    assert last['output_level'] == level and int(last['setpoints_sent']) == len(frames)
    assert int(last['levels_refused']) == 1 and int(last['setpoints_rejected']) == 1
    assert last['last_rejection'] == HOSTILE[level]
    assert "refused output level 'attitude_thrust'" in err
    assert any('no output level from the controller yet' in s['message'] for s in statuses)


def _fly_level(node: Node, executor: SingleThreadedExecutor, bridge: subprocess.Popen,
               peer: subprocess.Popen, level: str) -> tuple[list[dict], str, dict]:
    """Announce ``level``, then 1 s of its setpoints at 100 Hz, another level announced half
    way; (the link's diagnostics, the bridge's stderr, the peer's result)."""
    statuses: list[dict] = []
    wire.subscribe(node, wire.DIAGNOSTICS, lambda msg: statuses.extend(
        {'message': s.message, **{kv.key: kv.value for kv in s.values}} for s in msg.status
        if s.name == f'{BRIDGE}: mavlink'), qos=wire.RELIABLE)
    deadline = time.monotonic() + 60.0  # only a bound for a bridge that never reports
    while not statuses:  # before the level: the bridge says it waits for one
        assert bridge.poll() is None and time.monotonic() < deadline, bridge.communicate()
        executor.spin_once(timeout_sec=0.05)
    announcer = announce(node, level)
    frame = load_airframe('paper_table1')
    p = frame.propulsion
    f_max = 4 * p.thrust_coefficient * (p.kv_rad_s_per_v * p.voltage_max_v) ** 2
    pubs = {'motor': wire.advertise(node, wire.MOTOR), 'wrench': wire.advertise(node, wire.WRENCH),
            'rates': wire.advertise(node, wire.BODY_RATE)}
    needed = {'voltages': ['motor'], 'thrust_torques': ['wrench'],
              'rates_thrust': ['wrench', 'rates']}[level]

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.005)

    while min(pubs[n].get_subscription_count() for n in needed) == 0:
        assert bridge.poll() is None, bridge.communicate()
        assert time.monotonic() < deadline, f'the bridge did not subscribe to {needed} in 60 s'
        spin(0.05)
    assert all(pubs[n].get_subscription_count() == 0 for n in pubs if n not in needed)
    spin(0.3)
    for k in range(100):
        stamp, hostile = wire.to_time(1000.0 + 0.01 * k), k == 30
        if level == 'voltages':
            motor = wire.encode_motor(stamp, VOLTAGES, [0.0] * 4)
            if hostile:
                motor.name[0] = 'rotor_0'
            pubs['motor'].publish(motor)
        else:
            tau = np.array(TORQUE)[wire.BODY_XYZ]  # the paper's (τ1, τ2, τ3)
            if hostile and level == 'thrust_torques':
                tau[0] = math.nan  # about body y
            if level == 'rates_thrust':  # before its thrust: paired by stamp
                rates = np.array(BODY_RATES)
                if hostile:
                    rates[2] = 100.0
                pubs['rates'].publish(wire.encode_body_rate(stamp, rates))
            pubs['wrench'].publish(wire.encode_wrench(stamp, 0.5 * f_max, tau))
        if k == 50:
            announcer.publish(wire.encode_text('attitude_thrust'))
        spin(0.01)
    first = None
    while first is None or first + 1 >= len(statuses):  # stopped, and a report after that
        assert time.monotonic() < deadline + 60.0, 'the setpoint stream did not stop'
        spin(0.05)
        first = next((k for k, st in enumerate(statuses) if st['phase'] == 'stopped'), None)
    return (statuses, *finish(bridge, peer))
