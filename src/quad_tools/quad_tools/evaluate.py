"""``./quad eval BAG``: a recorded flight's report, timeseries and plots, or an estimate's APE/RPE.

Bags are read through ``rosbags`` (:mod:`quad_tools.bag.any_bag`): rosbag2 MCAP or sqlite3, ROS 1,
with or without ``metadata.yaml``, and cut ones up to the cut (said on stderr and in the report).
Two reports:

- **flight** (the controller's reference ``/quad_smc/reference`` is the reference): the bag
  becomes a ``runner.Recording`` sampled at the reference's header stamps (one per control
  step), so the metrics, report, timeseries and plots are the runner's own:

  - pose (Odometry, PoseStamped, PoseWithCovarianceStamped, TransformStamped or a tf topic):
    the latest pose stamped at or before each reference stamp (zero-order hold); all but
    Odometry get velocity and Euler rates by finite differences;
  - motor command, wrench, attitude setpoint, sliding surfaces: the message with exactly that
    stamp, else NaN (a missing topic leaves NaN columns);
  - the suite's topics are read through the wire contract (:mod:`quad_core.wire`): a message
    that breaks it (a field renamed or missing, other joint names, another frame) fails the
    evaluation naming the topic and the field, where it would otherwise leave NaN columns;

- **trajectory** (another reference topic, or ``--reference-file``): the pose topic as an
  estimate against a ground truth, with evo's APE and RPE (:mod:`quad_tools.trajectory_eval`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quad_core import pose_files, wire
from quad_core.config import ConfigError
from quad_core.pose_files import POSE_TYPES, PoseCollector, PoseFileError, deserialize
from quad_core.rotation import euler_from_quat
from quad_core.types import COMMAND, STATE, ReferenceSample, records
from quad_tools import plots, report
from quad_tools import trajectory_eval as te
from quad_tools import trajectory_metrics as tm
from quad_tools.bag import NotABagError, Truncation
from quad_tools.bag.any_bag import BagReadError, bag_name, cut_notes, cut_report, open_bag
from quad_tools.metrics import BatchMetrics
from quad_tools.runner import Recording, Setup, prepare_file
from quad_tools.trajectory_eval import TrajectoryEvalError

POSE_TOPIC = wire.TRUTH.name
REFERENCE_TOPIC = wire.REFERENCE.name

ODOMETRY = wire.TRUTH.type_name
#: Divergence threshold without a scenario (the scenario default), m.
DIVERGENCE_M = 1.0
#: A held pose older than this is noted on stderr, s.
STALE_POSE_S = 0.1
#: Exit code for bad input: an unreadable bag, a missing required topic, a bad scenario.
BAD_INPUT = 2


class EvalError(ValueError):
    """The bag cannot be evaluated; the message names the bag and the topic."""


@dataclass(frozen=True)
class Topics:
    """Where each stream is; ``pose`` and ``reference`` are required."""

    pose: str = POSE_TOPIC
    reference: str = REFERENCE_TOPIC
    motor: str = wire.MOTOR.name
    wrench: str = wire.WRENCH.name
    attitude_setpoint: str = wire.ATTITUDE.name
    surfaces: str = wire.SURFACES.name

    def roles(self) -> dict[str, str]:
        """Topic name → role (field name)."""
        return {getattr(self, role): role for role in self.__dataclass_fields__}


@dataclass
class Series:
    """One topic's messages as header stamps (ns) and rows of numbers."""

    type: str
    stamps: np.ndarray
    rows: np.ndarray


@dataclass
class BagSeries:
    """What ``read_series`` found in a bag."""

    series: dict[str, Series]
    cuts: list[Truncation]
    notes: list[str]
    #: Topic → type of every topic with messages.
    found: dict[str, str]


@dataclass
class Evaluation:
    """What ``evaluate_bag`` found: report.json's content, the recording, and notes for stderr."""

    report: dict[str, Any]
    recording: Recording
    notes: list[str] = field(default_factory=list)


# --- messages to rows ----------------------------------------------------------------------------

def _yaw(q: np.ndarray) -> float:
    return euler_from_quat(*q.tolist())[2]


def _state(msg: Any, topic: wire.Topic) -> list[float]:
    """Position, velocity, Euler angles and Euler rates."""
    return wire.decode_state(msg, topic)[1].tolist()


