"""Open any bag with ``rosbags``: rosbag2 (MCAP or sqlite3), ROS 1, whole, unlisted or cut.

``rosbags`` reads a rosbag2 folder through its ``metadata.yaml``, a bare ``.mcap`` or ``.db3``
file, and ROS 1 ``.bag`` files, but only complete MCAP files (it starts from the summary). So
a folder without ``metadata.yaml``, a file that is not named ``.mcap``, or an MCAP file cut
short by a crash is first made readable in a temporary folder: links to the whole files, a
complete copy of what each cut file holds (every complete message, up to the cut inside its
last chunk, :mod:`quad_tools.bag.repair`), and a rebuilt ``metadata.yaml``. The bag itself is
never changed; the cuts are reported.
"""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from quad_tools.bag.metadata import METADATA_FILE, read_metadata
from quad_tools.bag.reader import MAGIC, NotABagError, Truncation, mcap_files
from quad_tools.bag.repair import repair

ROS1_MAGIC = b'#ROSBAG V2.0\n'
SQLITE_MAGIC = b'SQLite format 3\x00'
#: An MCAP file ends with a footer record (opcode, length, 20 bytes) and the magic.
_FOOTER = 1 + 8 + 20


class BagReadError(ValueError):
    """The bag cannot be read; the message names it and why."""


@dataclass
class OpenedBag:
    """An open ``rosbags`` reader over a bag, and the cuts found while making it readable."""

    reader: Any
    cuts: list[Truncation] = field(default_factory=list)

    def topics(self) -> dict[str, str]:
        """Topic → type of every topic with messages."""
        return {c.topic: c.msgtype for c in self.reader.connections if c.msgcount}


def _head(path: Path, size: int) -> bytes:
    with open(path, 'rb') as f:
        return f.read(size)


def mcap_whole(path: Path) -> bool:
    """Whether an MCAP file ends in its footer and magic (so rosbags can open it)."""
    size = path.stat().st_size
    if size < 2 * len(MAGIC) + _FOOTER:
        return False
    with open(path, 'rb') as f:
        f.seek(size - len(MAGIC) - _FOOTER)
        tail = f.read()
    return tail[0] == 0x02 and tail[-len(MAGIC):] == MAGIC


def _listed_mcap_ok(bag: Path) -> bool:
    """A folder whose metadata.yaml lists MCAP files that are all there and whole."""
    try:
        meta = read_metadata(bag)
        files = [bag / Path(p).name for p in meta['relative_file_paths']]
    except (OSError, ValueError, KeyError, TypeError, yaml.YAMLError):
        return False
    return bool(files) and all(f.is_file() and mcap_whole(f) for f in files)


def _storage(bag: Path) -> str:
    """What a bag folder's metadata.yaml says it is stored in ('' when it says nothing)."""
    try:
        return str(read_metadata(bag).get('storage_identifier', ''))
    except (OSError, ValueError, yaml.YAMLError):
        return ''


def _readable_mcap(stack: contextlib.ExitStack, files: list[Path]) -> tuple[Path, list[
        Truncation]]:
    """A temporary rosbag2 folder that rosbags reads: links to ``files``, cut ones replaced
    by complete copies, and a metadata.yaml built from them."""
    folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix='quad_bag_')))
    shadow = folder / 'bag'
    shadow.mkdir()
    for k, f in enumerate(files):
        (shadow / f'bag_{k}.mcap').symlink_to(f.resolve())
    report = repair(shadow, keep_truncated=False)
    cuts = []
    for original, entry in zip(files, report.files):
        if entry.truncation is not None:
            t = entry.truncation
            cuts.append(Truncation(original, t.valid_bytes, t.file_bytes, t.reason,
                                   t.data_complete, t.chunk))
    return shadow, cuts


def _paths(stack: contextlib.ExitStack, bag: Path) -> tuple[list[Path], list[Truncation]]:
    """What to hand rosbags for ``bag``, and the cuts."""
    if not bag.exists():
        raise NotABagError(f'{bag}: no such bag folder or file')
    if bag.is_file():
        head = _head(bag, 16)
        if head.startswith(ROS1_MAGIC):
            return [bag], []
        if head.startswith(SQLITE_MAGIC) and bag.suffix == '.db3':
            return [bag], []
        if head.startswith(MAGIC):
            if bag.suffix == '.mcap' and mcap_whole(bag):
                return [bag], []
            shadow, cuts = _readable_mcap(stack, [bag])
            return [shadow], cuts
        raise NotABagError(f'{bag}: not a bag (an MCAP, sqlite3 .db3 or ROS 1 .bag file); '
                           f'it starts with {head[:8]!r}')
    ros1 = sorted(bag.glob('*.bag'))
    if ros1 and not any(bag.glob('*.mcap')) and not any(bag.glob('*.db3')):
        return ros1, []
    storage = _storage(bag) if (bag / METADATA_FILE).is_file() else ''
    if storage == 'sqlite3':
        return [bag], []
    if storage == 'mcap' and _listed_mcap_ok(bag):
        return [bag], []
    databases = sorted(bag.glob('*.db3'))
    if not storage and len(databases) == 1 and not any(bag.glob('*.mcap')):
        return databases, []
    shadow, cuts = _readable_mcap(stack, mcap_files(bag))
    return [shadow], cuts


@contextlib.contextmanager
def open_bag(bag: str | Path) -> Iterator[OpenedBag]:
    """The bag open in a ``rosbags`` AnyReader (types from the bag, else ROS 2 Jazzy's).

    Raises ``BagReadError`` (or ``NotABagError``) naming the bag when it cannot be read.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error
    from rosbags.typesys import Stores, get_typestore

    bag = Path(bag)
    with contextlib.ExitStack() as stack:
        paths, cuts = _paths(stack, bag)
        try:
            reader = AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_JAZZY))
            reader.open()
        except (AnyReaderError, Ros1Error, Ros2Error, OSError, ValueError) as exc:
            raise BagReadError(f'{bag}: cannot read the bag: {exc}') from exc
        stack.callback(reader.close)
        yield OpenedBag(reader, cuts)


def bag_name(bag: str | Path) -> str:
    """The bag folder's name (a bare file's stem)."""
    bag = Path(bag)
    return bag.stem if bag.is_file() else bag.resolve().name


def cut_notes(cuts: list[Truncation]) -> list[str]:
    """The stderr warning of each cut file."""
    return [f'warning: {cut}; evaluating what is readable' for cut in cuts]


def cut_report(cuts: list[Truncation]) -> list[dict[str, Any]]:
    """report.json's ``truncated`` entries: where each cut file stops and what was kept."""
    return [{'file': str(c.path), 'file_bytes': c.file_bytes, 'whole_records_bytes':
             c.valid_bytes, 'reason': c.reason, 'data_complete': c.data_complete,
             'cut_chunk': None if c.chunk is None else dataclasses.asdict(c.chunk)}
            for c in cuts]
