"""The wire contract: every topic of the suite, and each kind of value's message both ways.

:data:`TOPICS` names each topic with its message type, QoS role, the ``header.frame_id`` it
carries where the contract fixes one, the nodes at either end and what it means; every node,
the wiring, eval and replay take them from here, and the nodes create their endpoints only
through :func:`advertise` and :func:`subscribe`. ``docs/wire.md`` is this table in words
(``tests/test_wire.py`` checks that they agree).

Frames follow REP-103: ``world`` is ENU, ``base_link`` is FLU. The paper's torques are τ1 about
body y (pitch), τ2 about body x (roll) and τ3 about z (eq. (2), docs/errata.md item 1), so a
wrench carries force.z = F and torque = (τ2, τ1, τ3) about body (x, y, z).

Each value kind has ``encode_*`` (values → message) and ``decode_*`` (message → values). The
encoders are the nodes' hot path (several messages per 2 ms step): one ``tolist()`` per vector,
and a step's messages may share one stamp (a ``Time``; a float is converted). The decoders are
strict: a missing field, other joint names, a wrong length or another frame than the contract's
raises :class:`WireError` naming the topic and the field. They read attributes only, so they
take rclpy messages and the ``rosbags``-deserialised messages of eval alike; the field paths
each one reads are its ``*_FIELDS``.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, QuaternionStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String

from quad_core.rotation import euler_from_quat, euler_rates_from_body
from quad_core.types import FLIGHT_STATES, OUTPUT_LEVELS

WORLD, BODY = 'world', 'base_link'
#: The joint names of a motor command, and of the sliding surfaces (eq. (7a)–(7f)).
ROTOR_NAMES = ('rotor_1', 'rotor_2', 'rotor_3', 'rotor_4')
SURFACE_NAMES = ('s_x', 's_y', 's_z', 's_theta', 's_phi', 's_psi')
#: The paper's (τ1, τ2, τ3) in body (x, y, z) order: (τ2, τ1, τ3).
BODY_XYZ = [1, 0, 2]
#: The mocap body of the suite's own wiring.
DEFAULT_BODY = 'quad'
#: The nodes of the suite, and ``./quad replay``'s stand-in for the simulator.
SUITE_NODES = ('recorder', 'quad_mocap_bridge', 'quad_smc', 'quad_sim')
REPLAY_NODE = 'quad_replay'


class WireError(ValueError):
    """A message that is not what the contract says; the message names the topic and field."""


# --- QoS ---------------------------------------------------------------------------------------

#: Reliable with a deep history, so that a recorder that lags behind is never starved.
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
#: The last message kept for subscribers that come later (states, readiness).
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Reliable with a shallow queue: status reports, and subscribers that want fresh messages only.
SHALLOW = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: The ``sensor_qos`` choices: SensorDataQoS in real time, as sensors are; reliable in lockstep,
#: where every sample must reach the controller and the recorder.
SENSOR_QOS = {'sensor_data': qos_profile_sensor_data, 'reliable': RELIABLE}
#: The QoS roles of :data:`TOPICS`; ``sensor`` is one of :data:`SENSOR_QOS`, chosen per node.
QOS = {'reliable': RELIABLE, 'latched': LATCHED, 'shallow': SHALLOW}
QOS_ROLES = ('sensor', *QOS)


# --- the topics --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Topic:
    """One topic of the suite. A name with ``<body>`` or ``<node>`` stands for one per body or
    node; a node may take another name for a topic by parameter, never another type or QoS."""

    name: str
    type: type
    #: One of :data:`QOS_ROLES`, what the publishers offer.
    qos: str
    #: The value kind: which ``encode_*`` / ``decode_*`` carry it.
    kind: str
    #: ``header.frame_id`` (and an Odometry's ``child_frame_id``) as the contract fixes them;
    #: None: the header names no frame (JointState) or any (another source's).
    frame: str | None
    child_frame: str | None
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    meaning: str

    @property
    def type_name(self) -> str:
        """The ROS 2 type name, e.g. ``sensor_msgs/msg/Imu``."""
        return f'{self.type.__module__.split(".")[0]}/msg/{self.type.__name__}'

    def renamed(self, name: str) -> Topic:
        """This topic under the name a node was given (its type, QoS and frames kept)."""
        return dataclasses.replace(self, name=name)


SIM, SMC, BRIDGE = 'quad_sim', 'quad_smc', 'quad_mocap_bridge'
CLOCK = Topic('/clock', Clock, 'reliable', 'clock', None, None, (SIM, REPLAY_NODE), (BRIDGE, SMC),
              'simulation time, every `clock_every` steps; the clock of `use_sim_time` nodes')
TRUTH = Topic('/quad_sim/ground_truth', Odometry, 'reliable', 'odometry', WORLD, BODY,
              (SIM, REPLAY_NODE), (SMC,),
              'the true state: pose and world-frame velocity, body rates in the twist')
IMU = Topic('/quad_sim/imu', Imu, 'sensor', 'imu', BODY, None, (SIM, REPLAY_NODE), (SMC,),
            'gyro (rad/s) and specific force (m/s²), no orientation (REP-145)')
SIM_MOCAP = Topic('/quad_sim/mocap/pose', PoseStamped, 'sensor', 'pose', None, None, (SIM,),
                  (BRIDGE,), 'the emulated mocap, capture stamp, in `world`; the bridge takes '
                  'any source\'s name for its world frame')
DISTURBANCE = Topic('/quad_sim/disturbance', WrenchStamped, 'reliable', 'disturbance', None, None,
                    (), (SIM,), 'an operator\'s impulse: peak force (world, N) in `force`, '
                    'width `impulse_width_s`; any frame_id')
MOCAP = Topic('/vrpn_mocap/<body>/pose', PoseStamped, 'sensor', 'pose', WORLD, None,
              (BRIDGE, REPLAY_NODE), (SMC, SIM), 'the conditioned mocap pose of one body, '
              'capture stamp, as vrpn_mocap names it; the simulator waits for its echo')
DIAGNOSTICS = Topic('/diagnostics', DiagnosticArray, 'shallow', 'diagnostics', None, None,
                    (BRIDGE,), (), "the bridge's health: each body, the input, the MAVLink link")
MOTOR = Topic('/quad_smc/motor_command', JointState, 'reliable', 'motor', None, None, (SMC,),
              (SIM, BRIDGE, REPLAY_NODE), '`rotor_1`…`rotor_4`: effort = voltage after the '
              'limiter (V), velocity = target rotor speed (rad/s); stamped like its input')
REFERENCE = Topic('/quad_smc/reference', PoseStamped, 'reliable', 'pose', WORLD, None, (SMC,),
                  (), 'the desired position, and the desired yaw as a yaw-only quaternion')
WRENCH = Topic('/quad_smc/wrench', WrenchStamped, 'reliable', 'wrench', BODY, None, (SMC,),
               (BRIDGE,), 'force.z = collective thrust F (N), torque = (τ2, τ1, τ3) about '
               'body x, y, z (N·m)')
ATTITUDE = Topic('/quad_smc/attitude_setpoint', QuaternionStamped, 'reliable', 'attitude', WORLD,
                 None, (SMC,), (BRIDGE,), 'the converter\'s (φ_d, θ_d, ψ_d) as a quaternion')
BODY_RATE = Topic('/quad_smc/body_rate_setpoint', Vector3Stamped, 'reliable', 'body_rate', BODY,
                  None, (SMC,), (BRIDGE,), "the attitude stage's (p, q, r) setpoint, rad/s; "
                  'only at `output.level: rates_thrust`')
SURFACES = Topic('/quad_smc/sliding_surfaces', JointState, 'reliable', 'surfaces', None, None,
                 (SMC,), (), '`s_x` … `s_psi` in position: (s_x, s_y, s_z, s_θ, s_φ, s_ψ), '
                 'eq. (7a)–(7f)')
ESTIMATE = Topic('/quad_smc/estimate', Odometry, 'reliable', 'odometry', WORLD, BODY, (SMC,), (),
                 "the controller's state: pose and world velocity (body rates zero)")
FLIGHT_STATE = Topic('/quad_smc/flight_state', String, 'latched', 'flight_state', None, None,
                     (SMC,), (), 'the flight state, on each change')
OUTPUT_LEVEL = Topic('/quad_smc/output_level', String, 'latched', 'output_level', None, None,
                     (SMC,), (BRIDGE,), '`output.level`, once: which setpoints the bridge '
                     'forwards')
PATH_DESIRED = Topic('/quad_smc/path/desired', Path, 'reliable', 'path', WORLD, None, (SMC,), (),
                     'the reference, a pose every 0.1 s, its last `path_length`, at '
                     '`path_rate_hz` while subscribed')
PATH_ACTUAL = Topic('/quad_smc/path/actual', Path, 'reliable', 'path', WORLD, None, (SMC,), (),
                    'the estimate, a pose every 0.1 s, its last `path_length`, at '
                    '`path_rate_hz` while subscribed')
READY = Topic('/<node>/ready', String, 'latched', 'ready', None, None, SUITE_NODES,
              (SIM, REPLAY_NODE), '`ready`, or what the node waits for')

#: Every topic of the suite by name.
TOPICS = {t.name: t for t in (
    CLOCK, TRUTH, IMU, SIM_MOCAP, DISTURBANCE, MOCAP, DIAGNOSTICS, MOTOR, REFERENCE, WRENCH,
    ATTITUDE, BODY_RATE, SURFACES, ESTIMATE, FLIGHT_STATE, OUTPUT_LEVEL, PATH_DESIRED,
    PATH_ACTUAL, READY)}


def mocap_topic(body: str = DEFAULT_BODY) -> str:
    """The conditioned pose topic of ``body``: ``/vrpn_mocap/<body>/pose``."""
    return MOCAP.name.replace('<body>', body)


def ready_topic(node: str) -> str:
    """Where ``node`` says whether it is ready: ``/<node>/ready``."""
    return READY.name.replace('<node>', node)


def qos_of(topic: Topic, sensor: QoSProfile | None = None) -> QoSProfile:
    """The topic's QoS; a sensor topic's is the node's ``sensor`` choice."""
    if topic.qos != 'sensor':
        return QOS[topic.qos]
    if sensor is None:
        raise ValueError(f'{topic.name}: a sensor topic takes the node\'s sensor QoS')
    return sensor


