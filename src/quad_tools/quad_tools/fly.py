"""``./quad fly``: the node suite as separate processes, recorded to a bag, then evaluated.

The nodes are started from the scenario's wiring (:mod:`quad_tools.wiring`) with their
installed executables, as ``ros2 run`` would start them, each with a params file and a log in
the output folder. The recorder, the bridge and the controller start first; once each says it
is loaded (``loaded in``; loading their numba kernels may take minutes on a cold cache), the
simulator starts, and its first step waits until the suite is ready (each publisher matched,
every node ready). The run ends when the simulator exits (its duration, a lost controller, or a
suite that never got ready), when the recorder or the bridge dies, or on SIGINT, SIGTERM or
SIGHUP; every node is then stopped with SIGINT, the recorder last, so it closes its bag with
every message its publishers sent. A bag whose recorder died is repaired before it is read.
"""

from __future__ import annotations

import ctypes
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from ament_index_python.packages import get_package_prefix

from quad_smc.smc_node import FAILSAFES
from quad_tools.bag import repair
from quad_tools.scenario import Scenario
from quad_tools.wiring import NodeSpec, nodes, params_file

#: Seconds a node gets to exit after SIGINT (it waits up to 5 s for its last messages to be
#: acknowledged) before it is killed.
STOP_TIMEOUT_S = 15.0
#: Seconds a node may take to load: its numba kernels come from the cache ./quad setup fills,
#: but compiling them on a cold cache takes minutes on a small machine.
LOAD_TIMEOUT_S = 900.0
#: How often the suite's processes and logs are looked at.
POLL_S = 0.1
SIM_EXIT = {0: 'completed', 2: 'bad input', 3: 'controller lost', 4: 'suite not ready'}
#: Signals that stop a flight (and every node of it) as Ctrl-C does.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: A transition as the controller logs it.
TRANSITION = re.compile(r'flight state: (\w+) -> (\w+) at t = ([-\d.]+) s \((.+)\)')


@dataclass
class Flight:
    """How a flight ended."""

    outcome: str
    exit_codes: dict[str, int | None]
    wall_s: float
    #: Simulated over wall seconds while stepping, as the simulator measured it.
    realtime_factor: float | None
    #: The failsafe transitions: t_s, from, to, reason.
    failsafes: list[dict] = field(default_factory=list)
    #: What was done to the bag, when its recorder died.
    bag_repair: list[str] | None = None


class NotReadyError(Exception):
    """A node that never got loaded, and why."""


def executable(spec: NodeSpec) -> list[str]:
    """The installed console script, ``<prefix>/lib/<pkg>/<exe>``, as ``ros2 run`` finds it."""
    return [str(Path(get_package_prefix(spec.package)) / 'lib' / spec.package / spec.executable)]


#: The ROS domains a run picks its own from, as ROS 2 advises: from 102 on, DDS ports fall in
#: Linux's ephemeral range, where a socket another program was given can take the port a
#: participant needs.
DOMAINS = range(1, 102)


