"""The live UDP input without the socket, and the replay schedule: allow-list, frame gaps,
occlusion (missing or repeated objects), bodies and their cap, lockstep stamps, re-anchoring
on restarts and lies, a property test of the recovery bound; replay timing, stamps and loops."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quad_core.vicon_stream import ViconObject, encode
from quad_mocap_bridge import sources
from quad_mocap_bridge.replay import schedule, span_ns
from quad_mocap_bridge.vicon_receiver import UdpConfig, ViconReceiver

QUAD = ViconObject('quad', (1000.0, 2000.0, 500.0), (0.0, 0.0, math.pi / 2))
BOX = ViconObject('box', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
NEXUS = Path(__file__).parent / 'data' / 'nexus_segments.csv'
MS = 1_000_000


def moved(obj: ViconObject, dx: float) -> ViconObject:
    x, y, z = obj.translation_mm
    return ViconObject(obj.name, (x + dx, y, z), obj.rotation_rad)


def receiver(bodies=('quad', 'box'), **udp) -> ViconReceiver:
    return ViconReceiver(UdpConfig(**udp), set(bodies))


def test_several_bodies_converted_and_refused_sources_counted():
    rx = receiver(allow=('10.0.0.5',))
    got = rx.receive(encode(1, [QUAD, BOX]), '10.0.0.5', 0)
    assert got.frame_number == 1 and [p.body for p in got.poses] == ['quad', 'box']
    np.testing.assert_allclose(got.poses[0].position, [1.0, 2.0, 0.5])
    h = math.sqrt(0.5)
    np.testing.assert_allclose(got.poses[0].quaternion, [h, 0, 0, h], atol=1e-15)
    assert rx.receive(encode(2, [QUAD]), '10.0.0.9', 10 * MS).poses == []
    assert rx.refused == {'10.0.0.9': 1} and rx.as_dict()['refused_sources'] == 1


def test_refused_senders_are_counted_in_bounded_memory():
    rx = receiver(allow=('10.0.0.5',))
    for k in range(5000):
        rx.receive(encode(k, [QUAD]), f'10.1.{k // 250}.{k % 250}', k * MS)
    assert rx.as_dict()['refused_sources'] == 5000 and len(rx.refused) <= 65


def test_frame_gaps_missing_and_repeated_objects():
    rx = receiver()
    rx.receive(encode(10, [QUAD, BOX]), 'a', 0)
    got = rx.receive(encode(13, [moved(QUAD, 1)]), 'a', 30 * MS)  # 11, 12 lost; box missing
    assert [p.body for p in got.poses] == ['quad'] and got.occluded == ['box']
    got = rx.receive(encode(14, [moved(QUAD, 1), moved(BOX, 1)]), 'a', 40 * MS)  # quad repeats
    assert [p.body for p in got.poses] == ['box'] and got.occluded == ['quad']
    assert rx.receive(encode(14, [moved(QUAD, 2)]), 'a', 45 * MS).poses == []  # frame again
    flat = rx.as_dict()
    assert (flat['dropped_frames'], flat['stale_frames'], flat['missing_objects'],
            flat['repeated_poses']) == (2, 1, 1, 1)
    noiseless = receiver(repeat_is_occlusion=False)
    noiseless.receive(encode(1, [QUAD]), 'a', 0)
    assert len(noiseless.receive(encode(2, [QUAD]), 'a', 10 * MS).poses) == 1


def test_bad_datagrams_bring_nothing_and_move_no_other_counter():
    """Finding 5: garbage that failed to parse still moved the frame counter (dropped_frames
    read 6.5e12 after a flood in which no frame was lost), and a cut datagram's objects were
    used."""
    rx = receiver()
    rx.receive(encode(1, [QUAD, BOX]), 'a', 0)
    before = rx.as_dict()
    rng = np.random.default_rng(5)
    garbage = [encode(2, [moved(QUAD, 1), BOX])[:100], b'\xff' * 2000]
    garbage += [rng.bytes(int(n)) for n in rng.choice([256, 512, 1024, 7, 300], 2000)]
    garbage += [encode(int(f), [QUAD])[:-1] + b'\x01' for f in rng.integers(0, 2**32, 500)]
    for k, data in enumerate(garbage):
        got = rx.receive(data, 'a', (k + 1) * MS)
        assert got.poses == [] and got.occluded == [] and got.refusal.startswith('bad')
    after = rx.as_dict()
    changed = {k for k in after if after[k] != before[k]}
    assert changed <= {'bad_packets', *(f'bad_{r}' for r in
                                        ('bad_block_size', 'truncated_item', 'oversized',
                                         'bad_padding', 'bad_object_size', 'bad_name'))}
    assert after['bad_packets'] == len(garbage)
    got = rx.receive(encode(2, [moved(QUAD, 1), moved(BOX, 1)]), 'a', 3 * 1000 * MS)
    assert len(got.poses) == 2 and rx.as_dict()['dropped_frames'] == 0


def test_only_configured_bodies_get_topics_unless_opted_in_with_a_cap():
    """Finding 5: 5 000 datagrams with distinct names created 2 523 topics."""
    names = [ViconObject(f'k{i}', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for i in range(5000)]
    rx = receiver(bodies=('quad',))
    for k, obj in enumerate(names):
        got = rx.receive(encode(k + 1, [QUAD, obj]), 'a', k * MS)
        assert [p.body for p in got.poses] in (['quad'], [])
    assert rx.bodies == {'quad'} and rx.as_dict()['unknown_objects'] == 5000
    opted = receiver(bodies=('quad',), new_bodies=True, max_bodies=8)
    for k, obj in enumerate(names):
        opted.receive(encode(k + 1, [QUAD, obj]), 'a', k * MS)
    assert len(opted.bodies) == 8 and {'quad', 'k0', 'k6'} <= opted.bodies
    assert opted.as_dict()['over_cap_objects'] == 5000 - 7
    assert ViconReceiver(UdpConfig(bodies=('lid',)), {'quad'}).bodies == {'quad', 'lid'}


def test_allow_list_entries_are_checked_and_open_binds_are_known():
    with pytest.raises(ValueError, match='udp.allow'):
        UdpConfig(allow=('10.0.0.300',))
    assert UdpConfig(address='0.0.0.0').open_to_anyone()
    assert UdpConfig(address='192.168.1.2').open_to_anyone()
    assert not UdpConfig(address='127.0.0.1').open_to_anyone()
    assert not UdpConfig(address='127.0.0.5').open_to_anyone()
    assert not UdpConfig(address='0.0.0.0', allow=('10.0.0.5',)).open_to_anyone()


def frame_receiver(**udp) -> ViconReceiver:
    return ViconReceiver(UdpConfig(stamp='frame', frame_period_s=0.002, **udp), {'quad'},
                         slack_ns=50 * MS, consensus=3)


def test_lockstep_stamp_is_frame_number_times_period_in_integer_ns():
    rx = frame_receiver()
    got = rx.receive(encode(1500, [QUAD]), 'a', 3_000_000_000)
    assert got.stamp_ns == 3_000_000_000
    assert rx.receive(encode(1507, [moved(QUAD, 1)]), 'a', 3_010_000_000).stamp_ns == \
        3_014_000_000  # exactly frame × period, even a few ms ahead of the receive clock


def test_a_frame_stamp_off_the_receive_clock_is_anchored_on_it():
    """A live Tracker numbers its frames from its own start: the first frame is stamped at its
    arrival (less latency), the next by their numbers, and never after their arrival."""
    rx = frame_receiver()
    t0 = 1_700_000_000 * 10**9
    assert rx.receive(encode(123456, [QUAD]), 'a', t0, 3 * MS).stamp_ns == t0 - 3 * MS
    got = rx.receive(encode(123461, [moved(QUAD, 1)]), 'a', t0 + 11 * MS, 3 * MS)
    assert got.stamp_ns == t0 + 10 * MS - 3 * MS  # five frames of 2 ms
    # The Tracker's clock runs fast: this frame's number puts it 1 ms after its arrival.
    got = rx.receive(encode(123472, [moved(QUAD, 2)]), 'a', t0 + 31 * MS, 3 * MS)
    assert got.stamp_ns == t0 + 31 * MS - 3 * MS


@pytest.mark.parametrize('drift', [-1e-3, 1e-3])
def test_frame_stamps_off_the_clock_follow_a_drifting_tracker(drift):
    """A Tracker's clock 0.1 % slow or fast against the receiver's, 60 s at 100 Hz, arrivals
    delayed 0 to 2 ms: the stamps never lead an arrival and never lag one by more than the
    delay plus two seconds' drift (anchored once, they would lag 60 ms, or lead it)."""
    rx = ViconReceiver(UdpConfig(stamp='frame', frame_period_s=0.01), {'quad'})
    rng = np.random.default_rng(1)
    t0, lags, stamps = 1_700_000_000 * 10**9, [], []
    for k in range(6000):
        arrived = t0 + round(k * 10 * MS * (1 + drift)) + int(rng.integers(0, 2 * MS))
        stamps.append(rx.receive(encode(7000 + k, [moved(QUAD, k)]), 'a', arrived).stamp_ns)
        lags.append(arrived - stamps[-1])
    assert min(lags) >= 0
    assert max(lags[200:]) <= 2 * MS + 2 * 10**9 * abs(drift) + MS
    assert np.all(np.diff(stamps) > 0)