def _endpoint_name(topic: Topic, name: str | None) -> str:
    if name is None and '<' in topic.name:
        raise ValueError(f'{topic.name}: one topic per body or node: give its name')
    return name or topic.name


def advertise(node: Any, topic: Topic, sensor: QoSProfile | None = None, name: str | None = None,
              **kwargs: Any) -> Any:
    """A publisher of ``topic`` (under ``name`` if given), with the contract's type and QoS."""
    return node.create_publisher(topic.type, _endpoint_name(topic, name), qos_of(topic, sensor),
                                 **kwargs)


def subscribe(node: Any, topic: Topic, callback: Callable[[Any], None],
              sensor: QoSProfile | None = None, name: str | None = None,
              qos: QoSProfile | None = None, **kwargs: Any) -> Any:
    """A subscription to ``topic`` (under ``name`` if given), of the contract's type; ``qos``:
    a request of the subscriber's own (a shallower queue), else the topic's."""
    return node.create_subscription(topic.type, _endpoint_name(topic, name), callback,
                                    qos or qos_of(topic, sensor), **kwargs)


# --- stamps ------------------------------------------------------------------------------------

def ns_of(t: float) -> int:
    """Seconds as integer nanoseconds, the stamp :func:`to_time` gives."""
    return int(round(t * 1e9))


