"""The mocap bridge node over real Fast DDS, in separate processes.

A publisher process feeds /quad_sim/mocap/pose (best effort) with good poses and a NaN, a
non-unit quaternion, an out-of-order and a repeated stamp, an outlier jump, a pose stamped an
hour ahead of the bridge's clock and one at 1e300 m; the bridge runs
as its own process; this process subscribes to its output and /diagnostics, and calls its
parameter services. Each test has a ROS domain of its own, loopback only.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from quad_core import wire

PUBLISHER = r'''
import json, math, sys, time
import rclpy
from rclpy.qos import qos_profile_sensor_data
from geometry_msgs.msg import PoseStamped

topic, samples = sys.argv[1], json.loads(sys.argv[2])
rclpy.init()
node = rclpy.create_node('test_mocap_source')
pub = node.create_publisher(PoseStamped, topic, qos_profile_sensor_data)
deadline = time.monotonic() + 60.0
while pub.get_subscription_count() == 0:
    if time.monotonic() > deadline:
        sys.exit('no subscriber')
    time.sleep(0.02)
time.sleep(0.3)  # let the match settle on the bridge's side too
for sec, nanosec, position, quaternion in samples:
    msg = PoseStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = 'vicon'
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = position
    q.w, q.x, q.y, q.z = quaternion
    pub.publish(msg)
    time.sleep(0.01)
print('published', len(samples), flush=True)
node.destroy_node()
rclpy.shutdown()
'''
BRIDGE = 'quad_mocap_bridge'
UNIT = (0.0, 0.7071067811865476, 0.0, 0.7071067811865476)
_domains = itertools.count()
#: How long a node may take to come up: a failure bound, not a wait (a cold start of the
#: bridge imports numba and rclpy, over 7 s on this 2-core machine when it is busy).
START_S = 60.0
# rclpy's message parser (lark, via rosidl_parser) imports sre_parse.
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')


def sample(k: int, x: float, quaternion=UNIT, nanos: int | None = None) -> list:
    """A pose at stamp 1700000000 s + k × 10 ms + 123 ns (odd nanoseconds: exact match)."""
    ns = k * 10_000_000 + 123 if nanos is None else nanos
    return [1_700_000_000, ns, [x, -0.5, 1.25], list(quaternion)]


def stream() -> tuple[list, list]:
    """(what the source sends, the indices of the poses that must come out)."""
    off = [c * (1 + 5e-4) for c in UNIT]  # |q| off by 5e-4: renormalised, kept
    sent = [sample(k, 0.01 * k) for k in range(5)]
    sent += [sample(5, math.nan),                      # non-finite
             sample(6, 0.06),
             sample(3, 0.065),                         # out of order
             sample(7, 0.07, off),
             sample(8, 0.08, [c * 1.2 for c in UNIT]),  # not a unit quaternion
             sample(9, 5.0),                           # 490 m/s: outlier
             sample(10, 0.10),
             sample(10, 0.10),                         # repeated stamp
             sample(11, 0.11),
             [int(time.time()) + 3600, 0, [0.12, -0.5, 1.25], list(UNIT)],  # an hour ahead
             sample(12, 1e300),                        # absurd
             sample(13, 0.13)]
    good = [0, 1, 2, 3, 4, 6, 8, 11, 13, 16]
    return sent, good


@dataclass
class Probe:
    """This process's view of the graph: poses out of the bridge and its diagnostics."""

    node: Node
    executor: SingleThreadedExecutor
    poses: list[PoseStamped] = field(default_factory=list)
    diagnostics: list[tuple[float, dict]] = field(default_factory=list)

    def spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        return done()

    def status(self, body: str) -> list[dict]:
        """Every diagnostics status of the bridge for ``body``, oldest first."""
        return [s for _, s in self.diagnostics if s['name'] == f'{BRIDGE}: {body}']


def _on_diagnostics(probe: Probe, msg: DiagnosticArray) -> None:
    for s in msg.status:
        values = {kv.key: kv.value for kv in s.values}
        probe.diagnostics.append((time.monotonic(), {
            'name': s.name, 'level': s.level, 'message': s.message, **values}))


@pytest.fixture
def domain(env: dict[str, str]) -> int:
    """This test's domain (``env``, from conftest)."""
    return int(env['ROS_DOMAIN_ID'])


@pytest.fixture
def body() -> str:
    return f'quad_{os.getpid()}_{next(_domains)}'


