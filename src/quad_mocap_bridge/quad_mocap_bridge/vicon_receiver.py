"""The live Vicon UDP input, without the socket (pure: no ROS): allow-list, parsing, frame
numbering and stamps, the bodies that get topics, and the occlusion rules of a stream that has
no occlusion flag.

Tracker sends no "occluded" bit: a lost object is either missing from the frame or repeats its
last pose bit for bit (docs/vicon.md). Both are counted per body and not passed on; frame gaps,
repeats, restarts and implausible jumps come from the frame numbers against the receive clock
(:class:`~quad_core.vicon_stream.StreamCounters`).

Frame stamps (``stamp: frame``) are ``frame_number × frame_period_s`` where that lies on the
receive clock (the simulator numbers its frames on the clock it shares with the bridge, so
lockstep stays bit-exact); otherwise the stamps are on the receive clock, offset by the lower
envelope of the arrivals over the last second or two (a live Tracker's own clock, drifting): they
never lead an arrival. A restart or a re-anchored numbering anchors again on the frame that
began it.
"""

from __future__ import annotations

import ipaddress
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

from quad_core.config import spec
from quad_core.mocap_frames import UP_AXES, to_enu
from quad_core.vicon_stream import (
    ANCHORS,
    CONSENSUS,
    DEFAULT_PORT,
    FRAME_SLACK_NS,
    MIN_FRAME_PERIOD_NS,
    USED,
    StreamCounters,
    ViconObject,
    parse,
    pose_floats,
)
from quad_mocap_bridge.sources import body_name

#: Frame stamps within this of the receive clock are taken as they are (``frame × period``).
ABSOLUTE_WINDOW_NS = 1_000_000_000
#: The window over which the arrivals' lower envelope anchors frame stamps off the clock.
ENVELOPE_NS = 1_000_000_000
#: A named tuple from all its fields in one C call (see :mod:`quad_core.vicon_stream`).
_new = tuple.__new__
#: How the log words a refused frame number.
REFUSALS = {'stale': 'not after the last one (repeated or reordered)',
            'jump': 'further ahead than the receive clock allows'}
#: Refused senders counted one by one; any more are counted together under ``other``.
MAX_SOURCES = 64


@dataclass(frozen=True)
class UdpConfig:
    """The ``udp.*`` parameters of the bridge."""

    #: Local address to bind (0.0.0.0: every interface).
    address: str = spec('0.0.0.0')
    port: int = spec(DEFAULT_PORT, low=1, high=65535)
    #: Source IPv4 addresses accepted; others are dropped and counted. Empty: any, which a
    #: non-loopback ``address`` accepts only with ``allow_any``.
    allow: tuple[str, ...] = spec(())
    #: Take datagrams from any sender on a non-loopback address (an empty ``allow``).
    allow_any: bool = spec(False)
    #: ``receive``: stamp = the kernel's receive time − latency_s; ``frame``: frame_number ×
    #: frame_period_s on the node's clock (lockstep with the simulator), re-anchored on
    #: restarts.
    stamp: str = spec('receive', choices=('receive', 'frame'))
    #: The source's frame period: the frame stamps' unit, and (``stamp: frame``) how fast a
    #: frame number may advance on the receive clock.
    frame_period_s: float = spec(0.01, low=1e-4, high=1.0, unit='s')
    #: The source's vertical axis.
    up: str = spec('z', choices=UP_AXES)
    #: A pose repeated bit for bit is an occluded object (Tracker's behaviour); turn off for a
    #: noiseless source such as the simulator's ideal sensing.
    repeat_is_occlusion: bool = spec(True)
    #: Record every datagram received to this capture file; empty: do not record.
    capture_path: str = spec('')
    #: Bodies (besides ``body``) to publish, from the start, so that subscribers have matched
    #: before their first pose. Objects of other names are dropped and counted.
    bodies: tuple[str, ...] = spec(())
    #: Also publish bodies first seen in the stream (``/vrpn_mocap/<name>/pose``), up to
    #: ``max_bodies`` in all; their first poses may reach no subscriber yet.
    new_bodies: bool = spec(False)
    #: The most bodies with a topic (configured ones included); objects of others are counted.
    max_bodies: int = spec(32, low=1, high=1000)

    def __post_init__(self) -> None:
        for source in self.allow:
            try:
                ipaddress.IPv4Address(source)
            except ValueError:
                raise ValueError(f'udp.allow: {source!r} is not an IPv4 address') from None

    def open_to_anyone(self) -> bool:
        """Whether any host but this one could send: a non-loopback address, no allow-list."""
        if self.allow:
            return False
        try:
            return not ipaddress.IPv4Address(self.address).is_loopback
        except ValueError:
            return True  # a host name: what it resolves to is not known here