def _reference(msg: Any, topic: wire.Topic) -> list[float]:
    """Desired position and yaw."""
    _, position, q = wire.decode_pose(msg, topic)
    return [*position.tolist(), _yaw(q)]


def _motor(msg: Any, topic: wire.Topic) -> list[float]:
    """Four voltages (effort) and four target rotor speeds (velocity), in rotor order."""
    _, voltage, speed = wire.decode_motor(msg, topic)
    return [*voltage.tolist(), *speed.tolist()]


def _wrench(msg: Any, topic: wire.Topic) -> list[float]:
    """(F, τ1 about y, τ2 about x, τ3 about z), the runner's order."""
    _, thrust, torque = wire.decode_wrench(msg, topic)
    return [thrust, *torque.tolist()]


def _attitude(msg: Any, topic: wire.Topic) -> list[float]:
    """(φ_d, θ_d, ψ_d)."""
    return list(euler_from_quat(*wire.decode_attitude(msg, topic)[1].tolist()))


def _surfaces(msg: Any, topic: wire.Topic) -> list[float]:
    _, position, attitude = wire.decode_surfaces(msg, topic)
    return [*position.tolist(), *attitude.tolist()]


#: Per role: the contract's topic it reads (under the role's name), and each accepted message
#: type's row converter. Poses other than Odometry are gathered by a PoseCollector (they may
#: be tf transforms, several per message).
Converter = Callable[[Any, wire.Topic], list[float]]
CONTRACT = {'pose': wire.TRUTH, 'reference': wire.REFERENCE, 'motor': wire.MOTOR,
            'wrench': wire.WRENCH, 'attitude_setpoint': wire.ATTITUDE, 'surfaces': wire.SURFACES}
CONVERTERS: dict[str, dict[str, Converter | None]] = {
    'pose': {ODOMETRY: _state, **{t: None for t in POSE_TYPES[1:]}},
    'reference': {wire.REFERENCE.type_name: _reference},
    'motor': {wire.MOTOR.type_name: _motor},
    'wrench': {wire.WRENCH.type_name: _wrench},
    'attitude_setpoint': {wire.ATTITUDE.type_name: _attitude},
    'surfaces': {wire.SURFACES.type_name: _surfaces},
}
REQUIRED = ('pose', 'reference')


def read_as(role: str, name: str) -> wire.Topic:
    """What a role's topic is read against: the contract's entry of that name, else the role's
    under this name, its frames free (a vehicle's Odometry names its own)."""
    entry = wire.TOPICS.get(name)
    if entry is not None and entry.kind == CONTRACT[role].kind:
        return entry
    return dataclasses.replace(CONTRACT[role], name=name, frame=None, child_frame=None)
#: The command streams: the COMMAND fields each row fills, in the row's order, with widths.
COMMAND_FIELDS = {'motor': (('voltage', 4), ('rotor_speed', 4)),
                  'wrench': (('thrust', 1), ('torque', 3)),
                  'attitude_setpoint': (('attitude_setpoint', 3),),
                  'surfaces': (('position_surface', 3), ('attitude_surface', 3))}
#: A pose row's fields, in the order of ``hold``'s columns.
STATE_FIELDS = (('position', 3), ('velocity', 3), ('euler', 3), ('euler_rate', 3))


# --- reading the bag -----------------------------------------------------------------------------

