"""The headless closed loop: one batch of vehicles, plant and controller, at fixed rates.

One path serves a single flight (N = 1, fully recorded) and a Monte Carlo batch (online metrics
only, so memory does not grow with N × steps).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from quad_core.airframe import Airframe, load_airframe
from quad_core.config import ConfigError
from quad_core.rotation import wrap_angle
from quad_core.types import ControlCommand, Controller, ReferenceSample, VehicleState
from quad_sim import params
from quad_sim.disturbance import schedule
from quad_sim.plant import Plant
from quad_sim.sensors import SensorSuite
from quad_smc.controllers import build_controller, load_controller
from quad_smc.estimator import StateEstimator
from quad_smc.trajectory import Trajectory, build_trajectory
from quad_smc.trajectory_file import ReferenceLimits
from quad_tools.metrics import BatchMetrics
from quad_tools.scenario import Scenario, load_scenario


@dataclass
class Recording:
    """Time series of one vehicle at the control rate: what it did and what it was told."""

    t: np.ndarray
    #: (T, 12) position, velocity, Euler angles and Euler rates, as the controller saw them.
    state: np.ndarray
    reference: ReferenceSample
    #: (T, 21) voltage (4), rotor speed (4), wrench (4), attitude setpoint (3), surfaces (6).
    command: np.ndarray
    #: The sensing block of report.json: mode, and with realistic sensing the seconds the
    #: estimate was stale and the samples the estimator rejected.
    sensing: dict = field(default_factory=lambda: {'mode': 'ideal'})

    position = property(lambda self: self.state[:, 0:3])
    velocity = property(lambda self: self.state[:, 3:6])
    euler = property(lambda self: self.state[:, 6:9])
    ref_position = property(lambda self: self.reference.position)
    ref_yaw = property(lambda self: self.reference.yaw)
    voltage = property(lambda self: self.command[:, 0:4])
    wrench = property(lambda self: self.command[:, 8:12])
    attitude_setpoint = property(lambda self: self.command[:, 12:15])
    surface = property(lambda self: self.command[:, 15:21])

    @property
    def error(self) -> np.ndarray:
        """(T,) 3D position error, m."""
        return np.linalg.norm(self.position - self.ref_position, axis=1)

    @property
    def yaw_error(self) -> np.ndarray:
        """(T,) yaw error wrapped to (−π, π], rad."""
        return wrap_angle(self.euler[:, 2] - self.ref_yaw)

    def every(self, step: int) -> Recording:
        """Every step-th sample, for plotting long runs."""
        pick = slice(None, None, step)
        return Recording(self.t[pick], self.state[pick], self.reference.at(pick),
                         self.command[pick], self.sensing)


@dataclass
class Setup:
    """Everything a run needs, built once from a scenario."""

    scenario: Scenario
    nominal: Airframe
    trajectory: Trajectory
    controller: Controller


def prepare(scenario: Scenario) -> Setup:
    """Load the airframe and the controller file (any ``type:``) and build the controller for
    the scenario's trajectory."""
    nominal = load_airframe(scenario.airframe)
    if scenario.plant_step_s > nominal.propulsion.time_constant_s:
        raise ValueError(f'plant_step_s: must be at most the motor time constant '
                         f'{nominal.propulsion.time_constant_s:g} s of {nominal.name} for a '
                         f'stable RK4 step, got {scenario.plant_step_s:g}')
    preset = load_controller(scenario.controller)
    trajectory = build_trajectory(scenario.trajectory, ReferenceLimits.of(nominal, preset))
    v_bar, a_bar = trajectory.bounds(scenario.duration_s)
    controller = build_controller(preset, nominal, scenario.uncertainty, v_bar, a_bar,
                                  scenario.control_rate_hz)
    return Setup(scenario, nominal, trajectory, controller)


