"""Capture files of the Vicon UDP Object Stream: a recorder and a reader (pure: no ROS).

Format (``.vcap``, little-endian): the 8-byte magic ``QUADVCP1``, then one record per datagram:
``int64 receive_time_ns`` (the receiver's clock: Unix time, or the simulation's), ``uint16
length``, and the ``length`` bytes exactly as received, bad ones included, so a replay meets
what the live bridge met. A file cut short by a crash reads up to its last whole record.

``python -m quad_mocap_bridge.capture OUT.vcap [--port 51001] [--seconds S]`` records a live
stream.
"""

from __future__ import annotations

import argparse
import socket
import struct
import sys
import time
from pathlib import Path
from typing import BinaryIO

from quad_core.mocap_frames import to_enu
from quad_core.vicon_stream import DEFAULT_PORT, USED, StreamCounters, parse, pose_of
from quad_mocap_bridge.sources import BodyPose, Frame, MocapFileError, Recording, body_name

MAGIC = b'QUADVCP1'
_RECORD = struct.Struct('<qH')
#: Largest datagram a record holds (a uint16 length).
MAX_DATAGRAM = 0xFFFF


class CaptureWriter:
    """Appends datagrams to a capture file; flushes each so a crash loses at most one."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: BinaryIO = open(self.path, 'wb')
        self._file.write(MAGIC)
        self.records = 0

    def write(self, receive_time_ns: int, datagram: bytes) -> None:
        """One datagram as received (cut to :data:`MAX_DATAGRAM` bytes)."""
        data = datagram[:MAX_DATAGRAM]
        self._file.write(_RECORD.pack(receive_time_ns, len(data)) + data)
        self._file.flush()
        self.records += 1

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_datagrams(path: str | Path) -> tuple[list[tuple[int, bytes]], str | None]:
    """([(receive_time_ns, datagram)], a note if the file is cut short)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MocapFileError(f'{path}: cannot read: {exc.strerror}') from exc
    if not data.startswith(MAGIC):
        raise MocapFileError(f'{path}: offset 0: not a capture file (no {MAGIC!r} magic)')
    out, offset = [], len(MAGIC)
    while offset + _RECORD.size <= len(data):
        ns, length = _RECORD.unpack_from(data, offset)
        if offset + _RECORD.size + length > len(data):
            break
        start = offset + _RECORD.size
        out.append((ns, data[start:start + length]))
        offset = start + length
    note = None if offset == len(data) else (
        f'{path}: cut short at byte {offset} of {len(data)}: read {len(out)} whole records')
    return out, note


def frames_of(datagrams: list[tuple[int, bytes]], up: str = 'z',
              counters: StreamCounters | None = None) -> list[Frame]:
    """The frames of new, readable datagrams (each counted in ``counters``), at receive time."""
    counters = counters or StreamCounters()
    frames = []
    for ns, datagram in datagrams:
        packet = parse(datagram)
        if counters.count(packet, ns) not in USED or not packet.objects:
            continue
        poses = []
        for obj in packet.objects:
            position, q = to_enu(*pose_of(obj), up)
            poses.append(BodyPose(body_name(obj.name), position, q))
        frames.append(Frame(ns, packet.frame_number, tuple(poses)))
    return frames


def read_capture(path: str | Path, up: str = 'z') -> Recording:
    """A capture file as a recording, timed by receive time; bad datagrams noted, not raised."""
    datagrams, cut = read_datagrams(path)
    counters = StreamCounters()
    frames = frames_of(datagrams, up, counters)
    notes = [cut] if cut else []
    if counters.bad_packets() or counters.stale_frames or counters.frame_jumps:
        notes.append(f'{path}: {counters.bad_packets()} bad datagrams '
                     f'({dict(counters.bad)}), {counters.stale_frames} repeated frames, '
                     f'{counters.frame_jumps} frame numbers ahead of the receive clock')
    return Recording(Path(path), 'capture', tuple(frames), (), 'receive', tuple(notes))


def record(path: Path, address: str, port: int, seconds: float) -> int:
    """Record datagrams arriving on ``address:port`` for ``seconds``; how many."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock, CaptureWriter(path) as out:
        sock.bind((address, port))
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            sock.settimeout(left)
            try:
                datagram = sock.recv(MAX_DATAGRAM)
            except TimeoutError:
                break
            out.write(time.time_ns(), datagram)
        return out.records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description='Record a Vicon UDP Object Stream.')
    parser.add_argument('out', type=Path)
    parser.add_argument('--address', default='0.0.0.0')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT)
    parser.add_argument('--seconds', type=float, default=60.0)
    args = parser.parse_args(argv)
    print(f'{record(args.out, args.address, args.port, args.seconds)} datagrams '
          f'-> {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
