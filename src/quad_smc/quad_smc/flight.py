"""Flight states and failsafes: what the controller is asked to track, as explicit state.

disarmed → armed → takeoff → mission → land → disarmed, plus hold. Commands move between them;
failsafes move to hold (pose stale), then land (pose stale for longer, or out of the geofence).
The kill switch stops the motors from any state.

A landing descends at ``land_speed_m_s`` to ``land_crawl_altitude_m`` and then crawls at
``land_crawl_speed_m_s`` on below the ground until the land detector says landed; only then do
the motors stop. The detector is staged like PX4's (MulticopterLandDetector): *ground contact*
(descent commanded, yet no vertical and little horizontal motion), *maybe landed* (that, and the
controller asks for well under hover thrust, since the ground carries the weight, and the
vehicle does not rotate), and *landed* (maybe landed for longer); each stage's condition must
hold for a third of ``land_trigger_time_s``, timed from the stamps. It never looks at the
estimated height: in the air, thrust that low makes the vehicle fall, and a fall breaks the
stillness each stage asks for within milliseconds.

One :class:`FlightManager` runs N vehicles, each with its own state in a :data:`MEMORY` record,
so the headless batch, the campaign and ``smc_node`` (N = 1) run the same code. Operator
commands are applied in Python (they are rare); the per-step failsafes, references and the
land detector are one numba kernel over the batch.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from quad_core.config import spec
from quad_core.jit import inlined, serial_and_parallel
from quad_core.rotation import wrap_angle
from quad_core.types import FLIGHT_STATES, REFERENCE, VehicleState
from quad_smc.trajectory import Trajectory

F8 = np.float64


class FlightState(enum.Enum):
    """Where the vehicle is in its flight (the words of the wire contract)."""

    DISARMED, ARMED, TAKEOFF, MISSION, HOLD, LAND = FLIGHT_STATES


#: The states by their code in :data:`MEMORY` ``state``.
STATES = tuple(FlightState)
DISARMED, ARMED, TAKEOFF, MISSION, HOLD, LAND = range(len(STATES))
FLYING = (FlightState.TAKEOFF, FlightState.MISSION, FlightState.HOLD, FlightState.LAND)
COMMANDS = ('arm', 'takeoff', 'start_mission', 'hold', 'land', 'disarm', 'kill')
#: Per command: the states it is accepted in, and the state it moves to.
ALLOWED = {
    'arm': ((FlightState.DISARMED,), FlightState.ARMED),
    'takeoff': ((FlightState.ARMED,), FlightState.TAKEOFF),
    'start_mission': ((FlightState.ARMED, FlightState.HOLD, FlightState.TAKEOFF),
                      FlightState.MISSION),
    'hold': ((FlightState.TAKEOFF, FlightState.MISSION, FlightState.LAND), FlightState.HOLD),
    'land': ((FlightState.TAKEOFF, FlightState.MISSION, FlightState.HOLD), FlightState.LAND),
    'disarm': ((FlightState.ARMED,), FlightState.DISARMED),
    'kill': (tuple(FlightState), FlightState.DISARMED),
}
#: Why the kernel moved a vehicle, by code (0: it did not), and where to.
GEOFENCE, POSE_LOST, POSE_STALE, LANDED = 1, 2, 3, 4
REASONS = {GEOFENCE: ('geofence', LAND), POSE_LOST: ('pose lost', LAND),
           POSE_STALE: ('pose stale', HOLD), LANDED: ('landed', DISARMED)}
#: The land detector's stages, by their code in :data:`MEMORY` ``land_stage``.
LAND_STAGES = ('in air', 'ground contact', 'maybe landed', 'landed')
IN_AIR, GROUND_CONTACT, MAYBE_LANDED, LANDED_STAGE = range(len(LAND_STAGES))


@dataclass(frozen=True)
class FlightConfig:
    """Takeoff, landing and failsafe settings."""

    takeoff_altitude_m: float = spec(1.0, low=0.1, high=100.0, unit='m')
    takeoff_duration_s: float = spec(3.0, low=0.5, high=60.0, unit='s')
    #: A landing descends this fast down to ``land_crawl_altitude_m``.
    land_speed_m_s: float = spec(0.5, low=0.05, high=3.0, unit='m/s')
    #: ... and from there on (or from where it starts, if lower) this fast, to touch down softly.
    land_crawl_speed_m_s: float = spec(0.2, low=0.05, high=1.0, unit='m/s')
    land_crawl_altitude_m: float = spec(0.6, low=0.0, high=100.0, unit='m')
    #: Land detector: slower than this vertically is no vertical motion (ground contact).
    land_detect_vz_m_s: float = spec(0.1, low=0.01, high=1.0, unit='m/s')
    #: ... slower than this horizontally is no horizontal motion (ground contact).
    land_detect_vxy_m_s: float = spec(0.5, low=0.01, high=5.0, unit='m/s')
    #: ... Euler rates below this are not rotating (maybe landed).
    land_detect_rotation_rad_s: float = spec(0.35, low=0.01, high=10.0, unit='rad/s')
    #: ... collective thrust commanded below this fraction of the nominal hover thrust is the
    #: ground carrying the weight (maybe landed).
    land_low_thrust: float = spec(0.5, low=0.01, high=0.9)
    #: ... with the pose lost (the estimated velocity drifts on dead reckoning), a specific
    #: force along body z above this fraction of g, while the thrust is low, is the ground
    #: carrying the weight (ground contact): in the air low thrust reads less than that.
    land_support_g: float = spec(0.8, low=0.6, high=0.99)
    #: ... the time the three stages take when their conditions hold throughout (a third each).
    land_trigger_time_s: float = spec(1.0, low=0.03, high=10.0, unit='s')
    #: A pose older than this: hold on the estimate.
    pose_timeout_s: float = spec(0.1, low=0.001, high=10.0, unit='s')
    #: A pose older than this: land.
    land_timeout_s: float = spec(2.0, low=0.01, high=60.0, unit='s')
    geofence_min_m: tuple[float, ...] = spec((-50.0, -50.0, -1.0), low=-1e4, high=1e4,
                                             length=3, unit='m')
    geofence_max_m: tuple[float, ...] = spec((50.0, 50.0, 50.0), low=-1e4, high=1e4,
                                             length=3, unit='m')

    def __post_init__(self) -> None:
        if self.land_crawl_speed_m_s > self.land_speed_m_s:
            raise ValueError(f'land_crawl_speed_m_s: must be at most land_speed_m_s '
                             f'{self.land_speed_m_s:g}, got {self.land_crawl_speed_m_s:g}')
        if self.land_detect_vz_m_s > 0.5 * self.land_crawl_speed_m_s:
            raise ValueError(f'land_detect_vz_m_s: must be at most half land_crawl_speed_m_s '
                             f'{self.land_crawl_speed_m_s:g} (a crawling descent is motion), '
                             f'got {self.land_detect_vz_m_s:g}')


@dataclass(frozen=True)
class OperatorCommand:
    """One scripted operator command of a simulated flight."""

    t_s: float = spec(low=0.0, high=1e5, unit='s')
    command: str = spec(choices=COMMANDS)


@dataclass(frozen=True)
class FlightPlan:
    """How a simulated flight starts and what its operator does, in time order: ``mission``
    flies the trajectory from t = 0 (the default); ``disarmed`` waits for ``commands``, e.g.
    arm, takeoff, start_mission, land. Run by the headless runner and, with
    ``initial_state: scenario``, by ``smc_node``."""

    initial_state: str = spec('mission', choices=('disarmed', 'mission'))
    commands: tuple[OperatorCommand, ...] = spec(())

    def __post_init__(self) -> None:
        times = [c.t_s for c in self.commands]
        if times != sorted(times):
            raise ValueError(f'commands: must be in time order, got t_s {times}')


#: The failsafe and reference settings the kernel reads.
PARAMS = np.dtype([
    ('takeoff_altitude', F8), ('takeoff_duration', F8), ('land_speed', F8),
    ('crawl_speed', F8), ('crawl_altitude', F8), ('detect_vz', F8), ('detect_vxy', F8),
    ('detect_rotation', F8), ('low_thrust', F8),  # N: the fraction times the hover thrust
    ('support', F8),  # m/s²: land_support_g times g
    ('stage_time', F8),  # each land detector stage, s
    ('pose_timeout', F8), ('land_timeout', F8), ('geofence_min', F8, 3), ('geofence_max', F8, 3),
])

#: One vehicle's flight state.
MEMORY = np.dtype([
    ('state', np.int64),  # a code of STATES
    ('since', F8),  # when it entered that state, s
    ('anchor', F8, 3),  # where it was then (hold, takeoff and landing start there), m
    ('yaw', F8),  # its yaw then, rad
    ('epoch', np.int64),  # in the mission: which of FlightManager.epochs it started at
    ('thrust', F8),  # the collective thrust the controller last commanded, N
    ('specific_force', F8),  # measured along body z at the newest IMU sample, m/s² (NaN: none)
    ('land_stage', np.int64),  # the land detector's, a code of LAND_STAGES
    ('contact_since', F8),  # since when the ground contact condition holds (inf: it does not)
    ('low_since', F8),  # since when the maybe-landed condition holds (inf: it does not)
])


def pack_params(cfg: FlightConfig, hover_thrust_n: float, gravity_m_s2: float) -> np.ndarray:
    """The (1,) :data:`PARAMS` record of a configuration, for a vehicle whose nominal hover
    thrust (its weight) is ``hover_thrust_n``, under gravity ``gravity_m_s2``."""
    p = np.zeros(1, PARAMS)
    p['takeoff_altitude'], p['takeoff_duration'] = cfg.takeoff_altitude_m, cfg.takeoff_duration_s
    p['land_speed'], p['crawl_speed'] = cfg.land_speed_m_s, cfg.land_crawl_speed_m_s
    p['crawl_altitude'] = cfg.land_crawl_altitude_m
    p['detect_vz'], p['detect_vxy'] = cfg.land_detect_vz_m_s, cfg.land_detect_vxy_m_s
    p['detect_rotation'] = cfg.land_detect_rotation_rad_s
    p['low_thrust'] = cfg.land_low_thrust * hover_thrust_n
    p['support'] = cfg.land_support_g * gravity_m_s2
    p['stage_time'] = cfg.land_trigger_time_s / 3.0
    p['pose_timeout'], p['land_timeout'] = cfg.pose_timeout_s, cfg.land_timeout_s
    p['geofence_min'], p['geofence_max'] = cfg.geofence_min_m, cfg.geofence_max_m
    return p


class Transition(NamedTuple):
    """One change of flight state."""

    t: float
    vehicle: int
    before: str
    after: str
    reason: str


# --- the per-step kernel --------------------------------------------------------------------------

@inlined
def _held(since: float, holds: bool, t: float) -> float:
    """Since when a condition holds continuously, given whether it holds at t (inf: not)."""
    if not holds:
        return math.inf
    return min(since, t)


@inlined
def land_detector(p, m, t: float, vel, rates, pose_age: float) -> int:
    """The land detector's stage at t (a code of :data:`LAND_STAGES`), from the estimated
    velocity, the Euler rates and the thrust last commanded, each stage's condition held for
    ``stage_time`` after the stage before it was reached. It runs while landing (descent
    commanded): the one place that decides touchdown, and it never reads the height. With the
    pose older than ``pose_timeout`` the estimated velocity is dead reckoning, off by its
    drift (0.08 m/s after a 5 s descent, measured): ground contact is then the ground carrying
    the weight that the low thrust does not (the measured specific force)."""
    if pose_age <= p.pose_timeout:
        still = (abs(vel[2]) < p.detect_vz
                 and math.sqrt(vel[0] * vel[0] + vel[1] * vel[1]) < p.detect_vxy)
    else:
        still = m.thrust < p.low_thrust and m.specific_force > p.support
    rotating = False
    for a in range(3):
        rotating |= not abs(rates[a]) < p.detect_rotation
    m.contact_since = _held(m.contact_since, still, t)
    m.low_since = _held(m.low_since, still and not rotating and m.thrust < p.low_thrust, t)
    contact = m.contact_since + p.stage_time  # when ground contact was (or will be) reached
    if not t >= contact:
        m.land_stage = IN_AIR
    elif not t >= max(m.low_since, contact) + p.stage_time:
        m.land_stage = GROUND_CONTACT
    elif not t >= max(m.low_since, contact) + 2.0 * p.stage_time:
        m.land_stage = MAYBE_LANDED
    else:
        m.land_stage = LANDED_STAGE
    return m.land_stage


@inlined
def _go(m, state: int, t: float, pos, yaw: float) -> None:
    m.state, m.since, m.yaw = state, t, yaw
    m.land_stage, m.contact_since, m.low_since = IN_AIR, math.inf, math.inf
    for a in range(3):
        m.anchor[a] = pos[a]


@inlined
def failsafe(p, m, t: float, pos, yaw: float, pose_age: float) -> int:
    """Stale pose → hold, then land; out of the geofence → land. The reason code, 0 if none."""
    state = m.state
    if state < TAKEOFF:
        return 0
    outside = False
    for a in range(3):
        outside |= pos[a] < p.geofence_min[a] or pos[a] > p.geofence_max[a]
    if outside and state != LAND:
        _go(m, LAND, t, pos, yaw)
        return GEOFENCE
    if pose_age > p.land_timeout and state != LAND:
        _go(m, LAND, t, pos, yaw)
        return POSE_LOST
    if pose_age > p.pose_timeout and (state == TAKEOFF or state == MISSION):
        _go(m, HOLD, t, pos, yaw)
        return POSE_STALE
    return 0


@inlined
def _hold(ref, position, yaw: float) -> None:
    for a in range(3):
        ref.position[a] = position[a]
        ref.velocity[a] = ref.acceleration[a] = 0.0
    ref.yaw, ref.yaw_rate, ref.yaw_acceleration = yaw, 0.0, 0.0


@inlined
def _takeoff(p, m, elapsed: float, ref) -> None:
    """Minimum-jerk climb from the anchor to the takeoff altitude."""
    tau = min(max(elapsed / p.takeoff_duration, 0.0), 1.0)
    height = p.takeoff_altitude - m.anchor[2]
    _hold(ref, m.anchor, m.yaw)
    ref.position[2] += height * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    ref.velocity[2] = height * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / p.takeoff_duration
    ref.acceleration[2] = height * (60 * tau - 180 * tau**2 + 120 * tau**3) \
        / p.takeoff_duration**2


@inlined
def _landing(p, m, elapsed: float, ref) -> None:
    """Descend from the anchor at the landing speed to the crawl altitude, then at the crawl
    speed, on below the ground with no floor (as PX4 keeps its land speed set): the ground
    stops the vehicle wherever the estimate puts it, the controller then falls behind its
    reference and lowers the thrust, and the land detector ends the landing."""
    _hold(ref, m.anchor, m.yaw)
    fast = max(m.anchor[2] - p.crawl_altitude, 0.0) / p.land_speed  # s at the landing speed
    if elapsed < fast:
        ref.position[2], ref.velocity[2] = m.anchor[2] - p.land_speed * elapsed, -p.land_speed
    else:
        ref.position[2] = min(m.anchor[2], p.crawl_altitude) - p.crawl_speed * (elapsed - fast)
        ref.velocity[2] = -p.crawl_speed


@njit(cache=True)
def track(p, m, table, rows, t: float, pos, yaw: float, ref) -> bool:
    """What to track at t into ``ref``; whether the motors run. In the mission the record is
    ``table[rows[epoch]]`` (:meth:`Mission.rows`); with the motors off the reference holds
    where the vehicle is."""
    state, elapsed = m.state, t - m.since
    if state == MISSION:
        row = table[rows[m.epoch]]
        for a in range(3):
            ref.position[a], ref.velocity[a] = row.position[a], row.velocity[a]
            ref.acceleration[a] = row.acceleration[a]
        ref.yaw, ref.yaw_rate, ref.yaw_acceleration = (row.yaw, row.yaw_rate,
                                                       row.yaw_acceleration)
    elif state == HOLD:
        _hold(ref, m.anchor, m.yaw)
    elif state == TAKEOFF:
        _takeoff(p, m, elapsed, ref)
    elif state == LAND:
        _landing(p, m, elapsed, ref)
    else:
        _hold(ref, pos, yaw)
        return False
    return True


@njit(cache=True)
def vehicle_step(p, m, table, rows, t: float, pos, vel, euler, rates, pose_age: float, ref,
                 log) -> bool:
    """One vehicle's failsafes, land detector and reference at t (``ref``); whether its motors
    run. Each change is logged as (reason, state before) in ``log`` (2, 2), 0 if none. With no
    state yet (no pose) its motors stay off and its flight state unchanged. The caller stores
    the thrust it then commands in ``m.thrust`` (:func:`commanded`)."""
    log[0, 0] = log[1, 0] = 0
    if not math.isfinite(pose_age):
        _hold(ref, pos, euler[2])
        return False
    log[0, 1] = m.state
    log[0, 0] = failsafe(p, m, t, pos, euler[2], pose_age)
    log[1, 1] = m.state
    if m.state == LAND and land_detector(p, m, t, vel, rates, pose_age) == LANDED_STAGE:
        _go(m, DISARMED, t, pos, m.yaw)
        log[1, 0] = LANDED
    return track(p, m, table, rows, t, pos, euler[2], ref)


@njit(cache=True)
def commanded(m, thrust: float, active: bool) -> None:
    """The collective thrust commanded after :func:`vehicle_step` (none with the motors off),
    N, which the land detector reads at the next step."""
    m.thrust = thrust if active else 0.0


@njit(cache=True)
def changes(log) -> int:
    """How many changes one vehicle's step logged."""
    return (log[0, 0] != 0) + (log[1, 0] != 0)


