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
import math
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher

from quad_core import wire
from quad_core.config import spec
from quad_core.nodes import SuiteNode, run
from quad_core.params import declare
from quad_mocap_bridge.conditioning import (
    REJECTIONS,
    ConditionerConfig,
    Counters,
    Pose,
    PoseConditioner,
    assess,
    stale_warning,
)
from quad_mocap_bridge.inputs import ReplayInput, UdpInput
from quad_mocap_bridge.mavlink_output import LinkParams, MavlinkOutput
from quad_mocap_bridge.replay import ReplayConfig
from quad_mocap_bridge.vicon_receiver import UdpConfig

NODE_NAME = 'quad_mocap_bridge'
#: Rejection and stale warnings are logged at most this often.
THROTTLE_S = 1.0
#: The stream's counters that WARN its status, and how its message words them.
UDP_PROBLEMS = {'bad_packets': 'bad datagrams', 'dropped_frames': 'frames dropped',
                'refused_sources': 'datagrams from refused sources',
                'stale_frames': 'repeated or reordered frames',
                'frame_jumps': 'frame numbers ahead of the clock', 'restarts': 'restarts',
                'reanchors': 'frame numberings re-anchored',
                'unknown_objects': 'objects of unconfigured bodies',
                'over_cap_objects': 'objects of bodies past udp.max_bodies',
                'rearms': 'unanswered wake-ups'}
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


@dataclass(frozen=True)
class BridgeConfig(ConditionerConfig):
    """The node's parameters: the conditioner's, plus the body, topics and diagnostics."""

    #: Settable while the node runs; the others are read-only.
    RUNTIME = ('max_speed_m_s', 'stale_timeout_s', 'latency_s')

    body: str = spec(wire.DEFAULT_BODY)
    input_topic: str = spec(wire.SIM_MOCAP.name)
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
        return self.output_topic or wire.mocap_topic(self.body)

    def conditioner(self) -> ConditionerConfig:
        """The conditioner's part of the parameters. A replay re-times its stamps (at
        ``replay.rate_factor``, 0 as fast as possible), so they may run ahead of the clock:
        ``max_future_s`` is for the live sources."""
        names = [f.name for f in dataclasses.fields(ConditionerConfig)]
        values = {n: getattr(self, n) for n in names}
        if self.source == 'replay':
            values['max_future_s'] = math.inf
        return ConditionerConfig(**values)


@dataclass
class Track:
    """One body: its conditioner, its publisher, and what its diagnostics last reported."""

    body: str
    conditioner: PoseConditioner
    pub: Publisher
    reported: Counters = field(default_factory=Counters)
    #: The pose serialised in place (frame ``world``, the contract's).
    serialized: wire.Serialized = field(
        default_factory=lambda: wire.Serialized(wire.encode_pose, 3, 4))

    def publish(self, stamp_ns: int, pose: Pose) -> None:
        """``pose`` with the capture stamp ``stamp_ns``, bit for bit."""
        self.pub.publish(self.serialized.encode(stamp_ns, pose.xyz, pose.wxyz))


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
        #: When each throttled warning was last logged (monotonic s), by key.
        self._warned: dict[str, float] = {}
        self.pub_diag = wire.advertise(self, wire.DIAGNOSTICS)
        self.mavlink = MavlinkOutput.create(self, self.cfg.mavlink)
        #: The udp or replay input; None for the topic.
        self.input: UdpInput | ReplayInput | None = None
        #: The input topic under the name given, for the errors that name it.
        self.input_topic = wire.SIM_MOCAP.renamed(self.cfg.input_topic)
        if self.cfg.source == 'topic':
            wire.subscribe(self, self.input_topic, self._on_pose, self.pose_qos)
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
            topic = self.cfg.pose_topic if body == self.cfg.body else wire.mocap_topic(body)
            pub = wire.advertise(self, wire.MOCAP, self.pose_qos, name=topic)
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

    def _on_pose(self, msg: Any) -> None:
        try:
            _, position, quaternion = wire.decode_pose(msg, self.input_topic)
        except wire.WireError as exc:
            why = str(exc)
            return self.warn('malformed', lambda: f'dropped a malformed pose: {why}')
        clock = self.get_clock()
        self.on_sample(self.cfg.body, wire.stamp_ns(msg.header.stamp), position, quaternion,
                       clock.now().nanoseconds,
                       time.monotonic_ns() if clock.ros_time_is_active else None)

    def on_sample(self, body: str, stamp_ns: int | None, position, quaternion,
                  received_ns: int, arrived_ns: int | None = None) -> bool:
        """Condition one pose and publish it if accepted; no stamp: receive time − latency.
        ``arrived_ns``: the arrival on the monotonic clock, where the node runs on simulation
        time (the conditioner then judges stamps against it too, not against the lagging
        /clock alone)."""
        track = self.tracks.get(body) or self.track(body)
        c = track.conditioner
        if stamp_ns is None:
            stamp_ns = received_ns - round(c.config.latency_s * 1e9)
        pose = c.condition(stamp_ns * 1e-9, position, quaternion, received_ns * 1e-9,
                           None if arrived_ns is None else arrived_ns * 1e-9)
        if pose is None:
            self.warn(f'rejected {body}', lambda: (
                f'rejected a pose of {body}: {c.last_rejection} ({c.counters.rejected()} '
                f'rejected so far: {rejection_counts(c.counters)})'))
            return False
        track.publish(stamp_ns, pose)
        if self.mavlink is not None and body == self.cfg.body:
            self.mavlink.forward(pose)
        return True

    def warn(self, key: str, message: Callable[[], str]) -> None:
        """Log ``message()`` at most once per THROTTLE_S for ``key``: throttled here, because
        rclpy's throttle inspects the caller's stack on every call, which a flood of bad
        datagrams would pay for each one."""
        now = time.monotonic()
        if now - self._warned.get(key, -THROTTLE_S) >= THROTTLE_S:
            self._warned[key] = now
            self.get_logger().warning(message())

    def reset_tracks(self, why: str) -> None:
        """Forget every body's track (its stamps no longer order the next ones): each starts
        again on its next plausible pose."""
        self.warn('reset', lambda: f'{why}: tracks of {", ".join(self.tracks)} reset')
        for track in self.tracks.values():
            track.conditioner.reset()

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
                # At most once per THROTTLE_S, even when episodes come faster (a backlog
                # older than stale_timeout_s flickers): each is counted in stale_events.
                # "None yet" and "none since" are keyed apart, so the first stale episode
                # after the stream began is told at once.
                key = 'stale' if c.last_received is not None else 'none yet'
                self.warn(f'{key} {track.body}', lambda t=track: stale_warning(
                    t.body, t.conditioner.age(now)))

    def _publish_diagnostics(self) -> None:
        self._watch()  # a status that says stale has had its warning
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
            problems = sum(values[k] for k in UDP_PROBLEMS)
            name, text = 'udp', ', '.join(f'{values[k]} {words}'
                                          for k, words in UDP_PROBLEMS.items() if values[k])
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
        self.reset_tracks(f'time jumped back {jump.delta.nanoseconds * -1e-9:g} s')
        if self.mavlink is not None:
            self.mavlink.link.reset_pose_stream()


def rejection_counts(counters: Counters) -> dict[str, int]:
    """The rejections so far, by reason (those that happened)."""
    return {k: getattr(counters, k) for k in REJECTIONS if getattr(counters, k)}


def main(args: list[str] | None = None) -> int:
    """Spin the bridge until a stop signal (exit 0); exit 2 on bad parameters."""
    return run(BridgeNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
