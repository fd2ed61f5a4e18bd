"""Stamped pose files as users have them, read into one form (pure: no ROS graph).

- EuRoC MAV: ``vicon0/data.csv`` (8 columns: ns stamp, position, quaternion w first) and the
  ground truth ``state_groundtruth_estimate0/data.csv`` (17 columns: the same, then velocity,
  gyro and accelerometer biases); a row with empty pose cells is an occluded sample (a gap);
- TUM: ``timestamp tx ty tz qx qy qz qw``, space separated, seconds, ``#`` comments;
- CSV: a header naming ``t`` (s) or ``t_ns``, ``x``, ``y``, ``z``, and optionally
  ``qw, qx, qy, qz`` or ``yaw`` (rad);
- a topic of a rosbag2 (MCAP, sqlite3) or ROS 1 bag, read with ``rosbags``: Odometry,
  PoseStamped, PoseWithCovarianceStamped, TransformStamped, or a ``tf2_msgs/TFMessage`` topic
  such as ``/tf`` with a parent and a child frame; stamps from each message's header.

Each gives :class:`StampedPoses`: exact integer-ns stamps, and the float seconds that evo reads
from the same file (``ns / 1e9`` for EuRoC, the decimal text for TUM, ``sec + nanosec · 1e-9``
for bags), so metrics computed here and by evo associate the same poses. A malformed file
raises :class:`PoseFileError` naming the file, line and column.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np

FORMATS = ('euroc', 'euroc_groundtruth', 'tum', 'csv', 'bag')
_EUROC_POSE = ['p_RS_R_x [m]', 'p_RS_R_y [m]', 'p_RS_R_z [m]', 'q_RS_w []', 'q_RS_x []',
               'q_RS_y []', 'q_RS_z []']
_EUROC_STATE = ['v_RS_R_x [m s^-1]', 'v_RS_R_y [m s^-1]', 'v_RS_R_z [m s^-1]',
                'b_w_RS_S_x [rad s^-1]', 'b_w_RS_S_y [rad s^-1]', 'b_w_RS_S_z [rad s^-1]',
                'b_a_RS_S_x [m s^-2]', 'b_a_RS_S_y [m s^-2]', 'b_a_RS_S_z [m s^-2]']
#: The two EuRoC layouts by column count: vicon0 and the ground-truth state estimate.
EUROC_LAYOUTS = {8: 'euroc', 17: 'euroc_groundtruth'}
#: Pose message types a bag topic may carry.
POSE_TYPES = ('nav_msgs/msg/Odometry', 'geometry_msgs/msg/PoseStamped',
              'geometry_msgs/msg/PoseWithCovarianceStamped',
              'geometry_msgs/msg/TransformStamped', 'tf2_msgs/msg/TFMessage')
#: A quaternion whose norm is off 1 by more than this is not a rotation.
UNIT_TOLERANCE = 1e-3


class PoseFileError(ValueError):
    """A pose file is malformed or lacks what was asked; the message names the file."""


@dataclass(frozen=True)
class StampedPoses:
    """Poses in file order."""

    source: str
    format: str
    #: (N,) int64 ns.
    t_ns: np.ndarray
    #: (N,) float s, as evo computes them from the same source.
    t: np.ndarray
    #: (N, 3) m.
    position: np.ndarray
    #: (N, 4) unit quaternion (w, x, y, z), body to world.
    quaternion: np.ndarray
    #: (N, 3) m/s where the file has it (EuRoC ground truth, Odometry), else None.
    velocity: np.ndarray | None = None
    #: (t_ns, line) of samples missing from the file (occluded).
    gaps: tuple[tuple[int, int], ...] = ()
    #: Frame ids: (parent, child) when the source names them.
    frames: tuple[str, str] = ('', '')
    #: The file line of each sample (files only).
    lines: tuple[int, ...] = ()

    def __len__(self) -> int:
        return len(self.t_ns)

    def _where(self, k: int) -> str:
        return f'{self.source}:{self.lines[k]}' if self.lines else \
            f'{self.source}: sample {k + 1}'

    def check(self) -> None:
        """Raise unless every value is finite and every quaternion a rotation (unit norm
        within UNIT_TOLERANCE), naming the first bad sample."""
        finite = np.isfinite(self.position).all(axis=1) & np.isfinite(self.quaternion).all(
            axis=1)
        norm = np.linalg.norm(self.quaternion, axis=1)
        bad = np.flatnonzero(~finite | ~(np.abs(norm - 1.0) <= UNIT_TOLERANCE))
        if len(bad):
            k = int(bad[0])
            raise PoseFileError(f'{self._where(k)}: quaternion of norm {norm[k]:.6g} is not a '
                                'rotation' if finite[k] else f'{self._where(k)}: not finite')

    def check_increasing(self) -> None:
        """Raise unless the stamps strictly increase (what a fit or an association needs)."""
        bad = np.flatnonzero(np.diff(self.t_ns) <= 0)
        if len(bad):
            k = int(bad[0])
            raise PoseFileError(f'{self._where(k + 1)}: stamps must increase; '
                                f'{self.t_ns[k + 1]} ns follows {self.t_ns[k]} ns')


def _fail(path: Path | str, line: int, column: int | None, what: str) -> PoseFileError:
    where = f'{path}:{line}' + (f':{column}' if column is not None else '')
    return PoseFileError(f'{where}: {what}')


def _number(path: Path, line: int, column: int, text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _fail(path, line, column, f'{what}: not a number: {text!r}') from None
    if not math.isfinite(value):
        raise _fail(path, line, column, f'{what}: not finite: {text!r}')
    return value


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    try:
        with open(path, newline='', encoding='utf-8-sig') as f:
            reader = csv.reader(f)
            return [(reader.line_num, row) for row in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise PoseFileError(f'{path}: cannot read: {exc}') from exc


def _empty(path: Path, fmt: str) -> StampedPoses:
    return StampedPoses(str(path), fmt, np.zeros(0, dtype=np.int64), np.zeros(0),
                        np.zeros((0, 3)), np.zeros((0, 4)))


# --- EuRoC ---------------------------------------------------------------------------------------

def read_euroc(path: str | Path, layout: str | None = None) -> StampedPoses:
    """A EuRoC MAV ``vicon0/data.csv`` or ``state_groundtruth_estimate0/data.csv``.

    ``layout``: ``euroc`` (8 columns), ``euroc_groundtruth`` (17), or None for either, as the
    header says.
    """
    path = Path(path)
    rows = _rows(path)
    if not rows:
        raise _fail(path, 1, None, 'missing header row: the EuRoC header (#timestamp ...)')
    line, header = rows[0]
    names = [h.strip() for h in header]
    fmt = EUROC_LAYOUTS.get(len(names))
    expected = ['#timestamp [ns]', *_EUROC_POSE] + (_EUROC_STATE if len(names) == 17 else [])
    if fmt is None or (layout is not None and fmt != layout):
        want = f'{len(expected)} columns' if layout is None else \
            f'{[k for k, v in EUROC_LAYOUTS.items() if v == layout][0]} columns ({layout})'
        raise _fail(path, line, None, f'a EuRoC header has {want}, this one has {len(names)}')
    names[0] = '#timestamp [ns]' if names[0] in ('#timestamp', '#timestamp [ns]') else names[0]
    if names != expected:
        bad = next(i for i, (h, w) in enumerate(zip(names, expected)) if h != w)
        raise _fail(path, line, bad + 1, f'expected the header {expected[bad]!r} there, got '
                                         f'{header[bad]!r}')
    width = len(expected)
    stamps, lines, values, gaps = [], [], [], []
    for line, row in rows[1:]:
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != width:
            raise _fail(path, line, min(len(row), width) + 1,
                        f'wrong column count: {len(row)}, the header has {width}')
        try:
            ns = int(row[0])
        except ValueError:
            raise _fail(path, line, 1, f'timestamp: not an integer of ns: {row[0]!r}') from None
        if any(not row[c].strip() for c in range(1, 8)):  # part of a pose is no pose
            gaps.append((ns, line))
            continue
        stamps.append(ns)
        lines.append(line)
        values.append([_number(path, line, c + 1, row[c], expected[c])
                       for c in range(1, 8 if width == 8 else 11)])
    if not stamps:
        return _empty(path, fmt)
    t_ns = np.array(stamps, dtype=np.int64)
    v = np.array(values, dtype=float)
    return StampedPoses(str(path), fmt, t_ns, t_ns / 1e9, v[:, 0:3], v[:, 3:7],
                        v[:, 7:10] if width == 17 else None, tuple(gaps), lines=tuple(lines))


# --- TUM and CSV ---------------------------------------------------------------------------------

def _ns(path: Path, line: int, column: int, text: str) -> int:
    """Decimal seconds to integer ns, exactly."""
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise _fail(path, line, column, f'timestamp: not a number: {text!r}') from None
    if not value.is_finite():
        raise _fail(path, line, column, f'timestamp: not finite: {text!r}')
    return int((value * 1_000_000_000).to_integral_value())


def read_tum(path: str | Path) -> StampedPoses:
    """A TUM RGB-D trajectory: ``timestamp tx ty tz qx qy qz qw`` per line."""
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as exc:
        raise PoseFileError(f'{path}: cannot read: {exc}') from exc
    stamps, seconds, lines, values = [], [], [], []
    for line, raw in enumerate(text.splitlines(), start=1):
        cells = raw.replace(',', ' ').split()
        if not cells or cells[0].startswith('#'):
            continue
        if len(cells) != 8:
            raise _fail(path, line, min(len(cells), 8) + 1,
                        f'a TUM line has 8 values (timestamp tx ty tz qx qy qz qw), '
                        f'got {len(cells)}')
        stamps.append(_ns(path, line, 1, cells[0]))
        seconds.append(float(cells[0]))
        lines.append(line)
        values.append([_number(path, line, c + 1, cells[c], 'pose') for c in range(1, 8)])
    if not stamps:
        return _empty(path, 'tum')
    v = np.array(values, dtype=float)
    return StampedPoses(str(path), 'tum', np.array(stamps, dtype=np.int64),
                        np.array(seconds), v[:, 0:3], v[:, [6, 3, 4, 5]], lines=tuple(lines))


def read_csv(path: str | Path) -> StampedPoses:
    """A CSV with a header: ``t`` (s) or ``t_ns``; ``x, y, z`` (m); ``qw, qx, qy, qz`` or
    ``yaw`` (rad), or neither (level, heading 0)."""
    path = Path(path)
    rows = _rows(path)
    if not rows:
        raise _fail(path, 1, None, 'empty file; expected a header with t, x, y, z')
    line, header = rows[0]
    names = [h.strip().lower() for h in header]
    stamp = 't_ns' if 't_ns' in names else 't'
    wanted = [stamp, 'x', 'y', 'z']
    attitude = ['qw', 'qx', 'qy', 'qz'] if 'qw' in names else ['yaw'] if 'yaw' in names else []
    missing = [n for n in wanted + attitude if n not in names]
    if missing:
        raise _fail(path, line, None, f'the header must name {", ".join(missing)} '
                                      f'(t or t_ns, x, y, z, and qw qx qy qz or yaw), got '
                                      f'{",".join(header)}')
    columns = [names.index(n) for n in wanted + attitude]
    stamps, lines, values = [], [], []
    for line, row in rows[1:]:
        if not any(cell.strip() for cell in row):
            continue
        if len(row) < len(names):
            raise _fail(path, line, len(row) + 1,
                        f'wrong column count: {len(row)}, the header has {len(names)}')
        text = row[columns[0]].strip()
        stamps.append(_ns(path, line, columns[0] + 1, text) if stamp == 't'
                      else _integer_ns(path, line, columns[0] + 1, text))
        lines.append(line)
        values.append([_number(path, line, c + 1, row[c], names[c]) for c in columns[1:]])
    if not stamps:
        return _empty(path, 'csv')
    v = np.array(values, dtype=float)
    if attitude == ['yaw']:
        q = np.column_stack([np.cos(v[:, 3] / 2), np.zeros((len(v), 2)), np.sin(v[:, 3] / 2)])
    elif attitude:
        q = v[:, 3:7]
    else:
        q = np.tile([1.0, 0.0, 0.0, 0.0], (len(v), 1))
    t_ns = np.array(stamps, dtype=np.int64)
    return StampedPoses(str(path), 'csv', t_ns, t_ns / 1e9, v[:, 0:3], q, lines=tuple(lines))


def _integer_ns(path: Path, line: int, column: int, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise _fail(path, line, column, f't_ns: not an integer: {text!r}') from None


# --- bags ----------------------------------------------------------------------------------------

def _frame(name: str) -> str:
    """A frame id without ROS 1's leading slash."""
    return name.lstrip('/')