def _step_batch(p, memory, table, rows, t: float, pos, vel, euler, rates, pose_age, ref,
                active, log) -> int:
    """:func:`vehicle_step` for every vehicle; how many changes they logged."""
    count = 0
    for i in prange(pos.shape[0]):
        active[i] = vehicle_step(p[0], memory[i], table, rows, t, pos[i], vel[i], euler[i],
                                 rates[i], pose_age[i], ref[i], log[i])
        count += changes(log[i])
    return count


_step_serial, _step_parallel = serial_and_parallel(_step_batch)


def _track_batch(p, memory, table, rows, t: float, pos, euler, ref) -> None:
    """The reference of every vehicle at t, its flight state unchanged."""
    for i in prange(pos.shape[0]):
        track(p[0], memory[i], table, rows, t, pos[i], euler[i, 2], ref[i])


_track_serial, _track_parallel = serial_and_parallel(_track_batch)
#: Batches at least this large run on all cores.
PARALLEL_FROM = 64


# --- the mission ---------------------------------------------------------------------------------

@inlined
def _copy(a, r) -> None:
    for k in range(3):
        r.position[k], r.velocity[k], r.acceleration[k] = (a.position[k], a.velocity[k],
                                                           a.acceleration[k])
    r.yaw, r.yaw_rate, r.yaw_acceleration = a.yaw, a.yaw_rate, a.yaw_acceleration


