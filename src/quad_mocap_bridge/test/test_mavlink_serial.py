"""The MAVLink link over a serial device, as a companion computer reaches its flight controller
(a UART or /dev/ttyACM0): here a pseudo-terminal, the autopilot's end held by the test. Frames
go out and come in through pymavlink's serial connection (pyserial)."""

from __future__ import annotations

import math
import os
import pty
import select
import time

import numpy as np
import pytest

from quad_core.config import ConfigError
from quad_core.rotation import quat_from_euler
from quad_mocap_bridge.mavlink_link import MavlinkConfig, MavlinkLink, mavlink2

F32 = 1e-6  # MAVLink floats are float32


def read_frames(fd: int, parser, count: int, timeout_s: float = 30.0) -> list:
    """The first ``count`` frames the link wrote to the autopilot's end (a generous time-out,
    for a real hang only)."""
    frames, end = [], time.monotonic() + timeout_s
    while len(frames) < count and (left := end - time.monotonic()) > 0:
        if select.select([fd], [], [], left)[0]:
            frames += parser.parse_buffer(os.read(fd, 4096)) or []
    return frames


def test_serial_link_forwards_poses_and_hears_the_autopilot():
    autopilot, device = pty.openpty()
    mav = mavlink2()
    try:
        link = MavlinkLink.open(MavlinkConfig(url=os.ttyname(device), baud=57600),
                                time.monotonic())
        try:
            attitude = np.array(quat_from_euler(0.1, 0.2, 0.3))
            before = time.monotonic_ns()
            assert link.forward_pose(1000.0, np.array([1.0, 2.0, 3.0]), attitude)
            after = time.monotonic_ns()
            link.poll(time.monotonic())  # the first heartbeat
            frames = read_frames(autopilot, mav.MAVLink(None), 2)
            # The autopilot's heartbeat back over the same line.
            them = mav.MAVLink(None, srcSystem=1, srcComponent=1)
            os.write(autopilot, them.heartbeat_encode(
                mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_ACTIVE,
                3).pack(them))
            # The link reads it on its next poll (the same clock instant: link_up is within
            # the heartbeat timeout of it).
            now, end = time.monotonic(), time.monotonic() + 30.0
            while link.counters.heartbeats_received == 0 and time.monotonic() < end:
                select.select([device], [], [], 0.1)
                link.poll(now)
            assert link.link_up(now)
        finally:
            link.close()
    finally:
        os.close(autopilot)
        os.close(device)
    kinds = [f.get_type() for f in frames]
    assert kinds == ['VISION_POSITION_ESTIMATE', 'HEARTBEAT']
    pose = frames[0]
    assert before // 1000 <= pose.usec <= after // 1000  # captured now, on the link's clock
    assert [pose.x, pose.y, pose.z] == pytest.approx([2.0, 1.0, -3.0], abs=F32)  # ENU → NED
    assert [pose.roll, pose.pitch, pose.yaw] == pytest.approx([0.1, -0.2, math.pi / 2 - 0.3],
                                                            abs=F32)
    assert (frames[1].type, frames[1].get_srcComponent()) == (mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                                              191)
    assert link.counters.heartbeats_received == 1 and link.counters.receive_errors == 0


def test_a_missing_serial_device_is_refused_naming_it():
    with pytest.raises(ConfigError, match='cannot open /dev/ttyNOPE0'):
        MavlinkLink.open(MavlinkConfig(url='/dev/ttyNOPE0'), time.monotonic())
