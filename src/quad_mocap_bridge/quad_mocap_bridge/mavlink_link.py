"""The MAVLink 2 link from the companion computer to a flight controller (PX4 or ArduPilot).

Pure (no ROS): the bridge node hands it conditioned poses and the controller's setpoints, and
calls :meth:`MavlinkLink.poll` from a timer. Over one pymavlink connection (UDP, TCP or serial)
it sends:

- a heartbeat at ``heartbeat_hz`` as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER);
- each pose as ``VISION_POSITION_ESTIMATE`` (#102) or ``ODOMETRY`` (#331, frame
  ``MAV_FRAME_LOCAL_FRD``, child ``MAV_FRAME_BODY_FRD``), converted from ROS ENU/FLU to
  MAVLink NED/FRD, at most ``forward_rate_hz`` on the pose stamps, stamped in µs in the link's
  own time base: its clock (``now_ns``, monotonic) less the pose's age, so the stamp says when
  the pose was captured on the clock the autopilot synchronized with;
- the latest setpoint (:class:`Setpoint`, at one of the controller's output levels) at
  ``setpoint_rate_hz`` (> 2 Hz, as offboard requires), while the controller keeps sending them
  (:class:`OffboardStream`): motor voltages and thrust with torques as
  ``SET_ACTUATOR_CONTROL_TARGET`` (#139), attitude and thrust, or body rates and thrust, as
  ``SET_ATTITUDE_TARGET`` (#82), all converted from ROS FLU/ENU to MAVLink FRD/NED;
- answers to the autopilot's ``TIMESYNC`` requests on that same clock, which is how PX4 maps
  the pose stamps onto its own clock. A pose's capture stamp is never sent as it is: it may be
  on another clock (simulation time) or from another epoch (a replayed file); an age outside
  [0, ``MAX_POSE_AGE_S``] is not this clock's, so such a pose is stamped as captured when it
  is forwarded (counted in ``pose_stamps_rebased``).

Signing (MAVLink 2 only): with a key every outgoing frame is signed; with ``require_signing``
every incoming frame that is unsigned or badly signed is rejected and counted. Each message,
field by field: docs/mavlink.md.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from pymavlink import mavutil

from quad_core.config import ConfigError, spec
from quad_core.types import OUTPUT_LEVELS

#: rpy(π, 0, π/2) and rpy(π, 0, 0), as MAVROS and px4_ros_com write them (docs/mavlink.md, Frames).
NED_ENU_Q = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])
AIRCRAFT_BASELINK_Q = np.array([0.0, 1.0, 0.0, 0.0])
#: Connection strings that open a network link; anything else must be a serial device.
NETWORK_PREFIXES = ('udpin:', 'udpout:', 'tcp:', 'tcpin:')
SIGNING_KEY_BYTES = 32
#: Main modes that accept the setpoints: PX4 OFFBOARD, ArduCopter GUIDED.
CUSTOM_MODES = {'px4_offboard': 6, 'ardupilot_guided': 4}
#: A mode switch unanswered this long is sent again, at most MODE_TRIES times in all.
ACK_TIMEOUT_S = 1.0
MODE_TRIES = 3
#: Incoming frames read per poll at most, so a flood cannot starve the node.
MAX_READS = 200
#: No heartbeat from the autopilot for this long: the link is reported down.
LINK_TIMEOUT_S = 3.0
#: A pose older than this on the receiving clock was not captured on that clock (a replayed
#: file's epoch): its age is unknown, and it is stamped when forwarded.
MAX_POSE_AGE_S = 1.0
#: SET_ATTITUDE_TARGET type_mask: attitude and thrust (the three BODY_*_RATE_IGNORE bits), or
#: body rates and thrust (ATTITUDE_IGNORE).
ATTITUDE_MASK, RATES_MASK = 0b0000_0111, 0b1000_0000
#: SET_ACTUATOR_CONTROL_TARGET's group of the attitude controls: roll, pitch, yaw, throttle.
ATTITUDE_GROUP = 0
#: A body-rate setpoint beyond a MEMS gyro's full scale (2000 °/s) is no vehicle's.
MAX_BODY_RATE = math.radians(2000.0)
#: How far from 1 a setpoint quaternion's norm may be.
UNIT_TOLERANCE = 1e-3


# --- frames -------------------------------------------------------------------------------------

def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """A world vector (position, velocity) from ENU to NED: (x, y, z) → (y, x, −z)."""
    return np.array([v[1], v[0], -v[2]], dtype=float)


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """A body vector (rates) from FLU to FRD: (x, y, z) → (x, −y, −z)."""
    return np.array([v[0], -v[1], -v[2]], dtype=float)


def attitude_enu_to_ned(q_enu_flu: np.ndarray) -> np.ndarray:
    """The FLU body attitude in ENU as the FRD body attitude in NED, w ≥ 0.

    q_ned = NED_ENU_Q ⊗ q_enu ⊗ AIRCRAFT_BASELINK_Q; in Z-Y-X Euler angles that is
    (φ, θ, ψ) → (φ, −θ, π/2 − ψ).
    """
    q = quat_multiply(quat_multiply(NED_ENU_Q, np.asarray(q_enu_flu, dtype=float)),
                      AIRCRAFT_BASELINK_Q)
    return q if q[0] >= 0.0 else -q


def euler_zyx(q: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a unit quaternion, Z-Y-X, as VISION_POSITION_ESTIMATE takes them."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def covariance(position_std_m: float, attitude_std_rad: float) -> list[float]:
    """The 21-value upper triangle of a diagonal 6×6 pose covariance; NaN first: unknown."""
    out = [0.0] * 21
    if position_std_m == 0.0 or attitude_std_rad == 0.0:
        out[0] = math.nan
        return out
    for i, diagonal in enumerate((0, 6, 11, 15, 18, 20)):
        out[diagonal] = (position_std_m if i < 3 else attitude_std_rad) ** 2
    return out


# --- configuration ------------------------------------------------------------------------------

@dataclass(frozen=True)
class MavlinkConfig:
    """The link's settings; an empty ``url`` means no link."""

    #: pymavlink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT,
    #: tcpin:HOST:PORT, or a serial device such as /dev/ttyACM0; empty: no link.
    url: str = spec('')
    baud: int = spec(921600, low=1200, high=4000000, unit='baud')
    #: Our ids: the vehicle's system and MAV_COMP_ID_ONBOARD_COMPUTER.
    system_id: int = spec(1, low=1, high=255)
    component_id: int = spec(191, low=1, high=255)
    #: The autopilot's ids (MAV_COMP_ID_AUTOPILOT1).
    target_system: int = spec(1, low=1, high=255)
    target_component: int = spec(1, low=1, high=255)
    heartbeat_hz: float = spec(1.0, low=0.2, high=10.0, unit='Hz')
    forward: str = spec('vision_position_estimate',
                        choices=('vision_position_estimate', 'odometry', 'none'))
    #: Poses are forwarded at most this often, on their stamps (PX4's EKF2 wants 30–50 Hz).
    forward_rate_hz: float = spec(50.0, low=1.0, high=500.0, unit='Hz')
    #: Standard deviations sent in the covariance; 0: unknown (NaN, the autopilot's default).
    position_std_m: float = spec(0.0, low=0.0, high=100.0, unit='m')
    attitude_std_rad: float = spec(0.0, low=0.0, high=10.0, unit='rad')
    #: Forward the controller's setpoints, at the level it announces (its output.level).
    setpoints: bool = spec(False)
    #: The actuator group of the voltages level (SET_ACTUATOR_CONTROL_TARGET), which the
    #: autopilot must pass through to the motors.
    motor_group: int = spec(1, low=0, high=3)
    #: Offboard needs a stream above 2 Hz.
    setpoint_rate_hz: float = spec(50.0, low=2.0, low_open=True, high=500.0, unit='Hz')
    #: Stream this long before the mode switch is requested.
    warmup_s: float = spec(1.0, low=0.5, high=60.0, unit='s')
    #: No setpoint from the controller for this long: it has stopped, so the stream stops.
    setpoint_timeout_s: float = spec(0.2, low=0.01, high=0.5, unit='s')
    #: The mode switch requested after the warm-up; none: the pilot switches.
    mode_request: str = spec('none', choices=('none', *CUSTOM_MODES))
    #: A file with the 32-byte key (raw, or 64 hex digits); empty: unsigned.
    signing_key_file: str = spec('')
    require_signing: bool = spec(False)
    link_id: int = spec(1, low=0, high=255)

    def __post_init__(self) -> None:
        if self.url and not (self.url.startswith(NETWORK_PREFIXES) or
                             self.url.startswith('/dev/')):
            raise ValueError(f'url: must start with one of {", ".join(NETWORK_PREFIXES)} or '
                             f'be a serial device under /dev/, got {self.url!r}')
        if self.require_signing and not self.signing_key_file:
            raise ValueError('require_signing: needs signing_key_file')


