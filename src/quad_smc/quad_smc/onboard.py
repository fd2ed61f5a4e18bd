"""Everything the onboard controller runs per step, without ROS: estimate, flight state,
failsafes and controller, for one vehicle (``smc_node``) or a batch (the headless runner, the
Monte Carlo batch and the campaign), through the same code.

The node feeds it sensor samples and asks for a command; a simulation, a test or a replay does
the same. :func:`build_law` is the one factory of what a scenario's controller section makes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quad_core.airframe import Airframe, load_airframe
from quad_core.types import REFERENCE, Controller, VehicleState
from quad_smc.controllers import build_controller, load_controller
from quad_smc.estimator import StateEstimator, rotor_model
from quad_smc.flight import (
    FlightConfig,
    FlightManager,
    FlightPlan,
    FlightState,
    Mission,
)
from quad_smc.scenario import SmcScenario
from quad_smc.trajectory import Trajectory, build_trajectory
from quad_smc.trajectory_file import ReferenceLimits

#: Operator commands after which the controller starts afresh.
RESTARTS = ('start_mission', 'takeoff')
#: A scripted command this close before a step's time is due at that step, s.
DUE_EPS_S = 1e-9
#: An IMU sample that queued up behind others (a busy host, a stalled driver) is still answered
#: while it is at most this much older than the newest, s; an older one only feeds the
#: estimator, so that a controller slower than its IMU keeps its latency bounded.
BACKLOG_S = 0.005


def answered(t: float, newest: float) -> bool:
    """Whether the sample at t gets a command of its own, the newest sample being at ``newest``
    (:data:`BACKLOG_S`)."""
    return newest - t <= BACKLOG_S + DUE_EPS_S


@dataclass(frozen=True)
class Law:
    """What a scenario's controller section builds: the nominal airframe, the mission and the
    controller (any ``type:``)."""

    nominal: Airframe
    trajectory: Trajectory
    controller: Controller


def build_law(scenario: SmcScenario) -> Law:
    """Load the airframe and the controller file and build the controller for the scenario's
    trajectory (its speed and acceleration bounds feed the SMC's eq. (13))."""
    if scenario.max_control_step_s < 1.0 / scenario.control_rate_hz:
        raise ValueError(f'max_control_step_s: must be at least the control period '
                         f'1/{scenario.control_rate_hz:g} Hz, got {scenario.max_control_step_s:g}')
    nominal = load_airframe(scenario.airframe)
    preset = load_controller(scenario.controller)
    trajectory = build_trajectory(scenario.trajectory, ReferenceLimits.of(nominal, preset))
    v_bar, a_bar = trajectory.bounds(scenario.duration_s)
    controller = build_controller(preset, nominal, scenario.uncertainty, v_bar, a_bar,
                                  scenario.max_control_step_s)
    return Law(nominal, trajectory, controller)


def _rows(values: np.ndarray) -> np.ndarray:
    """One vehicle's (k,) values as the (1, k) rows of a batch; a batch's rows as they are."""
    values = np.asarray(values)
    return values[None, :] if values.ndim == 1 else values


@dataclass
class Step:
    """One control step's output for N vehicles."""

    t: float
    #: What the controller flew on.
    state: VehicleState
    #: (N,) REFERENCE records: what each vehicle tracked (with its motors off: where it is).
    reference: np.ndarray
    #: (N,) COMMAND records.
    command: np.ndarray
    #: (N,) whether the motors run.
    active: np.ndarray
    #: (N,) flight-state codes, indices of :data:`quad_smc.flight.STATES`.
    flight_state: np.ndarray


class Onboard:
    """Estimator (or ground truth), flight manager with its failsafes, and controller, for N
    vehicles. ``plan`` sets the flight state at start and the operator commands run at their
    times (simulation). The mission is the trajectory on the control period's grid."""

    def __init__(self, scenario: SmcScenario, flight: FlightConfig, use_estimator: bool,
                 plan: FlightPlan, n: int = 1, law: Law | None = None) -> None:
        self.law = law or build_law(scenario)
        self.n = n
        self.controller = self.law.controller
        self.controller.reset(n)
        nominal = self.law.nominal
        mission = Mission(self.law.trajectory, 1.0 / scenario.control_rate_hz)
        self.flight = FlightManager(flight, mission,
                                    nominal.mass_kg * nominal.gravity_m_s2, n,
                                    FlightState(plan.initial_state), nominal.gravity_m_s2)
        #: Whether the controller's step runs in the flight manager's kernel.
        self._fused = hasattr(self.controller, 'fused')
        self.commands = list(plan.commands)
        model = rotor_model(nominal.inertia_kg_m2, nominal.mass_kg,
                            nominal.propulsion.time_constant_s,
                            nominal.mixer, nominal.propulsion.thrust_coefficient)
        self.estimator = (StateEstimator(scenario.estimator, n, nominal.gravity_m_s2,
                                         model=model) if use_estimator else None)
        #: The rotor speeds commanded by the last step (motors off before the first).
        self._rotor_speed = np.zeros((n, 4))
        nan = np.full((n, 3), np.nan)
        self.truth = VehicleState(nan, nan, nan, nan)
        self.truth_t = -np.inf
        self._age = np.empty(n)
        self._ref = np.empty(n, REFERENCE)
        self._states = self.flight.memory['state']

    def warm_up(self) -> None:
        """Load the compiled kernels now, so the first real step is not late (lockstep). The
        flight manager steps with no state known, so nothing changes; the estimator and the
        controller start afresh."""
        zero = np.zeros((self.n, 3))
        state = VehicleState(zero, zero, zero, zero)
        no_pose = np.full(self.n, np.inf)
        self.flight.step(0.0, state, no_pose, self._ref,
                         self.controller.fused if self._fused else None)
        if not self._fused:
            self.controller.update(0.0, state, self._ref, np.ones(self.n, bool))
        self.controller.reset(self.n)
        if self.estimator is not None:
            self.estimator.imu(0.0, zero, zero)
            self.estimator.mocap(0.0, zero, np.tile([1.0, 0.0, 0.0, 0.0], (self.n, 1)))
            self.estimator.state()
            self.estimator.reset(self.n)

    def initialize(self, t: float, state: VehicleState) -> None:
        """Start the estimator from a known state (simulation: the ground truth at start)."""
        if self.estimator is not None:
            self.estimator.reset(self.n, t, state)

    def next_due(self, k: int, end: int, period_s: float) -> int:
        """The first control step in [k, end) at which a scripted command is due (step j is at
        j·``period_s``), else ``end``."""
        if not self.commands:
            return end
        # From one step before the estimate (rounding), to the first step _due says is.
        due = max(k, math.ceil((self.commands[0].t_s - DUE_EPS_S) / period_s) - 1)
        while due < end and not self._due(due * period_s):
            due += 1
        return min(due, end)

    def _due(self, t: float) -> bool:
        """Whether the next scripted command is due at t."""
        return bool(self.commands) and self.commands[0].t_s <= t + DUE_EPS_S

    def on_pose(self, stamp: float, position: np.ndarray, quaternion: np.ndarray,
                valid: np.ndarray | None = None) -> None:
        """Mocap poses captured at ``stamp``: (N, 3) positions, (N, 4) quaternions (one
        vehicle: (3,), (4,)); rows with ``valid`` false were not delivered."""
        if self.estimator is not None:
            self.estimator.mocap(stamp, _rows(position), _rows(quaternion), valid)

    def on_imu(self, t: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        """An IMU sample at t: (N, 3) body rates and specific forces (one vehicle: (3,))."""
        if self.estimator is not None:
            self.estimator.imu(t, _rows(gyro), _rows(accel), self._rotor_speed)

    def on_truth(self, t: float, state: VehicleState) -> None:
        """Ground truth, for simulation without the estimator."""
        self.truth, self.truth_t = state, t

    def pose_age(self, t: float) -> np.ndarray:
        """(N,) seconds since the last pose (estimator) or ground truth; inf before the first."""
        if self.estimator is not None:
            return self.estimator.pose_age_s
        self._age[:] = t - self.truth_t
        return self._age

    def state(self) -> VehicleState:
        """The state the controller flies on (NaN before there is one)."""
        return self.estimator.state() if self.estimator is not None else self.truth

    def command(self, name: str, t: float) -> tuple[bool, str]:
        """An operator command at t (arm, takeoff, start_mission, hold, land, disarm, kill):
        whether the first vehicle accepted it, and why not."""
        state, known = self.state(), np.isfinite(self.pose_age(t))
        # A vehicle with no state yet is anchored at the origin, heading 0.
        position = np.where(known[:, None], state.position, 0.0)
        yaw = np.where(known, state.euler[:, 2], 0.0)
        accepted, why = self.flight.command(name, t, position, yaw)
        if name in RESTARTS:
            self.controller.restart(accepted)
        return bool(accepted[0]), why

    def reference(self, t: float) -> np.ndarray:
        """(N,) REFERENCE records: what each vehicle tracks at t in its current flight state."""
        ref = np.empty(self.n, REFERENCE)
        self.flight.reference(t, self.state(), ref)
        return ref

    @property
    def tracked(self) -> np.ndarray:
        """(N,) REFERENCE records: what each vehicle tracked at the last step."""
        return self._ref

    def flown(self) -> None:
        """After steps flown outside :meth:`step` by the same kernels (the headless runner's
        compiled loop): the rotor speeds they commanded last."""
        self._rotor_speed[:] = self.controller.command['rotor_speed']

    def step(self, t: float) -> Step:
        """The scripted commands due, the failsafes, the reference and the command for time t;
        motors off until a first state is known. The step's arrays are this stack's, valid
        until its next step."""
        while self._due(t):
            self.command(self.commands.pop(0).command, t)
        state, force = ((self.truth, None) if self.estimator is None
                        else self.estimator.estimate())
        if self._fused:  # one compiled call: the flight manager's kernel runs the law too
            active = self.flight.step(t, state, self.pose_age(t), self._ref,
                                      self.controller.fused, force)
            cmd = self.controller.command
        else:
            active = self.flight.step(t, state, self.pose_age(t), self._ref,
                                      specific_force=force)
            cmd = self.controller.update(t, state, self._ref, active)
            self.flight.commanded(cmd['thrust'])
        self._rotor_speed[:] = cmd['rotor_speed']
        return Step(t, state, self._ref, cmd, active, self._states)
