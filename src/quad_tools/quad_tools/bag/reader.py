"""Read rosbag2 MCAP bags (ours or ``ros2 bag record``'s), tolerating a truncated file.

Files are streamed from the start, chunk by chunk, never through the summary, so a file cut short
by a crash reads up to its last complete chunk; the cut is reported, not raised.
"""

from __future__ import annotations

import functools
import importlib
import re
import struct
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.exceptions import McapError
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
class Truncation:
    """Where and why an MCAP file stops early."""

    path: Path
    #: Bytes from the start up to the end of the last complete record.
    valid_bytes: int
    file_bytes: int
    reason: str
    #: True when only the summary or footer is missing (every message is there).
    data_complete: bool

    def __str__(self) -> str:
        lost = 'no messages lost' if self.data_complete else 'the chunk in progress is lost'
        return (f'{self.path}: truncated ({self.reason}); read {self.valid_bytes} of '
                f'{self.file_bytes} bytes, up to the last complete record ({lost})')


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
                self.truncation = Truncation(self.path, valid, self.path.stat().st_size,
                                             reason, data_end)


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
