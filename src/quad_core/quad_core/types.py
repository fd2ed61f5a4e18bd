"""Typed values exchanged by the plant, the controllers and the runners.

Every array has a leading batch axis N (one row per simulated vehicle; N = 1 on a real vehicle),
so one code path serves a flight and a Monte Carlo batch. Frames follow REP-103: world ENU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class VehicleState:
    """What a controller sees of the vehicle: true state, or the estimate."""

    #: (N, 3) position in the world frame, m.
    position: np.ndarray
    #: (N, 3) velocity in the world frame, m/s.
    velocity: np.ndarray
    #: (N, 3) Euler angles (roll φ, pitch θ, yaw ψ), Z-Y-X, rad.
    euler: np.ndarray
    #: (N, 3) Euler angle rates (φ̇, θ̇, ψ̇), rad/s.
    euler_rate: np.ndarray


@dataclass
class ReferenceSample:
    """The reference trajectory at one instant (or at T instants along axis 0)."""

    #: (…, 3) desired position, m.
    position: np.ndarray
    #: (…, 3) desired velocity, m/s.
    velocity: np.ndarray
    #: (…, 3) desired acceleration, m/s².
    acceleration: np.ndarray
    #: (…,) desired yaw ψ_d, rad.
    yaw: np.ndarray
    #: (…,) desired yaw rate, rad/s.
    yaw_rate: np.ndarray
    #: (…,) desired yaw acceleration, rad/s².
    yaw_acceleration: np.ndarray

    def at(self, k: int) -> ReferenceSample:
        """Sample k of a reference evaluated at T instants."""
        return ReferenceSample(self.position[k], self.velocity[k], self.acceleration[k],
                               self.yaw[k], self.yaw_rate[k], self.yaw_acceleration[k])


@dataclass
class ControlCommand:
    """A controller's output for N vehicles."""

    #: (N, 4) motor voltages after the limiter, V.
    voltage: np.ndarray
    #: (N, 4) rotor speeds the voltages target, rad/s.
    rotor_speed: np.ndarray
    #: (N, 4) commanded (F N, τ1 N·m about body y, τ2 about x, τ3 about z), before the limiter.
    wrench: np.ndarray
    #: (N, 3) attitude setpoint (roll φ_d, pitch θ_d, yaw ψ_d), rad.
    attitude_setpoint: np.ndarray
    #: (N, 6) sliding surfaces (s_x, s_y, s_z, s_θ, s_φ, s_ψ); NaN for controllers without them.
    surface: np.ndarray


class Controller(Protocol):
    """The one interface shared by the SMC presets and the baselines."""

    #: Preset name, as reported.
    name: str

    def reset(self, n: int) -> None:
        """Clear internal state (filters, integrators) for a batch of n vehicles."""

    def update(self, t: float, state: VehicleState, ref: ReferenceSample) -> ControlCommand:
        """One control step at time t (s) from the state and the reference."""