def read_series(bag: str | Path, topics: Topics = Topics(),
                pose_frames: tuple[str, str] = ('', '')) -> BagSeries:
    """Each role's series (roles without messages left out), the cuts, notes, and the topics.

    ``pose_frames``: the parent and child frame of a TransformStamped or tf pose topic.
    """
    roles = topics.roles()
    if len(roles) < len(topics.__dataclass_fields__):
        raise EvalError(f'{bag}: one topic configured for two streams: {topics}')
    raw: dict[str, tuple[str, list[int], list[list[float]]]] = {}
    notes: list[str] = []
    try:
        with open_bag(bag) as opened:
            found = opened.topics()
            wanted = [c for c in opened.reader.connections if c.topic in roles
                      and _accepted(bag, c.topic, roles[c.topic], c.msgtype, notes)]
            pose_type = found.get(topics.pose, ODOMETRY)
            collector = None if pose_type == ODOMETRY else PoseCollector(
                topics.pose, pose_type, *pose_frames, str(bag))
            contract = {topic: read_as(role, topic) for topic, role in roles.items()}
            for connection, _, data in opened.reader.messages(connections=wanted):
                msg = deserialize(opened.reader, data, connection.msgtype)
                role = roles[connection.topic]
                if role == 'pose' and collector is not None:
                    collector.add(msg)
                    continue
                entry = raw.setdefault(role, (connection.msgtype, [], []))
                entry[2].append(CONVERTERS[role][connection.msgtype](
                    msg, contract[connection.topic]))
                entry[1].append(wire.stamp_ns(msg.header.stamp))
            cuts = opened.cuts
    except (NotABagError, BagReadError, OSError, ImportError, AttributeError) as exc:
        raise EvalError(f'{bag}: unreadable bag: {exc}') from exc
    except wire.WireError as exc:
        raise EvalError(f'{bag}: {exc}') from exc
    except PoseFileError as exc:
        raise EvalError(str(exc)) from exc
    series = {role: Series(t, np.array(s, dtype=np.int64), np.array(r, dtype=float))
              for role, (t, s, r) in raw.items()}
    if collector is not None:
        poses = _collected(collector)
        if len(poses.stamps):
            series['pose'] = poses
    return BagSeries(series, cuts, notes, found)


def _collected(collector: PoseCollector) -> Series:
    """Position and Euler angles of the poses gathered, in bag order."""
    try:
        poses = collector.result()
    except PoseFileError as exc:
        raise EvalError(str(exc)) from exc
    euler = np.array([euler_from_quat(*q) for q in poses.quaternion]).reshape(-1, 3)
    return Series(collector.type, poses.t_ns, np.column_stack([poses.position, euler]))


def _accepted(bag: str | Path, topic: str, role: str, type_name: str,
              notes: list[str]) -> bool:
    """Whether a role's topic has a type it takes (required roles raise, others note)."""
    if type_name in CONVERTERS[role]:
        return True
    accepted = ' or '.join(CONVERTERS[role])
    message = f'{bag}: topic {topic} is {type_name}, expected {accepted}'
    if role in REQUIRED:
        raise EvalError(message)
    notes.append(f'warning: {message}; its columns are left NaN')
    return False


def _require(bag: str | Path, read: BagSeries, topics: Topics) -> None:
    for role in REQUIRED:
        if role not in read.series:
            found = ', '.join(sorted(read.found)) or 'none'
            raise EvalError(f'{bag}: no messages on the {role} topic {getattr(topics, role)} '
                            f'(required; topics with messages: {found})')


# --- series to a recording -----------------------------------------------------------------------

def _unique(s: Series) -> Series:
    """Sorted by stamp, the first message of each stamp kept."""
    stamps, first = np.unique(s.stamps, return_index=True)
    return Series(s.type, stamps, s.rows[first])


def _with_rates(pose: Series) -> np.ndarray:
    """(n, 12) state rows of a bare pose: velocity and Euler rates by finite differences."""
    n = len(pose.stamps)
    position, euler = pose.rows[:, 0:3], pose.rows[:, 3:6]
    if n < 2:
        return np.column_stack([position, np.full((n, 3), np.nan), euler,
                                np.full((n, 3), np.nan)])
    t = (pose.stamps - pose.stamps[0]) * 1e-9
    velocity = np.gradient(position, t, axis=0)
    rates = np.gradient(np.unwrap(euler, axis=0), t, axis=0)
    return np.column_stack([position, velocity, euler, rates])


def hold(pose: Series, stamps: np.ndarray) -> np.ndarray:
    """(T, 12) state at ``stamps``: the latest pose at or before each (NaN before the first)."""
    rows = pose.rows if pose.type == ODOMETRY else _with_rates(pose)
    index = np.searchsorted(pose.stamps, stamps, side='right') - 1
    state = rows[np.maximum(index, 0)]
    state[index < 0] = np.nan
    return state


def hold_age_s(pose_stamps: np.ndarray, stamps: np.ndarray) -> float:
    """The oldest pose the hold uses, s (stamps at or after the first pose)."""
    index = np.searchsorted(pose_stamps, stamps, side='right') - 1
    return float(np.max(stamps - pose_stamps[np.maximum(index, 0)])) / 1e9