class SigningKeyError(ConfigError):
    """The signing key file is missing or not a 32-byte key; the message names the file."""


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path``: 32 raw bytes, or 64 hex digits (whitespace around allowed)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f'{path}: cannot read the signing key: {exc.strerror}') from exc
    if len(data) == SIGNING_KEY_BYTES:
        return data
    text = data.strip()
    try:
        key = bytes.fromhex(text.decode('ascii')) if len(text) == 2 * SIGNING_KEY_BYTES else b''
    except (UnicodeDecodeError, ValueError):
        key = b''
    if len(key) != SIGNING_KEY_BYTES:
        raise SigningKeyError(f'{path}: a signing key must be {SIGNING_KEY_BYTES} raw bytes or '
                              f'{2 * SIGNING_KEY_BYTES} hex digits, got {len(data)} bytes')
    return key


def mavlink2() -> ModuleType:
    """pymavlink's dialect module, switched to MAVLink 2 (signing needs it).

    mavutil picks the wire protocol from the MAVLINK20 environment variable when a dialect is
    loaded, so it is set here, once, before the dialect is reloaded.
    """
    if mavutil.mavlink.WIRE_PROTOCOL_VERSION != '2.0':
        os.environ['MAVLINK20'] = '1'
        mavutil.set_dialect(mavutil.current_dialect)
    return mavutil.mavlink


