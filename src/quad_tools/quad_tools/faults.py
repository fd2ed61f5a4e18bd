"""``./quad faults``: the fault-injection matrix, as PX4's failure injection tests a vehicle.

Each row of ``config/faults.yaml`` injects one fault into the same base flight (a Pelican
hovering in its mission on realistic sensing) and states what must hold; the matrix flies every
row and writes what was observed and a verdict to ``faults.md`` and ``faults.json``.

Headless, a row flies the onboard stack through the headless runner (the same
:class:`~quad_smc.onboard.Onboard` as ``smc_node``), with its mocap carried as the node suite
carries it over UDP: each frame a Vicon datagram (numbered as the simulator's emitter numbers
it) into the bridge's own :class:`~quad_mocap_bridge.vicon_receiver.ViconReceiver` (frame
stamps) and :class:`~quad_mocap_bridge.conditioning.PoseConditioner`, reset when the numbering
re-anchors as the bridge node does (:class:`BridgeLink`). A row's faults are scenario keys
(``sensing.faults``, ``sensing.mocap.dropouts``, ``propulsion_faults``) and, for the stream
itself, a :class:`LinkFault`. With ``--suite`` the rows that involve processes and packets
fly the node suite (:func:`quad_tools.fly.fly`, lockstep): a controller or a recorder killed
mid-flight, and real datagrams sent to the bridge node while the simulator streams its mocap
to it over UDP.

Every row also checks that each motor command was finite and within [0, V_max] and that
nothing crashed.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from quad_core import config, wire
from quad_core.config import ConfigError, spec
from quad_core.scenario import check_references
from quad_core.vicon_stream import NAME_BYTES, encode, object_of
from quad_mocap_bridge.conditioning import ConditionerConfig, PoseConditioner
from quad_mocap_bridge.vicon_receiver import UdpConfig, ViconReceiver
from quad_sim.sensors import TIME_EPS, MocapSample
from quad_smc.flight import MISSION
from quad_tools import evaluate, report
from quad_tools.fly import fly
from quad_tools.metrics import touchdown_speed_m_s
from quad_tools.runner import Recording, prepare, simulate
from quad_tools.scenario import Scenario

#: Where the matrix is written by default.
DEFAULT_OUT = Path('runs/faults')
#: The bridge's body and the genuine sender's address; a refused sender's.
BODY, SENDER, STRANGER = 'quad', '127.0.0.1', '10.0.0.66'
#: A refused sender on loopback (all of 127/8 is this host), for the node suite.
LOCAL_STRANGER = '127.0.0.2'
#: Objects of one Vicon datagram at most (a 1024-byte block of 75-byte items).
MAX_OBJECTS = 13


# --- configuration -------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinkFault:
    """A fault of the Vicon UDP stream on the frames captured in [start_s, start_s +
    duration_s): ``restart``: the frame numbers start again from 0 (Tracker restarted);
    ``garbage``: ``per_frame`` datagrams of random bytes from the genuine sender before each
    frame; ``names``: ``per_frame`` objects of ever new names in each frame (at most 12);
    ``refused``: ``per_frame`` datagrams from a sender not on ``udp.allow``, numbered ahead and
    a metre off (a spoof)."""

    kind: str = spec(choices=('restart', 'garbage', 'names', 'refused'))
    start_s: float = spec(low=0.0, high=1e5, unit='s')
    duration_s: float = spec(low=0.0, low_open=True, high=1e5, unit='s')
    per_frame: int = spec(10, low=1, high=1000)

    def __post_init__(self) -> None:
        if self.kind == 'names' and self.per_frame > MAX_OBJECTS - 1:
            raise ValueError(f'per_frame: a frame holds the body and at most {MAX_OBJECTS - 1} '
                             f'more objects, got {self.per_frame}')

    def active(self, t: float) -> bool:
        return self.start_s - TIME_EPS <= t < self.start_s + self.duration_s - TIME_EPS

    @property
    def bad_until_s(self) -> float:
        """When its last bad datagram is sent: a restart is one instant (the frames after it
        are genuine, numbered anew)."""
        return self.start_s if self.kind == 'restart' else self.start_s + self.duration_s


@dataclass(frozen=True)
class Criteria:
    """What must hold in a row; a criterion left out is not asked. Always asked: every motor
    command finite and within [0, V_max], and no crash."""

    #: The flight holds within this many ``flight.pose_timeout_s`` of the fault's start.
    hold_within_pose_timeouts: float | None = spec(None, low=0.0, low_open=True, high=100.0)
    #: True: it lands and disarms on the ground; False: it never lands.
    lands: bool | None = spec(None)
    #: The true vertical speed at touchdown at most this.
    touchdown_max_m_s: float | None = spec(None, low=0.0, low_open=True, high=100.0,
                                           unit='m/s')
    #: The flight never leaves ``mission``.
    stays_in_mission: bool = spec(False)
    #: The true position within this of what it was told to track, throughout.
    max_error_m: float | None = spec(None, low=0.0, low_open=True, high=1e4, unit='m')
    #: After the last bad frame, a genuine pose reaches the estimator by this genuine frame
    #: (the README's bound through the UDP path: 2 × reacquire_poses − 1 = 5), and every later
    #: one does.
    pose_back_within: int | None = spec(None, low=1, high=1000)
    #: --suite: ``flight.outcome`` starts with this.
    outcome: str | None = spec(None)
    #: --suite: the bag reads back (it is evaluated).
    bag_read: bool = spec(False)
    #: --suite: the bag was repaired first (its recorder died).
    bag_repaired: bool = spec(False)
    #: --suite, over UDP: the bridge relayed every pose the simulator sent.
    every_pose_relayed: bool = spec(False)


@dataclass(frozen=True)
class Row:
    """One fault and what must hold."""

    name: str = spec()
    #: What it injects, in words (faults.md, README).
    injects: str = spec()
    #: Scenario keys laid over the base scenario: ``sensing.faults``,
    #: ``sensing.mocap.dropouts``, ``propulsion_faults``, …
    faults: dict | None = spec(None)
    link: LinkFault | None = spec(None)
    #: --suite only: the node killed mid-flight.
    kill: str | None = spec(None, choices=('quad_smc', 'recorder'))
    #: --suite only: ``link``'s datagrams (garbage, refused) sent over UDP to the bridge node
    #: while the simulator streams its mocap to it, in bursts of ``per_frame`` 10 ms apart on
    #: the wall clock for ``duration_s`` wall seconds from when the simulator is ``start_s``
    #: into the flight (to 10 %).
    udp: bool = spec(False)
    must: Criteria = spec(Criteria())

    def __post_init__(self) -> None:
        if self.udp and (self.link is None or self.link.kind not in ('garbage', 'refused')):
            raise ValueError('udp: needs a link of kind garbage or refused')

    @property
    def suite(self) -> bool:
        """Whether the row flies the node suite (--suite only)."""
        return self.kill is not None or self.udp


@dataclass(frozen=True)
class Matrix:
    """``config/faults.yaml``: the base flight and the rows."""

    #: The base scenario, as a scenario file holds it.
    scenario: dict = spec()
    rows: tuple[Row, ...] = spec()
    #: --suite: the node killed at this fraction of the flight.
    kill_at: float = spec(0.3, low=0.05, high=0.95)

    def __post_init__(self) -> None:
        names = [r.name for r in self.rows]
        if len(set(names)) != len(names):
            raise ValueError(f'rows: names must be unique, got {names}')


def merged(base: Any, over: Any) -> Any:
    """``over`` laid over ``base``: mappings key by key, anything else replaced."""
    if not isinstance(base, dict) or not isinstance(over, dict):
        return copy.deepcopy(over)
    out = dict(base)
    for key, value in over.items():
        out[key] = merged(base[key], value) if key in base else copy.deepcopy(value)
    return out


def scenario_of(matrix: Matrix, row: Row, source: str) -> Scenario:
    """The base scenario with the row's faults, validated (errors name the row)."""
    data = merged(matrix.scenario, row.faults or {})
    scenario = config.parse(Scenario, data, f'{source}: rows: {row.name}')
    check_references(scenario, source)
    return scenario