def message_pose(type_name: str, msg: Any) -> tuple[Any, Any, Any, Any]:
    """(header, position, orientation, twist or None) of one pose message."""
    if type_name == 'nav_msgs/msg/Odometry':
        return msg.header, msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    if type_name == 'geometry_msgs/msg/PoseStamped':
        return msg.header, msg.pose.position, msg.pose.orientation, None
    if type_name == 'geometry_msgs/msg/PoseWithCovarianceStamped':
        return msg.header, msg.pose.pose.position, msg.pose.pose.orientation, None
    if type_name == 'geometry_msgs/msg/TransformStamped':
        return msg.header, msg.transform.translation, msg.transform.rotation, None
    raise PoseFileError(f'{type_name} is not a pose ({", ".join(POSE_TYPES)})')


class PoseCollector:
    """Gathers the poses of one bag topic, message by message (see :func:`read_bag_poses`)."""

    def __init__(self, topic: str, type_name: str, parent: str = '', child: str = '',
                 where: str = '') -> None:
        if type_name not in POSE_TYPES:
            raise PoseFileError(f'{where}: topic {topic} is {type_name}, not a pose '
                                f'({", ".join(POSE_TYPES)})')
        self.topic, self.type, self.where = topic, type_name, where
        self.parent, self.child = _frame(parent), _frame(child)
        self.tf = type_name in POSE_TYPES[3:]
        if type_name == POSE_TYPES[4] and not (self.parent and self.child):
            raise PoseFileError(f'{where}: {topic} is a tf topic: give its parent and child '
                                'frames')
        self._stamps: list[int] = []
        self._seconds: list[float] = []
        self._values: list[list[float]] = []
        self._edges: set[tuple[str, str]] = set()

    def add(self, msg: Any) -> None:
        """One message of the topic."""
        if not self.tf:
            self._add(*message_pose(self.type, msg))
            return
        entries = msg.transforms if self.type == POSE_TYPES[4] else [msg]
        for entry in entries:
            edge = (_frame(entry.header.frame_id), _frame(entry.child_frame_id))
            self._edges.add(edge)
            if (not self.parent or edge[0] == self.parent) and (
                    not self.child or edge[1] == self.child):
                self._add(*message_pose(POSE_TYPES[3], entry))

    def _add(self, header: Any, p: Any, q: Any, twist: Any) -> None:
        stamp = header.stamp
        self._stamps.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
        self._seconds.append(stamp.sec + stamp.nanosec * 1e-9)
        linear = () if twist is None else (twist.linear.x, twist.linear.y, twist.linear.z)
        self._values.append([p.x, p.y, p.z, q.w, q.x, q.y, q.z, *linear])

    def result(self) -> StampedPoses:
        """The poses gathered; PoseFileError when a tf topic had no such transform."""
        if self.tf and not self._stamps and self._edges:
            edges = ', '.join(f'{p} -> {c}' for p, c in sorted(self._edges))
            raise PoseFileError(f'{self.where}: no transform {self.parent or "*"} -> '
                                f'{self.child or "*"} on {self.topic} (transforms there: '
                                f'{edges})')
        frames = (self.parent, self.child)
        if not self._stamps:
            return dataclasses.replace(_empty(Path(self.where), 'bag'), frames=frames)
        v = np.array(self._values, dtype=float)
        return StampedPoses(f'{self.where}: {self.topic}', 'bag',
                            np.array(self._stamps, dtype=np.int64), np.array(self._seconds),
                            v[:, 0:3], v[:, 3:7], v[:, 7:10] if v.shape[1] == 10 else None,
                            frames=frames)


