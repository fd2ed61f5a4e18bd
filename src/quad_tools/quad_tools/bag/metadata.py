"""rosbag2 ``metadata.yaml`` (version 9): building, yaml-cpp-style dumping, atomic writing.

Keys and their order follow rosbag2_storage's YAML encoder; the text is laid out as yaml-cpp's
``YAML::Dump`` does (block style, 2-space indent, ``""`` for empty strings, ``~`` for no value),
so a file written here reads like one from ``ros2 bag record``.
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

VERSION = 9
METADATA_FILE = 'metadata.yaml'
TOP_KEY = 'rosbag2_bagfile_information'
#: The keys of ``rosbag2_bagfile_information``, in rosbag2's order.
KEYS = ('version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
        'topics_with_message_count', 'compression_format', 'compression_mode',
        'relative_file_paths', 'files', 'custom_data', 'ros_distro')
TOPIC_KEYS = ('name', 'type', 'serialization_format', 'offered_qos_profiles',
              'type_description_hash')
QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
            'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')
#: rmw's "infinite" duration (RMW_DURATION_INFINITE), as rosbag2 writes it.
INFINITE = {'sec': 9223372036, 'nsec': 854775807}


@dataclass
class TopicRecord:
    """One topic of a bag: what ``topics_with_message_count`` holds for it."""

    name: str
    type: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ''
    serialization_format: str = 'cdr'
    message_count: int = 0


@dataclass
class FileRecord:
    """One storage file of a bag and its messages' time span."""

    path: str
    message_count: int = 0
    starting_time_ns: int = 0
    duration_ns: int = 0


def duration_dict(ns: int) -> dict[str, int]:
    """Nanoseconds -> rmw_time_t ``{sec, nsec}``."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def qos_dict(history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
             durability: str = 'volatile', deadline_ns: int | None = None,
             lifespan_ns: int | None = None, liveliness: str = 'automatic',
             liveliness_lease_duration_ns: int | None = None,
             avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One ``offered_qos_profiles`` entry; a duration of ``None`` is infinite."""
    def time(ns: int | None) -> dict[str, int]:
        return dict(INFINITE) if ns is None else duration_dict(ns)
    return {'history': history, 'depth': int(depth), 'reliability': reliability,
            'durability': durability, 'deadline': time(deadline_ns),
            'lifespan': time(lifespan_ns), 'liveliness': liveliness,
            'liveliness_lease_duration': time(liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions)}


def bag_metadata(topics: Sequence[TopicRecord], files: Sequence[FileRecord],
                 ros_distro: str = 'jazzy') -> dict[str, Any]:
    """The mapping under ``rosbag2_bagfile_information``, keys in rosbag2's order."""
    counted = [f for f in files if f.message_count]
    start = min((f.starting_time_ns for f in counted), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in counted), default=0)
    return {
        'version': VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': end - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': [
            {'topic_metadata': {k: getattr(t, k) for k in TOPIC_KEYS},
             'message_count': t.message_count} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': [{'path': f.path,
                   'starting_time': {'nanoseconds_since_epoch': f.starting_time_ns},
                   'duration': {'nanoseconds': f.duration_ns},
                   'message_count': f.message_count} for f in files],
        'custom_data': None,
        'ros_distro': ros_distro,
    }


def _scalar(value: Any) -> str:
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    return text if _plain(text) else json.dumps(text)


@functools.lru_cache(maxsize=4096)
def _plain(text: str) -> bool:
    """Whether ``text`` reads back as itself unquoted. Cached: the recorder rewrites the same
    names and QoS strings twice a second, and YAML-parsing each took a core's worth of CPU from
    a lockstep flight."""
    return bool(text and text == text.strip() and '\n' not in text and ': ' not in text
                and ' #' not in text and text[0] not in '!&*-?[]{}|>\'"%@`,#:'
                and yaml.safe_load(text) == text)


def _lines(value: Any, indent: int) -> list[str]:
    """Block-style lines of a mapping or sequence, each prefixed by ``indent`` spaces."""
    pad = ' ' * indent
    out: list[str] = []
    if isinstance(value, Mapping):
        for key, item in value.items():
            if isinstance(item, (Mapping, list, tuple)) and item:
                out.append(f'{pad}{_scalar(key)}:')
                out += _lines(item, indent + 2)
            else:
                out.append(f'{pad}{_scalar(key)}: {_inline(item)}')
        return out
    for item in value:
        if isinstance(item, (Mapping, list, tuple)) and item:
            inner = _lines(item, indent + 2)
            out.append(f'{pad}- {inner[0][indent + 2:]}')
            out += inner[1:]
        else:
            out.append(f'{pad}- {_inline(item)}')
    return out


def _inline(value: Any) -> str:
    if isinstance(value, Mapping):
        return '{}'
    if isinstance(value, (list, tuple)):
        return '[]'
    return _scalar(value)


def dump_yaml(value: Any) -> str:
    """``YAML::Dump``-like text of plain data (no trailing newline, like yaml-cpp)."""
    if isinstance(value, (Mapping, list, tuple)) and value:
        return '\n'.join(_lines(value, 0))
    return _inline(value)


def metadata_text(metadata: Mapping[str, Any]) -> str:
    """The ``metadata.yaml`` file text for a ``rosbag2_bagfile_information`` mapping."""
    return dump_yaml({TOP_KEY: metadata}) + '\n'


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'w', encoding='utf-8') as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_metadata(bag_dir: Path, metadata: Mapping[str, Any]) -> Path:
    """Atomically (re)write ``bag_dir/metadata.yaml``; returns its path."""
    path = Path(bag_dir) / METADATA_FILE
    write_atomic(path, metadata_text(metadata))
    return path


def read_metadata(bag_dir: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of ``bag_dir/metadata.yaml``."""
    data = yaml.safe_load((Path(bag_dir) / METADATA_FILE).read_text())
    if not isinstance(data, dict) or not isinstance(data.get(TOP_KEY), dict):
        raise ValueError(f'{bag_dir}/{METADATA_FILE}: no {TOP_KEY} mapping')
    return data[TOP_KEY]