def load_matrix(path: str | Path | None = None) -> tuple[Matrix, Path]:
    """Load and validate the matrix (default ``config/faults.yaml``), every row's scenario
    included."""
    path = Path(path) if path is not None else config.config_root() / 'faults.yaml'
    matrix = config.load(Matrix, path)
    for row in matrix.rows:
        scenario = scenario_of(matrix, row, str(path))
        if scenario.sensing.mode != 'realistic':
            raise ConfigError(f'{path}: scenario.sensing.mode: the matrix flies the estimator '
                              f'on realistic sensing, got {scenario.sensing.mode!r}')
    return matrix, path


# --- the mocap as the bridge receives it ----------------------------------------------------------

class BridgeLink:
    """Each mocap frame as the simulator sends it over UDP (one datagram, its frame number the
    capture stamp over the frame period) through the bridge's Vicon receiver (``stamp:
    frame``, only ``127.0.0.1`` allowed) and its conditioner, with a :class:`LinkFault`
    injected; the pose the bridge would publish, or None. It notes, per genuine frame, when it
    was captured and whether its pose got through."""

    def __init__(self, scenario: Scenario, fault: LinkFault | None) -> None:
        mocap = scenario.sensing.mocap
        self.period_s, self.latency_s, self.fault = 1.0 / mocap.rate_hz, mocap.latency_s, fault
        bridge = ConditionerConfig()
        self.receiver = ViconReceiver(
            UdpConfig(stamp='frame', frame_period_s=self.period_s, allow=(SENDER,)), {BODY},
            round(bridge.max_future_s * 1e9), bridge.reacquire_poses)
        self.conditioner = PoseConditioner(bridge)
        self.rng = np.random.default_rng(scenario.sensing.seed)
        #: (capture time s, got through) per genuine frame.
        self.frames: list[tuple[float, bool]] = []
        self._renumber: int | None = None
        self._names = 0

    def __call__(self, frame: MocapSample) -> MocapSample | None:
        captured = frame.arrival - self.latency_s
        number = round(frame.stamp / self.period_s)
        objects = [object_of(BODY, frame.position[0], frame.quaternion[0])]
        received = round(frame.arrival * 1e9)
        fault = self.fault if self.fault is not None and self.fault.active(captured) else None
        if fault is not None:
            number, objects = self._inject(fault, number, objects, received)
        pose = self._receive(encode(number & 0xFFFFFFFF, objects), SENDER, received)
        self.frames.append((captured, pose is not None))
        if pose is None:
            return None
        return MocapSample(pose.stamp, frame.arrival, pose.position[None],
                           pose.quaternion[None], np.ones(1, bool))

    def _inject(self, fault: LinkFault, number: int, objects: list, received: int
                ) -> tuple[int, list]:
        """The frame number and objects of a genuine frame under the fault; the datagrams it
        sends before it."""
        if fault.kind == 'restart':
            if self._renumber is None:
                self._renumber = number
            return number - self._renumber, objects
        if fault.kind == 'names':
            extra = [object_of(f'n{self._names + i}'[:NAME_BYTES], self.rng.normal(size=3),
                               np.array([1.0, 0.0, 0.0, 0.0])) for i in range(fault.per_frame)]
            self._names += fault.per_frame
            return number, objects + extra
        for _ in range(fault.per_frame):
            if fault.kind == 'garbage':
                size = int(self.rng.choice([256, 512, 1024, int(self.rng.integers(0, 1100))]))
                self._receive(self.rng.bytes(size), SENDER, received)
            else:  # refused: a spoof, a metre off and numbered ahead, from a stranger
                spoof = object_of(BODY, np.array(objects[0].translation_mm) * 1e-3 + 1.0,
                                  np.array([1.0, 0.0, 0.0, 0.0]))
                self._receive(encode(number + 1000, [spoof]), STRANGER, received)
        return number, objects

    def _receive(self, datagram: bytes, source: str, received_ns: int):
        """One datagram through the receiver and the conditioner, as the bridge node handles
        it (``UdpInput.handle``, ``on_sample``): the body's accepted pose, or None."""
        got = self.receiver.receive(datagram, source, received_ns)
        if got.reanchored:
            self.conditioner.reset()
        pose = None
        for body, position, quaternion in got.poses:
            if body == BODY:
                stamp = (received_ns if got.stamp_ns is None else got.stamp_ns) * 1e-9
                pose = self.conditioner.condition(stamp, position, quaternion,
                                                  received_ns * 1e-9)
        return pose

    def counters(self) -> dict[str, int]:
        """The receiver's and the conditioner's counters (nonzero ones)."""
        both = {**self.receiver.as_dict(), **self.conditioner.counters.as_dict()}
        return {k: v for k, v in both.items() if v}


