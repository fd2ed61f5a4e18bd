"""Flight states and failsafes: what the controller is asked to track, as explicit state.

disarmed → armed → takeoff → mission → land → disarmed, plus hold. Commands move between them;
failsafes move to hold (pose stale), then land (pose stale for longer, or out of the geofence).
The kill switch stops the motors from any state.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from quad_core.config import spec
from quad_core.types import ReferenceSample
from quad_smc.trajectory import Trajectory


class FlightState(enum.Enum):
    """Where the vehicle is in its flight."""

    DISARMED = 'disarmed'
    ARMED = 'armed'
    TAKEOFF = 'takeoff'
    MISSION = 'mission'
    HOLD = 'hold'
    LAND = 'land'


FLYING = (FlightState.TAKEOFF, FlightState.MISSION, FlightState.HOLD, FlightState.LAND)


@dataclass(frozen=True)
class FlightConfig:
    """Takeoff, landing and failsafe settings."""

    takeoff_altitude_m: float = spec(1.0, low=0.1, high=100.0, unit='m')
    takeoff_duration_s: float = spec(3.0, low=0.5, high=60.0, unit='s')
    land_speed_m_s: float = spec(0.5, low=0.05, high=3.0, unit='m/s')
    #: Below this height, slow, a landing is complete and the motors stop.
    landed_altitude_m: float = spec(0.05, low=0.0, high=1.0, unit='m')
    #: A pose older than this: hold on the estimate.
    pose_timeout_s: float = spec(0.1, low=0.001, high=10.0, unit='s')
    #: A pose older than this: land.
    land_timeout_s: float = spec(2.0, low=0.01, high=60.0, unit='s')
    geofence_min_m: tuple[float, ...] = spec((-50.0, -50.0, -1.0), low=-1e4, high=1e4,
                                             length=3, unit='m')
    geofence_max_m: tuple[float, ...] = spec((50.0, 50.0, 50.0), low=-1e4, high=1e4,
                                             length=3, unit='m')


def _hold_reference(position: np.ndarray, yaw: float) -> ReferenceSample:
    zero = np.zeros(3)
    return ReferenceSample(np.asarray(position, dtype=float), zero, zero, np.float64(yaw),
                           np.float64(0.0), np.float64(0.0))


@dataclass
class FlightManager:
    """The state machine, with the reference it produces in each state."""

    config: FlightConfig
    mission: Trajectory
    state: FlightState = FlightState.DISARMED
    #: (time s, from, to, reason) of every transition.
    events: list[tuple[float, str, str, str]] = field(default_factory=list)
    _since: float = 0.0
    _anchor: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _yaw: float = 0.0

    def _go(self, t: float, state: FlightState, reason: str, position: np.ndarray,
            yaw: float) -> None:
        self.events.append((t, self.state.value, state.value, reason))
        self.state, self._since = state, t
        self._anchor, self._yaw = np.array(position, dtype=float), float(yaw)

    def command(self, name: str, t: float, position: np.ndarray, yaw: float) -> tuple[bool, str]:
        """Apply an operator command; returns whether it was accepted, and why not."""
        allowed = {
            'arm': (FlightState.DISARMED,), 'takeoff': (FlightState.ARMED,),
            'start_mission': (FlightState.ARMED, FlightState.HOLD, FlightState.TAKEOFF),
            'hold': (FlightState.TAKEOFF, FlightState.MISSION, FlightState.LAND),
            'land': (FlightState.TAKEOFF, FlightState.MISSION, FlightState.HOLD),
            'disarm': (FlightState.ARMED,), 'kill': tuple(FlightState),
        }
        target = {'arm': FlightState.ARMED, 'takeoff': FlightState.TAKEOFF,
                  'start_mission': FlightState.MISSION, 'hold': FlightState.HOLD,
                  'land': FlightState.LAND, 'disarm': FlightState.DISARMED,
                  'kill': FlightState.DISARMED}
        if name not in allowed:
            return False, f'unknown command {name!r}'
        if self.state not in allowed[name]:
            return False, f'{name} is not allowed in state {self.state.value}'
        self._go(t, target[name], name, position, yaw)
        return True, f'{name}: now {self.state.value}'

    def failsafe(self, t: float, position: np.ndarray, yaw: float, pose_age_s: float) -> None:
        """Stale pose → hold, then land; out of the geofence → land."""
        if self.state not in FLYING:
            return
        cfg = self.config
        outside = np.any(position < cfg.geofence_min_m) or np.any(position > cfg.geofence_max_m)
        if outside and self.state != FlightState.LAND:
            self._go(t, FlightState.LAND, 'geofence', position, yaw)
        elif pose_age_s > cfg.land_timeout_s and self.state != FlightState.LAND:
            self._go(t, FlightState.LAND, 'pose lost', position, yaw)
        elif pose_age_s > cfg.pose_timeout_s and self.state in (FlightState.TAKEOFF,
                                                                FlightState.MISSION):
            self._go(t, FlightState.HOLD, 'pose stale', position, yaw)

    def reference(self, t: float, position: np.ndarray, velocity: np.ndarray
                  ) -> ReferenceSample | None:
        """What to track now; None when the motors must be off."""
        cfg, elapsed = self.config, t - self._since
        if self.state == FlightState.MISSION:
            return self.mission.sample(elapsed).at(0)
        if self.state == FlightState.HOLD:
            return _hold_reference(self._anchor, self._yaw)
        if self.state == FlightState.TAKEOFF:
            return self._takeoff(elapsed)
        if self.state == FlightState.LAND:
            if position[2] < cfg.landed_altitude_m and abs(velocity[2]) < cfg.land_speed_m_s:
                self._go(t, FlightState.DISARMED, 'landed', position, self._yaw)
                return None
            return self._landing(elapsed)
        return None

    def _takeoff(self, elapsed: float) -> ReferenceSample:
        """Minimum-jerk climb from the anchor to the takeoff altitude."""
        cfg = self.config
        tau = min(max(elapsed / cfg.takeoff_duration_s, 0.0), 1.0)
        height = cfg.takeoff_altitude_m - self._anchor[2]
        shape = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        rate = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / cfg.takeoff_duration_s
        accel = (60 * tau - 180 * tau**2 + 120 * tau**3) / cfg.takeoff_duration_s**2
        ref = _hold_reference(self._anchor + [0.0, 0.0, height * shape], self._yaw)
        ref.velocity = np.array([0.0, 0.0, height * rate])
        ref.acceleration = np.array([0.0, 0.0, height * accel])
        return ref

    def _landing(self, elapsed: float) -> ReferenceSample:
        """Descend at the landing speed to just below the ground, so touchdown is certain."""
        speed = self.config.land_speed_m_s
        z = max(self._anchor[2] - speed * elapsed, -0.2)
        ref = _hold_reference(np.array([self._anchor[0], self._anchor[1], z]), self._yaw)
        ref.velocity = np.array([0.0, 0.0, -speed if z > -0.2 else 0.0])
        return ref
