"""The bridge node's MAVLink side (rclpy glue around :mod:`quad_mocap_bridge.mavlink_link`).

Parameters ``mavlink.*``: the link's (:class:`~quad_mocap_bridge.mavlink_link.MavlinkConfig`)
plus the controller's topics and the airframe. The conditioned poses of the bridge's body are
forwarded as they are published, stamped on the link's monotonic clock with the age the node's
clock gives them (the link's TIMESYNC answers on that clock too, so the autopilot maps the
stamps onto its own).

With ``mavlink.setpoints`` the bridge forwards the controller's setpoints at the level the
controller announces on ``/quad_smc/output_level`` (latched: its ``output.level`` parameter,
the one choice), from these topics (:mod:`quad_core.wire`; the messages sent: docs/mavlink.md),
the halves of one step paired by their common stamp:

- ``voltages``: ``/quad_smc/motor_command`` (effort = V), as V / V_max;
- ``thrust_torques``: ``/quad_smc/wrench`` (force.z = F, torque about body x, y, z);
- ``attitude_thrust``: ``/quad_smc/wrench`` and ``/quad_smc/attitude_setpoint`` (ENU/FLU);
- ``rates_thrust``: ``/quad_smc/wrench`` and ``/quad_smc/body_rate_setpoint`` (FLU, rad/s).

Normalized by the airframe at full voltage (:class:`Limits`): thrust F / F_max, F_max = Σ rotors
k_f (KV·V_max)²; each torque over the largest the rotors give about that axis. The first level
announced holds for the node's life: another is refused and counted. The link is polled on the
steady clock; setpoints are judged fresh on it too, so a paused simulation or a dead controller
stops the stream either way. A setpoint message that breaks the wire contract (joint names,
lengths, frames) is rejected and counted as an implausible setpoint is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from quad_core import wire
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
SETPOINT_QOS = wire.SHALLOW


@dataclass(frozen=True)
class LinkParams(MavlinkConfig):
    """``mavlink.*``: the link's settings, the controller's topics and the airframe."""

    #: Where the controller announces its output level (std_msgs/String, latched).
    level_topic: str = spec(wire.OUTPUT_LEVEL.name)
    thrust_topic: str = spec(wire.WRENCH.name)
    attitude_topic: str = spec(wire.ATTITUDE.name)
    body_rate_topic: str = spec(wire.BODY_RATE.name)
    motor_topic: str = spec(wire.MOTOR.name)
    #: Name or path of the airframe whose full-voltage thrust, torques and voltage normalize
    #: the setpoints.
    airframe: str = spec('paper_table1')
    #: How often incoming frames are read and the heartbeat and setpoint streams served.
    poll_hz: float = spec(200.0, low=10.0, high=2000.0, unit='Hz')


@dataclass(frozen=True)
class Limits:
    """The airframe at full voltage, which normalizes the controller's setpoints."""

    #: F_max = Σ rotors k_f (KV·V_max)², N.
    thrust_n: float
    #: The largest torque about body x, y, z (FLU) that the rotors give either way: those that
    #: push that way at full lift, the others off (eq. (2)), N·m.
    torque_nm: np.ndarray
    #: V_max, V.
    voltage_v: float

    @classmethod
    def of(cls, airframe: str) -> Limits:
        frame = load_airframe(airframe)
        lift = frame.propulsion.max_lift_n
        rows = frame.mixer  # (F, τ1 about y, τ2 about x, τ3 about z) of the rotor lifts
        most = np.minimum(np.clip(rows, 0.0, None).sum(axis=1),
                          np.clip(-rows, 0.0, None).sum(axis=1)) * lift
        return cls(float(rows[0].sum() * lift), most[[2, 1, 3]],
                   frame.propulsion.voltage_max_v)