def test_one_frame_number_far_ahead_does_not_lock_out_the_stream():
    """Finding 1: in frame-stamp mode one datagram 2^24 frames ahead was accepted, and no
    genuine pose was relayed after it."""
    rx = frame_receiver()
    stamps = []
    for k in range(20):
        if k == 5:
            got = rx.receive(encode(k + 2**24, [moved(QUAD, 500)]), 'a', k * 2 * MS)
            assert got.poses == [] and got.stamp_ns is None and 'ahead' in got.refusal
        got = rx.receive(encode(k, [moved(QUAD, k)]), 'a', k * 2 * MS)
        assert len(got.poses) == 1 and not got.reanchored
        stamps.append(got.stamp_ns)
    assert stamps == [k * 2 * MS for k in range(20)]
    flat = rx.as_dict()
    assert (flat['frame_jumps'], flat['dropped_frames'], flat['restarts']) == (1, 0, 0)


def test_on_simulation_time_frame_numbers_are_judged_on_the_wall_clock():
    """Simulation time moves in /clock steps: the node's clock may stand still while frames
    arrive. The numbering is judged on their wall-clock arrival instead; the stamps stay
    frame × period."""
    rx = frame_receiver()
    sim_clock = 10 * 10**9  # the node's clock: /clock lags, frames run 200 ms ahead of it
    stamps = [rx.receive(encode(5000 + k, [moved(QUAD, k)]), 'a', sim_clock, 0,
                         arrived_ns=(77_000 + 2 * k) * MS).stamp_ns for k in range(100)]
    assert stamps == [(5000 + k) * 2 * MS for k in range(100)]
    assert rx.as_dict()['frame_jumps'] == 0
    got = rx.receive(encode(5100 + 2**24, [QUAD]), 'a', sim_clock, 0, arrived_ns=77_200 * MS)
    assert got.poses == [] and rx.as_dict()['frame_jumps'] == 1


