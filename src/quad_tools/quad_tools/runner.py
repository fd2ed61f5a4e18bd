"""The headless closed loop: one batch of vehicles, plant and controller, at fixed rates.

One path serves a single flight (N = 1, fully recorded) and a Monte Carlo batch (online metrics
only, so memory does not grow with N × steps).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from quad_core.airframe import Airframe
from quad_core.config import ConfigError
from quad_core.rotation import wrap_angle
from quad_core.types import (
    COMMAND,
    REFERENCE,
    STATE,
    Controller,
    ReferenceSample,
    VehicleState,
    records,
)
from quad_sim import params
from quad_sim import params as prm
from quad_sim.disturbance import schedule
from quad_sim.plant import ROTOR, Plant
from quad_sim.sensors import TIME_EPS, MocapSample, SensorSuite
from quad_smc.flight import Transition
from quad_smc.onboard import Law, Onboard, Step, answered, build_law
from quad_smc.trajectory import Trajectory
from quad_tools import compiled_loop
from quad_tools.metrics import BatchMetrics
from quad_tools.scenario import Scenario, load_scenario

#: What carries a mocap frame from the sensors to the estimator: the frame delivered, or None.
Link = Callable[[MocapSample], MocapSample | None]


@dataclass
class Recording:
    """Time series of one vehicle at the control rate: what it did and what it was told."""

    t: np.ndarray
    #: (T,) STATE records: the true state (the runner) or the recorded pose (``./quad eval``).
    state: np.ndarray
    #: What it tracked at each step (with the motors off: where it was).
    reference: ReferenceSample
    #: (T,) COMMAND records: every stage's output, as last commanded at each step.
    command: np.ndarray
    #: The sensing block of report.json: mode, and with realistic sensing the seconds the
    #: estimate was stale and the samples the estimator rejected.
    sensing: dict = field(default_factory=lambda: {'mode': 'ideal'})
    #: (T,) flight-state codes (indices of quad_smc.flight.STATES); None when not known.
    flight_state: np.ndarray | None = None
    #: Every flight-state change of this vehicle.
    events: list[Transition] = field(default_factory=list)

    position = property(lambda self: self.state['position'])
    velocity = property(lambda self: self.state['velocity'])
    euler = property(lambda self: self.state['euler'])
    ref_position = property(lambda self: self.reference.position)
    ref_yaw = property(lambda self: self.reference.yaw)
    voltage = property(lambda self: self.command['voltage'])
    attitude_setpoint = property(lambda self: self.command['attitude_setpoint'])

    @property
    def wrench(self) -> np.ndarray:
        """(T, 4) commanded (F, τ1, τ2, τ3), N and N·m."""
        return np.column_stack([self.command['thrust'], self.command['torque']])

    @property
    def surface(self) -> np.ndarray:
        """(T, 6) sliding surfaces (s_x, s_y, s_z, s_θ, s_φ, s_ψ)."""
        return np.column_stack([self.command['position_surface'],
                                self.command['attitude_surface']])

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
        states = None if self.flight_state is None else self.flight_state[pick]
        return Recording(self.t[pick], self.state[pick], self.reference.at(pick),
                         self.command[pick], self.sensing, states, self.events)


@dataclass
class Setup:
    """Everything a run needs, built once from a scenario."""

    scenario: Scenario
    nominal: Airframe
    trajectory: Trajectory
    controller: Controller


def prepare(scenario: Scenario) -> Setup:
    """Build the scenario's controller (any ``type:``) for its trajectory, as the onboard
    stack does (:func:`quad_smc.onboard.build_law`)."""
    law = build_law(scenario)
    if scenario.plant_step_s > law.nominal.propulsion.time_constant_s:
        raise ValueError(f'plant_step_s: must be at most the motor time constant '
                         f'{law.nominal.propulsion.time_constant_s:g} s of {law.nominal.name} '
                         f'for a stable RK4 step, got {scenario.plant_step_s:g}')
    return Setup(scenario, law.nominal, law.trajectory, law.controller)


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


def onboard_for(setup: Setup, n: int) -> Onboard:
    """The onboard stack of ``n`` vehicles for a scenario: estimator (with realistic sensing),
    flight manager and failsafes with the scenario's flight settings and plan, and the
    controller."""
    sc = setup.scenario
    return Onboard(sc, sc.flight, sc.sensing.mode == 'realistic', sc.flight_plan, n,
                   Law(setup.nominal, setup.trajectory, setup.controller))


def simulate(setup: Setup, airframes: Sequence[Airframe], record: bool = False,
             progress: Callable[[float], None] | None = None,
             sensor_rows: tuple[np.ndarray, int] | None = None,
             link: Link | None = None, compiled: bool = True,
             ) -> tuple[BatchMetrics, Recording | None]:
    """Fly ``len(airframes)`` vehicles (their true parameters) through the scenario.

    Each vehicle flies the onboard stack (:class:`quad_smc.onboard.Onboard`): with ideal
    sensing on the true state at every control step; with realistic sensing on its estimate,
    the controller answering each delivered IMU sample at that sample's stamp (those a stall
    delivers together one after the other, but for those more than ``BACKLOG_S`` older than the
    newest), as ``smc_node`` does with ``trigger: sample``. The
    motors hold the last command in between. Metrics and the recording are of the true state
    at the control steps. ``sensor_rows`` (rows, batch size) replays the sensor noise those
    rows had in a batch. ``link`` carries each mocap frame to the estimator (default: as it
    is; the fault matrix sends it through the bridge's Vicon receiver and conditioner).
    Unrecorded runs on ground truth fly their plain steps in compiled calls
    (:mod:`quad_tools.compiled_loop`); ``compiled`` false flies every step from here, as the
    tests compare.
    """
    sc = setup.scenario
    plant = Plant(sc.plant, params.pack(airframes), schedule(sc.disturbances), sc.plant_step_s,
                  sc.ground_contact, sc.propulsion_faults)
    x = _initial_state(setup, plant)
    n = len(airframes)
    onboard = onboard_for(setup, n)
    sensors = None
    if onboard.estimator is not None:
        rows, batch = sensor_rows or (None, None)
        sensors = SensorSuite(sc.sensing, plant, 1.0 / sc.plant_step_s, batch=batch, rows=rows)
        onboard.initialize(0.0, plant.observe(x))
    period, h, every = 1.0 / sc.control_rate_hz, sc.plant_step_s, sc.substeps
    steps = round(sc.duration_s * sc.control_rate_hz)
    voltage = np.ascontiguousarray(x[:, ROTOR:ROTOR + 4] / plant.params[:, prm.KV, None])
    metrics = BatchMetrics(n, sc.settle_s, sc.divergence_m)
    rec = _Recorder(steps) if record else None
    stale = np.zeros(n, dtype=int)
    step, tick, k = None, 0, 0
    report_every = max(1, steps // 100)
    plain = compiled and rec is None and compiled_loop.plain(onboard, plant)
    with np.errstate(all='ignore'):  # diverging vehicles overflow; they are flagged, not fatal
        while k < steps:
            if progress is not None and k % report_every == 0:
                progress(k / steps)
            # The plain steps up to the next command or progress report, in one compiled call.
            end = onboard.next_due(k, min(steps, (k // report_every + 1) * report_every),
                                   period) if plain else k
            if end > k and (flown := compiled_loop.fly(onboard, plant, x, voltage, k, end,
                                                       period, every, metrics)) is not None:
                voltage, tick, k, step = flown, (end - 1) * every, end, None
                continue
            # To control step k, stopping at each sensor instant on the way (plant ticks).
            while sensors is not None:
                sensed = math.ceil((sensors.next_time() - TIME_EPS) / h)
                if sensed >= k * every:
                    break
                plant.advance(x, voltage, tick * h, sensed - tick)
                tick = sensed
                step = _sensed(onboard, sensors, tick * h, x, link) or step
                if step is not None:  # the newest command, held until the next
                    voltage = step.command['voltage']
            plant.advance(x, voltage, tick * h, k * every - tick)
            tick, t = k * every, k * period
            truth = plant.observe(x)
            if sensors is None:
                onboard.on_truth(t, truth)
                step = onboard.step(t)
            else:
                step = _sensed(onboard, sensors, t, x, link) or step
                stale += onboard.estimator.stale
            if step is not None:
                voltage = step.command['voltage']
            # What each vehicle tracks now: the step's, or between two IMU samples the same
            # flight states' reference at t.
            ref = step.reference if step is not None and step.t == t else onboard.reference(t)
            metrics.update(t, truth.position, ref['position'], truth.euler[:, 2], ref['yaw'])
            if rec is not None:
                rec.store(k, t, truth, ref, step)
            k += 1
    if rec is None:
        return metrics, None
    return metrics, rec.finish(onboard, stale, period)


def _sensed(onboard: Onboard, sensors: SensorSuite, t: float, x: np.ndarray,
            link: Link | None) -> Step | None:
    """The IMU samples delivered at t in order, as the node takes them: each to the estimator,
    the poses delivered with them after the first, and a step at each sample's stamp within
    ``BACKLOG_S`` of the newest. The newest sample's step, if any arrived."""
    readings = sensors.step(t, x)
    step = None
    for i, s in enumerate(readings.imu):
        onboard.on_imu(s.t, s.gyro, s.accel)
        if i == 0:
            _poses(onboard, readings.mocap, link)
        if answered(s.t, readings.imu[-1].t):
            step = onboard.step(s.t)
    if not readings.imu:
        _poses(onboard, readings.mocap, link)
    return step


def _poses(onboard: Onboard, frames: Sequence[MocapSample], link: Link | None) -> None:
    """The mocap frames delivered, to the estimator (through ``link`` if given)."""
    for frame in frames:
        if link is not None and (frame := link(frame)) is None:
            continue
        onboard.on_pose(frame.stamp, frame.position, frame.quaternion, frame.valid)


class _Recorder:
    """Vehicle 0's time series, filled step by step."""

    def __init__(self, steps: int) -> None:
        self.t = np.empty(steps)
        self.state = records(STATE, steps)
        self.reference = records(REFERENCE, steps)
        self.command = records(COMMAND, steps)
        self.flight_state = np.zeros(steps, dtype=np.int64)

    def store(self, k: int, t: float, truth: VehicleState, ref: np.ndarray,
              step: Step | None) -> None:
        self.t[k] = t
        row = self.state[k]
        row['position'], row['velocity'] = truth.position[0], truth.velocity[0]
        row['euler'], row['euler_rate'] = truth.euler[0], truth.euler_rate[0]
        self.reference[k] = ref[0]
        if step is not None:
            self.command[k], self.flight_state[k] = step.command[0], step.flight_state[0]

    def finish(self, onboard: Onboard, stale: np.ndarray, period_s: float) -> Recording:
        sensing: dict = {'mode': 'ideal'}
        if onboard.estimator is not None:
            rejected = {k: int(v[0]) for k, v in onboard.estimator.rejected.items()}
            sensing = {'mode': 'realistic', 'stale_s': float(stale[0] * period_s),
                       'rejected': rejected}
        events = [e for e in onboard.flight.events if e.vehicle == 0]
        return Recording(self.t, self.state, ReferenceSample.of(self.reference), self.command,
                         sensing, self.flight_state, events)