def topic_type(reader: Any, topic: str, where: str) -> str:
    """The type of ``topic`` in an open rosbags reader; PoseFileError listing the topics."""
    types = {c.topic: c.msgtype for c in reader.connections}
    if topic not in types:
        found = ', '.join(f'{t} ({types[t]})' for t in sorted(types))
        raise PoseFileError(f'{where}: no topic {topic} (topics: {found or "none"})')
    return types[topic]


def collect_poses(reader: Any, topic: str, parent: str = '', child: str = '',
                  where: str = '') -> StampedPoses:
    """The poses of ``topic`` in an open rosbags AnyReader, by header stamp, in bag order."""
    collector = PoseCollector(topic, topic_type(reader, topic, where), parent, child, where)
    connections = [c for c in reader.connections if c.topic == topic]
    for connection, _, raw in reader.messages(connections=connections):
        collector.add(deserialize(reader, raw, connection.msgtype))
    return collector.result()


def read_bag_poses(paths: Sequence[Path], topic: str, parent: str = '', child: str = '',
                   name: str = '') -> StampedPoses:
    """The poses of ``topic`` in a bag that rosbags opens (a rosbag2 folder or storage file,
    or ROS 1 ``.bag`` files), by header stamp, in bag order.

    For TransformStamped and TFMessage topics, ``parent`` and ``child`` select the transform
    (leading slashes ignored); a TFMessage topic needs both. Raises PoseFileError naming the
    bag and what it has when the topic, its type or the frames are not there.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    where = name or ', '.join(str(p) for p in paths)
    with AnyReader(list(paths), default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        return collect_poses(reader, topic, parent, child, where)


def deserialize(reader: Any, raw: bytes, type_name: str) -> Any:
    """A message from a rosbags reader, tolerating the spare bytes rclpy leaves at the end.

    rclpy (Fast CDR) can size a message beyond the bytes it writes: every JointState with an
    empty sequence, as the controller publishes them, ends in 8 unwritten bytes (measured).
    rosbags' size check (at most 3 spare bytes) refuses those; fewer than two 8-byte
    alignments (16 bytes) are accepted here, after the message decoded whole.
    """
    from rosbags.serde import SerdeError

    try:
        return reader.deserialize(raw, type_name)
    except Exception as exc:  # rosbags' AnyReaderError wraps the SerdeError
        if 'size mismatch' not in str(exc) or not reader.is2:
            raise
    msgdef = reader.typestore.get_msgdef(type_name)
    decode = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    message, used = decode(memoryview(raw)[4:], 0, msgdef.cls, reader.typestore)
    if len(raw) - 4 - used >= 16:
        raise SerdeError(f'CDR message size mismatch for {type_name!r}')
    return message


# --- any file ------------------------------------------------------------------------------------

def detect(path: str | Path) -> str:
    """The format of a pose file from its name or first line."""
    path = Path(path)
    if path.is_dir() or path.suffix in ('.mcap', '.db3', '.bag'):
        return 'bag'
    try:
        with open(path, encoding='utf-8-sig') as f:
            first = f.readline()
    except (OSError, UnicodeDecodeError) as exc:
        raise PoseFileError(f'{path}: cannot read: {exc}') from exc
    if first.startswith('#timestamp'):
        return EUROC_LAYOUTS.get(len(first.split(',')), 'euroc')
    head = first.strip().lower().split(',')
    if 'x' in head and ('t' in head or 't_ns' in head):
        return 'csv'
    return 'tum'


def read(path: str | Path, fmt: str = 'auto', topic: str = '', parent: str = '',
         child: str = '') -> StampedPoses:
    """Any pose file (``fmt`` one of FORMATS, or auto); a bag needs ``topic``."""
    fmt = detect(path) if fmt == 'auto' else fmt
    if fmt in ('euroc', 'euroc_groundtruth'):
        return read_euroc(path, None if fmt == 'euroc' else fmt)
    if fmt == 'tum':
        return read_tum(path)
    if fmt == 'csv':
        return read_csv(path)
    if fmt == 'bag':
        if not topic:
            raise PoseFileError(f'{path}: a bag needs a topic')
        return read_bag_poses([Path(path)], topic, parent, child, str(path))
    raise ValueError(f'format must be auto or one of {", ".join(FORMATS)}, got {fmt!r}')
