"""Typed values exchanged by the plant, the controllers and the runners.

Every array has a leading batch axis N (one row per simulated vehicle; N = 1 on a real vehicle),
so one code path serves a flight and a Monte Carlo batch. Frames follow REP-103: world ENU.

The per-vehicle records the numba kernels read and write are numpy structured dtypes: a field
is read by name in Python (``command['voltage']``, an (N, 4) view) and in a kernel
(``out[i].voltage[k]``), so no reader counts columns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

F8 = np.float64

#: What a controller tracks at one instant, one record per vehicle.
REFERENCE = np.dtype([
    ('position', F8, 3),  # x_d, m (world)
    ('velocity', F8, 3),  # ẋ_d, m/s
    ('acceleration', F8, 3),  # ẍ_d, m/s²
    ('yaw', F8),  # ψ_d, rad
    ('yaw_rate', F8),  # ψ̇_d, rad/s
    ('yaw_acceleration', F8),  # ψ̈_d, rad/s²
])

#: What a controller sees of a vehicle, one record per vehicle (a recorded time series).
STATE = np.dtype([
    ('position', F8, 3),  # m (world)
    ('velocity', F8, 3),  # m/s (world)
    ('euler', F8, 3),  # (roll φ, pitch θ, yaw ψ), Z-Y-X, rad
    ('euler_rate', F8, 3),  # (φ̇, θ̇, ψ̇), rad/s
])

#: One control step's output, stage by stage (Section 2 of the paper), one record per vehicle.
#: Fields a controller does not compute are NaN (the PID and SE(3) have no sliding surfaces).
COMMAND = np.dtype([
    # position stage: eq. (9a)–(9c) and (11a)–(11c) for the SMC
    ('force', F8, 3),  # (Fx, Fy, Fz), world frame, N
    ('position_surface', F8, 3),  # (s_x, s_y, s_z), eq. (7a)–(7c)
    # converter: eq. (4) for the SMC
    ('thrust', F8),  # collective thrust F, N, eq. (4a)
    ('attitude_setpoint', F8, 3),  # (φ_d, θ_d, ψ_d), rad, eq. (4b), (4c)
    # attitude stage: eq. (10a)–(10c) and (11d)–(11f) for the SMC
    ('body_rate', F8, 3),  # body-rate setpoint (p, q, r), rad/s
    ('torque', F8, 3),  # (τ1 about body y, τ2 about body x, τ3 about body z), N·m
    ('attitude_surface', F8, 3),  # (s_θ, s_φ, s_ψ), eq. (7d)–(7f)
    # allocation: the inverse of eq. (2)
    ('lift', F8, 4),  # per rotor, N
    # limiter
    ('voltage', F8, 4),  # motor voltages in [0, V_max], V
    ('rotor_speed', F8, 4),  # the rotor speeds those voltages target, rad/s
])


#: The COMMAND stage outputs a flight controller can be handed (``smc_node``'s
#: ``output.level``, which the bridge's MAVLink setpoints follow), lowest first: the limiter's
#: voltages; the attitude stage's torques with the converter's thrust; the converter's attitude
#: setpoint and thrust; the attitude stage's body-rate setpoint and the thrust.
OUTPUT_LEVELS = ('voltages', 'thrust_torques', 'attitude_thrust', 'rates_thrust')
#: The flight manager's states (``quad_smc.flight.FlightState``), as ``/quad_smc/flight_state``
#: carries them.
FLIGHT_STATES = ('disarmed', 'armed', 'takeoff', 'mission', 'hold', 'land')


def records(dtype: np.dtype, n: int) -> np.ndarray:
    """(n,) records of ``dtype`` with every field NaN."""
    out = np.empty(n, dtype)
    for name in dtype.names:
        out[name] = np.nan
    return out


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

    @classmethod
    def of(cls, rows: np.ndarray) -> VehicleState:
        """The views of (N,) :data:`STATE` records."""
        return cls(rows['position'], rows['velocity'], rows['euler'], rows['euler_rate'])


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

    def at(self, k: int | slice) -> ReferenceSample:
        """Sample k of a reference evaluated at T instants."""
        return ReferenceSample(self.position[k], self.velocity[k], self.acceleration[k],
                               self.yaw[k], self.yaw_rate[k], self.yaw_acceleration[k])

    def records(self, n: int | None = None) -> np.ndarray:
        """As :data:`REFERENCE` records: one per instant, or ``n`` copies of one instant."""
        count = n if n is not None else np.shape(self.yaw)[0]
        out = np.empty(count, REFERENCE)
        for name in REFERENCE.names:
            out[name] = getattr(self, name)
        return out

    @classmethod
    def of(cls, rows: np.ndarray) -> ReferenceSample:
        """The views of :data:`REFERENCE` records."""
        return cls(*(rows[name] for name in REFERENCE.names))


class Controller(Protocol):
    """The one interface shared by the SMC presets and the baselines.

    Every controller takes the time of each call from the sample it answers and integrates its
    filters over the time that really passed (see :func:`quad_core.jit.control_dt`).
    """

    #: Preset name, as reported.
    name: str

    def reset(self, n: int) -> None:
        """Clear internal state (filters, integrators) for a batch of n vehicles."""

    def restart(self, rows: np.ndarray) -> None:
        """Clear the internal state of the vehicles where the (N,) mask ``rows`` is true, so
        their next step starts afresh (a takeoff, a mission start)."""

    def update(self, t: float, state: VehicleState, ref: np.ndarray,
               active: np.ndarray) -> np.ndarray:
        """One control step at time t (s) from the state and the (N,) :data:`REFERENCE`
        records; (N,) :data:`COMMAND` records, the controller's own, valid until its next step
        (copy them to keep them). Vehicles where the (N,) mask ``active`` is false get their
        motors off and keep their internal state."""
