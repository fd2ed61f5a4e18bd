"""Everything the onboard controller runs per step, without ROS: estimate, flight state, SMC.

The node feeds it sensor samples and asks for a command; a test or a replay can do the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from quad_core.airframe import load_airframe
from quad_core.types import ControlCommand, Controller, ReferenceSample, VehicleState
from quad_smc.controllers import build_controller, load_controller
from quad_smc.estimator import StateEstimator
from quad_smc.flight import FlightConfig, FlightManager, FlightState
from quad_smc.scenario import SmcScenario
from quad_smc.trajectory import build_trajectory
from quad_smc.trajectory_file import ReferenceLimits


@dataclass
class Step:
    """One control step's output."""

    t: float
    state: VehicleState
    reference: ReferenceSample | None
    command: ControlCommand
    flight_state: FlightState


def _motors_off() -> ControlCommand:
    nan = np.full((1, 3), np.nan)
    return ControlCommand(np.zeros((1, 4)), np.zeros((1, 4)), np.zeros((1, 4)), nan,
                          np.full((1, 6), np.nan))


class Onboard:
    """Estimator (or ground truth), flight manager and controller (any type) for one vehicle."""

    def __init__(self, scenario: SmcScenario, flight: FlightConfig, use_estimator: bool,
                 initial: FlightState = FlightState.DISARMED) -> None:
        nominal = load_airframe(scenario.airframe)
        preset = load_controller(scenario.controller)
        trajectory = build_trajectory(scenario.trajectory, ReferenceLimits.of(nominal, preset))
        v_bar, a_bar = trajectory.bounds(scenario.duration_s)
        self.controller: Controller = build_controller(
            preset, nominal, scenario.uncertainty, v_bar, a_bar, scenario.control_rate_hz)
        self.controller.reset(1)
        self.flight = FlightManager(flight, trajectory, initial)
        self.estimator = (StateEstimator(scenario.estimator, 1, nominal.gravity_m_s2)
                          if use_estimator else None)
        self.truth: VehicleState | None = None
        self.pose_t = -np.inf
        self._warm_up(trajectory.sample(0.0).at(0))

    def _warm_up(self, ref: ReferenceSample) -> None:
        """Load the compiled kernels now, so the first real step is not late (lockstep)."""
        zero = np.zeros((1, 3))
        self.controller.update(0.0, VehicleState(zero, zero, zero, zero), ref)
        self.controller.reset(1)
        if self.estimator is not None:
            self.estimator.imu(0.0, zero, zero)
            self.estimator.mocap(0.0, zero, np.array([[1.0, 0.0, 0.0, 0.0]]))
            self.estimator.state()
            self.estimator.reset(1)

    def initialize(self, t: float, state: VehicleState) -> None:
        """Start the estimator from a known state (simulation: the ground truth at start)."""
        if self.estimator is not None:
            self.estimator.reset(1, t, state)
        self.pose_t = t

    def on_pose(self, stamp: float, position: np.ndarray, quaternion: np.ndarray) -> None:
        """A mocap pose captured at ``stamp``."""
        self.pose_t = max(self.pose_t, stamp)
        if self.estimator is not None:
            self.estimator.mocap(stamp, position[None, :], quaternion[None, :])

    def on_imu(self, t: float, gyro: np.ndarray, accel: np.ndarray) -> None:
        """An IMU sample at t."""
        if self.estimator is not None:
            self.estimator.imu(t, gyro[None, :], accel[None, :])

    def on_truth(self, t: float, state: VehicleState) -> None:
        """Ground truth, for simulation without the estimator."""
        self.truth, self.pose_t = state, t

    def pose_age(self, t: float) -> float:
        """Seconds since the last pose (estimator) or ground truth."""
        if self.estimator is not None:
            return float(self.estimator.pose_age_s[0])
        return t - self.pose_t

    def state(self) -> VehicleState | None:
        """The state the controller flies on, once there is one."""
        if self.estimator is not None:
            return self.estimator.state() if np.isfinite(self.estimator.pose_age_s[0]) else None
        return self.truth

    def command(self, name: str, t: float) -> tuple[bool, str]:
        """An operator command at t (arm, takeoff, start_mission, hold, land, disarm, kill)."""
        state = self.state()
        position = state.position[0] if state is not None else np.zeros(3)
        yaw = float(state.euler[0, 2]) if state is not None else 0.0
        ok, why = self.flight.command(name, t, position, yaw)
        if ok and name in ('start_mission', 'takeoff'):
            self.controller.reset(1)
        return ok, why

    def step(self, t: float) -> Step:
        """The command for time t; motors off until a first state is known."""
        state = self.state()
        if state is None:
            nan = np.full((1, 3), np.nan)
            return Step(t, VehicleState(nan, nan, nan, nan), None, _motors_off(),
                        self.flight.state)
        position, velocity = state.position[0], state.velocity[0]
        self.flight.failsafe(t, position, float(state.euler[0, 2]), self.pose_age(t))
        ref = self.flight.reference(t, position, velocity)
        cmd = _motors_off() if ref is None else self.controller.update(t, state, ref)
        return Step(t, state, ref, cmd, self.flight.state)
