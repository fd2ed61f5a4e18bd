"""Vicon Tracker "UDP Object Stream": encoder and a parser that never raises.

Layout (docs/vicon.md; inferred from open-source parsers that agree, no official document):
packed little-endian ``uint32 FrameNumber; uint8 ItemsInBlock;`` then per item ``uint8 ItemID;
uint16 ItemDataSize;`` and ``ItemDataSize`` bytes. An object item (ID 0, 72 bytes) holds
``char ItemName[24]`` (NUL-padded), ``float64 TransX, TransY, TransZ`` (mm) and ``float64 RotX,
RotY, RotZ`` (rad, Euler XYZ: R = Rx·Ry·Rz). Item 1 starts at byte 5; an object item takes 75
bytes; a datagram is a 256, 512 or 1024-byte block, zero-padded after the last item.

Pure Python (no ROS): the simulator's emitter and the bridge's parser share it.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from quad_core.mocap_frames import euler_xyz, length_scale, quat_xyz

#: Vicon Tracker's default UDP port.
DEFAULT_PORT = 51001
#: The block sizes Tracker sends; the encoder pads to the smallest that fits.
BLOCK_SIZES = (256, 512, 1024)
MAX_PACKET = BLOCK_SIZES[-1]
OBJECT_ID = 0
NAME_BYTES = 24
_HEADER = struct.Struct('<IB')
_ITEM = struct.Struct('<BH')
_OBJECT = struct.Struct(f'<{NAME_BYTES}s6d')
#: An item's header and an object, read in one call.
_ITEM_OBJECT = struct.Struct(f'<BH{NAME_BYTES}s6d')
OBJECT_SIZE = _OBJECT.size  # 72
_MM = length_scale('mm')
#: A frame number this far below the last one is a restart of the source, not a late packet.
RESTART_FRAMES = 100
#: The shortest frame period a Tracker streams at (2 kHz): how fast, at most, a frame number
#: may advance on the receive clock when no ``frame_period`` is given.
MIN_FRAME_PERIOD_NS = 500_000
#: How far a frame number may run ahead of the receive clock (as ``max_future_s``), by default.
FRAME_SLACK_NS = 50_000_000
#: Refused datagrams in a row, consistent among themselves, that re-anchor the numbering.
CONSENSUS = 3
#: Why a datagram was bad (the parser's counter names).
REASONS = ('oversized', 'truncated_header', 'bad_block_size', 'truncated_item',
           'bad_object_size', 'bad_name', 'bad_padding')
#: What :meth:`StreamCounters.count` made of a packet's frame number. ``first``, ``new``,
#: ``restart`` (far back: re-anchored at once) and ``reanchor`` (:data:`CONSENSUS` refused
#: packets in a row agreed) are used; ``stale`` (not after the last), ``jump`` (further ahead
#: than the receive clock allows) and ``bad`` (the datagram failed the format) are not.
USED = ('first', 'new', 'restart', 'reanchor')
#: The verdicts that start a new numbering (the frame stamps' anchor moves).
ANCHORS = ('first', 'restart', 'reanchor')


class ViconObject(NamedTuple):
    """One tracked object of a frame, in Vicon's units and convention."""

    #: Subject name, at most 24 bytes of UTF-8.
    name: str
    #: (x, y, z) translation in the Vicon world frame, mm.
    translation_mm: tuple[float, float, float]
    #: (rx, ry, rz) Euler XYZ angles, rad: R = Rx(rx)·Ry(ry)·Rz(rz).
    rotation_rad: tuple[float, float, float]


class Packet(NamedTuple):
    """What :func:`parse` read from one datagram: all of it, or (a bad one) nothing.

    Named tuples, as :class:`ViconObject`: a datagram is parsed in microseconds, and a frozen
    dataclass costs twice a tuple to build.
    """

    #: None for a bad datagram.
    frame_number: int | None
    #: Empty for a bad datagram: a datagram that fails the format brings no pose.
    objects: tuple[ViconObject, ...]
    #: None for a good packet, else one of :data:`REASONS` (the first problem met).
    error: str | None = None
    #: Items of an unknown ID, skipped by their size.
    skipped_items: int = 0