# --- judging a flight -----------------------------------------------------------------------------

@dataclass
class Check:
    """One criterion of a row: what must hold, what was seen, and whether it held."""

    must: str
    observed: str
    ok: bool


@dataclass
class Result:
    """One row of the matrix as flown."""

    name: str
    injects: str
    checks: list[Check]
    #: Measured values, for faults.json.
    measured: dict[str, Any]
    wall_s: float

    @property
    def passed(self) -> bool:
        return all(c.ok for c in self.checks)

    def as_dict(self) -> dict[str, Any]:
        return {'name': self.name, 'injects': self.injects,
                'verdict': 'pass' if self.passed else 'fail',
                'checks': [dataclasses.asdict(c) for c in self.checks],
                'measured': self.measured, 'wall_s': round(self.wall_s, 2)}


def fault_window(scenario: Scenario, link: LinkFault | None) -> tuple[float, float]:
    """When the row's faults start and when the last ends, s (inf: never)."""
    spans = [(f.start_s, f.start_s + f.duration_s) for f in scenario.sensing.faults]
    spans += [(d.start_s, d.start_s + d.duration_s) for d in scenario.sensing.mocap.dropouts]
    spans += [(f.t_s, math.inf) for f in scenario.propulsion_faults]
    if link is not None:
        spans.append((link.start_s, link.bad_until_s))
    if not spans:
        return 0.0, 0.0
    return min(s for s, _ in spans), max(e for _, e in spans)