def node_env() -> dict[str, str]:
    """The environment of the suite's processes: this one's, on a domain of its own (unless
    set) with discovery kept on this machine."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(DOMAINS[os.getpid() % len(DOMAINS)]))
    return env


_PRCTL = ctypes.CDLL(None, use_errno=True).prctl  # looked up here, not in the forked child
PR_SET_PDEATHSIG = 1


def _stop_with_parent() -> None:
    """In the child: SIGINT when the parent dies, even by SIGKILL, so no node outlives
    ``./quad fly``."""
    _PRCTL(PR_SET_PDEATHSIG, signal.SIGINT)


def start_node(spec: NodeSpec, out: Path, env: dict[str, str]) -> subprocess.Popen:
    """Start one node with its params file ``out/params`` and its log in ``out/logs``."""
    for folder in ('params', 'logs'):
        (out / folder).mkdir(parents=True, exist_ok=True)
    params = out / 'params' / f'{spec.name}.yaml'
    params.write_text(yaml.safe_dump(params_file(spec), sort_keys=False))
    log = open(out / 'logs' / f'{spec.name}.log', 'w')  # noqa: SIM115 (closed with the process)
    return subprocess.Popen([*executable(spec), '--ros-args', '--params-file', str(params)],
                            stdout=log, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True, preexec_fn=_stop_with_parent)


def _interrupt(procs: dict[str, subprocess.Popen]) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)


def _wait(procs: dict[str, subprocess.Popen]) -> None:
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for p in procs.values():
        try:
            p.wait(max(deadline - time.monotonic(), 0.0))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def stop_nodes(procs: dict[str, subprocess.Popen]) -> dict[str, int | None]:
    """SIGINT to every node but the recorder; once they are gone (each waits until its last
    messages are acknowledged), to the recorder, which then closes its bag."""
    others = {name: p for name, p in procs.items() if name != 'recorder'}
    rest = {name: p for name, p in procs.items() if name == 'recorder'}
    for group in (others, rest):
        _interrupt(group)
        _wait(group)
    return {name: p.returncode for name, p in procs.items()}


@contextmanager
def _stopped_by_signals() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise KeyboardInterrupt once (a second one while the nodes
    are being stopped is ignored, so none is left running)."""
    raised = [False]

    def handle(signum: int, frame: object) -> None:
        if not raised[0]:
            raised[0] = True
            raise KeyboardInterrupt
    previous = {sig: signal.signal(sig, handle) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def fly(scenario: Scenario, scenario_file: Path, out: Path,
        progress: Callable[[float], None] | None = None, lockstep: bool = True) -> Flight:
    """Run the suite until the simulator exits; the bag is ``out/bag``. A scenario that records
    a topic no node publishes is refused (ConfigError) before anything starts."""
    *first, sim = nodes(scenario, scenario_file, out / 'bag', lockstep)
    env = node_env()
    procs: dict[str, subprocess.Popen] = {}
    start, outcome = time.monotonic(), 'interrupted'
    logs = out / 'logs'
    with _stopped_by_signals():
        try:
            for spec in first:
                procs[spec.name] = start_node(spec, out, env)
            _wait_loaded(procs, logs)
            procs[sim.name] = start_node(sim, out, env)
            outcome = _watch(procs, logs, progress)
        except NotReadyError as exc:
            outcome = f'suite not ready: {exc}'
        except KeyboardInterrupt:
            print('interrupted: stopping the nodes', file=sys.stderr)
        finally:
            codes = stop_nodes(procs)
    flight = Flight(outcome, codes, time.monotonic() - start,
                    _logged_factor(logs / 'quad_sim.log'), _failsafes(logs / 'quad_smc.log'))
    if flight.failsafes and outcome == 'completed':
        flight.outcome = 'failsafe: ' + ', then '.join(
            f"{f['to']} at t = {f['t_s']:.3f} s ({f['reason']})" for f in flight.failsafes)
    if codes.get('recorder') != 0 and (out / 'bag').exists():
        flight.bag_repair = repair(out / 'bag').lines()
    return flight


def _wait_loaded(procs: dict[str, subprocess.Popen], logs: Path) -> None:
    """Until each node says it is loaded; NotReadyError naming one that exits or never loads."""
    deadline, waiting = time.monotonic() + LOAD_TIMEOUT_S, dict(procs)
    told = time.monotonic()
    while waiting:
        for name, p in list(waiting.items()):
            text = _read(logs / f'{name}.log')
            if 'loaded in ' in text:
                del waiting[name]
            elif p.poll() is not None:
                raise NotReadyError(f'{name} exited with {_how(p.returncode)} while loading: '
                               f'{_last_line(text)}')
        if waiting and time.monotonic() > deadline:
            name = next(iter(waiting))
            raise NotReadyError(f'{name} not loaded within {LOAD_TIMEOUT_S:g} s: '
                           f'{_last_line(_read(logs / f"{name}.log"))}')
        if waiting and time.monotonic() - told > 30.0:
            told = time.monotonic()
            print(f"waiting for {', '.join(waiting)} to load (a cold numba cache compiles for "
                  f"minutes; ./quad setup fills it)", file=sys.stderr, flush=True)
        time.sleep(POLL_S)


def _watch(procs: dict[str, subprocess.Popen], logs: Path,
           progress: Callable[[float], None] | None) -> str:
    """Wait for the simulator to end the run, reporting its progress; a dead recorder or
    bridge ends it too (the simulator itself reports a lost controller)."""
    sim = procs['quad_sim']
    while (code := sim.poll()) is None:
        for name in ('recorder', 'quad_mocap_bridge'):
            if procs[name].poll() is not None:
                return f'{name} lost ({_how(procs[name].returncode)}) at ' \
                    f'{_sim_progress(logs / "quad_sim.log"):.0%} of the flight'
        if progress is not None:
            progress(_sim_progress(logs / 'quad_sim.log'))
        time.sleep(POLL_S)
    outcome = SIM_EXIT.get(code, f'simulator exited with {_how(code)}')
    if code == 4:
        errors = [ln for ln in _read(logs / 'quad_sim.log').splitlines() if 'not ready' in ln]
        outcome += ': ' + (errors[-1].split(']: ', 1)[-1] if errors else 'see quad_sim.log')
    return outcome


def _how(code: int | None) -> str:
    if code is not None and code < 0:
        return f'killed by {signal.Signals(-code).name}'
    return f'exit code {code}'


def _read(log: Path) -> str:
    return log.read_text(errors='replace') if log.exists() else ''


def _last_line(text: str) -> str:
    lines = text.strip().splitlines()
    return lines[-1] if lines else '(nothing logged)'


def _sim_progress(log: Path) -> float:
    """The simulator's last 'progress: N %' line, as a fraction."""
    lines = [ln for ln in _read(log).splitlines() if 'progress: ' in ln]
    return int(lines[-1].split('progress: ')[1].split(' %')[0]) / 100 if lines else 0.0


def _logged_factor(log: Path) -> float | None:
    """The simulator's closing 'realtime_factor: X' figure, if it got that far."""
    lines = [ln for ln in _read(log).splitlines() if 'realtime_factor: ' in ln]
    return float(lines[-1].split('realtime_factor: ')[1].rstrip(')')) if lines else None


def _failsafes(log: Path) -> list[dict]:
    """The controller's failsafe transitions, from its log."""
    found = [TRANSITION.search(ln) for ln in _read(log).splitlines()]
    return [{'t_s': float(t), 'from': old, 'to': new, 'reason': reason}
            for old, new, t, reason in (f.groups() for f in found if f)
            if reason in FAILSAFES]
