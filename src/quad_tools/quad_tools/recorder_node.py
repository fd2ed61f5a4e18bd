"""``recorder``: record topics into a rosbag2-compatible bag (a thin node over ``quad_tools.bag``).

Each configured topic is subscribed to as soon as it has a publisher on the graph, with the type
and QoS learnt from its publishers (a publisher that waits for its subscribers, as the suite's
do, so loses nothing); topics that still have none after ``discovery_timeout_s`` are reported,
and recorded if they appear later. If no topic has a publisher by then, the recorder exits 1.
Messages are recorded raw (serialized CDR, no deserialization), with the middleware's receive
and send times. SIGINT, SIGTERM or SIGHUP closes the bag and logs a summary line
``summary: {json}``.

The subscriptions belong to a hidden node that no executor spins: a timer drains them every
``drain_period_s``, taking all queued messages at once. Dispatching each message through the
executor costs several times more CPU, and a recorder beside a lockstep flight on a small
machine takes that CPU from the flight (the keep-last queues hold far more than one period).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    QoSDurabilityPolicy,
    QoSHistoryPolicy,
    QoSProfile,
    QoSReliabilityPolicy,
)

from quad_core.config import ConfigError
from quad_core.nodes import SuiteNode, run, take_all
from quad_tools.bag.metadata import qos_dict
from quad_tools.bag.reader import message_class
from quad_tools.bag.writer import BagWriter

#: Exit code: no configured topic found on the graph.
NO_TOPICS = 1
POLL_PERIOD_S = 0.1


def offered_qos(profile: QoSProfile) -> dict[str, Any]:
    """A publisher's QoS (as the graph reports it) as an ``offered_qos_profiles`` entry."""
    return qos_dict(
        history=profile.history.name.lower(), depth=profile.depth,
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        deadline_ns=profile.deadline.nanoseconds, lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def subscription_qos(offers: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """A request every publisher can serve (rosbag2's rule): reliable / transient_local only
    when all publishers offer it, else best effort (SensorDataQoS-compatible) / volatile."""
    reliable = all(p.reliability == QoSReliabilityPolicy.RELIABLE for p in offers)
    latched = all(p.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL for p in offers)
    return QoSProfile(
        history=QoSHistoryPolicy.KEEP_LAST, depth=depth,
        reliability=QoSReliabilityPolicy.RELIABLE if reliable
        else QoSReliabilityPolicy.BEST_EFFORT,
        durability=QoSDurabilityPolicy.TRANSIENT_LOCAL if latched
        else QoSDurabilityPolicy.VOLATILE)


def default_bag_path() -> str:
    """rosbag2's default bag name: ``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the working folder."""
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


class Recorder(SuiteNode):
    """Subscribe (raw) to each configured topic once it has publishers; write a bag."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder', **kwargs)
        self._declare_parameters()
        get = self.get_parameter
        try:
            topics = [self.resolve_topic_name(t) for t in get('topics').value]
        except ParameterUninitializedException:
            topics = []
        if not topics:
            raise ConfigError('parameter topics: no topic given (e.g. -p topics:="[/a, /b]")')
        self.bag_path = Path(get('bag_path').value or default_bag_path())
        try:
            self.writer = BagWriter(self.bag_path, flush_interval_s=get('flush_interval_s').value)
        except FileExistsError as exc:
            raise ConfigError(f'bag_path: {exc}') from exc
        self.pending = list(dict.fromkeys(topics))
        self._depth = get('queue_depth').value
        self._deadline = time.monotonic() + get('discovery_timeout_s').value
        self._subscriptions_by_topic: dict[str, Any] = {}
        self._intake = Node(f'_{self.get_name()}_intake', context=self.context)
        self.create_timer(POLL_PERIOD_S, self._tick)
        self.create_timer(get('drain_period_s').value, self._drain)
        self.get_logger().info(f'recording into {self.bag_path}; waiting for publishers on '
                               f'{", ".join(self.pending)}')

    def _declare_parameters(self) -> None:
        def desc(text: str, **ranges: Any) -> ParameterDescriptor:
            return ParameterDescriptor(description=text, **ranges)
        positive = FloatingPointRange(from_value=0.0, to_value=3600.0)
        self.declare_parameter('bag_path', '', desc(
            'bag folder to create (must not exist); empty: rosbag2_<date>-<time>'))
        self.declare_parameter('topics', Parameter.Type.STRING_ARRAY, desc(
            'topics to record; each one\'s type and QoS come from its publishers'))
        self.declare_parameter('discovery_timeout_s', 10.0, desc(
            'topics with no publisher by then are left out', floating_point_range=[positive]))
        self.declare_parameter('flush_interval_s', 0.5, desc(
            'close the MCAP chunk in progress at least this often (what a crash can lose)',
            floating_point_range=[positive]))
        self.declare_parameter('drain_period_s', 0.01, desc(
            'take the queued messages this often (each queue must hold a period of them)',
            floating_point_range=[FloatingPointRange(from_value=0.0005, to_value=1.0)]))
        self.declare_parameter('queue_depth', 1000, desc(
            'subscription history depth (keep_last)',
            integer_range=[IntegerRange(from_value=1, to_value=100000)]))

    def _tick(self) -> None:
        self.writer.tick()
        if self.pending:
            self._discover()

    def _discover(self) -> None:
        """Subscribe to each pending topic that has publishers; report those that have none
        at the deadline (exit if no topic has any)."""
        for topic in list(self.pending):
            infos = self.get_publishers_info_by_topic(topic)
            types = sorted({i.topic_type for i in infos})
            if len(types) == 1:
                self._subscribe(topic, types[0], [i.qos_profile for i in infos])
            elif len(types) > 1:
                self.get_logger().error(f'{topic}: publishers disagree on the type {types}; '
                                        'not recording it')
                self.pending.remove(topic)
        if self.pending and self._deadline is not None and time.monotonic() >= self._deadline:
            self._deadline = None
            if not self._subscriptions_by_topic:
                self.get_logger().error(f'no publisher within discovery_timeout_s on '
                                        f'{", ".join(self.pending)}; nothing to record')
                return self.finish(NO_TOPICS)
            self.get_logger().warning(f'no publisher within discovery_timeout_s on '
                                      f'{", ".join(self.pending)}; recording them if they '
                                      'appear')

    def _subscribe(self, topic: str, type_name: str, offers: list[QoSProfile]) -> None:
        qos = subscription_qos(offers, self._depth)
        self.writer.add_topic(topic, type_name, [offered_qos(q) for q in offers])
        self._subscriptions_by_topic[topic] = self._intake.create_subscription(
            message_class(type_name), topic, lambda _: None, qos, raw=True)
        self.pending.remove(topic)
        self.get_logger().info(f'{topic}: recording {type_name} '
                               f'({qos.reliability.name.lower()}, publishers: {len(offers)})')

    def _drain(self) -> None:
        """Write every queued message, in the order received across topics."""
        taken = []
        for topic, sub in self._subscriptions_by_topic.items():
            for data, info in take_all(sub):
                taken.append((info.get('received_timestamp') or time.time_ns(), topic, data,
                              info))
        taken.sort(key=lambda item: item[0])
        for received, topic, data, info in taken:
            self.writer.write(topic, data, received, info.get('source_timestamp') or received,
                              info.get('publication_sequence_number') or 0)

    def destroy_node(self) -> None:
        """Destroy the hidden node and this one (:func:`~quad_core.nodes.run` has closed the
        bag)."""
        self._intake.destroy_node()
        super().destroy_node()

    def close(self) -> dict[str, int]:
        """Take what is still queued, close the bag and log the per-topic counts
        (``summary: {json}``)."""
        self._drain()
        counts = self.writer.close()
        self.get_logger().info(f'closed {self.bag_path}: {sum(counts.values())} messages; '
                               f'summary: {json.dumps(counts, sort_keys=True)}')
        return counts


def main(args: Sequence[str] | None = None) -> int:
    """Entry point (``ros2 run quad_tools recorder_node`` / ``python -m``)."""
    return run(Recorder, 'recorder', args)


if __name__ == '__main__':
    sys.exit(main())