#: Builds a named tuple from a tuple of all its fields in one C call: a named tuple's own
#: constructor is a Python function, a tenth of the time of a datagram on the UDP path.
_new = tuple.__new__
#: The packet of a bad datagram, by reason.
_BAD = {reason: Packet(None, (), reason) for reason in REASONS}


def encode(frame_number: int, objects: list[ViconObject] | tuple[ViconObject, ...],
           block_size: int | None = None) -> bytes:
    """One datagram; zero-padded to ``block_size`` (default: the smallest block that fits)."""
    body = [_HEADER.pack(frame_number & 0xFFFFFFFF, len(objects))]
    for obj in objects:
        name = obj.name.encode('utf-8')
        if not name or len(name) > NAME_BYTES or b'\0' in name:
            raise ValueError(f'object name must be 1 to {NAME_BYTES} bytes, got {obj.name!r}')
        body.append(_ITEM.pack(OBJECT_ID, OBJECT_SIZE))
        body.append(_OBJECT.pack(name, *obj.translation_mm, *obj.rotation_rad))
    data = b''.join(body)
    size = block_size or next((b for b in BLOCK_SIZES if b >= len(data)), None)
    if size is None or size < len(data) or len(objects) > 255:
        raise ValueError(f'{len(objects)} objects do not fit in a {MAX_PACKET}-byte block')
    return data.ljust(size, b'\0')


def parse(data: bytes) -> Packet:
    """Read a datagram; never raises. It must be what the format fixes, all of it: a block of
    :data:`BLOCK_SIZES` bytes, items that fit, 72-byte objects with NUL-padded UTF-8 names,
    and zeros after the last item (a name's NUL padding too); else it is bad (its reason)
    and brings nothing."""
    n = len(data)
    if n > MAX_PACKET:
        return _BAD['oversized']
    if n < _HEADER.size:
        return _BAD['truncated_header']
    if n not in BLOCK_SIZES:
        return _BAD['bad_block_size']
    frame_number, items = _HEADER.unpack_from(data, 0)
    objects: list[ViconObject] = []
    offset, skipped = _HEADER.size, 0
    for _ in range(items):
        if offset + _ITEM.size > n:
            return _BAD['truncated_item']
        item_id, size = _ITEM.unpack_from(data, offset)
        if offset + _ITEM.size + size > n:
            return _BAD['truncated_item']
        if item_id != OBJECT_ID:
            skipped, offset = skipped + 1, offset + _ITEM.size + size
            continue
        if size != OBJECT_SIZE:
            return _BAD['bad_object_size']
        item = _ITEM_OBJECT.unpack_from(data, offset)  # id, size, name, 3 mm, 3 rad
        name, _, pad = item[2].partition(b'\0')
        if not name or pad.count(0) != len(pad):
            return _BAD['bad_name']
        try:
            objects.append(_new(ViconObject, (name.decode('utf-8'), item[3:6], item[6:9])))
        except UnicodeDecodeError:
            return _BAD['bad_name']
        offset += _ITEM.size + size
    if data.count(0, offset) != n - offset:
        return _BAD['bad_padding']
    return _new(Packet, (frame_number, tuple(objects), None, skipped))