class MavlinkOutput:
    """Owns the link for a node: subscriptions, the poll timer, and its diagnostics."""

    def __init__(self, node: Node, cfg: LinkParams) -> None:
        self.node, self.cfg = node, cfg
        self.limits = Limits.of(cfg.airframe) if cfg.setpoints else None
        self.link = MavlinkLink.open(cfg, time.monotonic())
        self.join = SetpointJoin()
        #: The controller's topics under the names given (the level latched, as published: a
        #: bridge started later still hears it).
        self.topics = {'level': wire.OUTPUT_LEVEL.renamed(cfg.level_topic),
                       'motor': wire.MOTOR.renamed(cfg.motor_topic),
                       'wrench': wire.WRENCH.renamed(cfg.thrust_topic),
                       'attitude': wire.ATTITUDE.renamed(cfg.attitude_topic),
                       'body_rate': wire.BODY_RATE.renamed(cfg.body_rate_topic)}
        #: The controller's output level, once announced; announcements of another refused.
        self.level: str | None = None
        self.levels_refused = 0
        self._reported = LinkCounters()
        self._refused_reported = 0
        if cfg.setpoints:
            wire.subscribe(node, self.topics['level'], self._on_level)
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

    def _on_level(self, msg: Any) -> None:
        """The controller's output level: subscribe to what it needs, once."""
        log = self.node.get_logger()
        try:
            level = wire.decode_text(msg, self.topics['level'])
        except wire.WireError as exc:
            self.levels_refused += 1
            return log.error(f'refused output level: {exc}')
        if self.level is None:
            self.level = level
            self._subscribe(level)
            log.info(f'MAVLink setpoints at the controller\'s level: {level}')
        elif level != self.level:  # the same level again: a restarted controller, welcome
            self.levels_refused += 1
            log.error(f'refused output level {level!r}: the setpoints stay at {self.level} '
                      'while this node runs')

    def _subscribe(self, level: str) -> None:
        def sub(kind: str, callback: Any) -> None:
            wire.subscribe(self.node, self.topics[kind], callback, qos=SETPOINT_QOS)
        if level == 'voltages':
            return sub('motor', self._on_motors)
        sub('wrench', self._on_wrench)
        if level == 'attitude_thrust':
            sub('attitude', self._on_attitude)
        elif level == 'rates_thrust':
            sub('body_rate', self._on_body_rate)

    def _on_motors(self, msg: Any) -> None:
        try:
            _, voltage, _ = wire.decode_motor(msg, self.topics['motor'])
        except wire.WireError:
            return self.link.reject_setpoint('voltages: malformed motor command')
        self._set(Setpoint('voltages', motors=voltage / self.limits.voltage_v))

    def _on_wrench(self, msg: Any) -> None:
        try:
            _, thrust, tau = wire.decode_wrench(msg, self.topics['wrench'])
        except wire.WireError:
            return self.link.reject_setpoint(f'{self.level}: malformed wrench')
        if self.level == 'thrust_torques':
            torque = tau[wire.BODY_XYZ] / self.limits.torque_nm
            return self._set(Setpoint('thrust_torques', thrust / self.limits.thrust_n,
                                      torque=torque))
        self._offer(self.join.on_thrust(wire.stamp_ns(msg.header.stamp), thrust))

    def _on_attitude(self, msg: Any) -> None:
        try:
            _, q = wire.decode_attitude(msg, self.topics['attitude'])
        except wire.WireError:
            return self.link.reject_setpoint('attitude_thrust: malformed attitude setpoint')
        self._offer(self.join.on_target(wire.stamp_ns(msg.header.stamp), q))

    def _on_body_rate(self, msg: Any) -> None:
        try:
            _, rates = wire.decode_body_rate(msg, self.topics['body_rate'])
        except wire.WireError:
            return self.link.reject_setpoint('rates_thrust: malformed body-rate setpoint')
        self._offer(self.join.on_target(wire.stamp_ns(msg.header.stamp), rates))

    def _offer(self, pair: tuple | None) -> None:
        """Both halves of a step: the attitude quaternion or body rates, and the thrust."""
        if pair is not None:
            target, thrust_n = pair
            field = 'quaternion' if self.level == 'attitude_thrust' else 'body_rates'
            self._set(Setpoint(self.level, thrust_n / self.limits.thrust_n, **{field: target}))

    def _set(self, setpoint: Setpoint) -> None:
        self.link.set_setpoint(time.monotonic(), setpoint)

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
        if self.cfg.setpoints and self.level is None:
            problems.append('no output level from the controller yet')
        if self.levels_refused != self._refused_reported:
            problems.append(f'levels_refused {self.levels_refused - self._refused_reported}')
        self._reported, self._refused_reported = LinkCounters(**c.as_dict()), self.levels_refused
        values = {**c.as_dict(), 'levels_refused': self.levels_refused,
                  'output_level': self.level or '', 'last_rejection': self.link.last_rejection,
                  'phase': self.link.stream.phase.value,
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
