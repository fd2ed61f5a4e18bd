"""Vicon Tracker "UDP Object Stream": encoder and a parser that never raises.

Layout (``formats.md``; inferred from open-source parsers that agree, no official document):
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
OBJECT_SIZE = _OBJECT.size  # 72
#: A frame number this far below the last one is a restart of the source, not a late packet.
RESTART_FRAMES = 100
#: Why a packet was bad (the parser's counter names).
REASONS = ('oversized', 'truncated_header', 'truncated_item', 'bad_object_size', 'bad_name')


@dataclass(frozen=True)
class ViconObject:
    """One tracked object of a frame, in Vicon's units and convention."""

    #: Subject name, at most 24 bytes of UTF-8.
    name: str
    #: (x, y, z) translation in the Vicon world frame, mm.
    translation_mm: tuple[float, float, float]
    #: (rx, ry, rz) Euler XYZ angles, rad: R = Rx(rx)·Ry(ry)·Rz(rz).
    rotation_rad: tuple[float, float, float]


@dataclass(frozen=True)
class Packet:
    """What :func:`parse` read from one datagram."""

    #: None when the datagram is too short to hold one, or oversized.
    frame_number: int | None
    #: The objects read before any problem (all of them for a good packet).
    objects: tuple[ViconObject, ...]
    #: None for a good packet, else one of :data:`REASONS` (the first problem met).
    error: str | None = None
    #: Items of an unknown ID, skipped by their size.
    skipped_items: int = 0


def encode(frame_number: int, objects: list[ViconObject] | tuple[ViconObject, ...],
           block_size: int | None = None) -> bytes:
    """One datagram; zero-padded to ``block_size`` (default: the smallest block that fits)."""
    body = [_HEADER.pack(frame_number & 0xFFFFFFFF, len(objects))]
    for obj in objects:
        name = obj.name.encode('utf-8')
        if not name or len(name) > NAME_BYTES:
            raise ValueError(f'object name must be 1 to {NAME_BYTES} bytes, got {obj.name!r}')
        body.append(_ITEM.pack(OBJECT_ID, OBJECT_SIZE))
        body.append(_OBJECT.pack(name, *obj.translation_mm, *obj.rotation_rad))
    data = b''.join(body)
    size = block_size or next((b for b in BLOCK_SIZES if b >= len(data)), None)
    if size is None or size < len(data) or len(objects) > 255:
        raise ValueError(f'{len(objects)} objects do not fit in a {MAX_PACKET}-byte block')
    return data.ljust(size, b'\0')


def parse(data: bytes) -> Packet:
    """Read a datagram; never raises. A bad packet keeps the objects read before the problem."""
    if len(data) > MAX_PACKET:
        return Packet(None, (), 'oversized')
    if len(data) < _HEADER.size:
        return Packet(None, (), 'truncated_header')
    frame_number, items = _HEADER.unpack_from(data, 0)
    objects: list[ViconObject] = []
    offset, skipped = _HEADER.size, 0
    for _ in range(items):
        if offset + _ITEM.size > len(data):
            return Packet(frame_number, tuple(objects), 'truncated_item', skipped)
        item_id, size = _ITEM.unpack_from(data, offset)
        offset += _ITEM.size
        if offset + size > len(data):
            return Packet(frame_number, tuple(objects), 'truncated_item', skipped)
        if item_id != OBJECT_ID:
            skipped, offset = skipped + 1, offset + size
            continue
        if size != OBJECT_SIZE:
            return Packet(frame_number, tuple(objects), 'bad_object_size', skipped)
        obj = _object(data, offset)
        if obj is None:
            return Packet(frame_number, tuple(objects), 'bad_name', skipped)
        objects.append(obj)
        offset += size
    return Packet(frame_number, tuple(objects), None, skipped)


def _object(data: bytes, offset: int) -> ViconObject | None:
    """The object item at ``offset``; None when its name is empty or not UTF-8."""
    raw, tx, ty, tz, rx, ry, rz = _OBJECT.unpack_from(data, offset)
    try:
        name = raw.split(b'\0', 1)[0].decode('utf-8')
    except UnicodeDecodeError:
        return None
    return ViconObject(name, (tx, ty, tz), (rx, ry, rz)) if name else None


@dataclass
class StreamCounters:
    """Packets seen by a receiver, bad ones by reason, and frames lost from the numbering."""

    packets: int = 0
    objects: int = 0
    skipped_items: int = 0
    #: Frames missing between consecutive packets (from the frame numbers).
    dropped_frames: int = 0
    #: Packets whose frame number did not increase (duplicated or reordered).
    stale_frames: int = 0
    #: Frame numbers that jumped far back: the source restarted its numbering.
    restarts: int = 0
    bad: Counter = field(default_factory=Counter)
    last_frame: int | None = None

    def count(self, packet: Packet) -> bool:
        """Account for one parsed packet; whether its frame is new (so its objects are used)."""
        self.packets += 1
        self.objects += len(packet.objects)
        self.skipped_items += packet.skipped_items
        if packet.error is not None:
            self.bad[packet.error] += 1
        if packet.frame_number is None:
            return False
        if self.last_frame is not None:
            step = packet.frame_number - self.last_frame
            if -RESTART_FRAMES <= step <= 0:
                self.stale_frames += 1
                return False
            self.restarts += step < 0
            self.dropped_frames += max(step - 1, 0)
        self.last_frame = packet.frame_number
        return True

    def bad_packets(self) -> int:
        """Packets with any problem."""
        return sum(self.bad.values())

    def as_dict(self) -> dict[str, int]:
        """Flat counters by name, every reason present (0 when none)."""
        out = {'packets': self.packets, 'objects': self.objects,
               'skipped_items': self.skipped_items, 'dropped_frames': self.dropped_frames,
               'stale_frames': self.stale_frames, 'restarts': self.restarts,
               'bad_packets': self.bad_packets()}
        out.update({f'bad_{reason}': self.bad[reason] for reason in REASONS})
        return out


def pose_of(obj: ViconObject) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,) m, quaternion (4,) w, x, y, z) of an object, in Vicon's Z-up world."""
    return (np.array(obj.translation_mm) * length_scale('mm'),
            np.array(quat_xyz(*obj.rotation_rad)))


def object_of(name: str, position: np.ndarray, quaternion: np.ndarray) -> ViconObject:
    """The object Tracker would send for a pose in metres and a unit quaternion (w, x, y, z)."""
    mm = tuple(float(v) / length_scale('mm') for v in position)
    return ViconObject(name, mm, euler_xyz(*(float(v) for v in quaternion)))
