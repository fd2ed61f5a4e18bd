"""``ros2 run quad_mocap_bridge bridge_node``: condition a mocap pose stream, republish it the
way vrpn_mocap does, and report its health on /diagnostics.

Each input PoseStamped goes through :class:`~quad_mocap_bridge.conditioning.PoseConditioner`;
accepted poses are republished on ``/vrpn_mocap/<body>/pose`` in frame ``world`` with their
original capture stamp (in lockstep the simulation's determinism depends on it). Staleness is
judged on the node's clock, so with ``use_sim_time`` it is simulation time; until /clock has
started nothing is judged stale, and a jump back in time resets the track.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import time
from dataclasses import dataclass

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.exceptions import InvalidTopicNameException, ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from quad_core import messages as m
from quad_core.config import ConfigError, spec
from quad_core.params import declare
from quad_mocap_bridge.conditioning import (
    ConditionerConfig,
    Counters,
    PoseConditioner,
    assess,
    stale_warning,
)

NODE_NAME = 'quad_mocap_bridge'
#: Exit code for bad parameters.
BAD_INPUT = 2
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: Rejection and stale warnings are logged at most this often.
THROTTLE_S = 1.0
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


@dataclass(frozen=True)
class BridgeConfig(ConditionerConfig):
    """The node's parameters: the conditioner's, plus the body, topics and diagnostics."""

    #: Settable while the node runs; the others are read-only.
    RUNTIME = ('max_speed_m_s', 'stale_timeout_s', 'latency_s')

    body: str = spec('quad')
    input_topic: str = spec('/quad_sim/mocap/pose')
    #: Empty: ``/vrpn_mocap/<body>/pose``.
    output_topic: str = spec('')
    diagnostics_period_s: float = spec(1.0, low=0.01, high=60.0, unit='s')

    def __post_init__(self) -> None:
        if not _TOKEN.fullmatch(self.body):
            raise ValueError(f'body: must be a name of letters, digits and _ (not starting '
                             f'with a digit), got {self.body!r}')

    @property
    def pose_topic(self) -> str:
        """Where the conditioned poses go."""
        return self.output_topic or f'/vrpn_mocap/{self.body}/pose'

    def conditioner(self) -> ConditionerConfig:
        """The conditioner's part of the parameters."""
        names = [f.name for f in dataclasses.fields(ConditionerConfig)]
        return ConditionerConfig(**{n: getattr(self, n) for n in names})


