"""A lockstep flight whose mocap goes through the Vicon UDP stream and the bridge's parser
matches the same flight over PoseStamped: the same pose stamps (frame number × frame period),
the same poses and tracking error within 1 mm, the bound test_fly holds the node suite to
against the headless runner. (Most runs agree to 1e-15 m; one run in three that re-sent its
first step at start-up drifted by up to 0.1 mm from t = 0.05 s, a lockstep start-up race, not
a difference of the parser: a replayed CSV and the same data over UDP agree to 1e-12 m in
test_bridge_inputs.)"""

from __future__ import annotations

import shutil
import socket
import time

import numpy as np
import rclpy
import yaml
from rclpy.node import Node
from rosbags.highlevel import AnyReader
from test_fly import CONFIG, isolated, report, scenario_file  # noqa: F401 (a fixture)

from quad_core.vicon_stream import encode, object_of
from quad_mocap_bridge.bridge_node import BridgeNode
from quad_tools import cli

POSE = '/vrpn_mocap/quad/pose'


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def poses(bag) -> np.ndarray:
    """Rows of (stamp ns, position, quaternion w, x, y, z) of the bridge's output."""
    rows = []
    with AnyReader([bag]) as reader:
        for c, _, raw in reader.messages([c for c in reader.connections if c.topic == POSE]):
            msg = reader.deserialize(raw, c.msgtype)
            p, q = msg.pose.position, msg.pose.orientation
            rows.append([msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                         p.x, p.y, p.z, q.w, q.x, q.y, q.z])
    return np.array(rows)


def test_a_flight_through_the_udp_stream_matches_the_pose_topic(tmp_path):
    sensing = {'mode': 'realistic', 'seed': 4}
    topic = scenario_file(tmp_path, 'topic', sensing=sensing, duration_s=2.0)
    udp = scenario_file(tmp_path, 'udp', sensing=sensing, duration_s=2.0,
                        nodes={'quad_sim': {'mocap_udp_port': free_port()}})
    for path in (topic, udp):
        assert cli.main(['fly', str(path), '--out', str(tmp_path / path.stem)]) == 0
    by_topic, by_udp = report(tmp_path / 'topic'), report(tmp_path / 'udp')
    assert by_udp['flight']['outcome'] == 'completed'
    log = (tmp_path / 'udp' / 'logs' / 'quad_mocap_bridge.log').read_text()
    assert 'udp 127.0.0.1:' in log  # the bridge read the stream, not the topic
    a, b = poses(tmp_path / 'topic' / 'bag'), poses(tmp_path / 'udp' / 'bag')
    assert len(a) == len(b) == 199  # 2 s at 100 Hz, the last one delivered after the end
    np.testing.assert_array_equal(a[:, 0], b[:, 0])
    np.testing.assert_allclose(a[:, 1:], b[:, 1:], rtol=0, atol=1e-3)
    assert abs(by_udp['rmse_m'] - by_topic['rmse_m']) < 1e-3


def test_the_demo_in_real_time_relays_every_pose(tmp_path, monkeypatch):
    """The demo's wiring (the simulator's Vicon UDP stream through the bridge) on the wall
    clock: the stream never stops, whatever the machine's load does to the pacing."""
    config = tmp_path / 'config'
    shutil.copytree(CONFIG, config)
    demo = yaml.safe_load((config / 'scenarios' / 'demo.yaml').read_text())
    demo.update(duration_s=6.0, settle_s=1.0, disturbances=[])
    demo['nodes']['quad_sim']['mocap_udp_port'] = free_port()
    (config / 'scenarios' / 'demo.yaml').write_text(yaml.safe_dump(demo))
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(config))
    out = tmp_path / 'demo'
    assert cli.main(['fly', 'demo', '--out', str(out), '--realtime']) == 0
    expected = 6.0 * 100 - 1  # 100 Hz, 10 ms late: the last frame is delivered after the end
    relayed = len(poses(out / 'bag'))
    assert abs(relayed - expected) <= 0.01 * expected, (relayed, expected)
    sent = (out / 'logs' / 'quad_sim.log').read_text().split('udp: ', 1)[1].split()[0]
    assert int(sent) == expected


def test_the_udp_input_survives_a_lost_wake_up(env, monkeypatch):
    """rmw_fastrtps 8.4 can lose a guard condition triggered from another thread (measured: 1
    in about 60 000 with a busy executor), the wake-up with which the bridge's socket watcher
    hands datagrams to the executor: the real-time stream froze for good mid-flight. Here the
    bridge's guard loses its first triggers; every datagram must still be relayed."""
    create = Node.create_guard_condition

    def losing(node: Node, callback, *args, **kwargs):
        guard = create(node, callback, *args, **kwargs)
        trigger, lost = guard.trigger, [3]

        def lossy() -> None:
            if lost[0]:
                lost[0] -= 1
                return
            trigger()
        guard.trigger = lossy
        return guard
    monkeypatch.setattr(Node, 'create_guard_condition', losing)
    port = free_port()
    # The datagrams go back to back, microseconds apart by the kernel's receive stamps, so the
    # body keeps still (any step would be a speed outlier) and a repeated pose is no occlusion.
    rclpy.init(args=['--ros-args', '-p', 'source:=udp', '-p', 'udp.address:=127.0.0.1',
                     '-p', 'udp.repeat_is_occlusion:=false', '-p', f'udp.port:={port}'])
    try:
        node = BridgeNode()
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            for frame in range(1, 11):
                obj = object_of('quad', np.array([0.0, 0.0, 1.0]),
                                np.array([1.0, 0.0, 0.0, 0.0]))
                sender.sendto(encode(frame, [obj]), ('127.0.0.1', port))
        counters = node.conditioner.counters
        deadline = time.monotonic() + 30.0  # for a real hang only
        while counters.published < 10 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert counters.published == 10
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
