"""The live Vicon UDP input, without the socket (pure: no ROS): allow-list, parsing, frame
numbering and the occlusion rules of a stream that has no occlusion flag.

Tracker sends no "occluded" bit: a lost object is either missing from the frame or repeats its
last pose bit for bit (``formats.md``). Both are counted per body and not passed on; frame gaps
and repeats come from the frame numbers (:class:`~quad_core.vicon_stream.StreamCounters`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from quad_core.config import spec
from quad_core.mocap_frames import UP_AXES, to_enu
from quad_core.vicon_stream import DEFAULT_PORT, StreamCounters, ViconObject, parse, pose_of
from quad_mocap_bridge.sources import BodyPose, body_name


@dataclass(frozen=True)
class UdpConfig:
    """The ``udp.*`` parameters of the bridge."""

    #: Local address to bind (0.0.0.0: every interface).
    address: str = spec('0.0.0.0')
    port: int = spec(DEFAULT_PORT, low=1, high=65535)
    #: Source IPv4 addresses accepted; empty: any. Others are dropped and counted.
    allow: tuple[str, ...] = spec(())
    #: ``receive``: stamp = receive time − latency_s; ``frame``: frame_number × frame_period_s
    #: on the node's clock (lockstep with the simulator).
    stamp: str = spec('receive', choices=('receive', 'frame'))
    frame_period_s: float = spec(0.01, low=1e-6, high=10.0, unit='s')
    #: The source's vertical axis.
    up: str = spec('z', choices=UP_AXES)
    #: A pose repeated bit for bit is an occluded object (Tracker's behaviour); turn off for a
    #: noiseless source such as the simulator's ideal sensing.
    repeat_is_occlusion: bool = spec(True)
    #: Record every datagram received to this capture file; empty: do not record.
    capture_path: str = spec('')
    #: Bodies (besides ``body``) to publish from the start, so that subscribers have matched
    #: before their first pose; others get their topic when first seen (and their first
    #: poses may reach no one yet).
    bodies: tuple[str, ...] = spec(())


@dataclass(frozen=True)
class Received:
    """What one datagram brought."""

    #: None when refused or unreadable.
    frame_number: int | None
    #: New poses, ENU metres.
    poses: list[BodyPose]
    #: Bodies known from earlier frames that this one lost (missing, or a repeated pose).
    occluded: list[str]


@dataclass
class ViconReceiver:
    """Turns datagrams into body poses, counting everything it does not pass on."""

    config: UdpConfig = field(default_factory=UdpConfig)
    stream: StreamCounters = field(default_factory=StreamCounters)
    #: Datagrams dropped because their source is not allowed, by source address.
    refused: Counter = field(default_factory=Counter)
    #: Per body: frames it was missing from, and poses repeated bit for bit (occluded).
    missing: Counter = field(default_factory=Counter)
    repeated: Counter = field(default_factory=Counter)
    _last: dict[str, ViconObject] = field(default_factory=dict)

    def allowed(self, source: str) -> bool:
        """Whether datagrams from IP ``source`` are taken."""
        return not self.config.allow or source in self.config.allow

    def receive(self, datagram: bytes, source: str) -> Received:
        """What one datagram from IP ``source`` brings."""
        if not self.allowed(source):
            self.refused[source] += 1
            return Received(None, [], [])
        packet = parse(datagram)
        if not self.stream.count(packet):
            return Received(packet.frame_number, [], [])
        poses, occluded, seen = [], [], set()
        for obj in packet.objects:
            body = body_name(obj.name)
            seen.add(body)
            if self.config.repeat_is_occlusion and self._last.get(body) == obj:
                self.repeated[body] += 1
                occluded.append(body)
                continue
            self._last[body] = obj
            position, quaternion = to_enu(*pose_of(obj), self.config.up)
            poses.append(BodyPose(body, position, quaternion))
        if packet.error is None:  # a bad packet's missing objects may just be cut off
            for body in sorted(self._last.keys() - seen):
                self.missing[body] += 1
                occluded.append(body)
        return Received(packet.frame_number, poses, occluded)

    def frame_stamp_ns(self, frame_number: int) -> int:
        """The lockstep stamp of a frame: frame_number × frame_period_s, in integer ns."""
        return frame_number * round(self.config.frame_period_s * 1e9)

    def as_dict(self) -> dict[str, int]:
        """Stream counters and the totals of the per-source and per-body ones."""
        return {**self.stream.as_dict(), 'refused_sources': sum(self.refused.values()),
                'missing_objects': sum(self.missing.values()),
                'repeated_poses': sum(self.repeated.values())}