class BridgeNode(Node):
    """Thin wrapper: parameters, topics, QoS and timers; the checks are the conditioner's."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.cfg: BridgeConfig = declare(self, BridgeConfig)
        self.conditioner = PoseConditioner(self.cfg.conditioner())
        self._reported = Counters()
        #: When the node's clock was first seen running (the grace before the first pose).
        self._since: float | None = None
        #: (stale episode, monotonic time) of the last stale warning.
        self._warned: tuple[int, float] = (-1, 0.0)
        self.pub = self.create_publisher(PoseStamped, self.cfg.pose_topic,
                                         qos_profile_sensor_data)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.create_subscription(PoseStamped, self.cfg.input_topic, self._on_pose,
                                 qos_profile_sensor_data)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._jump = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=False), post_callback=self._on_time_jump)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        watch_s = min(max(self.cfg.stale_timeout_s / 2, 0.01), 0.5)
        self.create_timer(watch_s, self._watch, clock=steady)
        self.create_timer(self.cfg.diagnostics_period_s, self._publish_diagnostics, clock=steady)
        self.get_logger().info(f'{self.cfg.input_topic} -> {self.cfg.pose_topic} '
                               f'(body {self.cfg.body})')

    def _now(self) -> float | None:
        """The node clock in seconds; None while simulation time has not started."""
        clock = self.get_clock()
        ns = clock.now().nanoseconds
        return None if clock.ros_time_is_active and ns == 0 else ns * 1e-9

    def _on_pose(self, msg: PoseStamped) -> None:
        stamp, position, quaternion = m.from_pose(msg)
        now = self.get_clock().now().nanoseconds * 1e-9
        pose = self.conditioner.condition(stamp, position, quaternion, received=now)
        if pose is None:
            self.get_logger().warning(
                f'rejected a pose of {self.cfg.body}: {self.conditioner.last_rejection} '
                f'({self.conditioner.counters.rejected()} rejected so far)',
                throttle_duration_sec=THROTTLE_S)
            return
        out = m.pose_msg(0.0, pose.position, pose.quaternion, m.WORLD)
        out.header.stamp = msg.header.stamp  # the capture stamp, bit for bit
        self.pub.publish(out)

    def _watch(self) -> None:
        now = self._now()
        if now is None:
            return
        self._since = now if self._since is None else self._since
        waited = now - self._since > self.cfg.stale_timeout_s
        if self.conditioner.stale(now) and (waited or self.conditioner.last is not None):
            self._warn_stale(now)

    def _warn_stale(self, now: float) -> None:
        """The stale warning: at once when an episode starts, then once per THROTTLE_S."""
        episode, wall = self.conditioner.counters.stale_events, time.monotonic()
        if episode != self._warned[0] or wall - self._warned[1] >= THROTTLE_S:
            self._warned = (episode, wall)
            self.get_logger().warning(stale_warning(self.cfg.body, self.conditioner.age(now)))

    def _publish_diagnostics(self) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self._status()]
        self.pub_diag.publish(array)
        self._reported = dataclasses.replace(self.conditioner.counters)

    def _status(self) -> DiagnosticStatus:
        now, counters = self._now(), self.conditioner.counters
        age = None if now is None else self.conditioner.age(now)
        stale = now is not None and self.conditioner.stale(now)
        healthy, text = assess(counters, self._reported, stale, age, self.cfg.body)
        if now is None and healthy:
            text = 'waiting for /clock (use_sim_time)'
        values = {**counters.as_dict(), 'age_s': '' if age is None else f'{age:.6f}',
                  'stale': stale, 'last_rejection': self.conditioner.last_rejection or '',
                  'max_speed_m_s': self.conditioner.config.max_speed_m_s,
                  'stale_timeout_s': self.conditioner.config.stale_timeout_s,
                  'input_topic': self.cfg.input_topic, 'output_topic': self.cfg.pose_topic}
        return DiagnosticStatus(
            level=DiagnosticStatus.OK if healthy else DiagnosticStatus.WARN,
            name=f'{self.get_name()}: {self.cfg.body}', message=text,
            hardware_id=self.cfg.body,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def _on_parameters_set(self, changed: list[Parameter]) -> None:
        """Apply run-time changes (already validated against the ranges)."""
        names = {f.name for f in dataclasses.fields(BridgeConfig)}
        updates = {p.name: p.value for p in changed if p.name in names}
        if updates:
            self.cfg = dataclasses.replace(self.cfg, **updates)
            self.conditioner.config = self.cfg.conditioner()
            self.get_logger().info(f'parameters set: {updates}')

    def _on_time_jump(self, jump: TimeJump) -> None:
        self.get_logger().warning(f'time jumped back {jump.delta.nanoseconds * -1e-9:g} s: '
                                  f'track of {self.cfg.body} reset')
        self.conditioner.reset()


def _make_node() -> BridgeNode | None:
    """The node, or None (the reason on stderr) when a parameter is bad."""
    try:
        return BridgeNode()
    except (ParameterException, ConfigError, InvalidTopicNameException) as exc:
        print(f'{NODE_NAME}: bad parameter: {exc}', file=sys.stderr, flush=True)
        return None


def main(args: list[str] | None = None) -> int:
    """Spin the bridge until Ctrl-C (exit 0); exit 2 on bad parameters."""
    rclpy.init(args=args)
    node = _make_node()
    try:
        if node is not None:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0 if node is not None else BAD_INPUT


if __name__ == '__main__':
    sys.exit(main())
