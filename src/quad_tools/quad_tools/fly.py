"""``./quad fly``: the node suite as separate processes, recorded to a bag, then evaluated.

The nodes are started from the scenario's wiring (:mod:`quad_tools.wiring`) with their
installed executables, as ``ros2 run`` would start them, each with a params file and a log in
the output folder. The run ends when the simulator exits (its duration, or a lost controller),
or on Ctrl-C; every node is then stopped with SIGINT, so the recorder closes its bag.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import yaml
from ament_index_python.packages import get_package_prefix

from quad_tools.scenario import Scenario
from quad_tools.wiring import NodeSpec, nodes, params_file

#: Seconds a node gets to exit after SIGINT before it is killed.
STOP_TIMEOUT_S = 10.0
#: Seconds the recorder gets to take the last messages before it is stopped.
DRAIN_S = 0.5
SIM_EXIT = {0: 'completed', 2: 'bad input', 3: 'controller lost', 4: 'suite not ready'}


@dataclass
class Flight:
    """How a flight ended."""

    outcome: str
    exit_codes: dict[str, int | None]
    wall_s: float
    #: Simulated over wall seconds while stepping, as the simulator measured it.
    realtime_factor: float | None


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


def start_node(spec: NodeSpec, out: Path, env: dict[str, str]) -> subprocess.Popen:
    """Start one node with its params file ``out/params`` and its log in ``out/logs``."""
    for folder in ('params', 'logs'):
        (out / folder).mkdir(parents=True, exist_ok=True)
    params = out / 'params' / f'{spec.name}.yaml'
    params.write_text(yaml.safe_dump(params_file(spec), sort_keys=False))
    log = open(out / 'logs' / f'{spec.name}.log', 'w')  # noqa: SIM115 (closed with the process)
    return subprocess.Popen([*executable(spec), '--ros-args', '--params-file', str(params)],
                            stdout=log, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)


def stop_nodes(procs: dict[str, subprocess.Popen]) -> dict[str, int | None]:
    """SIGINT in reverse start order, the recorder last, after the last messages drained."""
    for name, p in reversed(procs.items()):
        if name == 'recorder':
            time.sleep(DRAIN_S)
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
        try:
            p.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    return {name: p.returncode for name, p in procs.items()}


def fly(scenario: Scenario, scenario_file: Path, out: Path,
        progress: Callable[[float], None] | None = None, lockstep: bool = True) -> Flight:
    """Run the suite until the simulator exits; the bag is ``out/bag``."""
    env = node_env()
    procs: dict[str, subprocess.Popen] = {}
    start, outcome = time.monotonic(), 'interrupted'
    try:
        for spec in nodes(scenario, scenario_file, out / 'bag', lockstep):
            procs[spec.name] = start_node(spec, out, env)
        outcome = _watch(procs, out / 'logs' / 'quad_sim.log', progress)
    except KeyboardInterrupt:
        print('interrupted: stopping the nodes', file=sys.stderr)
    finally:
        codes = stop_nodes(procs)
    return Flight(outcome, codes, time.monotonic() - start,
                  _logged_factor(out / 'logs' / 'quad_sim.log'))


def _watch(procs: dict[str, subprocess.Popen], sim_log: Path,
           progress: Callable[[float], None] | None) -> str:
    """Wait for the simulator to end the run; report its progress lines."""
    while (code := procs['quad_sim'].poll()) is None:
        if progress is not None:
            progress(_sim_progress(sim_log))
        time.sleep(0.25)
    return SIM_EXIT.get(code, f'simulator exited with {code}')


def _sim_progress(log: Path) -> float:
    """The simulator's last 'progress: N %' line, as a fraction."""
    lines = [ln for ln in log.read_text(errors='replace').splitlines() if 'progress: ' in ln]
    return int(lines[-1].split('progress: ')[1].split(' %')[0]) / 100 if lines else 0.0


def _logged_factor(log: Path) -> float | None:
    """The simulator's closing 'realtime_factor: X' figure, if it got that far."""
    lines = [ln for ln in log.read_text(errors='replace').splitlines()
             if 'realtime_factor: ' in ln]
    return float(lines[-1].split('realtime_factor: ')[1].rstrip(')')) if lines else None
