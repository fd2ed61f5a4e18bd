"""Recorded mocap files read into one typed form, for replay (pure: no ROS).

Readers: Vicon Nexus CSV (``Segments`` section), OptiTrack Motive CSV, EuRoC ``vicon0/data.csv``
and ``state_groundtruth_estimate0/data.csv``, a capture of the Vicon UDP stream
(:mod:`quad_mocap_bridge.capture`), and PoseStamped topics of a rosbag2 MCAP bag. Each gives a
:class:`Recording`: frames of poses in ENU metres with unit quaternions (w, x, y, z), the
samples lost to occlusion (empty cells) as gaps, and what the frame times are. A malformed
file raises :class:`MocapFileError` naming the file, line and column.
"""

from __future__ import annotations

import csv
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quad_core import pose_files
from quad_core.mocap_frames import (
    angle_scale,
    length_scale,
    quat_from_euler_xyz,
    quat_from_rotation_vector,
    to_enu,
)

#: What a recording's frame times are: the capture time (the pose's stamp), the time a
#: receiver got it (stamp = t − latency), or seconds from the start of the take.
TIME_KINDS = ('capture', 'receive', 'relative')
FORMATS = ('nexus', 'motive', 'euroc', 'euroc_groundtruth', 'capture', 'bag')
#: How Nexus's RX, RY, RZ encode the segment's rotation.
NEXUS_ROTATIONS = ('helical', 'euler_xyz')


class MocapFileError(ValueError):
    """A mocap file is malformed: the message starts with ``file:line:column:``."""


@dataclass(frozen=True)
class BodyPose:
    """One body's pose in one frame."""

    body: str
    #: (3,) position in the world frame (ENU), m.
    position: np.ndarray
    #: (4,) unit quaternion (w, x, y, z), body to world.
    quaternion: np.ndarray


@dataclass(frozen=True)
class Frame:
    """The poses of one instant."""

    #: ns, exact (Unix stamps do not fit a float's resolution); its meaning is the
    #: recording's ``time_kind``.
    t_ns: int
    #: The source's frame number, None where it has none.
    frame_number: int | None
    poses: tuple[BodyPose, ...]

    @property
    def t(self) -> float:
        """The frame time in s."""
        return self.t_ns * 1e-9


@dataclass(frozen=True)
class Gap:
    """A body's sample missing from a frame (empty cells: occluded)."""

    body: str
    #: ns, on the recording's time base (as :attr:`Frame.t_ns`).
    t_ns: int
    line: int


@dataclass(frozen=True)
class Recording:
    """A whole file, in file order."""

    path: Path
    format: str
    frames: tuple[Frame, ...]
    gaps: tuple[Gap, ...]
    #: One of :data:`TIME_KINDS`.
    time_kind: str
    #: Problems that did not stop the reading (a capture cut short, bad datagrams).
    notes: tuple[str, ...] = ()

    @property
    def bodies(self) -> tuple[str, ...]:
        """Every body that has at least one pose, in order of appearance."""
        seen: dict[str, None] = {}
        for frame in self.frames:
            seen.update((p.body, None) for p in frame.poses)
        return tuple(seen)

    def poses(self) -> int:
        """Poses in all frames."""
        return sum(len(f.poses) for f in self.frames)


def _fail(path: Path, line: int, column: int | None, what: str) -> MocapFileError:
    where = f'{path}:{line}' + (f':{column}' if column is not None else '')
    return MocapFileError(f'{where}: {what}')


@dataclass
class _Rows:
    """A CSV file's rows with their 1-based line numbers."""

    path: Path
    rows: list[tuple[int, list[str]]]

    @classmethod
    def read(cls, path: Path) -> _Rows:
        try:
            with open(path, newline='', encoding='utf-8-sig') as f:
                reader = csv.reader(f)
                rows = [(reader.line_num, row) for row in reader]
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise MocapFileError(f'{path}: cannot read: {exc}') from exc
        return cls(Path(path), rows)

    def row(self, index: int, what: str) -> tuple[int, list[str]]:
        if index >= len(self.rows):
            last = self.rows[-1][0] if self.rows else 0
            raise _fail(self.path, last + 1, None, f'missing header row: {what}')
        return self.rows[index]

    def number(self, line: int, row: list[str], column: int, what: str) -> float:
        """Cell ``column`` (0-based) as a finite number."""
        try:
            value = float(row[column])
        except IndexError:
            raise _fail(self.path, line, column + 1,
                        f'{what}: row has {len(row)} columns, needs {column + 1}') from None
        except ValueError:
            raise _fail(self.path, line, column + 1,
                        f'{what}: not a number: {row[column]!r}') from None
        if not math.isfinite(value):
            raise _fail(self.path, line, column + 1, f'{what}: not finite: {row[column]!r}')
        return value