@inlined
def _between(table, i: int, s: float, h: float, on_grid: float, out, k: int) -> None:
    """``out[k]`` = the record at s ∈ [0, 1) of the way from ``table[i]`` to ``table[i + 1]``,
    h apart: on the grid (within ``on_grid`` s) the record itself; between, cubic Hermite
    (position from positions and velocities, velocity from velocities and accelerations,
    yaw likewise, the short way round) and acceleration linear."""
    a, b, r = table[i], table[i + 1], out[k]
    if s * h <= on_grid or (1.0 - s) * h <= on_grid:
        _copy(a if s * h <= on_grid else b, r)
        return
    h00, h10 = (1.0 + 2.0 * s) * (1.0 - s) ** 2, s * (1.0 - s) ** 2 * h
    h01, h11 = s * s * (3.0 - 2.0 * s), s * s * (s - 1.0) * h
    for j in range(3):
        r.position[j] = (h00 * a.position[j] + h10 * a.velocity[j] + h01 * b.position[j]
                         + h11 * b.velocity[j])
        r.velocity[j] = (h00 * a.velocity[j] + h10 * a.acceleration[j] + h01 * b.velocity[j]
                         + h11 * b.acceleration[j])
        r.acceleration[j] = (1.0 - s) * a.acceleration[j] + s * b.acceleration[j]
    yaw_b = a.yaw + wrap_angle(b.yaw - a.yaw)
    r.yaw = h00 * a.yaw + h10 * a.yaw_rate + h01 * yaw_b + h11 * b.yaw_rate
    r.yaw_rate = (h00 * a.yaw_rate + h10 * a.yaw_acceleration + h01 * b.yaw_rate
                  + h11 * b.yaw_acceleration)
    r.yaw_acceleration = (1.0 - s) * a.yaw_acceleration + s * b.yaw_acceleration


