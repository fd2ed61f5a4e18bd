"""Conversions between common_interfaces messages and the library's arrays (nodes only).

Frames follow REP-103: poses in ``world`` (ENU), IMU in ``base_link`` (FLU).
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState

from quad_core.rotation import euler_from_quat, euler_rates_from_body

ROTORS = ['rotor_1', 'rotor_2', 'rotor_3', 'rotor_4']
WORLD, BODY = 'world', 'base_link'


def to_time(t: float) -> Time:
    """Seconds to a ROS stamp, exact to the nanosecond."""
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def from_time(stamp: Time) -> float:
    """A ROS stamp in seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_ns(stamp: Time) -> int:
    """A ROS stamp in integer nanoseconds, for exact matching."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def pose_msg(t: float, position: np.ndarray, quaternion: np.ndarray,
             frame: str = WORLD) -> PoseStamped:
    """PoseStamped from a position (3,) and a quaternion (w, x, y, z)."""
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = to_time(t), frame
    _set_pose(msg.pose, position, quaternion)
    return msg


def _set_pose(pose, position: np.ndarray, quaternion: np.ndarray) -> None:
    # tolist() gives Python floats in one call: the setters type-check every field, and the
    # simulator and the controller build several messages per 2 ms step.
    p, q = pose.position, pose.orientation
    p.x, p.y, p.z = np.asarray(position, dtype=float).tolist()
    q.w, q.x, q.y, q.z = np.asarray(quaternion, dtype=float).tolist()


def from_pose(msg: PoseStamped) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp s, position (3,), quaternion (w, x, y, z)) of a PoseStamped."""
    p, q = msg.pose.position, msg.pose.orientation
    return (from_time(msg.header.stamp), np.array([p.x, p.y, p.z]),
            np.array([q.w, q.x, q.y, q.z]))


def imu_msg(t: float, gyro: np.ndarray, accel: np.ndarray) -> Imu:
    """Imu with body rates (rad/s) and specific force (m/s²); no orientation (REP-145)."""
    msg = Imu()
    msg.header.stamp, msg.header.frame_id = to_time(t), BODY
    msg.orientation_covariance[0] = -1.0
    w, a = msg.angular_velocity, msg.linear_acceleration
    w.x, w.y, w.z = np.asarray(gyro, dtype=float).tolist()
    a.x, a.y, a.z = np.asarray(accel, dtype=float).tolist()
    return msg


def from_imu(msg: Imu) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp s, gyro (3,), accel (3,)) of an Imu."""
    w, a = msg.angular_velocity, msg.linear_acceleration
    return from_time(msg.header.stamp), np.array([w.x, w.y, w.z]), np.array([a.x, a.y, a.z])


def odometry_msg(t: float, position: np.ndarray, quaternion: np.ndarray, velocity: np.ndarray,
                 body_rate: np.ndarray) -> Odometry:
    """Ground truth: pose and world-frame velocity in ``world``, body rates in ``base_link``."""
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = to_time(t), WORLD, BODY
    _set_pose(msg.pose.pose, position, quaternion)
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    v.x, v.y, v.z = np.asarray(velocity, dtype=float).tolist()
    w.x, w.y, w.z = np.asarray(body_rate, dtype=float).tolist()
    return msg


def from_odometry(msg: Odometry) -> tuple[float, np.ndarray]:
    """(stamp s, (12,) position, world velocity, Euler angles, Euler rates) of an Odometry
    whose twist holds the world velocity and the body rates, as the ground truth does."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    roll, pitch, yaw = euler_from_quat(q.w, q.x, q.y, q.z)
    rates = euler_rates_from_body(roll, pitch, w.x, w.y, w.z)
    return from_time(msg.header.stamp), np.array([p.x, p.y, p.z, v.x, v.y, v.z, roll, pitch,
                                                  yaw, *rates])


def motor_msg(t: float, voltage: np.ndarray, rotor_speed: np.ndarray) -> JointState:
    """Motor command: effort = voltage after the limiter (V), velocity = target speed (rad/s)."""
    msg = JointState()
    msg.header.stamp = to_time(t)
    msg.name = list(ROTORS)
    msg.effort = np.asarray(voltage, dtype=float).tolist()
    msg.velocity = np.asarray(rotor_speed, dtype=float).tolist()
    return msg


def from_motor(msg: JointState) -> np.ndarray | None:
    """The four voltages of a motor command, or None when malformed or not finite."""
    if list(msg.name) != ROTORS or len(msg.effort) != 4:
        return None
    voltage = np.array(msg.effort, dtype=float)
    return voltage if np.all(np.isfinite(voltage)) else None


def finite(*values: float | np.ndarray) -> bool:
    """Whether every value is finite."""
    return all(np.all(np.isfinite(v)) for v in values)