def _cells(rows: _Rows, line: int, row: list[str], columns: list[int], width: int,
           what: str) -> np.ndarray | None:
    """The numbers in ``columns``; None when every one is empty (occluded)."""
    if len(row) < width:
        raise _fail(rows.path, line, len(row) + 1,
                    f'wrong column count: {len(row)}, the header has {width}')
    if any(not row[c].strip() for c in columns):  # part of a pose is no pose: occluded
        return None
    return np.array([rows.number(line, row, c, what) for c in columns])


# --- Vicon Nexus ---------------------------------------------------------------------------------

def read_nexus(path: str | Path, up: str = 'z', rotation: str = 'helical') -> Recording:
    """The ``Segments`` section of a Nexus CSV export: RX RY RZ (deg or rad) and TX TY TZ (mm).

    Five header rows (section name, rate in Hz, ``Subject:Segment`` names, ``Frame,Sub Frame,
    RX,…`` and units), then one row per frame until a blank line. ``rotation`` says whether
    RX, RY, RZ are helical angles (a rotation vector) or Euler XYZ angles.
    """
    rows, path = _Rows.read(Path(path)), Path(path)
    if rotation not in NEXUS_ROTATIONS:
        raise ValueError(f"rotation must be one of {', '.join(NEXUS_ROTATIONS)}, got {rotation!r}")
    start = next((i for i, (_, r) in enumerate(rows.rows) if r[:1] == ['Segments']), None)
    if start is None:
        raise _fail(path, 1, None, 'no Segments section (a line that reads "Segments")')
    line, rate_row = rows.row(start + 1, 'the rate in Hz')
    rate = rows.number(line, rate_row, 0, 'rate (Hz)')
    if rate <= 0:
        raise _fail(path, line, 1, f'rate (Hz): must be positive, got {rate:g}')
    _, names = rows.row(start + 2, 'the Subject:Segment names')
    line, labels = rows.row(start + 3, 'Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ')
    units_line, units = rows.row(start + 4, 'the units')
    if labels[:2] != ['Frame', 'Sub Frame']:
        raise _fail(path, line, 1, f'expected "Frame,Sub Frame" labels, got {labels[:2]}')
    bodies = _nexus_bodies(path, line, names, labels)
    scales = {}
    for body, col in bodies:
        scales[body] = _nexus_units(path, units_line, units, col)
    width = len(labels)
    frames, gaps = [], []
    for line, row in rows.rows[start + 5:]:
        if not any(cell.strip() for cell in row):
            break  # the blank line that ends the section
        number = int(rows.number(line, row, 0, 'Frame'))
        t = (number - 1 + rows.number(line, row, 1, 'Sub Frame')) / rate
        poses = []
        for body, col in bodies:
            cells = _cells(rows, line, row, list(range(col, col + 6)), width, body)
            if cells is None:
                gaps.append(Gap(body, round(t * 1e9), line))
                continue
            angle, length = scales[body]
            turn = cells[:3] * angle
            q = (quat_from_rotation_vector(turn) if rotation == 'helical'
                 else quat_from_euler_xyz(turn))
            poses.append(BodyPose(body, *to_enu(cells[3:] * length, q, up)))
        frames.append(Frame(round(t * 1e9), number, tuple(poses)))
    return Recording(path, 'nexus', tuple(frames), tuple(gaps), 'relative')


def _nexus_bodies(path: Path, line: int, names: list[str], labels: list[str]
                  ) -> list[tuple[str, int]]:
    """(body, first column) of each segment: six labelled columns RX … TZ."""
    bodies = []
    for col, name in enumerate(names):
        if not name.strip():
            continue
        if labels[col:col + 6] != ['RX', 'RY', 'RZ', 'TX', 'TY', 'TZ']:
            raise _fail(path, line, col + 1, f'segment {name!r}: expected RX,RY,RZ,TX,TY,TZ, '
                                             f'got {",".join(labels[col:col + 6])}')
        bodies.append((body_name(name.split(':')[-1]), col))
    if not bodies:
        raise _fail(path, line - 1, None, 'no segment names')
    return bodies


def _nexus_units(path: Path, line: int, units: list[str], col: int) -> tuple[float, float]:
    """(rad per angle unit, m per length unit) of one segment's six columns."""
    cells = (units + [''] * 6)[col:col + 6]
    try:
        angles = {angle_scale(u) for u in cells[:3]}
    except ValueError as exc:
        raise _fail(path, line, col + 1, f'angle unit: {exc}') from None
    try:
        lengths = {length_scale(u) for u in cells[3:]}
    except ValueError as exc:
        raise _fail(path, line, col + 4, f'length unit: {exc}') from None
    if len(angles) > 1 or len(lengths) > 1:
        raise _fail(path, line, col + 1, f'mixed units in one segment: {cells}')
    return angles.pop(), lengths.pop()