class Mission:
    """The mission trajectory as REFERENCE records at elapsed times, tabulated on a grid of
    ``period_s`` (the control period) in blocks, each computed in one vectorised call when the
    mission first reaches it. A time on the grid is looked up (the headless runner's and
    lockstep's steps: exactly the sampled record); a time between two grid points (a real-time
    stamp) is interpolated between them (:func:`_between`; within 1e-9 m of the sample at 1 ms,
    tested), since sampling a trajectory for one time costs 0.1-0.9 ms, as much as the rest of
    a 1 kHz step.
    """

    #: A time this close to a grid point is on it, s.
    ON_GRID_S = 1e-9
    #: Grid points per block, and how many blocks are kept.
    BLOCK, KEPT = 1024, 4

    def __init__(self, trajectory: Trajectory, period_s: float) -> None:
        self.trajectory = trajectory
        self._period = period_s
        self._blocks: dict[int, np.ndarray] = {}
        self._out = np.zeros(1, REFERENCE)
        self._rows = np.zeros(1, np.int64)

    def rows(self, t: float, epochs: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """(table, row per epoch): the mission's record at t for a vehicle that started it at
        ``epochs[k]`` is ``table[row[k]]``. The arrays are this mission's, valid until its next
        call."""
        if len(self._rows) != len(epochs):
            self._out, self._rows = np.zeros(len(epochs), REFERENCE), np.arange(len(epochs))
        for k, epoch in enumerate(epochs):
            steps = (t - epoch) / self._period
            near = round(steps)
            i = near if abs(steps - near) * self._period <= self.ON_GRID_S else math.floor(steps)
            block, row = divmod(i, self.BLOCK)
            _between(self._block(block), row, steps - i, self._period, self.ON_GRID_S,
                     self._out, k)
        return self._out, self._rows

    def grid(self, k0: int, k1: int, epochs: list[float]) -> tuple[np.ndarray, np.ndarray] | None:
        """The records :meth:`rows` gives at the grid times k·period, k0 ≤ k < k1, in one
        table: (table, (k1 − k0, len(epochs)) rows); None if an epoch is off the grid, where
        :meth:`rows` would interpolate."""
        steps = np.arange(k0, k1) * self._period
        count = len(epochs)
        table = np.empty((k1 - k0, count), REFERENCE)
        for e, epoch in enumerate(epochs):
            since = (steps - epoch) / self._period
            grid = np.round(since).astype(np.int64)
            if (np.abs(since - grid) * self._period > self.ON_GRID_S).any() or grid.min() < 0:
                return None
            blocks, rows = np.divmod(grid, self.BLOCK)
            for block in np.unique(blocks):
                on = blocks == block
                table[on, e] = self._block(int(block))[rows[on]]
        return table.reshape(-1), np.arange((k1 - k0) * count).reshape(k1 - k0, count)

    def _block(self, block: int) -> np.ndarray:
        """The records of grid points block·BLOCK … (block + 1)·BLOCK (one past, so that
        every row of the block has its successor)."""
        table = self._blocks.get(block)
        if table is None:
            if len(self._blocks) >= self.KEPT:
                del self._blocks[next(iter(self._blocks))]
            steps = block * self.BLOCK + np.arange(self.BLOCK + 1)
            table = self._blocks[block] = self.trajectory.sample(
                steps * self._period).records()
        return table


#: A controller's step fused into the flight manager's kernel, as
#: (kernel, its trailing arguments): one compiled call per step for the SMC and the PID.
#: The kernel takes the arguments of :func:`_step_batch`, runs :func:`vehicle_step`, then the
#: law and :func:`commanded` for every vehicle, and returns how many changes of flight state
#: were logged.
Fused = tuple


# --- the manager ---------------------------------------------------------------------------------

class FlightManager:
    """The state machine of N vehicles, with the reference it produces in each state."""

    def __init__(self, config: FlightConfig, mission: Mission, hover_thrust_n: float, n: int = 1,
                 initial: FlightState = FlightState.DISARMED,
                 gravity_m_s2: float = 9.80665) -> None:
        #: The nominal vehicle's weight, N: the land detector's low thrust is a fraction of it.
        self.hover_thrust_n = hover_thrust_n
        self.gravity_m_s2 = gravity_m_s2
        self.config = config
        self.mission = mission
        self.n = n
        self.memory = np.zeros(n, MEMORY)
        self.memory['state'] = STATES.index(initial)
        self.memory['contact_since'] = self.memory['low_since'] = np.inf
        self.memory['specific_force'] = np.nan
        #: When vehicles started the mission, s: its time is t minus one of these.
        self.epochs = [0.0]
        #: Every change of state, in order.
        self.events: list[Transition] = []
        self._log = np.zeros((n, 2, 2), np.int64)
        self._active = np.empty(n, np.bool_)
        parallel = n >= PARALLEL_FROM
        self._step = _step_parallel if parallel else _step_serial
        self._track = _track_parallel if parallel else _track_serial

    @property
    def config(self) -> FlightConfig:
        """The settings; they may change in flight (``smc_node``'s parameters)."""
        return self._config

    @config.setter
    def config(self, cfg: FlightConfig) -> None:
        self._config, self._params = cfg, pack_params(cfg, self.hover_thrust_n,
                                                      self.gravity_m_s2)

    @property
    def params(self) -> np.ndarray:
        """The settings packed for the kernels, (1,) record."""
        return self._params

    @property
    def states(self) -> np.ndarray:
        """(N,) state codes, indices of :data:`STATES`."""
        return self.memory['state']

    @property
    def state(self) -> FlightState:
        """The first vehicle's state."""
        return STATES[self.memory['state'][0]]

    def command(self, name: str, t: float, position: np.ndarray,
                yaw: np.ndarray) -> tuple[np.ndarray, str]:
        """Apply an operator command to every vehicle at its (N, 3) position and (N,) yaw:
        (N,) whether each accepted it, and the new state (or why not) of the first."""
        if name not in ALLOWED:
            return np.zeros(self.n, bool), f'unknown command {name!r}'
        sources, target = ALLOWED[name]
        before = self.memory['state'].copy()
        accepted = np.isin(before, [STATES.index(s) for s in sources])
        m = self.memory
        m['state'][accepted], m['since'][accepted] = STATES.index(target), t
        m['anchor'][accepted], m['yaw'][accepted] = position[accepted], yaw[accepted]
        m['land_stage'][accepted] = LAND_STAGES.index('in air')
        m['contact_since'][accepted] = m['low_since'][accepted] = np.inf
        if target == FlightState.MISSION and accepted.any():
            if t not in self.epochs:
                self.epochs.append(t)
            m['epoch'][accepted] = self.epochs.index(t)
        self.events += [Transition(t, int(i), STATES[before[i]].value, target.value, name)
                        for i in np.flatnonzero(accepted)]
        if accepted[0]:
            return accepted, f'{name}: now {target.value}'
        return accepted, f'{name} is not allowed in state {STATES[before[0]].value}'

    def step(self, t: float, state: VehicleState, pose_age: np.ndarray, ref: np.ndarray,
             law: Fused | None = None, specific_force: np.ndarray | None = None) -> np.ndarray:
        """Failsafes, then the reference each vehicle tracks now into the (N,) REFERENCE
        records ``ref``; (N,) whether its motors run (this manager's array, valid until its
        next step). With ``law``, a controller's step runs in the same kernel.
        ``specific_force``: (N,) measured along body z, m/s², for the land detector on dead
        reckoning (none: unknown, and then a vehicle without a pose never says landed)."""
        if specific_force is not None:
            self.memory['specific_force'] = specific_force
        table, rows = self.mission.rows(t, self.epochs)
        kernel, law_args = law if law is not None else (self._step, ())
        count = kernel(self._params, self.memory, table, rows, t, state.position,
                       state.velocity, state.euler, state.euler_rate, pose_age, ref,
                       self._active, self._log, *law_args)
        if count:
            self._record(t)
        return self._active

    def commanded(self, thrust: np.ndarray) -> None:
        """The (N,) collective thrusts a controller outside the kernel commanded after
        :meth:`step` (the fused laws store theirs), N: the land detector reads them."""
        self.memory['thrust'] = np.where(self._active, thrust, 0.0)

    def reference(self, t: float, state: VehicleState, ref: np.ndarray) -> None:
        """The reference each vehicle tracks at t into ``ref``, its flight state unchanged
        (what a recording compares against between two steps)."""
        table, rows = self.mission.rows(t, self.epochs)
        self._track(self._params, self.memory, table, rows, t, state.position, state.euler,
                    ref)

    def _record(self, t: float) -> None:
        for i, j in zip(*np.nonzero(self._log[:, :, 0])):
            self.record(t, int(i), *self._log[i, j])

    def record(self, t: float, vehicle: int, reason: int, before: int) -> None:
        """A change of state a kernel logged, (reason, state before), at t."""
        name, after = REASONS[reason]
        self.events.append(Transition(t, vehicle, STATES[before].value, STATES[after].value,
                                      name))