def to_time(t: float) -> Time:
    """Seconds to a ROS stamp, exact to the nanosecond."""
    ns = ns_of(t)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def from_time(stamp: Any) -> float:
    """A ROS stamp in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_ns(stamp: Any) -> int:
    """A ROS stamp in integer nanoseconds, for exact matching."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _stamp(stamp: float | Time) -> Time:
    # A step's messages may share one Time: building one costs as much as a small message.
    return stamp if isinstance(stamp, Time) else to_time(stamp)


def finite(*values: float | np.ndarray) -> bool:
    """Whether every value is finite (checked in Python: on a message's few values numpy's
    reductions cost 3.5x more, on every 1 kHz sample)."""
    return all(math.isfinite(x) for v in values for x in np.ravel(v).tolist())


# --- strict reading ----------------------------------------------------------------------------

HEADER_FIELDS = ('header.stamp.sec', 'header.stamp.nanosec', 'header.frame_id')


def _xyz(prefix: str) -> tuple[str, ...]:
    return tuple(f'{prefix}.{c}' for c in 'xyz')


def _wxyz(prefix: str) -> tuple[str, ...]:
    return tuple(f'{prefix}.{c}' for c in 'wxyz')


def _missing(msg: Any, topic: Topic, paths: Sequence[str]) -> WireError:
    """The error for a message that lacks one of the field paths a decoder reads."""
    for path in paths:
        obj = msg
        for part in path.split('.'):
            if not hasattr(obj, part):
                return WireError(f'{topic.name}: {path}: no such field in '
                                 f'{type(msg).__name__} (expected {topic.type_name})')
            obj = getattr(obj, part)
    return WireError(f'{topic.name}: a field of {type(msg).__name__} could not be read '
                     f'(expected {topic.type_name})')


