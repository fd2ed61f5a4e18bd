"""The MAVLink link against a stand-in autopilot in another process (``mavlink_peer.py``) on
loopback UDP: every frame decoded there, with its values, frames, rates and signatures checked;
frames signed with a wrong key, or unsigned, rejected on both sides and counted."""

from __future__ import annotations

import json
import math
import select
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from quad_core.rotation import quat_from_euler
from quad_mocap_bridge.mavlink_link import (
    MavlinkConfig,
    MavlinkLink,
    Phase,
    Setpoint,
    euler_zyx,
    flu_to_frd,
    mavlink2,
)

PEER = Path(__file__).with_name('mavlink_peer.py')
POSE_Q = np.array(quat_from_euler(0.1, 0.2, 0.3))      # ENU/FLU
SETPOINT_Q = np.array(quat_from_euler(0.05, -0.1, 0.4))
F32 = 1e-6  # MAVLink floats are float32
#: The tests' clock advances this much per poll, however long a poll takes on a busy machine.
STEP_S = 0.002


class Peer:
    """The peer process: started, its port read, stopped by closing its stdin."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, str(PEER), *args], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ready, _, _ = select.select([self.proc.stdout], [], [], 10.0)
        line = self.proc.stdout.readline() if ready else ''
        if not line.startswith('PORT '):
            self.proc.kill()
            pytest.fail(f'peer did not start: {line!r} {self.proc.communicate()[1]}')
        self.url = f'udpout:127.0.0.1:{int(line.split()[1])}'

    def finish(self) -> dict:
        out, err = self.proc.communicate(input='', timeout=10)
        assert self.proc.returncode == 0, err
        return json.loads(out)


def keys(tmp_path: Path) -> tuple[str, str]:
    good, wrong = tmp_path / 'good.key', tmp_path / 'wrong.key'
    good.write_bytes(bytes(range(32)))
    wrong.write_text(bytes(range(1, 33)).hex())
    return str(good), str(wrong)


def attitude(thrust: float) -> Setpoint:
    return Setpoint('attitude_thrust', thrust, quaternion=SETPOINT_Q)


def fly(link: MavlinkLink, seconds: float, setpoints_until: float = 0.0,
        setpoint: Callable[[float], Setpoint] = lambda t: attitude(0.55)
        ) -> tuple[list[Phase], float, list[int]]:
    """Poll the link for ``seconds`` of a simulated clock (STEP_S per poll, never ahead of the
    wall clock, so the peer answers in time), feeding 100 Hz poses (stamps 1000 s + k × 10 ms,
    as a simulation's clock, captured as they are given) and, until ``setpoints_until``, 100 Hz
    ``setpoint(t)``; (the stream phases seen, when the last setpoint was
    given, ms on the link's clock, and when each pose k was given, monotonic ns)."""
    start, phases, k, last, given = time.monotonic(), [], 0, math.nan, []
    for step in range(round(seconds / STEP_S)):
        now = start + step * STEP_S
        while k * 0.01 <= now - start:
            given.append(time.monotonic_ns())
            link.forward_pose(1000.0 + 0.01 * k, np.array([1.0 + 0.01 * k, 2.0, 3.0]), POSE_Q)
            if now - start < setpoints_until:
                link.set_setpoint(now, setpoint(now - start))
                last = (now - link.start_s) * 1000
            k += 1
        link.poll(now)
        if not phases or phases[-1] != link.stream.phase:
            phases.append(link.stream.phase)
        time.sleep(max(now - time.monotonic(), 0.0))  # pace, never ahead of the wall clock
    return phases, last, given


def of(records: list[dict], kind: str) -> list[dict]:
    return [r for r in records if r['type'] == kind]


def assert_stamped_on_the_link_clock(result: dict, frames: list[dict], given: list[int],
                                     key: str) -> None:
    """Each pose's stamp, mapped onto the autopilot's clock through its TIMESYNC exchange,
    lies between when the pose was given to the link and when the autopilot got it (give or
    take half the round trip the mapping is good for): never a capture time of another clock."""
    sync = result['timesync']
    slack = sync['rtt_ns'] // 2 + 1000  # and the µs rounding
    for f in frames:
        k = round((f['fields']['y'] - 1.0) / 0.01)
        mapped = f['fields'][key] * 1000 - sync['offset_ns']
        assert given[k] - slack <= mapped <= f['t_ns'] + slack, (k, mapped - given[k])


def test_signed_link_mocap_setpoints_offboard_and_forgeries_rejected(tmp_path):
    good, wrong = keys(tmp_path)
    peer = Peer('--key', good, '--wrong-key', wrong, '--ack', 'accept')
    config = MavlinkConfig(url=peer.url, signing_key_file=good, require_signing=True,
                           setpoints=True, setpoint_rate_hz=20.0, warmup_s=0.5,
                           mode_request='px4_offboard', forward_rate_hz=50.0)
    link = MavlinkLink.open(config, time.monotonic())
    try:
        phases, last_ms, given = fly(link, 2.2, setpoints_until=1.6,
                                     setpoint=lambda t: attitude(0.55 if t < 1.0 else 1.4))
    finally:
        link.close()
    result = peer.finish()
    records, sent = result['records'], result['sent']

    assert not of(records, 'BAD_DATA')
    assert all(r['version2'] and r['signature_block'] and r['verified'] for r in records)
    assert {r['link_id'] for r in records} == {1} and {tuple(r['src']) for r in records} == {
        (1, 191)}

    beats = of(records, 'HEARTBEAT')
    assert len(beats) == 3 and all(
        (b['fields']['type'], b['fields']['autopilot']) == (18, 8) for b in beats)
    # A second apart on the simulated clock: the last pose sent before each (pose k is given
    # at k × 10 ms, forwarded at 50 Hz) tells when.
    sent_at = [max((r['fields']['y'] - 1.0 for r in records[:records.index(b)]
                    if r['type'] == 'VISION_POSITION_ESTIMATE'), default=0.0) for b in beats]
    assert np.diff(sent_at) == pytest.approx([1.0, 1.0], abs=0.03)

    poses = of(records, 'VISION_POSITION_ESTIMATE')
    ks = [round((p['fields']['y'] - 1.0) / 0.01) for p in poses]
    assert len(ks) >= 100 and ks == list(range(0, 2 * len(ks), 2))  # 50 of the 100 Hz
    assert_stamped_on_the_link_clock(result, poses, given, 'usec')
    for k, p in zip(ks, poses):
        f = p['fields']
        assert [f['x'], f['y'], f['z']] == pytest.approx([2.0, 1.0 + 0.01 * k, -3.0], abs=F32)
        assert [f['roll'], f['pitch'], f['yaw']] == pytest.approx(
            [0.1, -0.2, math.pi / 2 - 0.3], abs=F32)
        assert math.isnan(f['covariance'][0]) and f['reset_counter'] == 0

    # times on the sender's clock (time_boot_ms), so a busy machine cannot skew them
    targets = of(records, 'SET_ATTITUDE_TARGET')
    sent_ms = np.array([t['fields']['time_boot_ms'] for t in targets])
    assert np.all(np.diff(sent_ms) < 500)  # offboard: always above 2 Hz
    assert len(targets) / (sent_ms[-1] - sent_ms[0]) * 1000 == pytest.approx(20.0, rel=0.2)
    assert last_ms - 1 <= sent_ms[-1] <= last_ms + 200 + 1  # stopped after the timeout
    expected_q = quat_from_euler(0.05, 0.1, math.pi / 2 - 0.4)
    for t in targets:
        f = t['fields']
        assert (f['type_mask'], f['target_system'], f['target_component']) == (7, 1, 1)
        assert f['q'] == pytest.approx(expected_q, abs=F32)
    thrusts = [t['fields']['thrust'] for t in targets]
    assert thrusts[0] == pytest.approx(0.55, abs=F32) and thrusts[-1] == 1.0  # clipped
    assert link.counters.thrust_clipped > 0

    modes = of(records, 'COMMAND_LONG')
    assert len(modes) == 1
    assert (modes[0]['fields']['command'], modes[0]['fields']['param1'],
            modes[0]['fields']['param2']) == (176, 1.0, 6.0)
    before = [t['fields']['time_boot_ms'] for t in records[:records.index(modes[0])]
              if t['type'] == 'SET_ATTITUDE_TARGET']
    assert before[-1] - before[0] >= 500 - 50 - 1  # streamed for the warm-up, give a period
    # the real ack was taken, the forged denials before it were not
    assert phases == [Phase.WARMING, Phase.REQUESTED, Phase.OFFBOARD, Phase.STOPPED]

    c = link.counters
    assert sent['unsigned'] == sent['wrong_key'] == 3  # 2 heartbeats and a forged denial
    assert c.signature_rejected == sent['unsigned'] + sent['wrong_key']
    assert c.heartbeats_received == sent['good'] - 2  # all but the ack and the TIMESYNC
    syncs = of(records, 'TIMESYNC')
    assert len(syncs) == c.timesync_replies == 1
    assert syncs[0]['fields']['ts1'] == result['timesync']['ts1']  # echoed
    # the link's clock is the monotonic one (the same on both ends here, so the offset the
    # peer measured is within its round trip of zero)
    assert abs(result['timesync']['offset_ns']) <= result['timesync']['rtt_ns']
    assert (c.mode_requests, c.mode_refused, c.stream_stops) == (1, 0, 1)
    assert c.setpoints_sent == len(targets) and c.poses_sent == len(poses)
    assert c.heartbeats_sent == 3 and c.receive_errors == 0 and c.unverified_accepted == 0


def test_wrong_key_rejected_both_ways(tmp_path):
    good, wrong = keys(tmp_path)
    peer = Peer('--key', good)
    link = MavlinkLink.open(MavlinkConfig(url=peer.url, signing_key_file=wrong,
                                          require_signing=True), time.monotonic())
    try:
        fly(link, 1.2)
    finally:
        link.close()
    result = peer.finish()
    records = result['records']
    c = link.counters
    assert records and all(r == {**r, 'type': 'BAD_DATA', 'reason': 'Invalid signature'}
                           for r in records)
    assert len(records) == c.heartbeats_sent + c.poses_sent
    assert c.heartbeats_received == c.messages_received == 0
    assert result['sent']['good'] > 0  # signed with the peer's key, which the link lacks
    assert c.signature_rejected == sum(result['sent'].values())


def test_unsigned_peer_odometry_frames_and_unverified_counted(tmp_path):
    """A key without require_signing: frames go out signed, unsigned ones are let in (counted);
    ODOMETRY carries the NED position, the NED/FRD quaternion and unknown velocities; body-rate
    setpoints go out in FRD with the attitude ignored."""
    good, _ = keys(tmp_path)
    peer = Peer()
    link = MavlinkLink.open(MavlinkConfig(url=peer.url, signing_key_file=good, setpoints=True,
                                          forward='odometry', forward_rate_hz=25.0),
                            time.monotonic())
    try:
        _, _, given = fly(link, 1.1, setpoints_until=1.1, setpoint=lambda t: Setpoint(
            'rates_thrust', 0.55, body_rates=np.array([0.1, 0.2, 0.3])))
    finally:
        link.close()
    result = peer.finish()
    records, sent = result['records'], result['sent']
    assert all(r['signature_block'] and not r['verified'] for r in records)  # the peer has no key
    odometry = of(records, 'ODOMETRY')
    assert len(odometry) >= 25
    assert_stamped_on_the_link_clock(result, odometry, given, 'time_usec')
    expected_q = quat_from_euler(0.1, -0.2, math.pi / 2 - 0.3)
    for k, o in enumerate(odometry):  # 25 Hz of 100 Hz
        f = o['fields']
        assert (f['frame_id'], f['child_frame_id'], f['estimator_type']) == (20, 12, 6)
        assert [f['x'], f['y'], f['z']] == pytest.approx([2.0, 1.0 + 0.04 * k, -3.0], abs=F32)
        assert f['q'] == pytest.approx(expected_q, abs=F32)
        assert all(math.isnan(f[v]) for v in ('vx', 'vy', 'vz', 'rollspeed', 'pitchspeed',
                                              'yawspeed'))
    targets = [t['fields'] for t in of(records, 'SET_ATTITUDE_TARGET')]
    assert len(targets) >= 40 and all(
        (t['type_mask'], t['thrust']) == (128, pytest.approx(0.55, abs=F32)) and
        [t['body_roll_rate'], t['body_pitch_rate'], t['body_yaw_rate']] == pytest.approx(
            [0.1, -0.2, -0.3], abs=F32) for t in targets)
    c = link.counters
    assert sent['unsigned'] == 2 and sent['good'] >= 3  # the peer signs nothing here
    assert c.unverified_accepted == c.messages_received == sum(sent.values())
    assert c.heartbeats_received == sum(sent.values()) - 1  # and a TIMESYNC request
    assert c.signature_rejected == 0


def given_at(level: str, k: int) -> Setpoint:
    """Setpoint k of a 100 Hz stream at ``level``, every value changing with k; at k = 50 one
    value out of range (clipped)."""
    r = 0.001 * k
    thrust = 1.3 if k == 50 else 0.4 + r
    if level == 'voltages':
        return Setpoint(level, motors=np.array([0.2 + r, 0.3, 1.2 if k == 50 else 0.4, 0.5 - r]))
    if level == 'thrust_torques':
        return Setpoint(level, thrust, torque=np.array([0.1 + r, -0.2, -1.5 if k == 50 else 0.3]))
    if level == 'attitude_thrust':
        return Setpoint(level, thrust, quaternion=np.array(quat_from_euler(0.05, -0.1, 0.4 + r)))
    return Setpoint(level, thrust, body_rates=np.array([0.1 + r, -0.2, 0.3 - r]))


def sent_back(level: str, f: dict) -> tuple[float, np.ndarray, int]:
    """A received frame's (thrust, the level's vector back in ROS FLU/ENU, index k of the
    setpoint it carried, from its time on the link's clock)."""
    mav = mavlink2()
    if level in ('voltages', 'thrust_torques'):
        c, k = np.array(f['controls']), round(f['time_usec'] / 10_000)
        if level == 'voltages':
            assert f['group_mlx'] == 2 and list(c[4:]) == [0.0] * 4
            return math.nan, c[:4], k
        assert f['group_mlx'] == 0 and list(c[4:]) == [0.0] * 4
        return c[3], flu_to_frd(c[:3]), k
    k = round(f['time_boot_ms'] / 10)
    if level == 'attitude_thrust':
        ignore = (mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                  | mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                  | mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
        assert f['type_mask'] == ignore == 7
        roll, pitch, yaw = euler_zyx(np.array(f['q']))  # NED/FRD: (φ, −θ, π/2 − ψ)
        return f['thrust'], np.array(quat_from_euler(roll, -pitch, math.pi / 2 - yaw)), k
    assert f['type_mask'] == mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE == 128
    assert f['q'] == [1.0, 0.0, 0.0, 0.0]  # ignored, yet a valid quaternion
    return f['thrust'], flu_to_frd(np.array([f['body_roll_rate'], f['body_pitch_rate'],
                                             f['body_yaw_rate']])), k


@pytest.mark.parametrize('level, message', [
    ('voltages', 'SET_ACTUATOR_CONTROL_TARGET'), ('thrust_torques', 'SET_ACTUATOR_CONTROL_TARGET'),
    ('attitude_thrust', 'SET_ATTITUDE_TARGET'), ('rates_thrust', 'SET_ATTITUDE_TARGET')])
def test_each_output_level_reaches_the_autopilot_as_given(level, message):
    """1 s of 100 Hz setpoints at one level, streamed at 50 Hz on a simulated clock: each frame
    the autopilot decodes, converted back to ROS frames, is the setpoint given last before it
    was sent (float32), clipped where it was out of range; nothing else is streamed."""
    peer = Peer()
    start = 100.0
    link = MavlinkLink.open(MavlinkConfig(url=peer.url, setpoints=True, forward='none',
                                          setpoint_rate_hz=50.0, motor_group=2), start)
    try:
        for k in range(100):
            now = start + 0.01 * k
            assert link.set_setpoint(now, given_at(level, k))
            link.poll(now)
    finally:
        link.close()
    records = peer.finish()['records']
    frames = of(records, message)
    assert {r['type'] for r in records} - {'HEARTBEAT', 'TIMESYNC'} == {message}
    assert len(frames) == 50 == link.counters.setpoints_sent
    ks = []
    for frame in frames:
        thrust, values, k = sent_back(level, frame['fields'])
        expected_thrust, expected = clipped_values(given_at(level, k))
        assert values == pytest.approx(expected, abs=F32), k
        if level != 'voltages':
            assert thrust == pytest.approx(expected_thrust, abs=F32), k
        ks.append(k)
    assert ks == list(range(0, 100, 2)) and 50 in ks  # the clipped one went out, clipped
    c = link.counters
    assert (c.setpoints_received, c.setpoints_rejected) == (100, 0)
    assert (c.thrust_clipped, c.controls_clipped) == {
        'voltages': (0, 1), 'thrust_torques': (1, 1)}.get(level, (1, 0))


def clipped_values(sp: Setpoint) -> tuple[float, np.ndarray]:
    """What the autopilot must get for ``sp``: thrust in [0, 1], torques in [−1, 1], voltages
    in [0, 1] (worked out here, not by the link's code)."""
    bounds = {'thrust_torques': (-1.0, 1.0), 'voltages': (0.0, 1.0)}.get(sp.level)
    values = np.asarray(sp.target, dtype=float)
    return min(max(sp.thrust, 0.0), 1.0), values if bounds is None else np.clip(values, *bounds)