def match(s: Series | None, stamps: np.ndarray, width: int) -> np.ndarray:
    """(T, width) rows of the messages stamped exactly at ``stamps``; NaN elsewhere."""
    out = np.full((len(stamps), width), np.nan)
    if s is None:
        return out
    s = _unique(s)
    index = np.clip(np.searchsorted(s.stamps, stamps), 0, len(s.stamps) - 1)
    hit = s.stamps[index] == stamps
    out[hit] = s.rows[index[hit]]
    return out


def _reference_sample(rows: np.ndarray) -> ReferenceSample:
    """Position and yaw as recorded; the derivatives are not on the topic (NaN)."""
    nan3, nan1 = np.full((len(rows), 3), np.nan), np.full(len(rows), np.nan)
    return ReferenceSample(rows[:, 0:3], nan3, nan3.copy(), rows[:, 3], nan1, nan1.copy())


def _fill(out: np.ndarray, fields: tuple[tuple[str, int], ...], rows: np.ndarray) -> None:
    """The record fields of ``out`` from consecutive columns of ``rows``."""
    start = 0
    for name, width in fields:
        out[name] = rows[:, start] if width == 1 else rows[:, start:start + width]
        start += width


def build_recording(series: dict[str, Series]) -> tuple[Recording, np.ndarray, list[str]]:
    """The recording at the reference stamps, those stamps (ns), and notes.

    t counts from the first reference stamp; samples before the first pose are dropped.
    """
    ref, pose = _unique(series['reference']), _unique(series['pose'])
    notes = []
    keep = ref.stamps >= pose.stamps[0]
    if not keep.all():
        notes.append(f'{int((~keep).sum())} reference samples precede the first pose and are '
                     'not evaluated')
    if not keep.any():
        raise EvalError('every reference sample precedes the first pose')
    stamps = ref.stamps[keep]
    command = records(COMMAND, len(stamps))
    for role, fields in COMMAND_FIELDS.items():
        _fill(command, fields, match(series.get(role), stamps, sum(w for _, w in fields)))
    state = records(STATE, len(stamps))
    _fill(state, STATE_FIELDS, hold(pose, stamps))
    t = (stamps - ref.stamps[0]) / 1e9
    rec = Recording(t, state, _reference_sample(ref.rows[keep]), command, {'mode': 'recorded'})
    age = hold_age_s(pose.stamps, stamps)
    if age > STALE_POSE_S:
        notes.append(f'the pose is held up to {age:.3g} s old (a gap on the pose topic)')
    return rec, stamps, notes


def load_recording(bag: str | Path, topics: Topics = Topics(),
                   pose_frames: tuple[str, str] = ('', '')
                   ) -> tuple[Recording, np.ndarray, list[str]]:
    """A bag as a Recording (see the module docstring), its stamps (ns), and notes for stderr.

    Raises ``EvalError`` if the bag is unreadable or a required topic has no messages.
    """
    rec, stamps, notes, _ = _load(bag, topics, pose_frames)
    return rec, stamps, notes


def _load(bag: str | Path, topics: Topics, pose_frames: tuple[str, str]
          ) -> tuple[Recording, np.ndarray, list[str], list[Truncation]]:
    read = read_series(bag, topics, pose_frames)
    notes = read.notes + cut_notes(read.cuts)
    _require(bag, read, topics)
    for role in CONVERTERS:
        topic = getattr(topics, role)
        if role not in read.series and not any(f' {topic} ' in n for n in notes):
            notes.append(f'note: no messages on {topic}; its columns are NaN')
    try:
        rec, stamps, more = build_recording(read.series)
    except EvalError as exc:
        raise EvalError(f'{bag}: {topics.reference}, {topics.pose}: {exc}') from exc
    return rec, stamps, notes + [f'note: {n}' for n in more], read.cuts


# --- metrics and report --------------------------------------------------------------------------

def duration_s(stamps: np.ndarray) -> float:
    """Seconds covered: first to last stamp plus one (median) control period."""
    period = int(np.median(np.diff(stamps))) if len(stamps) > 1 else 0
    return float(stamps[-1] - stamps[0] + period) / 1e9