@dataclass
class StreamCounters:
    """Datagrams seen by a receiver: the good ones, the bad ones by reason, and the frame
    numbering judged against the receive clock.

    A bad datagram moves only its reason's counter. A frame number is never taken as time on
    its own: it may run ahead of the last used one by no more than the receive time that
    passed (at ``frame_period_ns`` per frame) plus ``slack_ns``; a packet further ahead is a
    ``jump``, refused, and moves nothing. One far back (more than :data:`RESTART_FRAMES`) is a
    restart of the source: the numbering re-anchors on it at once. :data:`CONSENSUS` refused
    packets in a row whose numbers agree with each other and with their receive times
    re-anchor it too, so whatever one bad packet claimed, the genuine stream is used again by
    its CONSENSUS-th packet.
    """

    frame_period_ns: int = MIN_FRAME_PERIOD_NS
    slack_ns: int = FRAME_SLACK_NS
    consensus: int = CONSENSUS
    #: Good datagrams, the objects they held and the items of unknown ID they skipped.
    packets: int = 0
    objects: int = 0
    skipped_items: int = 0
    #: Frames missing between consecutive used packets (from the frame numbers).
    dropped_frames: int = 0
    #: Packets whose frame number did not increase (duplicated or reordered).
    stale_frames: int = 0
    #: Frame numbers far back: the source restarted its numbering.
    restarts: int = 0
    #: Frame numbers further ahead than the receive clock allows (refused).
    frame_jumps: int = 0
    #: The numbering re-anchored on refused packets that agreed.
    reanchors: int = 0
    bad: Counter = field(default_factory=Counter)
    #: (frame number, receive ns) of the last used packet, and of the frame the numbering was
    #: last anchored on.
    last: tuple[int, int] | None = None
    anchor: tuple[int, int] | None = None
    #: The refused packets in a row that agree: (last frame number, its receive ns, how many).
    _candidate: tuple[int, int, int] | None = None

    @property
    def last_frame(self) -> int | None:
        return None if self.last is None else self.last[0]

    def count(self, packet: Packet, received_ns: int) -> str:
        """Account for one parsed packet received at ``received_ns``; its verdict (one of
        :data:`USED` when its objects are to be used)."""
        if packet.error is not None:
            self.bad[packet.error] += 1
            return 'bad'
        self.packets += 1
        self.objects += len(packet.objects)
        self.skipped_items += packet.skipped_items
        frame = packet.frame_number
        if self.last is None:
            return self._anchor(frame, received_ns, 'first')
        step = frame - self.last[0]
        if step < -RESTART_FRAMES:
            self.restarts += 1
            return self._anchor(frame, received_ns, 'restart')
        if step > 0 and self._plausible(self.last, frame, received_ns):
            self.dropped_frames += step - 1
            self.last, self._candidate = (frame, received_ns), None
            return 'new'
        verdict = 'stale' if step <= 0 else 'jump'
        if step <= 0:
            self.stale_frames += 1
        else:
            self.frame_jumps += 1
        if self._agrees(frame, received_ns):
            self.reanchors += 1
            return self._anchor(frame, received_ns, 'reanchor')
        return verdict

    def _plausible(self, before: tuple[int, int], frame: int, received_ns: int) -> bool:
        """Whether ``frame`` may follow ``before`` (frame, receive ns) by the receive clock."""
        ahead = (frame - before[0]) * self.frame_period_ns
        return 0 < ahead <= received_ns - before[1] + self.slack_ns

    def _agrees(self, frame: int, received_ns: int) -> bool:
        """Add a refused packet to the run of those that agree; whether the run is complete."""
        c = self._candidate
        n = c[2] + 1 if c is not None and self._plausible(c[:2], frame, received_ns) else 1
        self._candidate = (frame, received_ns, n)
        return n >= self.consensus

    def _anchor(self, frame: int, received_ns: int, verdict: str) -> str:
        self.last = self.anchor = (frame, received_ns)
        self._candidate = None
        return verdict

    def bad_packets(self) -> int:
        """Datagrams with any problem."""
        return sum(self.bad.values())

    def as_dict(self) -> dict[str, int]:
        """Flat counters by name, every reason present (0 when none)."""
        out = {'packets': self.packets, 'objects': self.objects,
               'skipped_items': self.skipped_items, 'dropped_frames': self.dropped_frames,
               'stale_frames': self.stale_frames, 'restarts': self.restarts,
               'frame_jumps': self.frame_jumps, 'reanchors': self.reanchors,
               'bad_packets': self.bad_packets()}
        out.update({f'bad_{reason}': self.bad[reason] for reason in REASONS})
        return out


def pose_of(obj: ViconObject) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,) m, quaternion (4,) w, x, y, z) of an object, in Vicon's Z-up world."""
    position, quaternion = pose_floats(obj)
    return np.array(position), np.array(quaternion)


def pose_floats(obj: ViconObject) -> tuple[tuple[float, float, float],
                                           tuple[float, float, float, float]]:
    """:func:`pose_of` as plain floats, for the live stream (no numpy per datagram)."""
    x, y, z = obj.translation_mm
    return (x * _MM, y * _MM, z * _MM), quat_xyz(*obj.rotation_rad)


def object_of(name: str, position: np.ndarray, quaternion: np.ndarray) -> ViconObject:
    """The object Tracker would send for a pose in metres and a unit quaternion (w, x, y, z)."""
    mm = tuple(float(v) / _MM for v in position)
    return ViconObject(name, mm, euler_xyz(*(float(v) for v in quaternion)))
