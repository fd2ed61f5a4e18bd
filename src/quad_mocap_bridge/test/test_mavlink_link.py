"""The MAVLink link's pure parts: ENU/FLU → NED/FRD against hand-computed values, the
covariance layout, the signing key file, the config ranges, the rate gate, the offboard rules,
the pairing of thrust with attitude or body rates, the setpoints' plausibility and the airframe
limits that normalize them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_core.config import ConfigError, parse
from quad_core.rotation import quat_from_euler
from quad_mocap_bridge.mavlink_link import (
    ACK_TIMEOUT_S,
    ATTITUDE_MASK,
    MODE_TRIES,
    RATES_MASK,
    MavlinkConfig,
    MavlinkLink,
    OffboardStream,
    Phase,
    RateGate,
    Setpoint,
    SetpointJoin,
    SigningKeyError,
    attitude_enu_to_ned,
    covariance,
    enu_to_ned,
    euler_zyx,
    flu_to_frd,
    guard_replay_window,
    load_signing_key,
    mavlink2,
)
from quad_mocap_bridge.mavlink_output import Limits

H = math.sqrt(0.5)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q (w, x, y, z)."""
    w, u = q[0], np.asarray(q[1:])
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


def test_position_and_rates_swap_and_flip():
    np.testing.assert_array_equal(enu_to_ned(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(flu_to_frd(np.array([0.1, 0.2, 0.3])), [0.1, -0.2, -0.3])


@pytest.mark.parametrize('q_enu, q_ned', [
    ((1, 0, 0, 0), (H, 0, 0, H)),            # nose east: yaw +90° in NED
    ((H, 0, 0, H), (1, 0, 0, 0)),            # nose north: level, yaw 0 in NED
    ((H, H, 0, 0), (0.5, 0.5, 0.5, 0.5)),    # nose east, rolled right wing down 90°
    ((0, 0, 0, 1), (H, 0, 0, -H)),           # nose west: yaw −90°
])
def test_attitude_hand_computed(q_enu, q_ned):
    np.testing.assert_allclose(attitude_enu_to_ned(np.array(q_enu, float)), q_ned, atol=1e-15)


def test_euler_angles_map_to_roll_minus_pitch_and_yaw_from_north():
    """ENU (φ, θ, ψ) = (0.1, 0.2, 0.3) is NED/FRD (0.1, −0.2, π/2 − 0.3)."""
    q = attitude_enu_to_ned(np.array(quat_from_euler(0.1, 0.2, 0.3)))
    np.testing.assert_allclose(euler_zyx(q), (0.1, -0.2, math.pi / 2 - 0.3), atol=1e-14)
    np.testing.assert_allclose(q, quat_from_euler(0.1, -0.2, math.pi / 2 - 0.3), atol=1e-15)


def test_attitude_agrees_with_the_vector_conversions():
    """A body vector seen in the world is the same arrow in both conventions."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3)
        q_ned = attitude_enu_to_ned(q)
        assert q_ned[0] >= 0 and math.isclose(np.linalg.norm(q_ned), 1.0)
        np.testing.assert_allclose(rotate(q_ned, flu_to_frd(v)), enu_to_ned(rotate(q, v)),
                                   atol=1e-12)


def test_covariance_upper_triangle():
    assert math.isnan(covariance(0.0, 0.01)[0]) and covariance(0.0, 0.01)[1:] == [0.0] * 20
    c = covariance(0.002, 0.01)
    assert [i for i, v in enumerate(c) if v] == [0, 6, 11, 15, 18, 20]
    assert c[0] == c[6] == c[11] == pytest.approx(4e-6)
    assert c[15] == c[18] == c[20] == pytest.approx(1e-4)


def test_signing_key_raw_or_hex(tmp_path):
    raw = bytes(range(32))
    (tmp_path / 'raw.key').write_bytes(raw)
    (tmp_path / 'hex.key').write_text(raw.hex().upper() + '\n')
    assert load_signing_key(tmp_path / 'raw.key') == raw
    assert load_signing_key(tmp_path / 'hex.key') == raw


@pytest.mark.parametrize('content', [b'x' * 31, b'x' * 33, b'', b'zz' * 32, b'ab' * 31])
def test_signing_key_of_wrong_length_names_the_file(tmp_path, content):
    path = tmp_path / 'bad.key'
    path.write_bytes(content)
    with pytest.raises(SigningKeyError, match=rf'{path}: a signing key must be 32 raw bytes '
                                              rf'or 64 hex digits, got {len(content)} bytes'):
        load_signing_key(path)


def test_missing_signing_key_names_the_file(tmp_path):
    with pytest.raises(ConfigError, match=f'{tmp_path / "nope.key"}: cannot read'):
        load_signing_key(tmp_path / 'nope.key')


@pytest.mark.parametrize('data, message', [
    ({'url': 'flight.tlog'}, 'url: must start with one of udpin:'),
    ({'url': 'firmware.elf'}, 'url: must start with one of'),
    ({'require_signing': True}, 'require_signing: needs signing_key_file'),
    ({'setpoint_rate_hz': 2.0}, r'setpoint_rate_hz: must be in \(2, 500\] Hz'),
    ({'setpoint_timeout_s': 0.6}, r'setpoint_timeout_s: must be in \[0.01, 0.5\] s'),
    ({'forward': 'att_pos_mocap'}, 'forward: must be one of vision_position_estimate'),
    ({'mode_request': 'stabilize'}, 'mode_request: must be one of none, px4_offboard'),
    ({'system_id': 0}, r'system_id: must be in \[1, 255\]'),
    ({'motor_group': 4}, r'motor_group: must be in \[0, 3\]'),
])
def test_config_errors_name_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        parse(MavlinkConfig, data, 'bridge.yaml')


def test_config_accepts_links():
    for url in ('udpout:127.0.0.1:14540', 'udpin:0.0.0.0:14540', 'tcp:10.0.0.2:5760',
                '/dev/ttyACM0', ''):
        assert parse(MavlinkConfig, {'url': url}, 'bridge.yaml').url == url


def test_rate_gate_keeps_the_phase_through_jitter():
    gate = RateGate(0.02)
    jitter = np.random.default_rng(1).uniform(-0.002, 0.002, 200)
    stamps = [10.0 + 0.01 * k + (jitter[k] if k else 0.0) for k in range(200)]
    passed = [k for k, t in enumerate(stamps) if gate.due(t)]
    assert len(passed) == 100  # 50 Hz out of 100 Hz, on average exactly
    assert all(b - a in (1, 2, 3) for a, b in zip(passed, passed[1:]))


def test_rate_gate_exact_stamps_every_other():
    gate = RateGate(0.02)
    assert [k for k in range(10) if gate.due(1000.0 + 0.01 * k)] == [0, 2, 4, 6, 8]


def test_rate_gate_restarts_after_a_gap_or_time_going_back():
    gate = RateGate(0.1)
    assert gate.due(0.0) and not gate.due(0.05) and gate.due(0.1)
    assert gate.due(5.0) and not gate.due(5.05)   # after a gap: phase taken from 5.0
    assert gate.due(1.0) and not gate.due(1.05)   # back in time: restart


def stream_until(s: OffboardStream, t0: float, t1: float, dt: float = 0.01,
                 setpoints: bool = True) -> list[tuple[float, bool, bool]]:
    """Run the stream from t0 to t1 (setpoints at 100 Hz when told); (t, stream, request)."""
    out = []
    for k in range(round((t1 - t0) / dt)):
        t = t0 + k * dt
        if setpoints:
            s.on_setpoint(t)
        out.append((t, *s.update(t)))
    return out


def test_offboard_streams_before_requesting_the_mode_once():
    s = OffboardStream(warmup_s=1.0, timeout_s=0.2, request_mode=True)
    assert s.update(0.0) == (False, False) and s.phase == Phase.IDLE
    steps = stream_until(s, 0.0, 1.5)
    requests = [t for t, _, request in steps if request]
    assert all(stream for _, stream, _ in steps)
    assert requests == [pytest.approx(1.0)] and s.phase == Phase.REQUESTED
    s.on_ack(True)
    assert s.phase == Phase.OFFBOARD
    assert not any(request for _, _, request in stream_until(s, 1.5, 3.0))


def test_offboard_retries_then_gives_up_and_a_denial_is_final():
    s = OffboardStream(warmup_s=0.5, timeout_s=0.2, request_mode=True)
    steps = stream_until(s, 0.0, 0.5 + ACK_TIMEOUT_S * (MODE_TRIES + 1))
    requests = [t for t, _, request in steps if request]
    assert requests == pytest.approx([0.5 + k * ACK_TIMEOUT_S for k in range(MODE_TRIES)])
    assert s.phase == Phase.STREAMING and s.refused == 1

    denied = OffboardStream(warmup_s=0.5, timeout_s=0.2, request_mode=True)
    stream_until(denied, 0.0, 0.6)
    denied.on_ack(False)
    assert denied.phase == Phase.STREAMING and denied.refused == 1
    assert not any(r for _, _, r in stream_until(denied, 0.6, 3.0))


def test_offboard_stops_when_the_controller_stops_and_never_re_requests():
    s = OffboardStream(warmup_s=0.5, timeout_s=0.2, request_mode=True)
    stream_until(s, 0.0, 1.0)
    s.on_ack(True)
    quiet = stream_until(s, 1.0, 1.5, setpoints=False)
    streaming = [t for t, stream, _ in quiet if stream]
    assert streaming and max(streaming) <= 0.99 + 0.2 + 1e-9  # last setpoint at 0.99 s
    assert s.phase == Phase.STOPPED and s.stops == 1
    resumed = stream_until(s, 2.0, 4.0)
    assert all(stream for _, stream, _ in resumed)
    assert not any(request for _, _, request in resumed) and s.phase == Phase.STREAMING


def test_no_mode_request_when_none_configured():
    s = OffboardStream(warmup_s=0.5, timeout_s=0.2, request_mode=False)
    steps = stream_until(s, 0.0, 2.0)
    assert not any(r for _, _, r in steps) and s.phase == Phase.STREAMING


def test_join_pairs_one_stamp_in_either_order():
    j = SetpointJoin()
    q = np.array([1.0, 0.0, 0.0, 0.0])
    assert j.on_thrust(10, 15.0) is None
    got = j.on_target(10, q)
    assert got is not None and got[1] == 15.0 and np.array_equal(got[0], q)
    assert j.on_target(20, q) is None and j.on_thrust(19, 1.0) is None
    got = j.on_thrust(20, 2.0)
    assert got is not None and got[1] == 2.0
    assert j.on_thrust(30, 3.0) is None and j.on_target(40, q) is None


def encoder(key: bytes, link_id: int, timestamp: int):
    mav = mavlink2().MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, timestamp
    return mav


@pytest.mark.parametrize('guarded', [False, True])
def test_a_forged_frame_stamped_ahead_does_not_lock_out_the_genuine_stream(guarded):
    """pymavlink alone lets a badly signed frame move the replay window; guarded, it cannot."""
    mavlink, key, now = mavlink2(), bytes(32), 10**12
    receiver = encoder(key, 0, now)
    receiver.robust_parsing = True
    if guarded:
        guard_replay_window(receiver)
    beat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    genuine, forger = encoder(key, 3, now), encoder(bytes(range(32)), 3, now + 10**8)

    def receive(frame: bytes) -> str:
        return receiver.parse_buffer(frame)[0].get_type()

    assert receive(beat.pack(genuine)) == 'HEARTBEAT'
    assert receive(beat.pack(forger)) == 'BAD_DATA'
    assert receive(beat.pack(genuine)) == ('HEARTBEAT' if guarded else 'BAD_DATA')


def test_a_serial_link_that_cannot_open_is_a_config_error():
    """No such device (or no pyserial, which the pinned requirements lack): an error naming the
    url key, not a traceback."""
    with pytest.raises(ConfigError, match='url: .*/dev/quad_no_such_tty'):
        MavlinkLink.open(MavlinkConfig(url='/dev/quad_no_such_tty'), 0.0)


class _Sink:
    """A connection that keeps what is sent."""

    def __init__(self) -> None:
        self.sent: list = []
        self.mav = self

    def send(self, msg) -> None:
        self.sent.append(msg)


def test_pose_stamps_are_the_link_clock_less_the_pose_age():
    """On an injected link clock: a live pose 30 ms old is stamped 30 ms before now; a pose of
    another epoch (a replayed file) or another clock is stamped now and counted, never sent
    with its own capture time; TIMESYNC answers on the same clock."""
    clock = [5_000_000_000_123]
    link = MavlinkLink(MavlinkConfig(url='udpout:127.0.0.1:9', forward_rate_hz=500.0), _Sink(),
                       0.0, now_ns=lambda: clock[0])
    q = np.array([1.0, 0.0, 0.0, 0.0])
    assert link.forward_pose(1_700_000_000.0, np.zeros(3), q, age_s=0.03)
    assert link.connection.sent[-1].usec == (clock[0] - 30_000_000) // 1000
    clock[0] += 10_000_000
    for k, age in enumerate((3.3e8, -5.0, float('nan'))):  # 2014 replayed in 2024; ahead; ?
        assert link.forward_pose(1_400_000_000.0 + 0.01 * k, np.zeros(3), q, age_s=age)
        assert link.connection.sent[-1].usec == clock[0] // 1000
    assert link.counters.pose_stamps_rebased == 3
    link.forward_pose(1_400_000_000.05, np.zeros(3), q, age_s=-0.002)  # clock skew: not counted
    assert link.counters.pose_stamps_rebased == 3 and link.connection.sent[-1].usec == \
        clock[0] // 1000
    link._on_message(0.0, _Request())
    assert (link.connection.sent[-1].tc1, link.connection.sent[-1].ts1) == (clock[0], 42)


class _Request:
    """The autopilot's TIMESYNC request, as pymavlink hands it over."""

    tc1, ts1 = 0, 42

    def get_type(self) -> str:
        return 'TIMESYNC'

    def get_srcSystem(self) -> int:  # noqa: N802 (pymavlink's name)
        return 1


def test_setpoint_type_masks_are_the_mavlink_bits():
    mav = mavlink2()
    assert ATTITUDE_MASK == (mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                             | mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                             | mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
    assert RATES_MASK == mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


RATES = np.array([0.1, -0.2, 0.3])


@pytest.mark.parametrize('bad, reason', [
    (Setpoint('rates_thrust', math.nan, body_rates=RATES), 'rates_thrust: not finite'),
    (Setpoint('rates_thrust', 0.5, body_rates=np.array([0.0, math.inf, 0.0])), 'not finite'),
    (Setpoint('rates_thrust', 0.5, body_rates=np.array([0.0, 0.0, 40.0])),
     'body rate beyond 34.9 rad/s'),
    (Setpoint('rates_thrust', 0.5, body_rates=RATES[:2]), 'needs body_rates of 3 values'),
    (Setpoint('rates_thrust', 0.5, quaternion=np.array([1.0, 0, 0, 0])), 'needs body_rates'),
    (Setpoint('hover', 0.5, body_rates=RATES), "unknown level 'hover'"),
    (Setpoint('attitude_thrust', 0.5, quaternion=np.array([1.0, 0, 0, 0])),
     'attitude_thrust: the stream is at rates_thrust'),
])
def test_an_implausible_setpoint_is_dropped_counted_and_the_next_taken(bad, reason):
    """Whatever comes in, nothing but a plausible setpoint of the stream's level is streamed,
    and the genuine stream is taken again at once."""
    link = MavlinkLink(MavlinkConfig(url='udpout:127.0.0.1:9', setpoints=True), None, 0.0)
    good = Setpoint('rates_thrust', 0.5, body_rates=RATES)
    assert link.set_setpoint(0.00, good)
    assert not link.set_setpoint(0.01, bad)
    assert reason in link.last_rejection
    assert link.level == 'rates_thrust'  # still streaming the good one
    np.testing.assert_array_equal(link._setpoint.body_rates, RATES)
    assert link.set_setpoint(0.02, good)
    c = link.counters
    assert (c.setpoints_received, c.setpoints_rejected) == (2, 1)


@pytest.mark.parametrize('q', [(2.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (1.0, 0.1, 0.0, 0.0)])
def test_an_attitude_that_is_not_a_unit_quaternion_is_dropped(q):
    link = MavlinkLink(MavlinkConfig(url='udpout:127.0.0.1:9', setpoints=True), None, 0.0)
    assert not link.set_setpoint(0.0, Setpoint('attitude_thrust', 0.5, quaternion=np.array(q)))
    assert 'not a unit quaternion' in link.last_rejection and link.level is None


def test_setpoints_off_takes_none_and_counts_none():
    link = MavlinkLink(MavlinkConfig(url='udpout:127.0.0.1:9'), None, 0.0)
    assert not link.set_setpoint(0.0, Setpoint('rates_thrust', 0.5, body_rates=RATES))
    assert link.counters.setpoints_received == link.counters.setpoints_rejected == 0


def test_limits_of_the_paper_airframe_by_hand():
    """Table 1: l = 0.35 m, c_τ = 0.035 m, one rotor's lift f = k_f (KV·V_max)² at 11.1 V; the
    "+" frame rolls and pitches on one rotor's lift at arm l, and yaws on two rotors' c_τ f."""
    f = 1.0e-5 * (102.6 * 11.1) ** 2
    limits = Limits.of('paper_table1')
    assert limits.thrust_n == pytest.approx(4 * f) == pytest.approx(51.9, abs=0.05)
    np.testing.assert_allclose(limits.torque_nm, [0.35 * f, 0.35 * f, 2 * 0.035 * f])
    assert limits.voltage_v == 11.1