def recording_metrics(rec: Recording, settle_s: float, divergence_m: float) -> BatchMetrics:
    """The runner's metrics, folded in step by step exactly as ``runner.simulate`` does."""
    metrics = BatchMetrics(1, settle_s, divergence_m)
    with np.errstate(all='ignore'):
        for k, t in enumerate(rec.t):
            metrics.update(float(t), rec.position[k:k + 1], rec.ref_position[k:k + 1],
                           rec.euler[k:k + 1, 2], rec.ref_yaw[k:k + 1])
    return metrics


def _settle(settle_s: float | None, setup: Setup | None, duration: float) -> float:
    settle = settle_s if settle_s is not None else (setup.scenario.settle_s if setup else 0.0)
    if not (math.isfinite(settle) and 0.0 <= settle < duration):
        raise EvalError(f'settle_s: must be in [0, {duration:g}) s (the evaluated duration), '
                        f'got {settle:g}')
    return settle


def build_eval_report(rec: Recording, name: str, duration: float, settle: float,
                      setup: Setup | None) -> dict[str, Any]:
    """report.json of a recorded flight: ``report.build_report``'s keys, plant 'recorded'."""
    divergence = setup.scenario.divergence_m if setup else DIVERGENCE_M
    summary = report.vehicle_summary(recording_metrics(rec, settle, divergence), 0)
    if setup is not None:
        result = report.build_report(setup, name, summary, rec, None)
        result.update(plant='recorded', duration_s=duration, settle_s=settle)
        return result
    return {'scenario': name, 'controller': 'unknown', 'plant': 'recorded',
            'duration_s': duration, 'settle_s': settle, **summary, 'gain_check': None,
            'disturbances': [], 'sensing': rec.sensing,
            'touchdown_speed_m_s': report.touchdown(rec)}


def evaluate_bag(bag: str | Path, scenario: str | None = None, settle_s: float | None = None,
                 topics: Topics = Topics(), pose_frames: tuple[str, str] = ('', '')
                 ) -> Evaluation:
    """Evaluate a bag, optionally against the scenario it flew (gains, impulses, settle)."""
    setup, path, notes = prepare_file(scenario) if scenario else (None, None, [])
    rec, stamps, more, cuts = _load(bag, topics, pose_frames)
    duration = duration_s(stamps)
    name = path.stem if path else bag_name(bag)
    if settle_s is None and setup is not None and setup.scenario.settle_s >= duration:
        # The flight stopped (disarmed) before the scenario's settle_s: nothing after it to
        # measure, which is a result, not bad input.
        why = (f'the flight ended at {duration:g} s, before settle_s '
               f'({setup.scenario.settle_s:g} s): no after-settle metrics')
        result = build_eval_report(rec, name, duration, setup.scenario.settle_s, setup)
        result.update(max_error_m=None, yaw_max_error_rad=None, notes=[why])
        more = more + [f'note: {why}']
    else:
        result = build_eval_report(rec, name, duration, _settle(settle_s, setup, duration), setup)
    if cuts:
        result['truncated'] = cut_report(cuts)
    return Evaluation(result, rec, notes + more)


