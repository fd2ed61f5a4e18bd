"""``ros2 run quad_mocap_bridge bridge_node``: condition a mocap pose stream, republish it the
way vrpn_mocap does, and report its health on /diagnostics.

Sources (``source``): ``topic``, PoseStamped of one body on ``input_topic``; ``udp``, the Vicon
Tracker UDP Object Stream (several bodies per datagram, allow-listed senders, frame gaps
counted, optionally captured to a file); ``replay``, a recorded file at its recorded timing
(scaled, looped) or as fast as possible. Each body's poses go through its own
:class:`~quad_mocap_bridge.conditioning.PoseConditioner`; accepted ones are published on
``/vrpn_mocap/<body>/pose`` in frame ``world`` with their capture stamp, bit for bit (in
lockstep the simulation's determinism depends on it). Staleness is judged on the node's clock,
so with ``use_sim_time`` it is simulation time; until /clock has started nothing is judged
stale, and a jump back in time resets every track.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import time
from dataclasses import dataclass, field

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy

from quad_core import messages as m
from quad_core.config import spec
from quad_core.nodes import SuiteNode, run
from quad_core.params import declare
from quad_mocap_bridge.conditioning import (
    ConditionerConfig,
    Counters,
    PoseConditioner,
    assess,
    stale_warning,
)
from quad_mocap_bridge.inputs import ReplayInput, UdpInput
from quad_mocap_bridge.mavlink_output import LinkParams, MavlinkOutput
from quad_mocap_bridge.replay import ReplayConfig
from quad_mocap_bridge.vicon_receiver import UdpConfig

NODE_NAME = 'quad_mocap_bridge'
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
    #: Where the poses come from: ``topic`` (input_topic), ``udp`` or ``replay``.
    source: str = spec('topic', choices=('topic', 'udp', 'replay'))
    udp: UdpConfig = spec(UdpConfig())
    replay: ReplayConfig = spec(ReplayConfig())
    #: The link to a flight controller (off while ``mavlink.url`` is empty).
    mavlink: LinkParams = spec(LinkParams())

    def __post_init__(self) -> None:
        for key, name in (('body', self.body), *(('udp.bodies', b) for b in self.udp.bodies)):
            if not _TOKEN.fullmatch(name):
                raise ValueError(f'{key}: must be a name of letters, digits and _ (not starting '
                                 f'with a digit), got {name!r}')

    @property
    def pose_topic(self) -> str:
        """Where the conditioned poses go."""
        return self.output_topic or f'/vrpn_mocap/{self.body}/pose'

    def conditioner(self) -> ConditionerConfig:
        """The conditioner's part of the parameters."""
        names = [f.name for f in dataclasses.fields(ConditionerConfig)]
        return ConditionerConfig(**{n: getattr(self, n) for n in names})


@dataclass
class Track:
    """One body: its conditioner, its publisher, and what its diagnostics last reported."""

    body: str
    conditioner: PoseConditioner
    pub: Publisher
    reported: Counters = field(default_factory=Counters)
    #: (stale episode, monotonic time) of the last stale warning.
    warned: tuple[int, float] = (-1, 0.0)


