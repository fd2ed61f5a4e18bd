"""Stream rosbag2 MCAP files record by record (ours or ``ros2 bag record``'s), tolerating a cut.

Files are streamed from the start, chunk by chunk, never through the summary, so a file cut short
by a crash reads up to the cut: every complete chunk, then every complete message of the chunk
the cut falls in, decompressed as far as its data goes (none, zstd or lz4). The cut is
reported, not raised. This is for repairing a cut file and for what only MCAP records hold (a
message's publish time, for replay); messages are read for evaluation through ``rosbags``
(:mod:`quad_tools.bag.any_bag`).
"""

from __future__ import annotations

import functools
import importlib
import io
import re
import struct
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from quad_tools.bag.metadata import read_metadata
from quad_tools.bag.schema import split_type

MAGIC = b'\x89MCAP0\r\n'


class NotABagError(ValueError):
    """The path is neither a bag folder with MCAP files nor an MCAP file."""


class TruncatedBagWarning(UserWarning):
    """An MCAP file ended before its footer; its complete part was read."""


@dataclass(frozen=True)
class CutChunk:
    """What was kept of the chunk a cut falls in."""

    compression: str
    #: Complete messages kept from it, and the log time of the last one (ns; None if none).
    messages: int
    last_log_time_ns: int | None
    #: The chunk's own header: its messages' time span (ns), and its uncompressed size.
    start_time_ns: int
    end_time_ns: int
    declared_bytes: int
    #: Uncompressed bytes recovered: the data before the cut, decompressed as far as it goes.
    recovered_bytes: int

    def __str__(self) -> str:
        kind = f'{self.compression} chunk' if self.compression else 'uncompressed chunk'
        span = (self.end_time_ns - self.start_time_ns) / 1e9
        done = f'{self.recovered_bytes} of its {self.declared_bytes} bytes decoded'
        if not self.messages:
            return f'the cut is inside a {kind} of {span:.3f} s; no complete message ({done})'
        kept = (self.last_log_time_ns - self.start_time_ns) / 1e9
        return (f'the cut is inside a {kind}: kept its first {self.messages} messages, up to '
                f'{kept:.3f} s of its {span:.3f} s, log time {self.last_log_time_ns} ns '
                f'({done})')


@dataclass(frozen=True)
class Truncation:
    """Where and why an MCAP file stops early."""

    path: Path
    #: Bytes from the start up to the end of the last complete record.
    valid_bytes: int
    file_bytes: int
    reason: str
    #: True when only the summary or footer is missing (every message is there).
    data_complete: bool
    #: The chunk the cut falls in, when it does.
    chunk: CutChunk | None = None

    def __str__(self) -> str:
        if self.data_complete:
            lost = 'no messages lost'
        elif self.chunk is not None:
            lost = str(self.chunk)
        else:
            lost = 'the record in progress is lost'
        return (f'{self.path}: truncated ({self.reason}); read {self.valid_bytes} of '
                f'{self.file_bytes} bytes in whole records ({lost})')


class BagMessage(NamedTuple):
    """One deserialized message of a bag."""

    topic: str
    type: str
    log_time_ns: int
    message: Any


class McapScan:
    """The records of one MCAP file in file order (chunks opened), stopping at a cut."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.header: Header | None = None
        self.truncation: Truncation | None = None
        self.complete = False
        check_magic(self.path)

    def records(self) -> Iterator[McapRecord]:
        """Every complete record; sets ``truncation`` (or ``complete``) once exhausted."""
        valid, data_end = len(MAGIC), False
        with open(self.path, 'rb') as stream:
            try:
                for record in StreamReader(stream, emit_chunks=True).records:
                    inner = _open_chunk(record) if isinstance(record, Chunk) else [record]
                    valid = stream.tell()
                    data_end = data_end or isinstance(record, DataEnd)
                    if isinstance(record, Header):
                        self.header = record
                    self.complete = isinstance(record, Footer)
                    yield from inner
            except (McapError, CRCValidationError, struct.error, ValueError) as exc:
                reason = type(exc).__name__ + (f': {exc}' if str(exc) else '')
                if isinstance(exc, McapError) and not str(exc):
                    reason = 'file ends inside a record'
            else:
                return
        cut, kept = cut_chunk(self.path, valid) if not data_end else (None, [])
        self.truncation = Truncation(self.path, valid, self.path.stat().st_size, reason,
                                     data_end, cut)
        yield from kept


#: A chunk record's fixed fields after opcode and length: start and end time, uncompressed
#: size, CRC, and the compression name's length.
_CHUNK_HEAD = struct.Struct('<QQQII')
_RECORDS = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read}


def cut_chunk(path: Path, offset: int) -> tuple[CutChunk | None, list[McapRecord]]:
    """The complete records of a chunk record that starts at ``offset`` and is cut short.

    The chunk's data is decompressed as far as it goes (zstd and lz4 frames decode block by
    block, so the output stops at the last whole block before the cut), then split into
    records up to the first incomplete one. (None, []) when ``offset`` holds no chunk, a whole
    one, or one cut inside its header.
    """
    with open(path, 'rb') as f:
        f.seek(offset)
        data = f.read()
    head = 9 + _CHUNK_HEAD.size
    if len(data) < head or data[0] != Opcode.CHUNK or \
            9 + int.from_bytes(data[1:9], 'little') <= len(data):
        return None, []  # not a chunk, or a whole one (a bad CRC is damage, not a cut)
    start, end, size, _, name_length = _CHUNK_HEAD.unpack_from(data, 9)
    body = head + name_length + 8
    if len(data) < body:
        return None, []
    compression = data[head:head + name_length].decode('utf-8', 'replace')
    length = int.from_bytes(data[body - 8:body], 'little')
    raw = _decompress_prefix(compression, data[body:body + length])
    records = _whole_records(raw)
    messages = [r for r in records if isinstance(r, Message)]
    last = messages[-1].log_time if messages else None
    return CutChunk(compression, len(messages), last, start, end, size, len(raw)), records


def _decompress_prefix(compression: str, data: bytes) -> bytes:
    """As much of a cut compressed chunk as decodes."""
    if compression == 'zstd':
        import zstandard
        try:
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        except zstandard.ZstdError:
            return b''
    if compression == 'lz4':
        import lz4.frame
        try:
            return lz4.frame.LZ4FrameDecompressor().decompress(data)
        except RuntimeError:
            return b''
    return data if compression == '' else b''


def _whole_records(raw: bytes) -> list[McapRecord]:
    """The schema, channel and message records of chunk data, up to the first one cut."""
    out: list[McapRecord] = []
    at = 0
    while at + 9 <= len(raw):
        opcode, length = raw[at], int.from_bytes(raw[at + 1:at + 9], 'little')
        end = at + 9 + length
        if end > len(raw):
            break
        stream = ReadDataStream(io.BytesIO(raw[at + 9:end]))
        if opcode == Opcode.MESSAGE:
            out.append(Message.read(stream, length))
        elif opcode in _RECORDS:
            out.append(_RECORDS[opcode](stream))
        at = end
    return out


def _open_chunk(chunk: Chunk) -> list[McapRecord]:
    """A chunk's records, after checking that it is whole (size and CRC)."""
    if chunk.compression == '' and len(chunk.data) != chunk.uncompressed_size:
        raise ValueError('chunk shorter than its declared size')
    return breakup_chunk(chunk, validate_crc=True)


