"""A lockstep flight whose mocap goes through the Vicon UDP stream and the bridge's parser
matches the same flight over PoseStamped: the same pose stamps (frame number × frame period),
the same poses and tracking error within 1 mm, the bound test_fly holds the node suite to
against the headless runner. (Most runs agree to 1e-15 m; one run in three that re-sent its
first step at start-up drifted by up to 0.1 mm from t = 0.05 s, a lockstep start-up race, not
a difference of the parser: a replayed CSV and the same data over UDP agree to 1e-12 m in
test_bridge_inputs.)"""

from __future__ import annotations

import socket

import numpy as np
from rosbags.highlevel import AnyReader
from test_fly import isolated, report, scenario_file  # noqa: F401 (isolated: a fixture)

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