def pose_back(frames: list[tuple[float, bool]], end_s: float) -> tuple[int | None, bool]:
    """(the genuine frame after ``end_s`` whose pose got through first, 1-based, or None;
    whether every later one did)."""
    after = [ok for t, ok in frames if t >= end_s - TIME_EPS]
    if True not in after:
        return None, False
    first = after.index(True)
    return first + 1, all(after[first:])


def command_check(rec: Recording, voltage_max_v: float) -> Check:
    """Every motor command finite and within [0, V_max] (before the first there is none)."""
    v = rec.voltage
    commanded = ~np.isnan(v).all(axis=1)
    seen = v[commanded]
    ok = bool(np.isfinite(seen).all() and (seen >= 0.0).all() and (seen <= voltage_max_v).all())
    observed = (f'{len(seen)} commands in [{seen.min():.2f}, {seen.max():.2f}] V'
                if np.isfinite(seen).all() and len(seen) else
                f'{int((~np.isfinite(seen)).any(axis=1).sum())} non-finite commands')
    return Check(f'commands finite, in [0, {voltage_max_v:g}] V', observed, ok)


def judge(must: Criteria, rec: Recording, link: BridgeLink, window: tuple[float, float],
          pose_timeout_s: float) -> tuple[list[Check], dict[str, Any]]:
    """Each asked criterion against the flight."""
    checks: list[Check] = []
    start, end = window
    holds = [e.t - start for e in rec.events if e.after == 'hold' and e.t >= start - TIME_EPS]
    landing = [e for e in rec.events if e.after == 'land']
    landed = [e for e in rec.events if e.reason == 'landed']
    touchdown = touchdown_speed_m_s(rec.position[:, 2], rec.velocity[:, 2])
    back, kept = pose_back(link.frames, end)
    error = float(np.nanmax(rec.error))
    measured = {'fault_start_s': start, 'fault_end_s': end, 'hold_after_s': holds[0] if holds
                else None, 'land_at_s': landing[0].t if landing else None,
                'landed_at_s': landed[0].t if landed else None,
                'touchdown_speed_m_s': touchdown, 'max_error_m': error,
                'pose_back_frame': back, 'pose_kept': kept,
                'transitions': [f'{e.before} -> {e.after} at {e.t:.3f} s ({e.reason})'
                                for e in rec.events],
                'bridge': link.counters(), 'estimator_rejected': {
                    k: v for k, v in rec.sensing.get('rejected', {}).items() if v}}
    if must.hold_within_pose_timeouts is not None:
        bound = must.hold_within_pose_timeouts * pose_timeout_s
        checks.append(Check(f'hold within {bound:g} s', 'no hold' if not holds else
                            f'hold after {holds[0]:.3f} s', bool(holds) and holds[0] <= bound))
    if must.lands is True:
        checks.append(Check('lands and disarms', 'landed at ' + (
            f'{landed[0].t:.2f} s' if landed else 'no time: never') +
            (f' (land at {landing[0].t:.2f} s)' if landing else ''), bool(landed)))
    if must.lands is False:
        checks.append(Check('never lands', f'land at {landing[0].t:.2f} s' if landing else
                            'did not land', not landing))
    if must.touchdown_max_m_s is not None:
        checks.append(Check(f'touchdown ≤ {must.touchdown_max_m_s:g} m/s',
                            'no touchdown' if touchdown is None else
                            f'touchdown {touchdown:.2f} m/s',
                            touchdown is not None and touchdown <= must.touchdown_max_m_s))
    if must.stays_in_mission:
        left = [e for e in rec.events if e.before == 'mission']
        checks.append(Check('stays in mission', 'in mission throughout' if not left else
                            f'{left[0].after} at {left[0].t:.3f} s ({left[0].reason})',
                            not left and bool((rec.flight_state == MISSION).all())))
    if must.max_error_m is not None:
        checks.append(Check(f'error ≤ {must.max_error_m:g} m', f'max error {error:.3f} m',
                            error <= must.max_error_m))
    if must.pose_back_within is not None:
        observed = 'no genuine pose after the fault' if back is None else \
            f'pose back at genuine frame {back}' + ('' if kept else ', then lost again')
        checks.append(Check(f'genuine pose back by frame {must.pose_back_within}', observed,
                            back is not None and back <= must.pose_back_within and kept))
    return checks, measured


