"""The simulator's mocap as a Vicon Tracker UDP Object Stream on loopback, so a simulated
flight goes through the bridge's real parser.

:class:`ViconEmitter` has a ROS publisher's ``publish(PoseStamped)``, so the simulator sends,
holds and re-sends its mocap the same way on either path. Each pose becomes one datagram of
one object, in mm and Euler XYZ; its frame number is the capture stamp over the frame period,
so a bridge that stamps frame_number × frame_period (in lockstep) restores the stamp exactly.
"""

from __future__ import annotations

import socket

from geometry_msgs.msg import PoseStamped

from quad_core import wire
from quad_core.vicon_stream import encode, object_of

LOOPBACK = '127.0.0.1'


class ViconEmitter:
    """Sends each mocap pose to ``address:port`` as a Vicon UDP datagram."""

    def __init__(self, port: int, body: str, frame_period_s: float,
                 address: str = LOOPBACK) -> None:
        self.target, self.body = (address, port), body
        self.period_ns = round(frame_period_s * 1e9)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent = 0

    def publish(self, msg: PoseStamped) -> None:
        """Send one pose; its frame number is its stamp in frame periods."""
        _, position, quaternion = wire.decode_pose(msg, wire.SIM_MOCAP)
        frame = round(wire.stamp_ns(msg.header.stamp) / self.period_ns)
        self.sock.sendto(encode(frame, [object_of(self.body, position, quaternion)]),
                         self.target)
        self.sent += 1
