"""The bridge node's MAVLink side (rclpy glue around :mod:`quad_mocap_bridge.mavlink_link`).

Parameters ``mavlink.*``: the link's (:class:`~quad_mocap_bridge.mavlink_link.MavlinkConfig`)
plus the controller's topics and the airframe. The conditioned poses of the bridge's body are
forwarded as they are published, stamped on the link's monotonic clock with the age the node's
clock gives them (the link's TIMESYNC answers on that clock too, so the autopilot maps the
stamps onto its own). With ``mavlink.setpoints`` the controller's thrust
(``/quad_smc/wrench``, force.z = F in N) and attitude setpoint (``/quad_smc/attitude_setpoint``,
ENU/FLU quaternion), paired by their common stamp, go out as SET_ATTITUDE_TARGET with

    thrust = F / F_max,  F_max = Σ rotors k_f (KV·V_max)²  (the airframe at full voltage),

clipped to [0, 1] (counted). The link is polled on the steady clock; setpoints are judged fresh
on it too, so a paused simulation or a dead controller stops the stream either way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import QuaternionStamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from quad_core import messages as m
from quad_core.airframe import load_airframe
from quad_core.config import spec
from quad_mocap_bridge.conditioning import Pose
from quad_mocap_bridge.mavlink_link import (
    LinkCounters,
    MavlinkConfig,
    MavlinkLink,
    Setpoint,
    SetpointJoin,
)

#: The controller publishes its telemetry reliable; a shallow queue keeps only fresh setpoints.
SETPOINT_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


@dataclass(frozen=True)
class LinkParams(MavlinkConfig):
    """``mavlink.*``: the link's settings, the controller's topics and the airframe."""

    thrust_topic: str = spec('/quad_smc/wrench')
    attitude_topic: str = spec('/quad_smc/attitude_setpoint')
    #: Name or path of the airframe whose full-voltage thrust normalizes F.
    airframe: str = spec('paper_table1')
    #: How often incoming frames are read and the heartbeat and setpoint streams served.
    poll_hz: float = spec(200.0, low=10.0, high=2000.0, unit='Hz')


def max_thrust_n(airframe: str) -> float:
    """Σ rotors k_f (KV·V_max)²: the airframe's total thrust at full voltage, N."""
    frame = load_airframe(airframe)
    return len(frame.layout[1]) * frame.propulsion.max_lift_n


class MavlinkOutput:
    """Owns the link for a node: subscriptions, the poll timer, and its diagnostics."""

    def __init__(self, node: Node, cfg: LinkParams) -> None:
        self.node, self.cfg = node, cfg
        self.max_thrust_n = max_thrust_n(cfg.airframe) if cfg.setpoints else 0.0
        self.link = MavlinkLink.open(cfg, time.monotonic())
        self.join = SetpointJoin()
        self._reported = LinkCounters()
        if cfg.setpoints:
            node.create_subscription(WrenchStamped, cfg.thrust_topic, self._on_thrust,
                                     SETPOINT_QOS)
            node.create_subscription(QuaternionStamped, cfg.attitude_topic, self._on_attitude,
                                     SETPOINT_QOS)
        node.create_timer(1.0 / cfg.poll_hz, lambda: self.link.poll(time.monotonic()),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        node.get_logger().info(f'MAVLink link on {cfg.url}: poses as {cfg.forward}'
                               f'{", setpoints" if cfg.setpoints else ""}'
                               f'{", signed" if cfg.signing_key_file else ""}')

    @classmethod
    def create(cls, node: Node, cfg: LinkParams) -> MavlinkOutput | None:
        """The output, or None when no link is configured (empty url)."""
        return cls(node, cfg) if cfg.url else None

    def forward(self, pose: Pose) -> None:
        """A conditioned pose, as old as the node's clock says (its stamp's clock)."""
        age = self.node.get_clock().now().nanoseconds * 1e-9 - pose.stamp
        self.link.forward_pose(pose.stamp, pose.position, pose.quaternion, age)

    def _on_thrust(self, msg: WrenchStamped) -> None:
        self._offer(self.join.on_thrust(m.stamp_ns(msg.header.stamp), msg.wrench.force.z))

    def _on_attitude(self, msg: QuaternionStamped) -> None:
        q = msg.quaternion
        self._offer(self.join.on_attitude(m.stamp_ns(msg.header.stamp), [q.w, q.x, q.y, q.z]))

    def _offer(self, pair: tuple | None) -> None:
        if pair is not None:
            quaternion, thrust_n = pair
            self.link.set_setpoint(time.monotonic(),
                                   Setpoint(quaternion, thrust_n / self.max_thrust_n))

    def status(self) -> DiagnosticStatus:
        """Health of the link since the last report: the autopilot heard, nothing refused."""
        now, c, before = time.monotonic(), self.link.counters, self._reported
        problems = []
        if not self.link.link_up(now):
            problems.append('no heartbeat from the autopilot')
        for name in ('signature_rejected', 'send_errors', 'receive_errors', 'mode_refused',
                     'setpoints_rejected'):
            if getattr(c, name) != getattr(before, name):
                problems.append(f'{name} {getattr(c, name) - getattr(before, name)}')
        self._reported = LinkCounters(**c.as_dict())
        values = {**c.as_dict(), 'phase': self.link.stream.phase.value,
                  'link_up': self.link.link_up(now), 'url': self.cfg.url,
                  'forward': self.cfg.forward, 'signed': bool(self.cfg.signing_key_file),
                  'require_signing': self.cfg.require_signing}
        return DiagnosticStatus(
            level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
            name=f'{self.node.get_name()}: mavlink', message='; '.join(problems) or 'OK',
            hardware_id=self.cfg.url,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def close(self) -> None:
        self.link.close()
