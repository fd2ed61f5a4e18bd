"""Rebuild a bag's ``metadata.yaml`` from its MCAP files alone, like ``ros2 bag reindex``.

A file cut short by a crash (no summary, no footer) is also rewritten into a complete MCAP file
holding every complete message up to the cut, the complete ones of the chunk it falls in
included (uncompressed, zstd or lz4, decoded as far as its data goes), so any reader (rosbag2,
rosbags, mcap) opens it; the report says how many were kept and up to when. The cut original
is kept beside it as ``<file>.truncated`` unless told otherwise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from quad_tools.bag import metadata as md
from quad_tools.bag.reader import McapScan, NotABagError, Truncation, mcap_files
from quad_tools.bag.writer import CHUNK_SIZE, SERIALIZED_METADATA


@dataclass
class FileReport:
    """What ``repair`` found in (and did to) one MCAP file."""

    record: md.FileRecord
    truncation: Truncation | None = None
    backup: Path | None = None
    recovered: bool = False


@dataclass
class RepairReport:
    """The outcome of ``repair``."""

    metadata_path: Path
    metadata: dict[str, Any]
    topics: list[md.TopicRecord]
    files: list[FileReport] = field(default_factory=list)

    def lines(self) -> list[str]:
        """A human-readable account, one line per fact."""
        out = []
        for f in self.files:
            if f.truncation is None:
                out.append(f'{f.record.path}: complete, {f.record.message_count} messages')
                continue
            out.append(str(f.truncation))
            r = f.record
            until = (f', up to {r.duration_ns / 1e9:.3f} s after the first (log time '
                     f'{r.starting_time_ns + r.duration_ns} ns)' if r.message_count else '')
            if f.recovered:
                kept = f'; original kept as {f.backup.name}' if f.backup else ''
                out.append(f'{r.path}: rewritten with summary and footer: kept '
                           f'{r.message_count} messages{until}{kept}')
        meta = self.metadata
        out.append(f'wrote {self.metadata_path}: {len(self.topics)} topics, '
                   f'{meta["message_count"]} messages, '
                   f'{meta["duration"]["nanoseconds"] / 1e9:.3f} s')
        out += [f'  {t.name} ({t.type}): {t.message_count}' for t in self.topics]
        return out


@dataclass
class _Tally:
    """Schemas, channels, counts and times gathered from one scan."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    ros_distro: str = 'jazzy'

    def add(self, record: Any) -> None:
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif isinstance(record, Message):
            self.counts[record.channel_id] = self.counts.get(record.channel_id, 0) + 1
            t = record.log_time
            self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
            self.end_ns = t if self.end_ns is None else max(self.end_ns, t)
        elif isinstance(record, Metadata) and record.name == 'rosbag2':
            self.ros_distro = _distro(record) or self.ros_distro

    def file_record(self, name: str) -> md.FileRecord:
        if self.start_ns is None:
            return md.FileRecord(name)
        return md.FileRecord(name, sum(self.counts.values()), self.start_ns,
                             self.end_ns - self.start_ns)


def _distro(record: Metadata) -> str | None:
    try:
        return yaml.safe_load(record.metadata.get(SERIALIZED_METADATA, '')).get('ros_distro')
    except (yaml.YAMLError, AttributeError):
        return None


def _qos_list(channel: Channel) -> list[dict[str, Any]]:
    text = channel.metadata.get('offered_qos_profiles', '')
    value = yaml.safe_load(text) if text else []
    return value if isinstance(value, list) else []


def _topics(tallies: list[_Tally]) -> list[md.TopicRecord]:
    """Topics in order of first appearance, counts summed over files."""
    topics: dict[str, md.TopicRecord] = {}
    for tally in tallies:
        for cid, channel in tally.channels.items():
            schema = tally.schemas.get(channel.schema_id)
            topic = topics.setdefault(channel.topic, md.TopicRecord(
                channel.topic, schema.name if schema else '', _qos_list(channel),
                channel.metadata.get('topic_type_hash', ''), channel.message_encoding))
            topic.message_count += tally.counts.get(cid, 0)
    return list(topics.values())


def _backup_path(path: Path) -> Path:
    candidate, n = path.with_name(path.name + '.truncated'), 1
    while candidate.exists():
        candidate, n = path.with_name(f'{path.name}.truncated.{n}'), n + 1
    return candidate


def _rewrite(scan: McapScan, target: Path, serialized_metadata: str) -> None:
    """Copy every complete record of ``scan`` into a complete MCAP file at ``target``."""
    schema_ids: dict[int, int] = {0: 0}
    channel_ids: dict[int, int] = {}
    with open(target, 'wb') as stream:
        writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.NONE)
        started = False
        for record in scan.records():
            if isinstance(record, Header):
                writer.start(record.profile, record.library)
                started = True
            elif isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channel_ids:
                channel_ids[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_ids[record.schema_id],
                    record.metadata)
            elif isinstance(record, Message):
                writer.add_message(channel_ids[record.channel_id], record.log_time,
                                   record.data, record.publish_time, record.sequence)
            elif isinstance(record, Metadata) and record.name != 'rosbag2':
                writer.add_metadata(record.name, record.metadata)
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name,
                                      record.media_type, record.data)
        if not started:
            writer.start('ros2')
        writer.flush()
        writer.add_metadata('rosbag2', {SERIALIZED_METADATA: serialized_metadata})
        writer.finish()


def _recover(report: FileReport, path: Path, meta: dict[str, Any], keep_truncated: bool) -> None:
    """Replace a truncated file by a complete copy of its complete part."""
    tmp = path.with_name(f'.{path.name}.repair.tmp')
    try:
        _rewrite(McapScan(path), tmp, md.dump_yaml(meta))
        if keep_truncated:
            report.backup = _backup_path(path)
            os.replace(path, report.backup)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    report.recovered = True


def _tally(scan: McapScan) -> _Tally:
    tally = _Tally()
    for record in scan.records():
        tally.add(record)
    return tally


def repair(bag_dir: str | Path, *, recover: bool = True,
           keep_truncated: bool = True) -> RepairReport:
    """Rebuild ``bag_dir/metadata.yaml`` from its MCAP files; complete truncated ones.

    Topic names, types, QoS and type hashes come from the channels and schemas, counts and
    times from the messages. Raises ``NotABagError`` for a path that holds no MCAP file.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise NotABagError(f'{bag_dir}: not a bag folder')
    # metadata.yaml is exactly what may be wrong: list the folder itself.
    scans = [McapScan(p) for p in mcap_files(bag_dir)]
    tallies = [_tally(scan) for scan in scans]
    reports = [FileReport(t.file_record(s.path.name), s.truncation)
               for s, t in zip(scans, tallies)]
    topics = _topics(tallies)
    meta = md.bag_metadata(topics, [r.record for r in reports], tallies[0].ros_distro)
    for scan, report in zip(scans, reports):
        if recover and report.truncation is not None:
            _recover(report, scan.path, meta, keep_truncated)
    for stale in bag_dir.glob(f'.{md.METADATA_FILE}.*.tmp'):  # left by a kill mid-rewrite
        stale.unlink()
    path = md.write_metadata(bag_dir, meta)
    return RepairReport(path, meta, topics, reports)