def check_magic(path: Path) -> None:
    """Raise ``NotABagError`` unless ``path`` is a file starting with the MCAP magic."""
    if not path.is_file():
        raise NotABagError(f'{path}: not a file')
    with open(path, 'rb') as f:
        head = f.read(len(MAGIC))
    if head != MAGIC:
        what = 'empty' if not head else 'not an MCAP file (bad magic)'
        raise NotABagError(f'{path}: {what}')


def _index(path: Path) -> tuple[str, int, str]:
    match = re.search(r'_(\d+)\.mcap$', path.name)
    prefix = path.name[:match.start()] if match else path.stem
    return prefix, int(match[1]) if match else 0, path.name


def mcap_files(bag_dir: Path) -> list[Path]:
    """``bag_dir/*.mcap`` in rosbag2's split order (``name_0``, ``name_1``, ...)."""
    found = sorted(Path(bag_dir).glob('*.mcap'), key=_index)
    if not found:
        raise NotABagError(f'{bag_dir}: no *.mcap file')
    return found


def storage_files(bag: str | Path) -> list[Path]:
    """A bag's MCAP files in order: from ``metadata.yaml`` if usable, else ``*.mcap``."""
    bag = Path(bag)
    if bag.is_file():
        return [bag]
    if not bag.is_dir():
        raise NotABagError(f'{bag}: no such bag folder or MCAP file')
    try:
        listed = [bag / Path(p).name for p in read_metadata(bag)['relative_file_paths']]
        if listed and all(p.is_file() for p in listed):
            return listed
    except (OSError, ValueError, KeyError, TypeError, yaml.YAMLError):
        pass
    return mcap_files(bag)


@functools.cache
def message_class(type_name: str) -> type:
    """The Python message class of ``'pkg/msg/Type'`` (``importlib`` on ``pkg.msg``)."""
    package, namespace, name = split_type(type_name)
    return getattr(importlib.import_module(f'{package}.{namespace}'), name)


def iter_raw(bag: str | Path, topics: Iterable[str] | None = None,
             on_truncated: Callable[[Truncation], None] | None = None
             ) -> Iterator[tuple[Channel, Schema | None, Message]]:
    """``(channel, schema, message)`` of every message in file order, optionally some topics."""
    wanted = None if topics is None else set(topics)
    for path in storage_files(bag):
        scan = McapScan(path)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for record in scan.records():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise NotABagError(f'{path}: message on unknown channel {record.channel_id}')
                if wanted is None or channel.topic in wanted:
                    yield channel, schemas.get(channel.schema_id), record
        if scan.truncation:
            report_truncation(scan.truncation, on_truncated)


def report_truncation(truncation: Truncation,
                      on_truncated: Callable[[Truncation], None] | None) -> None:
    """Hand a truncation to ``on_truncated``, or warn with ``TruncatedBagWarning``."""
    if on_truncated is None:
        warnings.warn(str(truncation), TruncatedBagWarning, stacklevel=3)
    else:
        on_truncated(truncation)


def read_messages(bag: str | Path, topics: Iterable[str] | None = None,
                  on_truncated: Callable[[Truncation], None] | None = None
                  ) -> Iterator[BagMessage]:
    """``(topic, type, log_time_ns, message)`` of every message, deserialized with rclpy.

    ``bag`` is a bag folder or an MCAP file. A truncated file is read up to its last complete
    chunk and reported to ``on_truncated`` (default: a ``TruncatedBagWarning``).
    """
    from rclpy.serialization import deserialize_message

    for channel, schema, message in iter_raw(bag, topics, on_truncated):
        if schema is None:
            raise NotABagError(f'{channel.topic}: channel without a schema, type unknown')
        yield BagMessage(channel.topic, schema.name, message.log_time,
                         deserialize_message(message.data, message_class(schema.name)))