def prepare_file(name_or_path: str) -> tuple[Setup, Path, list[str]]:
    """Load a scenario file and prepare it; the gain warnings, and checks across the files it
    names turned into a ConfigError naming the scenario."""
    scenario, path = load_scenario(name_or_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        try:
            setup = prepare(scenario)
        except ConfigError:
            raise
        except ValueError as exc:
            raise ConfigError(f'{path}: {exc}') from exc
    return setup, path, [f'warning: {w.message}' for w in caught]


def _initial_state(setup: Setup, plant: Plant) -> np.ndarray:
    sc = setup.scenario
    if not sc.start_on_reference:
        return plant.initial_state(np.asarray(sc.start_position))
    ref = setup.trajectory.sample(0.0)
    return plant.initial_state(ref.position[0], ref.velocity[0], float(ref.yaw[0]),
                               hovering=True)


class Perception:
    """What the controller sees: the true state, or the estimator fed by the sensor models."""

    def __init__(self, setup: Setup, plant: Plant, x: np.ndarray,
                 rows: np.ndarray | None = None, batch: int | None = None) -> None:
        sc = setup.scenario
        self.realistic = sc.sensing.mode == 'realistic'
        n = x.shape[0]
        self.stale_steps = np.zeros(n, dtype=int)
        if self.realistic:
            self.sensors = SensorSuite(sc.sensing, plant, sc.control_rate_hz, batch=batch,
                                       rows=rows)
            self.estimator = StateEstimator(sc.estimator, n, setup.nominal.gravity_m_s2, 0.0,
                                            plant.observe(x))

    def see(self, t: float, x: np.ndarray, truth: VehicleState) -> VehicleState:
        """Feed the sensor samples due at t to the estimator and return its estimate."""
        if not self.realistic:
            return truth
        readings = self.sensors.step(t, x)
        for s in readings.imu:
            self.estimator.imu(s.t, s.gyro, s.accel)
        for frame in readings.mocap:
            self.estimator.mocap(frame.stamp, frame.position, frame.quaternion, frame.valid)
        self.stale_steps += self.estimator.stale
        return self.estimator.state()

    def summary(self, index: int, period_s: float) -> dict:
        """The sensing block of report.json for one vehicle."""
        if not self.realistic:
            return {'mode': 'ideal'}
        rejected = {k: int(v[index]) for k, v in self.estimator.rejected.items()}
        return {'mode': 'realistic', 'stale_s': float(self.stale_steps[index] * period_s),
                'rejected': rejected}


def simulate(setup: Setup, airframes: Sequence[Airframe], record: bool = False,
             progress: Callable[[float], None] | None = None,
             sensor_rows: tuple[np.ndarray, int] | None = None
             ) -> tuple[BatchMetrics, Recording | None]:
    """Fly ``len(airframes)`` vehicles (their true parameters) through the scenario.

    Metrics and the recording are of the true state; the controller sees ``Perception``.
    ``sensor_rows`` (rows, batch size) replays the sensor noise those rows had in a batch.
    """
    sc = setup.scenario
    plant = Plant(sc.plant, params.pack(airframes), schedule(sc.disturbances), sc.plant_step_s,
                  sc.ground_contact)
    x = _initial_state(setup, plant)
    perception = Perception(setup, plant, x, *(sensor_rows or (None, None)))
    n, period, substeps = len(airframes), 1.0 / sc.control_rate_hz, sc.substeps
    times = np.arange(round(sc.duration_s * sc.control_rate_hz)) * period
    refs = setup.trajectory.sample(times)
    metrics = BatchMetrics(n, sc.settle_s, sc.divergence_m)
    rec = Recording(times, np.full((len(times), 12), np.nan), refs,
                    np.full((len(times), 21), np.nan)) if record else None
    setup.controller.reset(n)
    report_every = max(1, len(times) // 100)
    with np.errstate(all='ignore'):  # diverging vehicles overflow; they are flagged, not fatal
        for k, t in enumerate(times):
            truth = plant.observe(x)
            ref = refs.at(k)
            cmd = setup.controller.update(t, perception.see(t, x, truth), ref)
            metrics.update(t, truth.position, ref.position, truth.euler[:, 2], float(ref.yaw))
            if rec is not None:
                _store(rec, k, truth, cmd)
            plant.advance(x, cmd.voltage, t, substeps)
            if progress is not None and k % report_every == 0:
                progress(k / len(times))
    if rec is not None:
        rec.sensing = perception.summary(0, period)
    return metrics, rec


def _store(rec: Recording, k: int, state: VehicleState, cmd: ControlCommand) -> None:
    row, out = rec.state[k], rec.command[k]
    row[0:3], row[3:6], row[6:9], row[9:12] = (state.position[0], state.velocity[0],
                                               state.euler[0], state.euler_rate[0])
    out[0:4], out[4:8], out[8:12] = cmd.voltage[0], cmd.rotor_speed[0], cmd.wrench[0]
    out[12:15], out[15:21] = cmd.attitude_setpoint[0], cmd.surface[0]