def ros_time(ns: int) -> Time:
    """A stamp from integer nanoseconds, exactly."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class BridgeNode(SuiteNode):
    """Thin wrapper: parameters, topics, QoS and timers; the checks are the conditioner's."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.cfg: BridgeConfig = declare(self, BridgeConfig)
        #: Reliable in lockstep (the simulator's poses, the controller's and recorder's).
        self.pose_qos = self.sensor_qos()
        #: Every body seen, by name; the configured body's from the start.
        self.tracks: dict[str, Track] = {}
        for body in (self.cfg.body, *self.cfg.udp.bodies):
            self.track(body)
        #: When the node's clock was first seen running (the grace before the first pose).
        self._since: float | None = None
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.mavlink = MavlinkOutput.create(self, self.cfg.mavlink)
        #: The udp or replay input; None for the topic.
        self.input: UdpInput | ReplayInput | None = None
        if self.cfg.source == 'topic':
            self.create_subscription(PoseStamped, self.cfg.input_topic, self._on_pose,
                                     self.pose_qos)
        else:
            self.input = (UdpInput if self.cfg.source == 'udp' else ReplayInput)(self)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._jump = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=False), post_callback=self._on_time_jump)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        watch_s = min(max(self.cfg.stale_timeout_s / 2, 0.01), 0.5)
        self.create_timer(watch_s, self._watch, clock=steady)
        self.create_timer(self.cfg.diagnostics_period_s, self._publish_diagnostics, clock=steady)
        self.get_logger().info(f'{self._input_name()} -> {self.cfg.pose_topic} '
                               f'(body {self.cfg.body})')

    @property
    def conditioner(self) -> PoseConditioner:
        """The configured body's conditioner."""
        return self.tracks[self.cfg.body].conditioner

    def track(self, body: str) -> Track:
        """The track of ``body``, created (with its publisher) on its first pose."""
        if body not in self.tracks:
            topic = self.cfg.pose_topic if body == self.cfg.body else f'/vrpn_mocap/{body}/pose'
            pub = self.create_publisher(PoseStamped, topic, self.pose_qos)
            self.tracks[body] = Track(body, PoseConditioner(self.cfg.conditioner()), pub)
        return self.tracks[body]

    def _input_name(self) -> str:
        if self.cfg.source == 'udp':
            return f'udp {self.cfg.udp.address}:{self.cfg.udp.port}'
        if self.cfg.source == 'replay':
            return f'replay {self.cfg.replay.path}'
        return self.cfg.input_topic

    def _now(self) -> float | None:
        """The node clock in seconds; None while simulation time has not started."""
        clock = self.get_clock()
        ns = clock.now().nanoseconds
        return None if clock.ros_time_is_active and ns == 0 else ns * 1e-9

    def _on_pose(self, msg: PoseStamped) -> None:
        _, position, quaternion = m.from_pose(msg)
        self.on_sample(self.cfg.body, m.stamp_ns(msg.header.stamp), position, quaternion,
                       self.get_clock().now().nanoseconds)

    def on_sample(self, body: str, stamp_ns: int | None, position, quaternion,
                  received_ns: int) -> bool:
        """Condition one pose and publish it if accepted; no stamp: receive time − latency."""
        track = self.track(body)
        if stamp_ns is None:
            stamp_ns = received_ns - round(track.conditioner.config.latency_s * 1e9)
        pose = track.conditioner.condition(stamp_ns * 1e-9, position, quaternion,
                                           received=received_ns * 1e-9)
        if pose is None:
            self.get_logger().warning(
                f'rejected a pose of {body}: {track.conditioner.last_rejection} '
                f'({track.conditioner.counters.rejected()} rejected so far)',
                throttle_duration_sec=THROTTLE_S)
            return False
        out = m.pose_msg(0.0, pose.position, pose.quaternion, m.WORLD)
        out.header.stamp = ros_time(stamp_ns)  # the capture stamp, bit for bit
        track.pub.publish(out)
        if self.mavlink is not None and body == self.cfg.body:
            self.mavlink.forward(pose)
        return True

    def on_occluded(self, body: str) -> None:
        """A sample the source lost (counted; the stale watch tells when it lasts)."""
        self.track(body).conditioner.counters.occluded += 1

    def _watch(self) -> None:
        now = self._now()
        if now is None:
            return
        self._since = now if self._since is None else self._since
        waited = now - self._since > self.cfg.stale_timeout_s
        for track in self.tracks.values():
            c = track.conditioner
            if c.stale(now) and (waited or c.last is not None):
                self._warn_stale(track, now)

    def _warn_stale(self, track: Track, now: float) -> None:
        """The stale warning: at once when an episode starts, then once per THROTTLE_S."""
        episode, wall = track.conditioner.counters.stale_events, time.monotonic()
        if episode != track.warned[0] or wall - track.warned[1] >= THROTTLE_S:
            track.warned = (episode, wall)
            self.get_logger().warning(stale_warning(track.body, track.conditioner.age(now)))

    def _publish_diagnostics(self) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [self._status(track) for track in self.tracks.values()]
        if self.input is not None:
            array.status.append(self._input_status())
        if self.mavlink is not None:
            array.status.append(self.mavlink.status())
        self.pub_diag.publish(array)
        for track in self.tracks.values():
            track.reported = dataclasses.replace(track.conditioner.counters)

    def _status(self, track: Track) -> DiagnosticStatus:
        c = track.conditioner
        now, counters = self._now(), c.counters
        age = None if now is None else c.age(now)
        stale = now is not None and c.stale(now)
        healthy, text = assess(counters, track.reported, stale, age, track.body)
        if now is None and healthy:
            text = 'waiting for /clock (use_sim_time)'
        values = {**counters.as_dict(), 'age_s': '' if age is None else f'{age:.6f}',
                  'stale': stale, 'last_rejection': c.last_rejection or '',
                  'max_speed_m_s': c.config.max_speed_m_s,
                  'stale_timeout_s': c.config.stale_timeout_s,
                  'input_topic': self._input_name(), 'output_topic': track.pub.topic_name}
        return DiagnosticStatus(
            level=DiagnosticStatus.OK if healthy else DiagnosticStatus.WARN,
            name=f'{self.get_name()}: {track.body}', message=text,
            hardware_id=track.body,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def _input_status(self) -> DiagnosticStatus:
        """The stream's own health: bad datagrams, lost frames, refused senders; replay
        progress."""
        values = self.input.as_dict()
        if isinstance(self.input, UdpInput):
            problems = values['bad_packets'] + values['dropped_frames'] + \
                values['refused_sources']
            name, text = 'udp', (f'{values["bad_packets"]} bad datagrams, '
                                 f'{values["dropped_frames"]} frames dropped, '
                                 f'{values["refused_sources"]} datagrams from refused sources')
        else:
            problems = 0
            name, text = 'replay', (f'{values["frames_sent"]} frames sent, {values["gaps"]} '
                                    f'occluded samples, {"done" if values["done"] else "running"}')
        return DiagnosticStatus(
            level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
            name=f'{self.get_name()}: {name}', message=text if problems or name == 'replay'
            else 'OK', hardware_id=self._input_name(),
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def _on_parameters_set(self, changed: list[Parameter]) -> None:
        """Apply run-time changes (already validated against the ranges)."""
        names = {f.name for f in dataclasses.fields(BridgeConfig)}
        updates = {p.name: p.value for p in changed if p.name in names}
        if updates:
            self.cfg = dataclasses.replace(self.cfg, **updates)
            for track in self.tracks.values():
                track.conditioner.config = self.cfg.conditioner()
            self.get_logger().info(f'parameters set: {updates}')

    def destroy_node(self) -> None:
        if isinstance(self.input, UdpInput):
            self.input.close()
        if self.mavlink is not None:
            self.mavlink.close()
        super().destroy_node()

    def _on_time_jump(self, jump: TimeJump) -> None:
        self.get_logger().warning(f'time jumped back {jump.delta.nanoseconds * -1e-9:g} s: '
                                  f'tracks of {", ".join(self.tracks)} reset')
        for track in self.tracks.values():
            track.conditioner.reset()
        if self.mavlink is not None:
            self.mavlink.link.reset_pose_stream()


def main(args: list[str] | None = None) -> int:
    """Spin the bridge until a stop signal (exit 0); exit 2 on bad parameters."""
    return run(BridgeNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
