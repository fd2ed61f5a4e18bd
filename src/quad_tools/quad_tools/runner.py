"""The headless closed loop: one batch of vehicles, plant and controller, at fixed rates.

One path serves a single flight (N = 1, fully recorded) and a Monte Carlo batch (online metrics
only, so memory does not grow with N × steps).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from quad_core.airframe import Airframe, load_airframe
from quad_core.rotation import wrap_angle
from quad_core.types import ControlCommand, Controller, ReferenceSample, VehicleState
from quad_sim import params
from quad_sim.disturbance import schedule
from quad_sim.plant import Plant
from quad_smc.controller import build_smc, load_preset
from quad_smc.trajectory import Trajectory, build_trajectory
from quad_tools.scenario import Scenario


@dataclass
class Recording:
    """Time series of one vehicle, at the control rate."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    ref_position: np.ndarray
    ref_yaw: np.ndarray
    wrench: np.ndarray
    voltage: np.ndarray
    attitude_setpoint: np.ndarray
    surface: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """(T,) 3D position error, m."""
        return np.linalg.norm(self.position - self.ref_position, axis=1)

    @property
    def yaw_error(self) -> np.ndarray:
        """(T,) yaw error wrapped to (−π, π], rad."""
        return wrap_angle(self.euler[:, 2] - self.ref_yaw)


@dataclass
class BatchMetrics:
    """Per-vehicle metrics accumulated step by step."""

    n: int
    settle_s: float
    divergence_m: float
    sum_sq: np.ndarray = field(init=False)
    max_error: np.ndarray = field(init=False)
    max_yaw_error: np.ndarray = field(init=False)
    diverged: np.ndarray = field(init=False)
    steps: int = 0

    def __post_init__(self) -> None:
        self.sum_sq = np.zeros(self.n)
        self.max_error = np.zeros(self.n)
        self.max_yaw_error = np.zeros(self.n)
        self.diverged = np.zeros(self.n, dtype=bool)

    def update(self, t: float, error: np.ndarray, yaw_error: np.ndarray) -> None:
        """Fold in one step's 3D errors (N,) and yaw errors (N,)."""
        self.steps += 1
        self.sum_sq += error**2
        self.diverged |= ~(error <= self.divergence_m)  # NaN counts as diverged
        if t >= self.settle_s:
            np.fmax(self.max_error, np.where(np.isfinite(error), error, np.inf),
                    out=self.max_error)
            np.fmax(self.max_yaw_error, np.abs(yaw_error), out=self.max_yaw_error)

    @property
    def rmse(self) -> np.ndarray:
        """3D position RMSE over the whole run, m."""
        return np.sqrt(self.sum_sq / max(self.steps, 1))


@dataclass
class Setup:
    """Everything a run needs, built once from a scenario."""

    scenario: Scenario
    nominal: Airframe
    trajectory: Trajectory
    controller: Controller


def prepare(scenario: Scenario) -> Setup:
    """Load the airframe and preset and build the controller for the scenario's trajectory."""
    nominal = load_airframe(scenario.airframe)
    trajectory = build_trajectory(scenario.trajectory)
    v_bar, a_bar = trajectory.bounds(scenario.duration_s)
    controller = build_smc(load_preset(scenario.controller), nominal, scenario.uncertainty,
                           v_bar, a_bar, scenario.control_rate_hz)
    return Setup(scenario, nominal, trajectory, controller)


def _initial_state(setup: Setup, plant: Plant) -> np.ndarray:
    sc = setup.scenario
    if not sc.start_on_reference:
        return plant.initial_state(np.asarray(sc.start_position))
    ref = setup.trajectory.sample(0.0)
    return plant.initial_state(ref.position[0], ref.velocity[0], float(ref.yaw[0]),
                               hovering=True)


def simulate(setup: Setup, airframes: Sequence[Airframe], record: bool = False,
             progress: Callable[[float], None] | None = None
             ) -> tuple[BatchMetrics, Recording | None]:
    """Fly ``len(airframes)`` vehicles (their true parameters) through the scenario."""
    sc = setup.scenario
    plant = Plant(sc.plant, params.pack(airframes), schedule(sc.disturbances), sc.plant_step_s,
                  sc.ground_contact)
    x = _initial_state(setup, plant)
    n, period = len(airframes), 1.0 / sc.control_rate_hz
    times = np.arange(round(sc.duration_s * sc.control_rate_hz)) * period
    refs = setup.trajectory.sample(times)
    metrics = BatchMetrics(n, sc.settle_s, sc.divergence_m)
    rec = _allocate(times) if record else None
    setup.controller.reset(n)
    report_every = max(1, len(times) // 100)
    with np.errstate(all='ignore'):  # diverging vehicles overflow; they are flagged, not fatal
        for k, t in enumerate(times):
            state = plant.observe(x)
            ref = refs.at(k)
            cmd = setup.controller.update(t, state, ref)
            error = np.linalg.norm(state.position - ref.position, axis=1)
            metrics.update(t, error, wrap_angle(state.euler[:, 2] - ref.yaw))
            if rec is not None:
                _store(rec, k, state, ref, cmd)
            plant.advance(x, cmd.voltage, t, sc.substeps)
            if progress is not None and k % report_every == 0:
                progress(k / len(times))
    return metrics, rec


def _allocate(times: np.ndarray) -> Recording:
    n = len(times)
    return Recording(times, *(np.full((n, w), np.nan) for w in (3, 3, 3, 3)),
                     np.full(n, np.nan), *(np.full((n, w), np.nan) for w in (4, 4, 3, 6)))


def _store(rec: Recording, k: int, state: VehicleState, ref: ReferenceSample,
           cmd: ControlCommand) -> None:
    rec.position[k], rec.velocity[k], rec.euler[k] = (state.position[0], state.velocity[0],
                                                      state.euler[0])
    rec.ref_position[k], rec.ref_yaw[k] = ref.position, ref.yaw
    rec.wrench[k], rec.voltage[k] = cmd.wrench[0], cmd.voltage[0]
    rec.attitude_setpoint[k], rec.surface[k] = cmd.attitude_setpoint[0], cmd.surface[0]