def test_a_restart_re_anchors_at_once():
    """Finding 7: a Vicon restart (frame counter back to 0) cost an outage as long as the uptime
    before it: the stamps went back to 0 and the conditioner called them out of order."""
    rx = frame_receiver()
    t0 = 600 * 10**9  # ten minutes of uptime
    for k in range(5):
        rx.receive(encode(300_000 + k, [moved(QUAD, k)]), 'a', t0 + k * 2 * MS)
    got = rx.receive(encode(0, [QUAD]), 'a', t0 + 60 * MS)
    assert len(got.poses) == 1 and got.reanchored and rx.as_dict()['restarts'] == 1
    assert got.stamp_ns == t0 + 60 * MS  # on the receive clock, not 10 minutes back
    got = rx.receive(encode(1, [moved(QUAD, 1)]), 'a', t0 + 62 * MS)
    assert got.stamp_ns == t0 + 62 * MS and not got.reanchored


def test_a_lie_about_a_restart_costs_at_most_consensus_frames():
    rx = frame_receiver()
    for k in range(5):
        rx.receive(encode(10_000 + k, [moved(QUAD, k)]), 'a', k * 2 * MS)
    assert rx.receive(encode(0, [QUAD]), 'a', 9 * MS).reanchored  # a lie, taken as a restart
    used = [bool(rx.receive(encode(10_005 + k, [moved(QUAD, 5 + k)]), 'a',
                            (10 + 2 * k) * MS).poses) for k in range(5)]
    assert used == [False, False, True, True, True]
    assert rx.as_dict()['reanchors'] == 1


# --- property: whatever the bad datagrams, the genuine frames are used again within the bound --

def genuine_frame(k: int) -> tuple[bytes, int]:
    """The k-th genuine frame of a 500 Hz stream numbered on the clock, and its arrival."""
    return encode(1000 + k, [moved(QUAD, k)]), (2000 + 2 * k) * MS


frame_numbers = st.one_of(st.integers(0, 2**32 - 1), st.integers(990, 1100),
                          st.sampled_from([0, 1, 2**24, 2**32 - 1]))
bad_datagrams = st.one_of(
    st.builds(lambda f, o: encode(f, o), frame_numbers,
              st.lists(st.sampled_from([QUAD, moved(QUAD, 1e9), BOX]), max_size=3)),
    st.binary(max_size=1100),
    st.builds(lambda f: struct.pack('<I', f) + encode(0, [QUAD])[4:], frame_numbers))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.lists(bad_datagrams, max_size=6)),
                min_size=1, max_size=8), st.sampled_from(['frame', 'receive']))