@pytest.fixture
def probe(domain: int, body: str, monkeypatch) -> Iterator[Probe]:
    """An rclpy node in this process on the test's domain, subscribed to the bridge's output."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node(f'bridge_probe_{domain}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    p = Probe(node, executor)
    wire.subscribe(node, wire.MOCAP, p.poses.append, qos_profile_sensor_data,
                   name=wire.mocap_topic(body))
    wire.subscribe(node, wire.DIAGNOSTICS, lambda msg: _on_diagnostics(p, msg),
                   qos=QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    try:
        yield p
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def start_bridge(env: dict[str, str], *ros_args: str) -> subprocess.Popen:
    cmd = [sys.executable, '-m', 'quad_mocap_bridge.bridge_node', '--ros-args', *ros_args]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def params(**values: object) -> list[str]:
    return [a for k, v in values.items() for a in ('-p', f'{k}:={v}')]


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[int, str]:
    """SIGINT, then (exit code, stderr); killed (and the test failed) if it hangs."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f'process did not end in {timeout} s:\n{err}')
    return proc.returncode, err


def kill(*procs: subprocess.Popen) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def wait_for_bridge(probe: Probe, body: str) -> None:
    topic = wire.mocap_topic(body)
    assert probe.spin_until(lambda: probe.node.count_publishers(topic) > 0, START_S), \
        'the bridge never came up'


def test_good_poses_out_unchanged_rejections_counted(tmp_path, env, probe, body):
    sent, good = stream()
    bridge = start_bridge(env, *params(body=body, diagnostics_period_s=0.2))
    script = tmp_path / 'source.py'
    script.write_text(PUBLISHER)
    source = None
    try:
        wait_for_bridge(probe, body)
        source = subprocess.Popen([sys.executable, str(script), wire.SIM_MOCAP.name,
                                   json.dumps(sent)], env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        done = lambda: any(s['received'] == str(len(sent)) and s['stale'] == 'True'  # noqa: E731
                           for s in probe.status(body))
        assert probe.spin_until(done, 10.0), probe.status(body)[-1:]
        out, _ = source.communicate(timeout=5)
        assert source.returncode == 0, out
        code, err = stop(bridge)
    finally:
        kill(bridge, *([source] if source else []))

    got = [(wire.stamp_ns(p.header.stamp), p.header.frame_id) for p in probe.poses]
    expected = [(s[0] * 10**9 + s[1], 'world') for s in (sent[i] for i in good)]
    assert got == expected
    for msg, i in zip(probe.poses, good):
        p, q = msg.pose.position, msg.pose.orientation
        assert [p.x, p.y, p.z] == sent[i][2]
        assert math.isclose(q.w**2 + q.x**2 + q.y**2 + q.z**2, 1.0, abs_tol=1e-12)
        assert [q.w, q.x, q.y, q.z] == pytest.approx(UNIT, abs=1e-12)

    last = probe.status(body)[-1]
    assert {k: int(last[k]) for k in ('received', 'published', 'non_finite', 'bad_quaternion',
                                      'out_of_order', 'outliers', 'future', 'out_of_range')} == {
        'received': 17, 'published': 10, 'non_finite': 1, 'bad_quaternion': 1,
        'out_of_order': 2, 'outliers': 1, 'future': 1, 'out_of_range': 1}
    assert int(last['stale_events']) >= 1 and last['level'] == b'\x01'  # WARN: stale
    assert f'No updated pose for {body} for' in last['message']
    rejecting = [s for s in probe.status(body) if 'rejected in the last period' in s['message']]
    assert rejecting and all(s['level'] == b'\x01' for s in rejecting)
    assert code == 0, err
    assert re.search(rf'No updated pose for {body} for \d+\.\d+ s\.', err), err
    assert 'rejected a pose' in err


@pytest.mark.parametrize('line, reason', [
    ('max_speed_m_s: -1.0', 'out of range'),
    ('max_speed_m_s: -1', 'INTEGER'),  # a double parameter given an integer
    ('stale_timeout_s: 0.0', 'out of range'),
    ('body: "9lives"', 'body'),
])
def test_bad_params_file_fails_at_startup(tmp_path, env, line, reason):
    key = line.split(':')[0]
    path = tmp_path / 'bridge.yaml'
    path.write_text(f'{BRIDGE}:\n  ros__parameters:\n    {line}\n')
    bridge = start_bridge(env, '--params-file', str(path))
    try:
        _, err = bridge.communicate(timeout=15)
    finally:
        kill(bridge)
    assert bridge.returncode == 2, err
    assert key in err and reason in err, err
    assert 'Traceback' not in err


def _value(v: float | str) -> ParameterValue:
    if isinstance(v, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=v)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)


def _call(probe: Probe, client, request, timeout: float = 5.0):
    assert client.wait_for_service(timeout_sec=START_S), f'no service {client.srv_name}'
    future = client.call_async(request)
    assert probe.spin_until(future.done, timeout), f'{client.srv_name} did not answer'
    return future.result()