def _check_frame(msg: Any, topic: Topic) -> None:
    if topic.frame is not None and msg.header.frame_id != topic.frame:
        raise WireError(f'{topic.name}: header.frame_id: expected {topic.frame!r}, got '
                        f'{msg.header.frame_id!r}')


def _joints(topic: Topic, names: Sequence[str], wanted: tuple[str, ...],
            arrays: dict[str, Sequence[float]]) -> np.ndarray:
    """(len(arrays), len(wanted)) values of a JointState's ``arrays``, ordered as ``wanted``:
    by name (a JointState pairs names and values by index), each name once, no other."""
    n = len(wanted)
    for field, values in arrays.items():
        if len(values) != n:
            raise WireError(f'{topic.name}: {field}: expected {n} values ({", ".join(wanted)}), '
                            f'got {len(values)}')
    rows = np.array(tuple(arrays.values()), dtype=float)
    if len(names) == n and tuple(names) == wanted:
        return rows
    if len(names) != n or set(names) != set(wanted):
        raise WireError(f'{topic.name}: name: expected {", ".join(wanted)} (in any order), got '
                        f'{", ".join(map(str, names)) or "none"}')
    return rows[:, [list(names).index(w) for w in wanted]]


# --- poses: the simulator's mocap, the bridge's, the reference, the paths' poses ---------------

POSE_FIELDS = (*HEADER_FIELDS, *_xyz('pose.position'), *_wxyz('pose.orientation'))


def _set_pose(pose: Any, position: np.ndarray, quaternion: np.ndarray) -> None:
    # tolist() gives Python floats in one call: the setters type-check every field, and the
    # simulator and the controller build several messages per 2 ms step.
    p, q = pose.position, pose.orientation
    p.x, p.y, p.z = np.asarray(position, dtype=float).tolist()
    q.w, q.x, q.y, q.z = np.asarray(quaternion, dtype=float).tolist()


def encode_pose(stamp: float | Time, position: np.ndarray, quaternion: np.ndarray,
                frame: str = WORLD) -> PoseStamped:
    """PoseStamped from a position (3,) and a quaternion (w, x, y, z)."""
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp = _stamp(stamp)
    _set_pose(msg.pose, position, quaternion)
    return msg


def decode_pose(msg: Any, topic: Topic = MOCAP) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp s, position (3,), quaternion (w, x, y, z)) of a PoseStamped."""
    try:
        p, q = msg.pose.position, msg.pose.orientation
        _check_frame(msg, topic)
        return (from_time(msg.header.stamp), np.array([p.x, p.y, p.z]),
                np.array([q.w, q.x, q.y, q.z]))
    except AttributeError:
        raise _missing(msg, topic, POSE_FIELDS) from None


# --- the IMU -----------------------------------------------------------------------------------

IMU_FIELDS = (*HEADER_FIELDS, *_xyz('angular_velocity'), *_xyz('linear_acceleration'))


def encode_imu(stamp: float | Time, gyro: np.ndarray, accel: np.ndarray) -> Imu:
    """Imu with body rates (rad/s) and specific force (m/s²); no orientation (REP-145)."""
    msg = Imu()
    msg.header.stamp, msg.header.frame_id = _stamp(stamp), BODY
    msg.orientation_covariance[0] = -1.0
    w, a = msg.angular_velocity, msg.linear_acceleration
    w.x, w.y, w.z = np.asarray(gyro, dtype=float).tolist()
    a.x, a.y, a.z = np.asarray(accel, dtype=float).tolist()
    return msg


def decode_imu(msg: Any, topic: Topic = IMU) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp s, gyro (3,), accel (3,)) of an Imu."""
    try:
        w, a = msg.angular_velocity, msg.linear_acceleration
        _check_frame(msg, topic)
        return (from_time(msg.header.stamp), np.array([w.x, w.y, w.z]),
                np.array([a.x, a.y, a.z]))
    except AttributeError:
        raise _missing(msg, topic, IMU_FIELDS) from None