# --- OptiTrack Motive ----------------------------------------------------------------------------

def read_motive(path: str | Path, up: str = 'y') -> Recording:
    """The rigid bodies of a Motive CSV export (quaternion x, y, z, w, then position).

    Row 1: key/value pairs (``Rotation Type`` must be ``Quaternion``; ``Length Units``); then
    a blank row, the type, name, ID and Rotation/Position rows, and ``Frame,Time,X,Y,Z,W,…``.
    Motive's world is Y-up unless it was exported otherwise.
    """
    rows, path = _Rows.read(Path(path)), Path(path)
    line, settings = rows.row(0, 'the key/value settings')
    pairs = dict(zip(settings[::2], settings[1::2]))
    if pairs.get('Rotation Type') != 'Quaternion':
        column = settings.index('Rotation Type') + 2 if 'Rotation Type' in settings else None
        raise _fail(path, line, column, f'Rotation Type must be Quaternion, got '
                                        f'{pairs.get("Rotation Type")!r}')
    try:
        length = length_scale(pairs.get('Length Units', ''))
    except ValueError as exc:
        column = settings.index('Length Units') + 2 if 'Length Units' in settings else None
        raise _fail(path, line, column, f'Length Units: {exc}') from None
    header = [rows.row(i, what) for i, what in
              ((2, 'the type row'), (3, 'the name row'), (5, 'the Rotation/Position row'),
               (6, 'the Frame,Time,X,Y,Z,W labels'))]
    bodies = _motive_bodies(path, header)
    width = len(header[3][1])
    frames, gaps = [], []
    for line, row in rows.rows[7:]:
        if not any(cell.strip() for cell in row):
            continue
        number = int(rows.number(line, row, 0, 'Frame'))
        t = rows.number(line, row, 1, 'Time')
        poses = []
        for body, col in bodies:
            cells = _cells(rows, line, row, list(range(col, col + 7)), width, body)
            if cells is None:
                gaps.append(Gap(body, round(t * 1e9), line))
                continue
            q = np.array([cells[3], *cells[:3]])
            poses.append(BodyPose(body, *to_enu(cells[4:] * length, q, up)))
        frames.append(Frame(round(t * 1e9), number, tuple(poses)))
    return Recording(path, 'motive', tuple(frames), tuple(gaps), 'relative')


def _motive_bodies(path: Path, header: list[tuple[int, list[str]]]) -> list[tuple[str, int]]:
    (_, types), (_, names), (_, kinds), (line, labels) = header
    if labels[:2] != ['Frame', 'Time']:
        raise _fail(path, line, 1, f'expected "Frame,Time" labels, got {labels[:2]}')
    bodies = []
    for col, kind in enumerate(types):
        first = kind == 'Rigid Body' and (col == 0 or types[col - 1] != 'Rigid Body'
                                          or names[col - 1] != names[col])
        if not first:
            continue
        want = ['X', 'Y', 'Z', 'W', 'X', 'Y', 'Z']
        if labels[col:col + 7] != want or kinds[col:col + 7] != ['Rotation'] * 4 + [
                'Position'] * 3:
            raise _fail(path, line, col + 1, f'rigid body {names[col]!r}: expected rotation '
                                             f'X,Y,Z,W then position X,Y,Z')
        bodies.append((body_name(names[col]), col))
    if not bodies:
        raise _fail(path, header[0][0], None, 'no Rigid Body columns')
    return bodies


# --- EuRoC ---------------------------------------------------------------------------------------

def read_euroc(path: str | Path, body: str = 'vicon0', up: str = 'z',
               layout: str | None = None) -> Recording:
    """EuRoC MAV ``vicon0/data.csv`` (8 columns) or ``state_groundtruth_estimate0/data.csv``
    (17: the pose, then velocity and IMU biases, which replay leaves out): ns stamps, position
    in m, quaternion w first. ``layout`` (``euroc``, ``euroc_groundtruth``) insists on one."""
    try:
        poses = pose_files.read_euroc(path, layout)
    except pose_files.PoseFileError as exc:
        raise MocapFileError(str(exc)) from None
    frames = tuple(Frame(int(ns), None, (BodyPose(body, *to_enu(p, q, up)),))
                   for ns, p, q in zip(poses.t_ns, poses.position, poses.quaternion))
    gaps = tuple(Gap(body, ns, line) for ns, line in poses.gaps)
    return Recording(Path(path), poses.format, frames, gaps, 'capture')