def write_evaluation(ev: Evaluation, out: Path) -> None:
    """report.json, timeseries.csv and plots/ in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    report.write_report(ev.report, out / 'report.json')
    report.write_timeseries(ev.recording, out / 'timeseries.csv')
    plots.write_plots(ev.recording, out / 'plots')


# --- command line --------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``quad eval`` arguments."""
    parser.add_argument('bag', help='bag: a rosbag2 folder (MCAP or sqlite3), an .mcap or .db3 '
                                    'file, or ROS 1 .bag file(s) in a folder or alone')
    parser.add_argument('--out', type=Path, required=True, help='output folder (replaced)')
    parser.add_argument('--report', choices=('auto', 'flight', 'trajectory'), default='auto',
                        help=f'flight: the runner\'s report against the controller\'s '
                             f'reference; trajectory: APE/RPE against a ground truth; auto: '
                             f'flight when the reference is {REFERENCE_TOPIC}')
    parser.add_argument('--pose-topic', default=POSE_TOPIC,
                        help='the pose (the estimate): Odometry, PoseStamped, '
                             'PoseWithCovarianceStamped, TransformStamped or a tf topic')
    parser.add_argument('--pose-frames', nargs=2, metavar=('PARENT', 'CHILD'),
                        default=('', ''), help='the transform of a tf or TransformStamped '
                                               'pose topic')
    parser.add_argument('--reference-topic', default=REFERENCE_TOPIC,
                        help='the reference: the controller\'s PoseStamped, or a ground truth '
                             'of any pose type')
    parser.add_argument('--reference-frames', nargs=2, metavar=('PARENT', 'CHILD'),
                        default=('', ''), help='the transform of a tf reference topic')
    parser.add_argument('--reference-file', help='a ground-truth file instead of a topic: '
                                                 'EuRoC, TUM or CSV')
    parser.add_argument('--reference-format', default='auto',
                        choices=('auto', *pose_files.FORMATS[:-1]))
    flight = parser.add_argument_group('flight report')
    flight.add_argument('--scenario', help='the scenario flown: controller, gain check, '
                                           'impulses, settle_s, divergence_m')
    flight.add_argument('--settle', type=float, help='seconds before max errors count')
    metrics = parser.add_argument_group('trajectory report (as evo_ape / evo_rpe)')
    metrics.add_argument('--align', choices=tm.ALIGNMENTS, default='none',
                         help='Umeyama alignment of the estimate onto the reference')
    metrics.add_argument('--max-diff', type=float, default=0.01,
                         help='largest stamp difference of an associated pair, s')
    metrics.add_argument('--offset', type=float, default=0.0,
                         help='added to the estimate\'s stamps before association, s')
    metrics.add_argument('--delta', type=float, default=1.0, help='the RPE delta')
    metrics.add_argument('--delta-unit', choices=tm.DELTA_UNITS, default='frames')
    metrics.add_argument('--all-pairs', action='store_true',
                         help='RPE over every pair delta apart, not consecutive ones')


def _trajectory_mode(args: argparse.Namespace) -> bool:
    if args.report != 'auto':
        return args.report == 'trajectory'
    return bool(args.reference_file) or args.reference_topic != REFERENCE_TOPIC


def main_eval(args: argparse.Namespace) -> int:
    """Run ``quad eval``; 0 on success, 2 on bad input."""
    try:
        lines = (_main_trajectory if _trajectory_mode(args) else _main_flight)(args)
    except (EvalError, ConfigError, TrajectoryEvalError) as exc:
        print(f'quad eval: error: {exc}', file=sys.stderr)
        return BAD_INPUT
    print(lines)
    return 0


def _main_flight(args: argparse.Namespace) -> str:
    if args.reference_file:
        raise EvalError('--reference-file: the flight report is against the controller\'s '
                        'reference topic; use --report trajectory')
    topics = Topics(pose=args.pose_topic, reference=args.reference_topic)
    ev = evaluate_bag(args.bag, args.scenario, args.settle, topics, tuple(args.pose_frames))
    for note in ev.notes:
        print(note, file=sys.stderr)
    report.replace_output(args.out)
    write_evaluation(ev, args.out)
    r = ev.report
    return (f"{r['scenario']} ({r['controller']}, recorded): {len(ev.recording.t)} samples, "
            f"RMSE {_mm(r['rmse_m'])}, max error after settle {_mm(r['max_error_m'])}, "
            f"diverged: {r['diverged']}\nwrote {args.out}/report.json, timeseries.csv and "
            f"plots/")


def _main_trajectory(args: argparse.Namespace) -> str:
    if args.scenario is not None or args.settle is not None:
        raise EvalError('--scenario and --settle are for the flight report, not the '
                        'trajectory report')
    estimate = te.PoseSource(topic=args.pose_topic, frames=tuple(args.pose_frames))
    reference = (te.PoseSource(file=args.reference_file, format=args.reference_format)
                 if args.reference_file else
                 te.PoseSource(topic=args.reference_topic, frames=tuple(args.reference_frames)))
    try:
        settings = tm.Settings(args.max_diff, args.offset, args.align, args.delta,
                               args.delta_unit, args.all_pairs)
    except ValueError as exc:
        raise EvalError(f'--{exc}') from None
    ev = te.evaluate_trajectory(args.bag, estimate, reference, settings)
    for note in ev.notes:
        print(note, file=sys.stderr)
    report.replace_output(args.out)
    te.write_evaluation(ev, args.out)
    return f'{te.headline(ev.report)}\nwrote {args.out}/report.json, trajectory.csv and plots/'


def _mm(value: float | None) -> str:
    return 'n/a' if value is None else f'{value * 1000:.3g} mm'