def test_runtime_set_out_of_range_refused(env, probe, body):
    bridge = start_bridge(env, *params(body=body, diagnostics_period_s=0.1))
    try:
        wait_for_bridge(probe, body)
        setter = probe.node.create_client(SetParameters, f'/{BRIDGE}/set_parameters')
        getter = probe.node.create_client(GetParameters, f'/{BRIDGE}/get_parameters')

        def set_one(name: str, value: float | str):
            request = SetParameters.Request(parameters=[ParameterMsg(name=name,
                                                                     value=_value(value))])
            return _call(probe, setter, request).results[0]

        refused = set_one('max_speed_m_s', -1.0)
        assert not refused.successful and 'max_speed_m_s' in refused.reason
        assert not set_one('stale_timeout_s', 1e6).successful
        assert not set_one('body', 'other').successful  # read-only
        assert set_one('max_speed_m_s', 5.0).successful
        got = _call(probe, getter, GetParameters.Request(names=['max_speed_m_s', 'body']))
        assert [got.values[0].double_value, got.values[1].string_value] == [5.0, body]
        applied = lambda: any(s['max_speed_m_s'] == '5.0' for s in probe.status(body))  # noqa: E731
        assert probe.spin_until(applied, 5.0), probe.status(body)[-1:]
        code, err = stop(bridge)
    finally:
        kill(bridge)
    assert code == 0, err


def _publish_clock(probe: Probe, pub, t: float) -> None:
    pub.publish(wire.encode_clock(t))
    probe.spin_until(lambda: False, 0.01)


def test_sim_time_stale_on_the_ros_clock_and_quiet_without_clock(env, probe, body):
    """Before /clock: no warnings. Then staleness in simulation time (frozen while the clock
    is), and a jump back in time resets the track instead of rejecting every later pose."""
    bridge = start_bridge(env, *params(body=body, use_sim_time='true', stale_timeout_s=0.5,
                                       diagnostics_period_s=0.1))
    clock = wire.advertise(probe.node, wire.CLOCK)
    poses = wire.advertise(probe.node, wire.SIM_MOCAP, qos_profile_sensor_data)
    try:
        wait_for_bridge(probe, body)
        probe.spin_until(lambda: len(probe.status(body)) >= 8, 3.0)  # ~0.8 s with no clock
        assert all(s['message'].startswith('waiting for /clock') for s in probe.status(body))
        clock_started = time.time()
        assert probe.spin_until(lambda: poses.get_subscription_count() > 0, 5.0)
        probe.spin_until(lambda: False, 0.3)  # let the match settle on the bridge's side too
        for k in range(50):  # 0.5 s of lockstep-like traffic at sim t = 100 s
            t = 100.0 + 0.01 * k
            clock.publish(wire.encode_clock(t))
            poses.publish(wire.encode_pose(t, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]))
            probe.spin_until(lambda: False, 0.01)
        for k in range(1, 26):  # the poses stop; the clock runs 2.5 s in ~0.3 s
            _publish_clock(probe, clock, 100.49 + 0.1 * k)
        n = len(probe.diagnostics)
        probe.spin_until(lambda: len(probe.diagnostics) >= n + 6, 3.0)
        frozen = probe.status(body)[-4:]
        assert all(s['stale'] == 'True' and float(s['age_s']) == pytest.approx(2.5, abs=0.02)
                   for s in frozen), frozen  # wall time went on; the age did not

        _publish_clock(probe, clock, 1.0)  # the simulation restarted
        probe.spin_until(lambda: False, 0.3)
        before = len(probe.poses)
        for k in range(1, 6):
            t = 1.0 + 0.01 * k
            clock.publish(wire.encode_clock(t))
            poses.publish(wire.encode_pose(t, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]))
            probe.spin_until(lambda: False, 0.02)
        probe.spin_until(lambda: len(probe.poses) >= before + 5, 2.0)
        code, err = stop(bridge)
    finally:
        kill(bridge)

    stamps = [round(wire.from_time(p.header.stamp), 6) for p in probe.poses]
    assert stamps[:50] == [round(100.0 + 0.01 * k, 6) for k in range(50)]
    assert stamps[50:] == [round(1.0 + 0.01 * k, 6) for k in range(1, 6)]
    assert code == 0, err
    assert 'time jumped back' in err
    warnings = re.findall(r'\[WARN\] \[(\d+\.\d+)\] \[quad_mocap_bridge\]: (No [^\n]*)', err)
    assert warnings and all(float(t) > clock_started for t, _ in warnings), warnings
    ages = [float(a) for a in re.findall(rf'No updated pose for {body} for (\d+\.\d+) s', err)]
    assert ages and all(0.5 < a <= 2.52 for a in ages), ages  # simulation seconds


