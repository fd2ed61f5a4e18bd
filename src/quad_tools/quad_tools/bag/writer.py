"""A rosbag2-compatible (Jazzy, MCAP storage) bag writer for serialized CDR messages.

Crash safety: messages go into modest MCAP chunks, and a chunk is also closed and handed to the
OS at least every ``flush_interval_s`` (on ``write`` or ``tick``), so a killed process loses at
most the chunk in progress. ``metadata.yaml`` is written at the start and rewritten atomically
after each flush and at close, so it is always valid YAML. ``repair`` turns a killed bag into a
complete one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer
from mcap.writer import __version__ as mcap_version

from quad_tools.bag import metadata as md
from quad_tools.bag.schema import message_definition, type_description_hash

PROFILE = 'ros2'
LIBRARY = f'quad_tools.bag (rosbag2 jazzy layout); mcap-python/{mcap_version}'
#: Chunk size in bytes; rosbag2 uses 768 KiB, smaller loses less on a crash.
CHUNK_SIZE = 64 * 1024
FLUSH_INTERVAL_S = 0.5
SERIALIZED_METADATA = 'serialized_metadata'


@dataclass
class _Topic:
    record: md.TopicRecord
    channel_id: int


def storage_file_name(bag_dir: Path) -> str:
    """rosbag2's name of a bag's first storage file: ``<bag name>_0.mcap``."""
    return f'{Path(bag_dir).name}_0.mcap'


def channel_metadata(topic: md.TopicRecord) -> dict[str, str]:
    """The MCAP channel metadata rosbag2 writes for a topic."""
    return {'offered_qos_profiles': md.dump_yaml(topic.offered_qos_profiles),
            'topic_type_hash': topic.type_description_hash}


class BagWriter:
    """Write a rosbag2 bag directory: ``metadata.yaml`` plus ``<name>_0.mcap``.

    Not thread-safe; use it from one thread (e.g. a single-threaded executor).
    """

    def __init__(self, bag_dir: str | Path, *, chunk_size: int = CHUNK_SIZE,
                 flush_interval_s: float = FLUSH_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.bag_dir = Path(bag_dir)
        if self.bag_dir.exists() and (not self.bag_dir.is_dir() or any(self.bag_dir.iterdir())):
            raise FileExistsError(f'{self.bag_dir}: exists and is not an empty folder')
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.file = md.FileRecord(storage_file_name(self.bag_dir))
        self._stream = open(self.bag_dir / self.file.path, 'wb')
        self._mcap = Writer(self._stream, chunk_size=chunk_size,
                            compression=CompressionType.NONE)
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        self._stream.flush()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._flush_interval_s = flush_interval_s
        self._clock = clock
        self._last_flush = clock()
        self._dirty = False
        self.closed = False
        self.write_metadata()

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {name: t.record.message_count for name, t in self._topics.items()}

    def add_topic(self, name: str, type_name: str,
                  offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
                  type_hash: str | None = None) -> None:
        """Register a topic (schema from the installed ``.msg`` files, hash from the ``.json``)."""
        if name in self._topics:
            raise ValueError(f'topic {name} already added')
        record = md.TopicRecord(name, type_name, [dict(q) for q in offered_qos_profiles],
                                type_hash or type_description_hash(type_name))
        if type_name not in self._schemas:
            encoding, data = message_definition(type_name)
            self._schemas[type_name] = self._mcap.register_schema(type_name, encoding, data)
        channel_id = self._mcap.register_channel(name, 'cdr', self._schemas[type_name],
                                                 channel_metadata(record))
        self._topics[name] = _Topic(record, channel_id)
        self.write_metadata()

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one serialized message (``log_time`` = receive time, ns since the epoch)."""
        entry = self._topics[topic]
        self._mcap.add_message(entry.channel_id, log_time=log_time_ns, data=bytes(data),
                               publish_time=log_time_ns if publish_time_ns is None
                               else publish_time_ns, sequence=sequence & 0xFFFFFFFF)
        entry.record.message_count += 1
        self._note_time(log_time_ns)
        self._dirty = True
        self.tick()

    def _note_time(self, t_ns: int) -> None:
        f = self.file
        start = t_ns if f.message_count == 0 else min(f.starting_time_ns, t_ns)
        end = t_ns if f.message_count == 0 else max(f.starting_time_ns + f.duration_ns, t_ns)
        f.starting_time_ns, f.duration_ns = start, end - start
        f.message_count += 1

    def tick(self) -> None:
        """Flush if ``flush_interval_s`` has passed since the last flush (call it periodically)."""
        if self._dirty and self._clock() - self._last_flush >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress, hand it to the OS and rewrite ``metadata.yaml``."""
        self._mcap.flush()
        self._last_flush = self._clock()
        self._dirty = False
        self.write_metadata()

    def metadata(self) -> dict[str, Any]:
        """The current ``rosbag2_bagfile_information`` mapping."""
        return md.bag_metadata([t.record for t in self._topics.values()], [self.file])

    def write_metadata(self) -> None:
        """Atomically rewrite ``metadata.yaml`` with the current counts."""
        md.write_metadata(self.bag_dir, self.metadata())

    def close(self) -> dict[str, int]:
        """Finish the MCAP file (rosbag2 metadata record, summary, footer); returns the counts."""
        if not self.closed:
            self._mcap.flush()
            self._mcap.add_metadata('rosbag2', {SERIALIZED_METADATA: md.dump_yaml(self.metadata())})
            self._mcap.finish()
            self._stream.close()
            self.closed = True
            self.write_metadata()
        return self.message_counts

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