def fly_row(matrix: Matrix, row: Row, source: str) -> Result:
    """One headless row."""
    start = time.monotonic()
    scenario = scenario_of(matrix, row, source)
    setup = prepare(scenario)
    link = BridgeLink(scenario, row.link)
    try:
        _, rec = simulate(setup, [scenario.true_params.apply(setup.nominal)], record=True,
                          link=link)
    except Exception as exc:  # a crash is a verdict, not the end of the matrix
        crash = Check('no crash', f'{type(exc).__name__}: {exc}', False)
        return Result(row.name, row.injects, [crash], {}, time.monotonic() - start)
    checks, measured = judge(row.must, rec, link, fault_window(scenario, row.link),
                             scenario.flight.pose_timeout_s)
    checks.insert(0, command_check(rec, setup.nominal.propulsion.voltage_max_v))
    return Result(row.name, row.injects, checks, measured, time.monotonic() - start)


# --- the node suite (--suite) ---------------------------------------------------------------------

def _when_flown(out: Path, fraction: float, done: threading.Event) -> bool:
    """Wait until the simulator of the flight in ``out`` has logged ``fraction`` of it (to
    10 %); False if the flight ended first."""
    log, mark = out / 'logs' / 'quad_sim.log', f'progress: {round(fraction * 10) * 10} %'
    while not done.is_set():
        if log.exists() and mark in log.read_text(errors='replace'):
            return True
        done.wait(0.05)
    return False


def _kill(out: Path, node: str, fraction: float, done: threading.Event) -> None:
    """SIGKILL ``node`` of the flight in ``out`` at ``fraction`` of it (the node found by its
    params file, which names this flight's folder)."""
    if _when_flown(out, fraction, done):
        for pid in _pids_with(f'{out.absolute()}/params/{node}.yaml'):
            os.kill(pid, signal.SIGKILL)