# --- rosbag2 -------------------------------------------------------------------------------------

POSE_TYPE = 'geometry_msgs/msg/PoseStamped'


def read_bag(path: str | Path, topics: tuple[str, ...] = ()) -> Recording:
    """PoseStamped topics of a rosbag2 MCAP bag (a folder or one ``.mcap``), by header stamp.

    ``topics``: which ones (default: the ``/vrpn_mocap/<body>/pose`` topics, or every
    PoseStamped topic if there are none). A body is named from its topic:
    ``/vrpn_mocap/<body>/pose`` gives ``<body>``.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    files = sorted(path.glob('*.mcap')) if path.is_dir() else [path]
    if not files or not all(f.is_file() for f in files):
        raise MocapFileError(f'{path}: no MCAP file')
    frames = []
    try:
        for file in files:
            with open(file, 'rb') as f:
                reader = make_reader(f, decoder_factories=[DecoderFactory()])
                for schema, channel, _, msg in reader.iter_decoded_messages(
                        topics=list(topics) or None):
                    if schema is not None and schema.name == POSE_TYPE:
                        frames.append((channel.topic, _bag_frame(channel.topic, msg)))
    except (McapError, OSError, ValueError, KeyError, EOFError) as exc:
        raise MocapFileError(f'{path}: cannot read the bag: {type(exc).__name__}: {exc}') \
            from exc
    mocap = {t for t, _ in frames if t.startswith('/vrpn_mocap/')}
    frames = [f for t, f in frames if topics or not mocap or t in mocap]
    return Recording(path, 'bag', tuple(frames), (), 'capture')


def _bag_frame(topic: str, msg: object) -> Frame:
    stamp, p, q = msg.header.stamp, msg.pose.position, msg.pose.orientation
    pose = BodyPose(topic_body(topic), np.array([p.x, p.y, p.z]), np.array([q.w, q.x, q.y, q.z]))
    return Frame(stamp.sec * 1_000_000_000 + stamp.nanosec, None, (pose,))


def topic_body(topic: str) -> str:
    """The body a pose topic is about: ``/vrpn_mocap/<body>/pose`` → ``<body>``."""
    parts = [p for p in topic.split('/') if p]
    if len(parts) >= 2 and parts[-1] == 'pose':
        return body_name(parts[-2])
    return body_name('_'.join(parts))


@functools.lru_cache(maxsize=1024)
def body_name(name: str) -> str:
    """A mocap subject name made a valid ROS name token (``Rigid Body 1`` → ``Rigid_Body_1``)."""
    token = ''.join(c if c.isascii() and (c.isalnum() or c == '_') else '_' for c in name)
    return token if token[:1].isalpha() or token[:1] == '_' else f'_{token}'


# --- any file ------------------------------------------------------------------------------------

def detect(path: str | Path) -> str:
    """The format of a file, from its name or its first bytes."""
    path = Path(path)
    if path.is_dir() or path.suffix == '.mcap':
        return 'bag'
    from quad_mocap_bridge.capture import MAGIC
    try:
        with open(path, 'rb') as f:
            head = f.read(256)
    except OSError as exc:
        raise MocapFileError(f'{path}: cannot read: {exc.strerror}') from exc
    if head.startswith(MAGIC):
        return 'capture'
    text = head.decode('utf-8', 'replace').lstrip('\ufeff')
    if text.startswith('#timestamp'):
        return 'euroc'
    if text.startswith('Format Version'):
        return 'motive'
    first = text.splitlines()[0] if text else ''
    if first.split(',', 1)[0] in ('Trajectories', 'Segments', 'Devices', 'Model Outputs'):
        return 'nexus'
    raise _fail(path, 1, 1, f'unknown mocap file format (known: {", ".join(FORMATS)})')


def read(path: str | Path, fmt: str = 'auto', up: str = '', body: str = 'vicon0',
         nexus_rotation: str = 'helical', topics: tuple[str, ...] = ()) -> Recording:
    """Any supported file; ``up`` '' is the format's own default (Motive y, the others z)."""
    from quad_mocap_bridge import capture

    fmt = detect(path) if fmt == 'auto' else fmt
    if fmt == 'nexus':
        return read_nexus(path, up or 'z', nexus_rotation)
    if fmt == 'motive':
        return read_motive(path, up or 'y')
    if fmt in ('euroc', 'euroc_groundtruth'):
        return read_euroc(path, body, up or 'z', None if fmt == 'euroc' else fmt)
    if fmt == 'capture':
        return capture.read_capture(path, up or 'z')
    if fmt == 'bag':
        return read_bag(path, topics)
    raise ValueError(f'format must be auto or one of {", ".join(FORMATS)}, got {fmt!r}')

