"""Scenarios (``config/scenarios/*.yaml``): the simulator's and the controller's sections, and
the runner's (settle time, start state, divergence limit)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from quad_core import config
from quad_core.config import spec
from quad_core.scenario import check_references
from quad_sim.scenario import SimScenario
from quad_smc.scenario import SmcScenario

#: What a flight records by default: enough for ``./quad eval`` and ``./quad replay``.
DEFAULT_TOPICS = (
    '/quad_sim/ground_truth', '/quad_sim/imu', '/vrpn_mocap/quad/pose',
    '/quad_smc/motor_command', '/quad_smc/reference', '/quad_smc/wrench',
    '/quad_smc/attitude_setpoint', '/quad_smc/sliding_surfaces', '/quad_smc/estimate',
    '/quad_smc/flight_state',
)
NODE_NAMES = ('recorder', 'quad_mocap_bridge', 'quad_smc', 'quad_sim')
#: Bytes a fully recorded flight holds per control step at its peak: the recording (its command
#: records hold every stage's output) and the reference sampled for the whole run, and the table
#: timeseries.csv is written from; measured 799 (tracemalloc,
#: tests/test_cli.py::test_the_memory_estimate_covers_a_recorded_run).
BYTES_PER_STEP = 840


@dataclass(frozen=True)
class PaperFigures:
    """What the paper reports for an experiment, carried into report.json beside the measured."""

    #: Where in the paper, e.g. 'Section 4, Fig. 11'.
    source: str = spec()
    #: Peak 3D error after the disturbance, m.
    peak_error_m: float | None = spec(None, low=0.0, unit='m')
    #: Time from the disturbance until back in the recovery band, s.
    recovery_s: float | None = spec(None, low=0.0, unit='s')


@dataclass(frozen=True, kw_only=True)
class Scenario(SimScenario, SmcScenario):
    """One experiment: the simulator's and the controller's sections, and the runner's own."""

    #: max_error_m and yaw_max_error_rad count from here on.
    settle_s: float = spec(0.0, low=0.0, unit='s')
    #: Start hovering on the reference at t = 0; otherwise at rest at start_position.
    start_on_reference: bool = spec(True)
    start_position: tuple[float, ...] = spec((0.0, 0.0, 0.0), low=-1e4, high=1e4, length=3,
                                             unit='m')
    #: A 3D error above this (or a non-finite state) counts as diverged.
    divergence_m: float = spec(1.0, low=0.0, low_open=True, unit='m')
    #: ``./quad fly``: the topics the recorder writes to the bag.
    record: tuple[str, ...] = spec(DEFAULT_TOPICS)
    #: ``./quad fly``: extra parameters per node, by node name (each node validates its own).
    nodes: dict[str, dict] | None = spec(None)
    #: The paper's figures for this experiment, for the report.
    paper: PaperFigures | None = spec(None)

    def __post_init__(self) -> None:
        substeps = round(1.0 / self.control_rate_hz / self.plant_step_s)
        if substeps < 1 or abs(substeps * self.plant_step_s * self.control_rate_hz - 1) > 1e-9:
            raise ValueError(f'plant_step_s: must divide the control period '
                             f'1/{self.control_rate_hz:g} Hz into whole steps, '
                             f'got {self.plant_step_s:g} s')
        if self.sensing.mode == 'realistic':
            self._check_sensing()
        unknown = sorted(set(self.nodes or {}) - set(NODE_NAMES))
        if unknown:
            raise ValueError(f"nodes.{unknown[0]}: unknown node (allowed: {', '.join(NODE_NAMES)})")
        if self.settle_s >= self.duration_s:
            raise ValueError(f'settle_s: must be below duration_s ({self.duration_s:g} s), '
                             f'got {self.settle_s:g}')

    def _check_sensing(self) -> None:
        for name, rate in (('imu', self.sensing.imu.rate_hz),
                           ('mocap', self.sensing.mocap.rate_hz)):
            if rate > self.control_rate_hz * (1 + 1e-9):
                raise ValueError(f'sensing.{name}.rate_hz: must be at most control_rate_hz '
                                 f'({self.control_rate_hz:g} Hz), got {rate:g}')
        window = self.estimator.history_length / self.sensing.imu.rate_hz
        if window <= self.sensing.mocap.latency_s:
            raise ValueError(f'estimator.history_length: {self.estimator.history_length} IMU '
                             f'samples ({window:g} s) must span the mocap latency '
                             f'{self.sensing.mocap.latency_s:g} s')


def load_scenario(name_or_path: str | Path) -> tuple[Scenario, Path]:
    """Load ``config/scenarios/<name>.yaml`` or a path; returns the scenario and its file.
    An airframe or controller it names must exist."""
    path = config.resolve(str(name_or_path), 'scenarios')
    scenario = config.load(Scenario, path)
    check_references(scenario, path)
    return scenario, path


def recording_bytes(scenario: Scenario) -> int:
    """The memory a fully recorded flight of the scenario needs, bytes."""
    return round(scenario.duration_s * scenario.control_rate_hz) * BYTES_PER_STEP


def available_bytes() -> int:
    """Memory available to a new allocation now (Linux ``MemAvailable``), bytes."""
    try:
        with open('/proc/meminfo') as f:
            for line in f:
                if line.startswith('MemAvailable:'):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf('SC_AVPHYS_PAGES') * os.sysconf('SC_PAGE_SIZE')


def check_memory(scenario: Scenario, path: Path) -> None:
    """Refuse, up front, a duration whose full recording would not fit in the memory available
    now (for every command that records a whole flight: sim, fly, compare, campaign --rerun)."""
    need, have = recording_bytes(scenario), available_bytes()
    if need > have:
        steps = round(scenario.duration_s * scenario.control_rate_hz)
        raise config.ConfigError(
            f'{path}: duration_s: {scenario.duration_s:g} s at {scenario.control_rate_hz:g} Hz '
            f'is {steps} control steps; recording them needs about {need / 2**30:.1f} GiB of '
            f'memory and {have / 2**30:.1f} GiB is available')