def guard_replay_window(mav: Any) -> None:
    """Make a frame with a bad signature leave the replay window as it was.

    pymavlink 2.4.50 records a frame's timestamp for its (link, system, component) stream before
    it compares the signature, so one forged frame stamped far ahead would have every genuine
    frame after it rejected as old. Wrapped here: the window is restored when the check fails.
    """
    check = mav.check_signature

    def checked(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        window = mav.signing.stream_timestamps
        key = (msgbuf[-13], src_system, src_component)
        before = window.get(key)
        ok = check(msgbuf, src_system, src_component)
        if not ok and before is None:
            window.pop(key, None)
        elif not ok:
            window[key] = before
        return ok

    mav.check_signature = checked


# --- timing -------------------------------------------------------------------------------------

@dataclass
class RateGate:
    """Lets events through at most once per period on average, keeping the phase, so a 100 Hz
    stream gated at 50 Hz passes every other sample even with jitter. A gap longer than a period,
    or time going back, restarts it."""

    period_s: float
    next_s: float | None = None
    last_s: float | None = None
    #: Stamps are whole nanoseconds; closer than this to due is due (float rounding).
    EPS_S = 1e-9

    def due(self, t: float) -> bool:
        """Whether an event at ``t`` goes through (and, if so, that it went)."""
        restart = self.next_s is None or self.last_s is None or t < self.last_s
        self.last_s = t
        if not restart and t < self.next_s - self.EPS_S:
            return False
        late = restart or t - self.next_s >= self.period_s
        self.next_s = t + self.period_s if late else self.next_s + self.period_s
        return True

    def reset(self) -> None:
        self.next_s = self.last_s = None


class Phase(str, Enum):
    """Where the offboard setpoint stream is."""

    IDLE = 'idle'            # no setpoint yet: nothing streamed
    WARMING = 'warming'      # streaming for less than warmup_s
    STREAMING = 'streaming'  # streaming; the mode may be switched (by us or by the pilot)
    REQUESTED = 'requested'  # our mode switch is waiting for the autopilot's COMMAND_ACK
    OFFBOARD = 'offboard'    # the autopilot accepted our mode switch
    STOPPED = 'stopped'      # the controller stopped: no stream, the autopilot's failsafe acts


@dataclass
class OffboardStream:
    """The offboard rules, on the receive clock: stream while the controller sends setpoints,
    request the mode switch (once per link, if configured) after ``warmup_s`` of streaming,
    and stop streaming when the controller has been silent for ``setpoint_timeout_s``.

    Stopping is the safe end: PX4 leaves offboard after COM_OF_LOSS_T and runs
    COM_OBL_RC_ACT, ArduPilot GUIDED times out after GUID_TIMEOUT; a stale setpoint is never
    repeated. A stream that resumes warms up again but never re-requests the mode, so a vehicle
    that failed safe is only taken over again by the pilot or the ground station.
    """

    warmup_s: float
    timeout_s: float
    request_mode: bool
    phase: Phase = Phase.IDLE
    last_setpoint_s: float = -math.inf
    since_s: float = 0.0
    requested_s: float = 0.0
    tries: int = 0
    stops: int = 0
    refused: int = 0

    def on_setpoint(self, now: float) -> None:
        self.last_setpoint_s = now
        if self.phase in (Phase.IDLE, Phase.STOPPED):
            self.phase, self.since_s = Phase.WARMING, now

    def update(self, now: float) -> tuple[bool, bool]:
        """(keep streaming, send the mode switch now)."""
        if self.phase in (Phase.IDLE, Phase.STOPPED):
            return False, False
        if now - self.last_setpoint_s > self.timeout_s:
            self.phase = Phase.STOPPED
            self.stops += 1
            return False, False
        if self.phase == Phase.WARMING and now - self.since_s >= self.warmup_s:
            self.phase = Phase.STREAMING
        first = self.phase == Phase.STREAMING and self.request_mode and self.tries == 0
        again = self.phase == Phase.REQUESTED and now - self.requested_s >= ACK_TIMEOUT_S
        if again and self.tries >= MODE_TRIES:
            self.phase, self.refused = Phase.STREAMING, self.refused + 1
            return True, False
        if first or again:
            self.phase, self.requested_s, self.tries = Phase.REQUESTED, now, self.tries + 1
        return True, first or again

    def on_ack(self, accepted: bool) -> None:
        """The autopilot's answer to our mode switch."""
        if self.phase != Phase.REQUESTED:
            return
        self.phase = Phase.OFFBOARD if accepted else Phase.STREAMING
        self.refused += not accepted


@dataclass(frozen=True)
class Setpoint:
    """One control step's setpoint at one of :data:`OUTPUT_LEVELS`, in ROS frames (REP-103:
    world ENU, body FLU), normalized as the autopilot takes it; the link converts the frames.

    - ``voltages``: ``motors``, per rotor V / V_max, in [0, 1];
    - ``thrust_torques``: ``thrust`` and ``torque`` (about x, y, z), each over the airframe's
      largest torque about that axis, in [−1, 1];
    - ``attitude_thrust``: ``thrust`` and ``quaternion`` (w, x, y, z);
    - ``rates_thrust``: ``thrust`` and ``body_rates`` (p, q, r), rad/s.

    ``thrust`` is F / F_max in [0, 1]; out-of-range thrusts, torques and voltages are clipped.
    """

    level: str
    thrust: float = 0.0
    quaternion: np.ndarray | None = None
    body_rates: np.ndarray | None = None
    torque: np.ndarray | None = None
    motors: np.ndarray | None = None

    #: The field each level commands, and its length.
    TARGETS = {'voltages': ('motors', 4), 'thrust_torques': ('torque', 3),
               'attitude_thrust': ('quaternion', 4), 'rates_thrust': ('body_rates', 3)}

    @property
    def target(self) -> np.ndarray:
        """The level's commanded vector (motors, torque, quaternion or body rates)."""
        return getattr(self, self.TARGETS[self.level][0])


def implausible(sp: Setpoint) -> str | None:
    """Why ``sp`` cannot be a controller's setpoint, or None."""
    if sp.level not in OUTPUT_LEVELS:
        return f'unknown level {sp.level!r}'
    name, size = Setpoint.TARGETS[sp.level]
    target = sp.target
    if target is None or np.shape(target) != (size,):
        return f'{sp.level}: needs {name} of {size} values'
    if not (math.isfinite(sp.thrust) and np.all(np.isfinite(target))):
        return f'{sp.level}: not finite'
    if name == 'quaternion' and abs(float(np.linalg.norm(target)) - 1.0) > UNIT_TOLERANCE:
        return f'{sp.level}: not a unit quaternion'
    if name == 'body_rates' and np.max(np.abs(target)) > MAX_BODY_RATE:
        return f'{sp.level}: body rate beyond {MAX_BODY_RATE:.1f} rad/s'
    return None


def clipped(sp: Setpoint) -> tuple[Setpoint, bool, bool]:
    """``sp`` with its thrust in [0, 1], torques in [−1, 1] and voltages in [0, 1]; (the
    setpoint, whether the thrust was clipped, whether a torque or voltage was)."""
    thrust = min(1.0, max(0.0, sp.thrust))
    name = Setpoint.TARGETS[sp.level][0]
    target = np.asarray(sp.target, dtype=float)
    bounded = {'torque': (-1.0, 1.0), 'motors': (0.0, 1.0)}.get(name)
    controls = target if bounded is None else np.clip(target, *bounded)
    out = dataclasses.replace(sp, thrust=thrust, **{name: controls})
    return out, thrust != sp.thrust, bool(np.any(controls != target))


@dataclass
class SetpointJoin:
    """Pairs the thrust with the attitude setpoint or the body rates of one control step,
    which the controller publishes on two topics with the same stamp; either may arrive first."""

    thrust: tuple[int, float] | None = None
    target: tuple[int, np.ndarray] | None = None

    def on_thrust(self, stamp_ns: int, thrust_n: float) -> tuple[np.ndarray, float] | None:
        self.thrust = (stamp_ns, thrust_n)
        return self._pair()

    def on_target(self, stamp_ns: int, values: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The attitude quaternion or the body rates of the step stamped ``stamp_ns``."""
        self.target = (stamp_ns, np.asarray(values, dtype=float))
        return self._pair()

    def _pair(self) -> tuple[np.ndarray, float] | None:
        """(the other half, thrust N) once both halves of one stamp are in."""
        if self.thrust is None or self.target is None or self.thrust[0] != self.target[0]:
            return None
        pair = (self.target[1], self.thrust[1])
        self.thrust = self.target = None
        return pair


# --- the link -----------------------------------------------------------------------------------

@dataclass
class LinkCounters:
    """What the link sent, received and refused."""

    heartbeats_sent: int = 0
    poses_sent: int = 0
    #: Poses not sent because they came faster than forward_rate_hz.
    poses_skipped: int = 0
    setpoints_received: int = 0
    setpoints_sent: int = 0
    #: Implausible setpoints (not finite, malformed, not a unit quaternion, an absurd rate,
    #: another level than the stream's), dropped.
    setpoints_rejected: int = 0
    thrust_clipped: int = 0
    #: Setpoints with a torque beyond [−1, 1] or a voltage beyond [0, 1] of the maximum.
    controls_clipped: int = 0
    #: Times the controller stopped and the stream with it.
    stream_stops: int = 0
    mode_requests: int = 0
    #: Mode switches denied, or unanswered after MODE_TRIES tries.
    mode_refused: int = 0
    messages_received: int = 0
    heartbeats_received: int = 0
    #: Unsigned or badly signed frames rejected (require_signing).
    signature_rejected: int = 0
    #: Unsigned or badly signed frames let through (a key, but require_signing off).
    unverified_accepted: int = 0
    receive_errors: int = 0
    #: TIMESYNC requests of the autopilot answered (so it can map our µs stamps onto its clock).
    timesync_replies: int = 0
    #: Poses whose age was not plausible (another clock or epoch), stamped when forwarded.
    pose_stamps_rebased: int = 0
    send_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


def open_connection(config: MavlinkConfig) -> Any:
    """The pymavlink connection for ``config.url`` (MAVLink 2)."""
    mavlink2()
    try:
        return mavutil.mavlink_connection(config.url, baud=config.baud,
                                          source_system=config.system_id,
                                          source_component=config.component_id)
    except OSError as exc:
        raise ConfigError(f'url: cannot open {config.url}: {exc}') from exc


@dataclass
class MavlinkLink:
    """One MAVLink 2 connection to the autopilot; times are the caller's monotonic seconds."""

    config: MavlinkConfig
    connection: Any
    start_s: float
    counters: LinkCounters = field(default_factory=LinkCounters)
    #: Incremented when the pose stream restarts (ODOMETRY / VISION_POSITION_ESTIMATE field).
    reset_counter: int = 0
    last_heartbeat_s: float | None = None
    #: The link's time base (ns): the forwarded poses' stamps and the TIMESYNC replies.
    now_ns: Callable[[], int] = time.monotonic_ns

    def __post_init__(self) -> None:
        cfg, self.mav = self.config, mavlink2()
        self.stream = OffboardStream(cfg.warmup_s, cfg.setpoint_timeout_s,
                                     cfg.mode_request != 'none')
        self._heartbeat = RateGate(1.0 / cfg.heartbeat_hz)
        self._poses = RateGate(1.0 / cfg.forward_rate_hz)
        self._setpoints = RateGate(1.0 / cfg.setpoint_rate_hz)
        self._setpoint: Setpoint | None = None
        #: The level of the first setpoint taken; the stream never changes it.
        self.level: str | None = None
        #: Why the last setpoint was rejected.
        self.last_rejection = ''
        self._covariance = covariance(cfg.position_std_m, cfg.attitude_std_rad)
        if cfg.signing_key_file:
            self.connection.setup_signing(load_signing_key(cfg.signing_key_file),
                                          sign_outgoing=True,
                                          allow_unsigned_callback=self._allow_unverified,
                                          link_id=cfg.link_id)
            guard_replay_window(self.connection.mav)

    @classmethod
    def open(cls, config: MavlinkConfig, now: float,
             now_ns: Callable[[], int] = time.monotonic_ns) -> MavlinkLink:
        """Check the key, then open the connection of ``config.url``."""
        if config.signing_key_file:
            load_signing_key(config.signing_key_file)
        return cls(config, open_connection(config), now, now_ns=now_ns)

    def close(self) -> None:
        """Close the connection; the setpoint stream ends with it (see OffboardStream)."""
        self.connection.close()

    def _allow_unverified(self, _mav: Any, _msg_id: int) -> bool:
        """pymavlink's verdict on an unsigned or badly signed frame (it counts rejections as
        BAD_DATA 'Invalid signature')."""
        if self.config.require_signing:
            return False
        self.counters.unverified_accepted += 1
        return True

    def _send(self, msg: Any) -> bool:
        try:
            self.connection.mav.send(msg)
        except OSError:  # a serial port gone; UDP errors are swallowed by pymavlink
            self.counters.send_errors += 1
            return False
        return True

    # --- poses ----------------------------------------------------------------------------------

    def forward_pose(self, stamp: float, position: np.ndarray, quaternion: np.ndarray,
                     age_s: float = 0.0) -> bool:
        """Send a conditioned ENU/FLU pose if forwarding is on and it is due (on its capture
        stamp, s); ``age_s``: how long ago it was captured, which sets its MAVLink stamp."""
        if self.config.forward == 'none':
            return False
        if not self._poses.due(stamp):
            self.counters.poses_skipped += 1
            return False
        usec = self.pose_usec(age_s)
        p, q = enu_to_ned(position), attitude_enu_to_ned(quaternion)
        if self.config.forward == 'odometry':
            nan3 = (math.nan,) * 3
            msg = self.mav.MAVLink_odometry_message(
                usec, self.mav.MAV_FRAME_LOCAL_FRD, self.mav.MAV_FRAME_BODY_FRD, *p, list(q),
                *nan3, *nan3, self._covariance, [math.nan] + [0.0] * 20, self.reset_counter,
                self.mav.MAV_ESTIMATOR_TYPE_MOCAP, 0)
        else:
            msg = self.mav.MAVLink_vision_position_estimate_message(
                usec, *p, *euler_zyx(q), self._covariance, self.reset_counter)
        sent = self._send(msg)
        self.counters.poses_sent += sent
        return sent

    def pose_usec(self, age_s: float) -> int:
        """The stamp of a pose captured ``age_s`` ago, µs on the link's clock."""
        if not 0.0 <= age_s <= MAX_POSE_AGE_S:
            self.counters.pose_stamps_rebased += not -MAX_POSE_AGE_S <= age_s <= 0.0
            age_s = 0.0  # a little ahead is skew between clocks; more is another epoch
        return max(0, (self.now_ns() - round(age_s * 1e9)) // 1000)

    def reset_pose_stream(self) -> None:
        """The pose track restarted (e.g. time jumped back): tell the autopilot's estimator."""
        self._poses.reset()
        self.reset_counter = (self.reset_counter + 1) % 256

    # --- setpoints ------------------------------------------------------------------------------

    def set_setpoint(self, now: float, setpoint: Setpoint) -> bool:
        """Take the controller's latest setpoint (streamed by :meth:`poll`); False if dropped:
        implausible, or of another level than the stream's first."""
        if not self.config.setpoints:
            return False
        reason = implausible(setpoint)
        if reason is None and self.level not in (None, setpoint.level):
            reason = f'{setpoint.level}: the stream is at {self.level}'
        if reason is not None:
            self.reject_setpoint(reason)
            return False
        self.counters.setpoints_received += 1
        self._setpoint, thrust_clipped, controls_clipped = clipped(setpoint)
        self.counters.thrust_clipped += thrust_clipped
        self.counters.controls_clipped += controls_clipped
        self.level = setpoint.level
        self.stream.on_setpoint(now)
        return True

    def reject_setpoint(self, reason: str) -> None:
        """Count a setpoint that cannot be sent (also one the node found malformed)."""
        self.counters.setpoints_rejected += 1
        self.last_rejection = reason

    def _setpoint_msg(self, now: float, sp: Setpoint) -> Any:
        m, cfg = self.mav, self.config
        if sp.level in ('voltages', 'thrust_torques'):
            group, controls = ((cfg.motor_group, list(sp.motors)) if sp.level == 'voltages' else
                               (ATTITUDE_GROUP, [*flu_to_frd(sp.torque), sp.thrust]))
            usec = max(0, round((now - self.start_s) * 1e6))
            return m.MAVLink_set_actuator_control_target_message(
                usec, group, cfg.target_system, cfg.target_component,
                [float(c) for c in controls] + [0.0] * (8 - len(controls)))
        if sp.level == 'attitude_thrust':
            mask, q, rates = ATTITUDE_MASK, attitude_enu_to_ned(sp.quaternion), np.zeros(3)
        else:  # the attitude ignored: a valid quaternion all the same (zero rotation)
            mask, q, rates = RATES_MASK, np.array([1.0, 0.0, 0.0, 0.0]), flu_to_frd(sp.body_rates)
        boot_ms = int((now - self.start_s) * 1000) & 0xFFFFFFFF
        return m.MAVLink_set_attitude_target_message(
            boot_ms, cfg.target_system, cfg.target_component, mask, [float(v) for v in q],
            *(float(r) for r in rates), sp.thrust)

    def _mode_msg(self) -> Any:
        m = self.mav
        return m.MAVLink_command_long_message(
            self.config.target_system, self.config.target_component, m.MAV_CMD_DO_SET_MODE,
            self.stream.tries - 1, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            CUSTOM_MODES[self.config.mode_request], 0, 0, 0, 0, 0)

    # --- the periodic work ----------------------------------------------------------------------

    def poll(self, now: float) -> None:
        """Read what came in, send the heartbeat and the setpoint stream when due."""
        self._receive(now)
        if self._heartbeat.due(now):
            self.counters.heartbeats_sent += self._send(self.mav.MAVLink_heartbeat_message(
                self.mav.MAV_TYPE_ONBOARD_CONTROLLER, self.mav.MAV_AUTOPILOT_INVALID, 0, 0,
                self.mav.MAV_STATE_ACTIVE, 3))
        stream, request = self.stream.update(now)
        self.counters.stream_stops = self.stream.stops
        self.counters.mode_refused = self.stream.refused
        if stream and self._setpoints.due(now):
            self.counters.setpoints_sent += self._send(self._setpoint_msg(now, self._setpoint))
        elif not stream:
            self._setpoints.reset()
        if request:
            self.counters.mode_requests += self._send(self._mode_msg())

    def _receive(self, now: float) -> None:
        for _ in range(MAX_READS):
            try:
                msg = self.connection.recv_msg()
            except (OSError, self.mav.MAVError):
                self.counters.receive_errors += 1
                return
            if msg is None:
                return
            self._on_message(now, msg)

    def _on_message(self, now: float, msg: Any) -> None:
        kind = msg.get_type()
        if kind == 'BAD_DATA':
            if 'signature' in str(msg.reason):
                self.counters.signature_rejected += 1
            else:
                self.counters.receive_errors += 1
            return
        self.counters.messages_received += 1
        if msg.get_srcSystem() != self.config.target_system:
            return
        if kind == 'HEARTBEAT' and msg.type != self.mav.MAV_TYPE_GCS:
            self.counters.heartbeats_received += 1
            self.last_heartbeat_s = now
        elif kind == 'COMMAND_ACK' and msg.command == self.mav.MAV_CMD_DO_SET_MODE:
            self.stream.on_ack(msg.result == self.mav.MAV_RESULT_ACCEPTED)
            self.counters.mode_refused = self.stream.refused
        elif kind == 'TIMESYNC' and msg.tc1 == 0:  # a request; the answer carries our time
            self.counters.timesync_replies += self._send(
                self.mav.MAVLink_timesync_message(self.now_ns(), msg.ts1))

    def link_up(self, now: float) -> bool:
        """Whether the autopilot's heartbeat was heard in the last LINK_TIMEOUT_S."""
        return self.last_heartbeat_s is not None and now - self.last_heartbeat_s < LINK_TIMEOUT_S
