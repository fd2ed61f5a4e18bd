"""What the benchmarks share: the host's load beside each timing, and the bare rclpy echo node
a suite node is measured against (run in its own process)."""

from __future__ import annotations

import os
from collections.abc import Callable

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def host_load() -> str:
    """The 1-minute load average against the core count: other work skews every timing."""
    return f'load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores'


def serve_echo(name: str, msg_type: type, topic: str, qos: QoSProfile, reply_topic: str,
               reply: Callable[[], JointState]) -> None:
    """Answer each message on ``topic`` at once with ``reply()`` stamped like it, on
    ``reply_topic`` (reliable), until Ctrl-C."""
    rclpy.init()
    node = rclpy.create_node(name)
    pub = node.create_publisher(JointState, reply_topic, RELIABLE)

    def answer(msg: object) -> None:
        out = reply()
        out.header.stamp = msg.header.stamp
        pub.publish(out)

    node.create_subscription(msg_type, topic, answer, qos)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
