"""What the benchmarks share: the host's load beside each timing, and the bare rclpy echo node
a suite node is measured against (run in its own process)."""

from __future__ import annotations

import os
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental.events_executor import EventsExecutor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from quad_core.wire import RELIABLE


def host_load() -> str:
    """The 1-minute load average against the core count: other work skews every timing."""
    return f'load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores'


def executor(events: bool) -> rclpy.executors.Executor:
    """rclpy's C++ events executor (as the suite's nodes spin), or its Python one."""
    return EventsExecutor() if events else rclpy.executors.SingleThreadedExecutor()


def serve_echo(name: str, msg_type: type, topic: str, qos: QoSProfile, reply_topic: str,
               reply: Callable[[], JointState], events: bool = False) -> None:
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
    spinner = executor(events)
    spinner.add_node(node)
    try:
        while rclpy.ok():  # the events executor's spin() does not see rclpy's shutdown
            spinner.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
