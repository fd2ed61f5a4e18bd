"""The recorder node over real Fast DDS: a publisher process, the recorder process, real signals.

Each test runs on a ROS domain of its own, loopback only. The bags are checked with rosbags
(counting what it actually deserializes) and with quad_tools.bag's reader.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSCompatibility,
    QoSProfile,
    ReliabilityPolicy,
    qos_check_compatible,
    qos_profile_sensor_data,
)
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from quad_tools.bag import read_messages, repair
from quad_tools.bag.metadata import qos_dict
from quad_tools.bag.reader import iter_raw
from quad_tools.recorder_node import offered_qos, subscription_qos

PUBLISHER = r'''
import sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Imu

n, rate, prefix = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
rclpy.init()
node = rclpy.create_node('test_publisher')
pose = node.create_publisher(PoseStamped, prefix + '/pose', qos_profile_sensor_data)
imu = node.create_publisher(Imu, prefix + '/imu',
                            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
deadline = time.monotonic() + 120.0  # for a real hang only
while (pose.get_subscription_count() == 0 or imu.get_subscription_count() == 0):
    if time.monotonic() > deadline:
        sys.exit('no subscriber')
    time.sleep(0.05)
for i in range(n):
    p, m = PoseStamped(), Imu()
    p.pose.position.x = m.linear_acceleration.z = float(i)
    pose.publish(p)
    imu.publish(m)
    time.sleep(1.0 / rate)  # a sensor's rate
# every reliable message in the recorder's queue before this says so
assert imu.wait_for_all_acked(Duration(seconds=120))
print('published', n, flush=True)
node.destroy_node()
rclpy.shutdown()
'''
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
#: Topic names of this test process's own (a domain clash with another run cannot mix them).
PREFIX = f'/recorder_test_{os.getpid()}'
POSE, IMU = PREFIX + '/pose', PREFIX + '/imu'
BOTH = f'[{POSE}, {IMU}]'
# rosbags' message parser (lark) imports sre_parse.
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')

def start_publisher(tmp_path: Path, env: dict[str, str], n: int, rate: float):
    script = tmp_path / 'publisher.py'
    script.write_text(PUBLISHER)
    return subprocess.Popen([sys.executable, str(script), str(n), str(rate), PREFIX], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def start_recorder(bag: Path, env: dict[str, str], topics: str = BOTH,
                   *params: str) -> subprocess.Popen:
    args = ['bag_path:=' + str(bag), 'topics:=' + topics, 'discovery_timeout_s:=10.0', *params]
    cmd = [sys.executable, '-m', 'quad_tools.recorder_node', '--ros-args']
    for a in args:
        cmd += ['-p', a]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def finish(proc: subprocess.Popen, timeout: float = 120.0) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f'process did not end in {timeout} s:\n{out}')
    return out


def summary_counts(output: str) -> dict[str, int]:
    match = re.search(r'summary: (\{.*\})', output)
    assert match, output
    return json.loads(match[1])


def rosbags_values(bag: Path) -> dict[str, list[float]]:
    """What rosbags actually deserializes, per topic (x of /pose, acceleration z of /imu)."""
    got: dict[str, list[float]] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for conn, _, raw in reader.messages(connections=reader.connections):
            msg = reader.deserialize(raw, conn.msgtype)
            value = msg.pose.position.x if conn.topic == POSE else msg.linear_acceleration.z
            got.setdefault(conn.topic, []).append(value)
    return got


def clean_shm() -> None:
    """Remove Fast DDS shared-memory segments left by killed processes (only unused ones)."""
    fastdds = Path(sys.executable).parent / 'fastdds'
    if fastdds.exists():
        subprocess.run([str(fastdds), 'shm', 'clean'], capture_output=True, timeout=30)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_records_every_message_and_closes_on_signal(tmp_path, env, sig):
    n = 150
    bag = tmp_path / 'run'
    recorder = start_recorder(bag, env)
    publisher = start_publisher(tmp_path, env, n, rate=300.0)
    pub_out = finish(publisher)
    assert publisher.returncode == 0 and f'published {n}' in pub_out, pub_out
    recorder.send_signal(sig)  # it takes what is queued before it closes the bag
    out = finish(recorder)
    assert recorder.returncode == 0, out
    counts = summary_counts(out)

    got = rosbags_values(bag)
    assert {t: len(v) for t, v in got.items()} == counts
    assert got[IMU] == [float(i) for i in range(n)]  # reliable: every message, in order
    assert 0 < counts[POSE] <= n  # best effort: what the recorder received
    assert got[POSE] == sorted(set(got[POSE]))

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == sum(counts.values())
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles'][0]
           for t in meta['topics_with_message_count']}
    assert qos[POSE]['reliability'] == 'best_effort' and qos[IMU]['reliability'] == 'reliable'
    stamps = [(m.publish_time, m.log_time) for _, _, m in iter_raw(bag)]
    assert len(stamps) == sum(counts.values())
    assert all(0 < sent <= received < sent + 10**9 for sent, received in stamps)


def test_killed_recorder_leaves_a_readable_bag(tmp_path, env):
    bag = tmp_path / 'killed'
    recorder = start_recorder(bag, env, BOTH, 'flush_interval_s:=0.2')
    publisher = start_publisher(tmp_path, env, 100_000, rate=250.0)
    try:
        deadline, flushed = time.monotonic() + 120.0, 0  # for a real hang only
        while flushed < 200:
            assert time.monotonic() < deadline, 'recorder wrote too little'
            time.sleep(0.1)
            meta = yaml.safe_load((bag / 'metadata.yaml').read_text()) if bag.exists() else None
            if meta:
                flushed = meta['rosbag2_bagfile_information']['message_count']
        recorder.kill()
        finish(recorder)
    finally:
        publisher.kill()
        finish(publisher)
        clean_shm()

    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())  # still valid YAML
    on_record = meta['rosbag2_bagfile_information']['message_count']
    cuts = []
    msgs = list(read_messages(bag, on_truncated=cuts.append))
    assert len(cuts) == 1 and len(msgs) >= on_record >= 200
    imu = [m.message.linear_acceleration.z for m in msgs if m.topic == IMU]
    assert imu == [float(i) for i in range(len(imu))]

    report = repair(bag)
    assert report.files[0].recovered and report.metadata['message_count'] == len(msgs)
    got = rosbags_values(bag)
    assert sum(len(v) for v in got.values()) == len(msgs)
    assert got[IMU] == imu
    shutil.rmtree(bag)


def test_topic_without_publisher_times_out(tmp_path, env):
    recorder = start_recorder(tmp_path / 'none', env, f'[{PREFIX}/nobody]',
                              'discovery_timeout_s:=1.0')
    out = finish(recorder)  # it exits by itself
    assert recorder.returncode == 1, out
    assert 'no publisher' in out and f'{PREFIX}/nobody' in out


def test_bad_parameters_exit_2(tmp_path, env):
    recorder = start_recorder(tmp_path / 'x', env, '[]')
    out = finish(recorder)
    assert recorder.returncode == 2 and 'topics' in out, out
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'keep').write_text('data')
    recorder = start_recorder(tmp_path / 'full', env)
    out = finish(recorder)
    assert recorder.returncode == 2 and 'exists' in out, out


# --- QoS rules (no DDS) --------------------------------------------------------------------------

def test_subscription_qos_follows_the_publishers():
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert subscription_qos([reliable, latched], 50).reliability == ReliabilityPolicy.RELIABLE
    assert subscription_qos([reliable], 50).durability == DurabilityPolicy.VOLATILE
    assert subscription_qos([latched], 50).durability == DurabilityPolicy.TRANSIENT_LOCAL
    mixed = subscription_qos([reliable, qos_profile_sensor_data], 50)
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT and mixed.depth == 50
    assert qos_check_compatible(qos_profile_sensor_data, mixed)[0] != QoSCompatibility.ERROR


def test_offered_qos_as_rosbag2_writes_it():
    graph = QoSProfile(history=HistoryPolicy.UNKNOWN, depth=0,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       deadline=Duration(nanoseconds=2**63 - 1),
                       lifespan=Duration(seconds=1.5))
    offer = offered_qos(graph)
    assert offer == qos_dict(history='unknown', depth=0, reliability='best_effort',
                             deadline_ns=None, lifespan_ns=1_500_000_000,
                             liveliness='system_default', liveliness_lease_duration_ns=0)
    assert offer['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert offer['lifespan'] == {'sec': 1, 'nsec': 500_000_000}