def _flood(out: Path, fault: LinkFault, port: int, duration_s: float, done: threading.Event,
           sent: list[int]) -> None:
    """Send ``fault``'s datagrams to the bridge on ``port`` (see :attr:`Row.udp`), counting
    them in ``sent``."""
    if not _when_flown(out, fault.start_s / duration_s, done):
        return
    rng = np.random.default_rng(0)
    spoof = encode(2**31, [object_of(BODY, np.ones(3), np.array([1.0, 0.0, 0.0, 0.0]))])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((SENDER if fault.kind == 'garbage' else LOCAL_STRANGER, 0))
        end = time.monotonic() + fault.duration_s
        while time.monotonic() < end and not done.is_set():
            for _ in range(fault.per_frame):
                sock.sendto(rng.bytes(int(rng.integers(0, 1100))) if fault.kind == 'garbage'
                            else spoof, (SENDER, port))
                sent[0] += 1
            done.wait(0.01)


def _pids_with(argument: str) -> list[int]:
    """The processes whose command line holds ``argument``."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            args = (entry / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if any(argument.encode() in a for a in args):
            found.append(int(entry.name))
    return found


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((SENDER, 0))
        return sock.getsockname()[1]


def fly_suite_row(matrix: Matrix, row: Row, source: str, out: Path) -> Result:
    """One row through the node suite (lockstep), its bag evaluated as ``./quad fly`` does:
    the base flight with ``row.kill`` killed mid-flight, or over UDP with ``row.link``'s
    datagrams sent to the bridge."""
    start = time.monotonic()
    data = merged(matrix.scenario, row.faults or {})
    port = free_port() if row.udp else 0
    if row.udp:
        data = merged(data, {'nodes': {'quad_sim': {'mocap_udp_port': port}}})
    scenario = config.parse(Scenario, data, f'{source}: rows: {row.name}')
    folder = out / 'suite' / row.name.replace(' ', '_')
    folder.mkdir(parents=True)
    path = folder / 'scenario.yaml'
    path.write_text(yaml.safe_dump(data))
    done, sent = threading.Event(), [0]
    job = (_kill, (folder, row.kill, matrix.kill_at, done)) if row.kill else \
        (_flood, (folder, row.link, port, scenario.duration_s, done, sent))
    worker = threading.Thread(target=job[0], args=job[1], daemon=True)
    worker.start()
    try:
        flight = fly(scenario, path, folder)
    finally:
        done.set()
        worker.join()
    checks = _judge_flight(row.must, flight, folder, path, scenario)
    if row.udp:
        checks.insert(1, Check('datagrams sent', f'{sent[0]} sent', sent[0] > 0))
    others = {n: c for n, c in flight.exit_codes.items() if n != row.kill}
    checks.append(Check('the other nodes stop cleanly', f'exit codes {others}',
                        all(c == 0 or (n == 'quad_sim' and c == 3) for n, c in others.items())))
    measured = {'outcome': flight.outcome, 'exit_codes': flight.exit_codes,
                'bag_repair': flight.bag_repair, 'bridge_log': _bridge_counts(folder)}
    return Result(row.name, row.injects, checks, measured, time.monotonic() - start)


def _judge_flight(must: Criteria, flight: Any, folder: Path, path: Path,
                  scenario: Scenario) -> list[Check]:
    """The asked criteria a node-suite flight can be judged on, from its outcome and bag."""
    checks: list[Check] = []
    if must.outcome is not None:
        checks.append(Check(f'outcome: {must.outcome}', flight.outcome,
                            flight.outcome.startswith(must.outcome)))
    try:
        ev = evaluate.evaluate_bag(folder / 'bag', str(path))
    except evaluate.EvalError as exc:
        ev, read = None, f'bag unreadable: {exc}'
    else:
        read = f'bag read: {len(ev.recording.t)} control steps'
        checks.insert(0, command_check(ev.recording,
                                       prepare(scenario).nominal.propulsion.voltage_max_v))
    if must.bag_repaired:
        kept = next((ln.split(' (log time')[0] for ln in flight.bag_repair or () if 'kept' in ln),
                    'not repaired')
        checks.append(Check('bag repaired', kept, bool(flight.bag_repair)))
    if must.bag_read:
        checks.append(Check('bag read', read, ev is not None))
    if must.max_error_m is not None:
        error = float(np.nanmax(ev.recording.error)) if ev is not None else math.inf
        checks.append(Check(f'error ≤ {must.max_error_m:g} m', f'max error {error:.3f} m',
                            error <= must.max_error_m))
    if must.every_pose_relayed:
        logs = folder / 'logs'
        sent = _lines(logs / 'quad_sim.log', 'udp: ')
        sent_n = int(sent[-1].split('udp: ', 1)[1].split()[0]) if sent else None
        told = _lines(logs / 'quad_mocap_bridge.log', 'sent: {')
        relayed = json.loads(told[-1].split('sent: ', 1)[1].split('; numba')[0]).get(
            wire.mocap_topic(BODY)) if told else None
        checks.append(Check('every genuine pose relayed', f'{relayed} of {sent_n} relayed',
                            sent_n is not None and relayed == sent_n))
    return checks


def _lines(log: Path, having: str) -> list[str]:
    """A node's log lines that have ``having``."""
    text = log.read_text(errors='replace') if log.exists() else ''
    return [ln for ln in text.splitlines() if having in ln]