# --- odometry: the ground truth and the estimate -----------------------------------------------

ODOMETRY_FIELDS = (*HEADER_FIELDS, 'child_frame_id', *_xyz('pose.pose.position'),
                   *_wxyz('pose.pose.orientation'), *_xyz('twist.twist.linear'),
                   *_xyz('twist.twist.angular'))


def encode_odometry(stamp: float | Time, position: np.ndarray, quaternion: np.ndarray,
                    velocity: np.ndarray, body_rate: np.ndarray) -> Odometry:
    """Pose and world-frame velocity in ``world``, body rates in ``base_link``."""
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = _stamp(stamp), WORLD, BODY
    _set_pose(msg.pose.pose, position, quaternion)
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    v.x, v.y, v.z = np.asarray(velocity, dtype=float).tolist()
    w.x, w.y, w.z = np.asarray(body_rate, dtype=float).tolist()
    return msg


def _odometry(msg: Any, topic: Topic) -> tuple[Any, Any, Any, Any]:
    """The checked position, orientation, linear and angular twist of an Odometry."""
    try:
        parts = (msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear,
                 msg.twist.twist.angular)
        _check_frame(msg, topic)
        if topic.child_frame is not None and msg.child_frame_id != topic.child_frame:
            raise WireError(f'{topic.name}: child_frame_id: expected {topic.child_frame!r}, '
                            f'got {msg.child_frame_id!r}')
        return parts
    except AttributeError:
        raise _missing(msg, topic, ODOMETRY_FIELDS) from None