class UdpPose(NamedTuple):
    """One body's new pose in a datagram, ENU: position m, unit quaternion (w, x, y, z)."""

    body: str
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]


class Received(NamedTuple):
    """What one datagram brought (a named tuple: the UDP path builds one per datagram)."""

    #: None when refused or unreadable.
    frame_number: int | None
    #: The frame stamp in ns (``stamp: frame``); None: the receive time less latency.
    stamp_ns: int | None
    #: New poses of bodies that have a topic.
    poses: list[UdpPose]
    #: Bodies known from earlier frames that this one lost (missing, or a repeated pose).
    occluded: list[str]
    #: The frame stamps started again from this frame (a restart, a re-anchored numbering):
    #: earlier stamps do not order later ones.
    reanchored: bool = False
    #: Why the datagram, or some of its objects, was not used (for the log); None: all used.
    refusal: str | None = None


@dataclass
class ViconReceiver:
    """Turns datagrams into body poses, counting everything it does not pass on."""

    config: UdpConfig = field(default_factory=UdpConfig)
    #: The bodies that have a topic; more join when ``config.new_bodies`` (up to the cap).
    bodies: set[str] = field(default_factory=set)
    #: The conditioner's ``max_future_s`` and ``reacquire_poses``, in the frame numbering's
    #: terms.
    slack_ns: int = FRAME_SLACK_NS
    consensus: int = CONSENSUS
    stream: StreamCounters = field(init=False)
    #: Datagrams dropped because their source is not allowed, by source address.
    refused: Counter = field(default_factory=Counter)
    #: Per body: frames it was missing from, and poses repeated bit for bit (occluded).
    missing: Counter = field(default_factory=Counter)
    repeated: Counter = field(default_factory=Counter)
    #: Objects dropped: of bodies not configured, and of new bodies past ``max_bodies``.
    unknown_objects: int = 0
    over_cap_objects: int = 0
    _last: dict[str, ViconObject] = field(default_factory=dict)
    #: Frame stamps: ``frame × period``, on the clock (``_absolute``) or plus the lower
    #: envelope of the arrivals' offsets: (this window's start, its lowest, the last window's).
    _absolute: bool = True
    _envelope: tuple[int, int, int] = (0, 0, 0)

    def __post_init__(self) -> None:
        self.bodies = set(self.bodies) | set(self.config.bodies)
        self._period_ns = round(self.config.frame_period_s * 1e9)
        # In receive mode the frame number stamps nothing: it only has to keep to Tracker's
        # fastest rate.
        frame = self.config.stamp == 'frame'
        self.stream = StreamCounters(self._period_ns if frame else MIN_FRAME_PERIOD_NS,
                                     self.slack_ns, self.consensus)

    def allowed(self, source: str) -> bool:
        """Whether datagrams from IP ``source`` are taken."""
        return not self.config.allow or source in self.config.allow

    def receive(self, datagram: bytes, source: str, received_ns: int, latency_ns: int = 0,
                arrived_ns: int | None = None) -> Received:
        """What one datagram from IP ``source``, received at ``received_ns``, brings. The
        frame numbering is judged on ``arrived_ns``, the monotonic clock, where ``received_ns``
        is simulation time (which moves in /clock steps, at its own rate)."""
        if not self.allowed(source):
            known = source in self.refused or len(self.refused) < MAX_SOURCES
            self.refused[source if known else 'other'] += 1
            return Received(None, None, [], [], refusal='refused source')
        packet = parse(datagram)
        verdict = self.stream.count(packet, received_ns if arrived_ns is None else arrived_ns)
        if verdict not in USED:
            why = f'bad datagram ({packet.error})' if verdict == 'bad' else \
                f'frame {packet.frame_number}: {REFUSALS[verdict]}'
            return Received(packet.frame_number, None, [], [], refusal=why)
        stamp = self._frame_stamp(packet.frame_number, received_ns, latency_ns, verdict)
        poses, occluded, refusal = [], [], None
        last, bodies, up = self._last, self.bodies, self.config.up
        repeats = self.config.repeat_is_occlusion
        for obj in packet.objects:
            body = obj.name
            if body not in bodies and not self._has_topic(body := body_name(body)):
                refusal = f'an object of {body!r}, which has no topic'
                continue
            if repeats and last.get(body) == obj:
                self.repeated[body] += 1
                occluded.append(body)
            else:
                last[body] = obj
                position, quaternion = pose_floats(obj)
                if up != 'z':
                    position, quaternion = to_enu(position, quaternion, up)
                poses.append(_new(UdpPose, (body, position, quaternion)))
        if len(poses) + len(occluded) < len(last):  # a known body missing from the frame
            seen = {p.body for p in poses} | set(occluded)
            for body in sorted(last.keys() - seen):
                self.missing[body] += 1
                occluded.append(body)
        reanchored = verdict in ('restart', 'reanchor') and self.config.stamp == 'frame'
        return _new(Received, (packet.frame_number, stamp, poses, occluded, reanchored,
                               refusal))

    def _has_topic(self, body: str) -> bool:
        """Whether ``body`` has (or now gets) a topic; its objects are counted if not."""
        if body in self.bodies:
            return True
        if not self.config.new_bodies:
            self.unknown_objects += 1
            return False
        if len(self.bodies) >= self.config.max_bodies:
            self.over_cap_objects += 1
            return False
        self.bodies.add(body)
        return True

    def _frame_stamp(self, frame: int, received_ns: int, latency_ns: int,
                     verdict: str) -> int | None:
        """The frame stamp of a used packet in ns (``stamp: frame``); None otherwise."""
        if self.config.stamp != 'frame':
            return None
        on_clock = frame * self._period_ns
        offset = received_ns - on_clock
        if verdict in ANCHORS:
            self._absolute = abs(offset) <= ABSOLUTE_WINDOW_NS
            self._envelope = (received_ns, offset, offset)
        if self._absolute:
            return on_clock
        # The frame clock's offset to the receive clock is the lower envelope of the arrivals
        # (a frame cannot arrive before it was taken; delays only add), over the last one to
        # two ENVELOPE_NS, so that it follows either clock drifting: stamps never lead an
        # arrival, nor fall behind by more than a window's drift.
        start, low, before = self._envelope
        if received_ns - start >= ENVELOPE_NS:
            start, low, before = received_ns, offset, low
        self._envelope = (start, min(low, offset), before)
        return on_clock + min(low, offset, before) - latency_ns

    def as_dict(self) -> dict[str, int]:
        """Stream counters and the totals of the per-source and per-body ones."""
        return {**self.stream.as_dict(), 'refused_sources': sum(self.refused.values()),
                'missing_objects': sum(self.missing.values()),
                'repeated_poses': sum(self.repeated.values()),
                'unknown_objects': self.unknown_objects,
                'over_cap_objects': self.over_cap_objects, 'bodies': len(self.bodies)}