def test_genuine_frames_used_again_within_consensus_whatever_came_between(bursts, stamp):
    """Random datagrams (any frame number, any bytes, lies about restarts) interleaved with a
    genuine stream: once they stop, the genuine frames are used again by the 3rd."""
    rx = ViconReceiver(UdpConfig(stamp=stamp, frame_period_s=0.002), {'quad', 'box'},
                       slack_ns=50 * MS, consensus=3)
    k = 0
    for genuine_before, burst in bursts + [(0, [])]:
        for _ in range(genuine_before):
            data, at = genuine_frame(k)
            rx.receive(data, 'a', at)
            k += 1
        for data in burst:
            rx.receive(data, 'a', genuine_frame(k)[1])
        used = []
        for _ in range(3):
            data, at = genuine_frame(k)
            used.append(any(p.body == 'quad' for p in rx.receive(data, 'a', at).poses))
            k += 1
        assert used[-1] and all(used[used.index(True):]), used


def test_replay_timing_stamps_and_loops():
    rec = sources.read(NEXUS)
    assert span_ns(rec) == 200_000_000  # 19 periods of 10 ms, plus one
    items = list(schedule(rec, 2.0, False, start_ns=5_000_000_000, latency_s=0.0))
    assert len(items) == 20
    assert [i.due_s for i in items[:3]] == pytest.approx([0.0, 0.005, 0.01])  # twice as fast
    assert [i.stamp_ns for i in items[:3]] == [5_000_000_000, 5_010_000_000, 5_020_000_000]
    looped = schedule(rec, 0.0, True, start_ns=0, latency_s=0.0)
    stamps = [next(looped).stamp_ns for _ in range(45)]
    assert np.all(np.diff(stamps) == 10_000_000)  # one period across each loop's seam too
    euroc = sources.read(Path(__file__).parent / 'data' / 'euroc_vicon0.csv')
    first = next(schedule(euroc, 1.0, False, start_ns=123, latency_s=0.5))
    assert first.stamp_ns == 1403715273262142976  # a capture time is kept as it is


def test_receive_times_less_latency(tmp_path):
    from quad_mocap_bridge.capture import CaptureWriter

    with CaptureWriter(tmp_path / 'c.vcap') as out:
        out.write(2_000_000_000, encode(1, [QUAD]))
    first = next(schedule(sources.read(tmp_path / 'c.vcap'), 1.0, False, 0, latency_s=0.004))
    assert first.stamp_ns == 1_996_000_000


hostile_poses = st.builds(
    lambda f, dx, name: encode(f, [moved(ViconObject(name, QUAD.translation_mm,
                                                     QUAD.rotation_rad), dx)]),
    frame_numbers, st.one_of(st.floats(-1e4, 1e4), st.sampled_from([0.0, 1e9, -1e12])),
    st.sampled_from(['quad', 'box']))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.lists(st.one_of(bad_datagrams, hostile_poses),
                                                      max_size=6)),
                min_size=1, max_size=8), st.sampled_from(['frame', 'receive']))
def test_through_receiver_and_conditioner_back_within_twice_consensus(bursts, stamp):
    """The whole UDP path, frame numbering then conditioner (reset when the numbering
    re-anchors, as the node does): whatever came between, a genuine pose is published again by
    the 5th genuine datagram (2 × reacquire_poses − 1), and keeps being."""
    from quad_mocap_bridge.conditioning import ConditionerConfig, PoseConditioner

    rx = ViconReceiver(UdpConfig(stamp=stamp, frame_period_s=0.002), {'quad', 'box'},
                       slack_ns=50 * MS, consensus=3)
    track = PoseConditioner(ConditionerConfig(reacquire_poses=3))

    def feed(data: bytes, at: int) -> bool:
        got = rx.receive(data, 'a', at)
        if got.reanchored:
            track.reset()
        published = False
        for body, position, quaternion in got.poses:
            if body == 'quad':
                stamp_s = (at if got.stamp_ns is None else got.stamp_ns) * 1e-9
                published |= track.condition(stamp_s, position, quaternion, at * 1e-9) is not None
        return published

    k = 0
    for genuine_before, burst in bursts + [(0, [])]:
        for _ in range(genuine_before):
            feed(*genuine_frame(k))
            k += 1
        for data in burst:
            feed(data, genuine_frame(k)[1])
        published = []
        for _ in range(5):
            published.append(feed(*genuine_frame(k)))
            k += 1
        assert published[-1] and all(published[published.index(True):]), published