def decode_odometry(msg: Any, topic: Topic = TRUTH
                    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(stamp s, position, quaternion (w, x, y, z), world velocity, body rates) of an
    Odometry."""
    p, q, v, w = _odometry(msg, topic)
    return (from_time(msg.header.stamp), np.array([p.x, p.y, p.z]),
            np.array([q.w, q.x, q.y, q.z]), np.array([v.x, v.y, v.z]), np.array([w.x, w.y, w.z]))


def decode_state(msg: Any, topic: Topic = TRUTH) -> tuple[float, np.ndarray]:
    """(stamp s, (12,) position, world velocity, Euler angles, Euler rates) of an Odometry
    whose twist holds the world velocity and the body rates, as the ground truth does."""
    p, q, v, w = _odometry(msg, topic)
    roll, pitch, yaw = euler_from_quat(q.w, q.x, q.y, q.z)
    rates = euler_rates_from_body(roll, pitch, w.x, w.y, w.z)
    return from_time(msg.header.stamp), np.array([p.x, p.y, p.z, v.x, v.y, v.z, roll, pitch,
                                                  yaw, *rates])


# --- the motor command -------------------------------------------------------------------------

MOTOR_FIELDS = ('header.stamp.sec', 'header.stamp.nanosec', 'name', 'effort', 'velocity')


def encode_motor(stamp: float | Time, voltage: np.ndarray, rotor_speed: np.ndarray
                 ) -> JointState:
    """Motor command: effort = voltage after the limiter (V), velocity = target speed (rad/s)."""
    msg = JointState()
    msg.name = list(ROTOR_NAMES)
    msg.header.stamp = _stamp(stamp)
    msg.effort = np.asarray(voltage, dtype=float).tolist()
    msg.velocity = np.asarray(rotor_speed, dtype=float).tolist()
    return msg


def decode_motor(msg: Any, topic: Topic = MOTOR) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp s, voltage (4,), rotor speed (4,)) of a motor command, in rotor order (not checked
    finite: a node drops a non-finite command, eval keeps it)."""
    try:
        voltage, speed = _joints(topic, msg.name, ROTOR_NAMES,
                                 {'effort': msg.effort, 'velocity': msg.velocity})
        return from_time(msg.header.stamp), voltage, speed
    except AttributeError:
        raise _missing(msg, topic, MOTOR_FIELDS) from None


# --- the wrench, the attitude and body-rate setpoints ------------------------------------------

WRENCH_FIELDS = (*HEADER_FIELDS, 'wrench.force.z', *_xyz('wrench.torque'))


def encode_wrench(stamp: float | Time, thrust: float, torque: np.ndarray) -> WrenchStamped:
    """Collective thrust F (N) and the paper's (τ1, τ2, τ3) (N·m) as force.z and torque
    (τ2, τ1, τ3) about body x, y, z."""
    msg = WrenchStamped()
    msg.header.stamp, msg.header.frame_id = _stamp(stamp), BODY
    tau1, tau2, tau3 = np.asarray(torque, dtype=float).tolist()
    w = msg.wrench
    w.force.z = float(thrust)
    w.torque.x, w.torque.y, w.torque.z = tau2, tau1, tau3
    return msg


def decode_wrench(msg: Any, topic: Topic = WRENCH) -> tuple[float, float, np.ndarray]:
    """(stamp s, thrust F, (τ1, τ2, τ3)) of a wrench."""
    try:
        f, t = msg.wrench.force, msg.wrench.torque
        _check_frame(msg, topic)
        return from_time(msg.header.stamp), f.z, np.array([t.y, t.x, t.z])
    except AttributeError:
        raise _missing(msg, topic, WRENCH_FIELDS) from None


ATTITUDE_FIELDS = (*HEADER_FIELDS, *_wxyz('quaternion'))


def encode_attitude(stamp: float | Time, quaternion: np.ndarray) -> QuaternionStamped:
    """The attitude setpoint as a quaternion (w, x, y, z) in ``world``."""
    msg = QuaternionStamped()
    msg.header.stamp, msg.header.frame_id = _stamp(stamp), WORLD
    o = msg.quaternion
    o.w, o.x, o.y, o.z = np.asarray(quaternion, dtype=float).tolist()
    return msg


def decode_attitude(msg: Any, topic: Topic = ATTITUDE) -> tuple[float, np.ndarray]:
    """(stamp s, quaternion (w, x, y, z)) of an attitude setpoint."""
    try:
        q = msg.quaternion
        _check_frame(msg, topic)
        return from_time(msg.header.stamp), np.array([q.w, q.x, q.y, q.z])
    except AttributeError:
        raise _missing(msg, topic, ATTITUDE_FIELDS) from None


BODY_RATE_FIELDS = (*HEADER_FIELDS, *_xyz('vector'))


def encode_body_rate(stamp: float | Time, rates: np.ndarray) -> Vector3Stamped:
    """The body-rate setpoint (p, q, r), rad/s, FLU."""
    msg = Vector3Stamped()
    msg.header.stamp, msg.header.frame_id = _stamp(stamp), BODY
    v = msg.vector
    v.x, v.y, v.z = np.asarray(rates, dtype=float).tolist()
    return msg


def decode_body_rate(msg: Any, topic: Topic = BODY_RATE) -> tuple[float, np.ndarray]:
    """(stamp s, (p, q, r)) of a body-rate setpoint."""
    try:
        v = msg.vector
        _check_frame(msg, topic)
        return from_time(msg.header.stamp), np.array([v.x, v.y, v.z])
    except AttributeError:
        raise _missing(msg, topic, BODY_RATE_FIELDS) from None


# --- the sliding surfaces ----------------------------------------------------------------------

SURFACES_FIELDS = ('header.stamp.sec', 'header.stamp.nanosec', 'name', 'position')


def encode_surfaces(stamp: float | Time, position_surface: np.ndarray,
                    attitude_surface: np.ndarray) -> JointState:
    """(s_x, s_y, s_z) and (s_θ, s_φ, s_ψ) as the positions of the joints ``s_x`` … ``s_psi``."""
    msg = JointState()
    msg.header.stamp = _stamp(stamp)
    msg.name = list(SURFACE_NAMES)
    msg.position = np.concatenate((position_surface, attitude_surface)).tolist()
    return msg


def decode_surfaces(msg: Any, topic: Topic = SURFACES) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp s, (s_x, s_y, s_z), (s_θ, s_φ, s_ψ)) of the sliding surfaces."""
    try:
        (values,) = _joints(topic, msg.name, SURFACE_NAMES, {'position': msg.position})
        return from_time(msg.header.stamp), values[:3], values[3:]
    except AttributeError:
        raise _missing(msg, topic, SURFACES_FIELDS) from None


# --- serialised in place: the messages of every sample --------------------------------------

class Serialized:
    """One encoder's messages serialised by writing the stamp and the floats into a template
    that rclpy's own serializer made of the encoder's message, to be published as bytes:
    rclpy's conversion of a message object is two thirds of a publish (``bench/mocap_udp.py``),
    and the bridge and the 1 kHz controller publish on every sample.

    ``shapes`` are the encoder's value arguments after the stamp: a count of floats, or None
    for one float. Each float's offset is found where the encoder put it, not assumed, so a
    reordering encoder (the wrench's axes, a quaternion's w) is followed: the template is
    serialised twice from two sets of distinct sentinels, and a float is where both sets put
    it. (rclpy leaves CDR's padding bytes as the memory held them, which may be an earlier
    message's sentinels.) A value not found exactly once refuses the encoder. A message
    deserialises to the encoder's own, in rclpy and in rosbags (``tests/test_wire.py``)."""

    #: Two stamps (sec, nanosec) and the first of two sentinel runs, all exact binary values.
    STAMPS, SENTINELS = ((0x11223344, 0x05566778), (0x22334455, 0x06677889)), (1.0, 2.0)

    def __init__(self, encoder: Callable[..., Any], *shapes: int | None) -> None:
        (data, flat, msg), (other, other_flat, _) = (
            self._sample(encoder, shapes, stamp, first)
            for stamp, first in zip(self.STAMPS, self.SENTINELS))
        order = '<' if data[1] == 1 else '>'  # the CDR encapsulation: 1 is little-endian

        def offset(code: str, values: tuple, others: tuple) -> int:
            mine, theirs = struct.pack(order + code, *values), struct.pack(order + code, *others)
            hits = [i for i in range(len(data) - len(mine) + 1)
                    if data.startswith(mine, i) and other.startswith(theirs, i)]
            if len(hits) != 1:
                raise RuntimeError(f'{type(msg).__name__} of {encoder.__name__} is not '
                                   f'serialised as expected')
            return hits[0]

        fields = sorted([(offset('iI', *self.STAMPS), 'iI', [('stamp', 0), ('stamp', 1)]),
                         *((offset('d', (v,), (w,)), 'd', [('float', i)])
                           for i, (v, w) in enumerate(zip(flat, other_flat)))])
        self._struct, self._pick, self._constants = _one_struct(order, data, fields)
        if self._struct.pack(*self._pick((*self._constants, *self.STAMPS[0], *flat))) != data:
            raise RuntimeError(f'{type(msg).__name__} of {encoder.__name__}: its fields '
                               f'overlap')

    @staticmethod
    def _sample(encoder: Callable[..., Any], shapes: tuple[int | None, ...],
                stamp: tuple[int, int], first: float) -> tuple[bytes, list[float], Any]:
        """The encoder's message of distinct sentinels from ``first`` on, serialised; the
        sentinels in argument order, and the message."""
        sentinels = iter(first + k / 1024 for k in range(1024))
        args = [next(sentinels) if n is None else [next(sentinels) for _ in range(n)]
                for n in shapes]
        msg = encoder(0.0, *args)
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
        data = serialize_message(msg)
        # rclpy's serializer may end a message with the alignment of an empty sequence of
        # 8-byte values, which a publish leaves out and a strict reader (rosbags, so eval)
        # refuses: the message is the shortest prefix that reads back as it.
        while _reads_as(data[:-1], msg):
            data = data[:-1]
        return data, _flat(args), msg

    def encode(self, stamp_ns: int, *values: float | Sequence[float]) -> bytes:
        """The encoder's message of these values, stamped ``stamp_ns`` (integer ns), as bytes."""
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        return self._struct.pack(*self._pick((*self._constants, sec, nanosec, *_flat(values))))


def _reads_as(data: bytes, msg: Any) -> bool:
    try:
        return deserialize_message(data, type(msg)) == msg
    except RuntimeError:  # rclpy's RMWError: too short
        return False


def _one_struct(order: str, data: bytes, fields: list[tuple[int, str, list[tuple[str, int]]]]
                ) -> tuple[struct.Struct, Callable[[tuple], tuple], tuple[bytes, ...]]:
    """``data`` as one struct in layout order: the constant bytes between the fields (each
    field: offset, struct code, what it holds), the stamp, the floats; the itemgetter that
    picks its arguments out of (constants, sec, nanosec, floats), and the constants."""
    code, constants, layout, end = order, [], [], 0
    for at, kind, refs in [*fields, (len(data), '', [])]:
        if at > end:
            code += f'{at - end}s'
            layout.append(('constant', len(constants)))
            constants.append(data[end:at])
        code += kind
        layout += refs
        end = at + struct.calcsize(order + kind)
    first = {'constant': 0, 'stamp': len(constants), 'float': len(constants) + 2}
    return (struct.Struct(code), operator.itemgetter(*(first[kind] + i for kind, i in layout)),
            tuple(constants))


def _flat(values: Sequence[float | Sequence[float]]) -> list[float]:
    out: list[float] = []
    for v in values:
        if isinstance(v, float | int):
            out.append(v)
        else:
            out.extend(v)
    return out


# --- the simulator's disturbance and clock -----------------------------------------------------

DISTURBANCE_FIELDS = ('header.stamp.sec', 'header.stamp.nanosec', *_xyz('wrench.force'))


def encode_disturbance(stamp: float | Time, force: np.ndarray) -> WrenchStamped:
    """An impulse's peak force (world, N)."""
    msg = WrenchStamped()
    msg.header.stamp, msg.header.frame_id = _stamp(stamp), WORLD
    f = msg.wrench.force
    f.x, f.y, f.z = np.asarray(force, dtype=float).tolist()
    return msg


def decode_disturbance(msg: Any, topic: Topic = DISTURBANCE) -> tuple[float, np.ndarray]:
    """(stamp s, peak force (3,)) of an impulse."""
    try:
        f = msg.wrench.force
        return from_time(msg.header.stamp), np.array([f.x, f.y, f.z])
    except AttributeError:
        raise _missing(msg, topic, DISTURBANCE_FIELDS) from None


CLOCK_FIELDS = ('clock.sec', 'clock.nanosec')


def encode_clock(stamp: float | Time) -> Clock:
    """The simulation time."""
    return Clock(clock=_stamp(stamp))


def decode_clock(msg: Any, topic: Topic = CLOCK) -> float:
    """The simulation time, s."""
    try:
        return from_time(msg.clock)
    except AttributeError:
        raise _missing(msg, topic, CLOCK_FIELDS) from None


# --- words: the flight state, the output level, readiness --------------------------------------

TEXT_FIELDS = ('data',)
#: The words each text kind may carry (readiness: any).
WORDS = {'flight_state': FLIGHT_STATES, 'output_level': OUTPUT_LEVELS, 'ready': None}


def encode_text(value: str) -> String:
    """A flight state, an output level or a readiness status."""
    return String(data=value)


def decode_text(msg: Any, topic: Topic) -> str:
    """The word a String topic carries, one of its kind's :data:`WORDS`."""
    try:
        value = msg.data
    except AttributeError:
        raise _missing(msg, topic, TEXT_FIELDS) from None
    words = WORDS[topic.kind]
    if words is not None and value not in words:
        raise WireError(f'{topic.name}: data: expected one of {", ".join(words)}, got {value!r}')
    return value


# --- the contract in words (docs/wire.md) ------------------------------------------------------

def _profile_words(profile: QoSProfile) -> str:
    return (f'keep last {profile.depth}, {profile.reliability.name.lower()}, '
            f'{profile.durability.name.lower()}')


def _frames(topic: Topic) -> str:
    frames = [f'`{f}`' for f in (topic.frame, topic.child_frame) if f is not None]
    return ' / '.join(frames) or '—'


def table_markdown() -> str:
    """The topic table and the QoS roles as docs/wire.md writes them."""
    rows = ['| topic | type | QoS | frame | from → to | what it carries |',
            '|---|---|---|---|---|---|']
    for t in TOPICS.values():
        ends = f'{", ".join(t.publishers) or "an operator"} → {", ".join(t.subscribers) or "—"}'
        rows.append(f'| `{t.name}` | {t.type_name} | {t.qos} | {_frames(t)} | {ends} | '
                    f'{t.meaning} |')
    rows += ['', '| QoS role | profile |', '|---|---|']
    rows.append('| sensor | ' + '; '.join(f'`sensor_qos: {k}`: {_profile_words(p)}'
                                          for k, p in SENSOR_QOS.items()) + ' |')
    rows += [f'| {role} | {_profile_words(p)} |' for role, p in QOS.items()]
    return '\n'.join(rows) + '\n'