def _bridge_counts(folder: Path) -> str:
    """The bridge's last 'udp: dropped' warning (its counters), if any."""
    lines = _lines(folder / 'logs' / 'quad_mocap_bridge.log', 'udp: dropped')
    return lines[-1].split(']: ', 1)[-1] if lines else ''


# --- the matrix -----------------------------------------------------------------------------------

def run_matrix(matrix: Matrix, source: str, out: Path, suite: bool = False,
               progress: Callable[[str], None] | None = None) -> list[Result]:
    """Fly every headless row (with ``suite``, the node-suite rows too), in order."""
    rows = [r for r in matrix.rows if suite or not r.suite]
    results = []
    for i, row in enumerate(rows, 1):
        result = fly_suite_row(matrix, row, source, out) if row.suite else \
            fly_row(matrix, row, source)
        results.append(result)
        if progress is not None:
            progress(f'[{i}/{len(rows)}] {row.name}: {"pass" if result.passed else "FAIL"} '
                     f'({result.wall_s:.1f} s)')
    return results


def markdown(results: list[Result]) -> str:
    """The matrix as a Markdown table: fault, what must hold, observed, verdict."""
    lines = ['| fault | injects | must hold | observed | verdict |', '|---|---|---|---|---|']
    for r in results:
        must = '; '.join(c.must for c in r.checks)
        seen = '; '.join(c.observed for c in r.checks)
        lines.append(f"| {r.name} | {r.injects} | {must} | {seen} | "
                     f"{'pass' if r.passed else '**fail**'} |")
    passed = sum(r.passed for r in results)
    return '\n'.join(lines) + f'\n\n{passed} of {len(results)} rows pass.\n'


def write(results: list[Result], out: Path, source: str) -> None:
    (out / 'faults.md').write_text(f'# Fault matrix ({source})\n\n' + markdown(results))
    report.write_report({'matrix': source, 'passed': sum(r.passed for r in results),
                         'rows': [r.as_dict() for r in results]}, out / 'faults.json')


def main_faults(out: Path, suite: bool, matrix_path: str | None = None) -> int:
    """``./quad faults``: 0 when every row passes, 1 when one fails, 2 on bad input."""
    try:
        matrix, path = load_matrix(matrix_path)
        report.replace_output(out, 'faults.json')
    except ConfigError as exc:
        print(f'quad faults: error: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
    results = run_matrix(matrix, str(path), out, suite,
                         lambda line: print(line, file=sys.stderr, flush=True))
    write(results, out, str(path))
    print(markdown(results))
    print(f'wrote {out}/faults.md and faults.json')
    return 0 if all(r.passed for r in results) else 1
