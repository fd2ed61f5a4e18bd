"""PoseConditioner: each rejection path counted, renormalisation, the outlier gate against a real
fast move, staleness on the receive clock, latency for stamp-less sources, the config ranges;
future stamps and absurd positions refused; a track that never locks out (a bad first pose, a
pose stamped ahead, a burst of lies), with a property test of the recovery bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quad_core.config import ConfigError, parse
from quad_mocap_bridge.conditioning import (
    QUATERNION_TOLERANCE,
    ConditionerConfig,
    Counters,
    PoseConditioner,
    assess,
    stale_warning,
)

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
DT = 0.01  # 100 Hz, as vrpn_mocap streams


def feed(c: PoseConditioner, t: float, x: float = 0.0, q: np.ndarray = IDENTITY,
         received: float | None = None):
    """One pose at stamp t, position (x, 0, 1), received at t unless told."""
    return c.condition(t, np.array([x, 0.0, 1.0]), q, received=t if received is None else received)


def counts(c: PoseConditioner) -> dict[str, int]:
    return {k: v for k, v in c.counters.as_dict().items() if v}


def test_good_stream_passes_unchanged():
    c = PoseConditioner()
    q = np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])
    for k in range(10):
        pose = feed(c, 5.0 + k * DT, 0.01 * k, q)
        assert pose is not None and pose.stamp == 5.0 + k * DT
        np.testing.assert_array_equal(pose.position, [0.01 * k, 0.0, 1.0])
        np.testing.assert_allclose(pose.quaternion, q, rtol=0, atol=1e-15)
    assert counts(c) == {'received': 10, 'published': 10}


@pytest.mark.parametrize('where', ['stamp', 'position', 'quaternion'])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_rejected_and_counted(where, bad):
    c = PoseConditioner()
    assert feed(c, 1.0) is not None
    stamp, position, q = 1.01, np.array([0.0, 0.0, 1.0]), IDENTITY.copy()
    if where == 'stamp':
        stamp = bad
    elif where == 'position':
        position[1] = bad
    else:
        q[2] = bad
    assert c.condition(stamp, position, q, received=1.01) is None
    assert counts(c) == {'received': 2, 'published': 1, 'non_finite': 1}
    assert c.last_rejection == 'non_finite'
    assert c.last.stamp == 1.0  # a rejected pose never becomes the reference


@pytest.mark.parametrize('norm', [0.0, 0.5, 1 - 2 * QUATERNION_TOLERANCE,
                                  1 + 2 * QUATERNION_TOLERANCE, 2.0])
def test_non_unit_quaternion_rejected(norm):
    c = PoseConditioner()
    assert feed(c, 1.0, q=IDENTITY * norm) is None
    assert counts(c) == {'received': 1, 'bad_quaternion': 1}
    assert c.last is None


@pytest.mark.parametrize('norm', [1 - 0.9 * QUATERNION_TOLERANCE, 1 + 0.9 * QUATERNION_TOLERANCE])
def test_nearly_unit_quaternion_renormalised(norm):
    q = np.array([0.5, 0.5, -0.5, 0.5]) * norm
    pose = feed(PoseConditioner(), 1.0, q=q)
    assert pose is not None
    assert abs(np.linalg.norm(pose.quaternion) - 1.0) < 1e-15
    np.testing.assert_allclose(pose.quaternion, [0.5, 0.5, -0.5, 0.5], atol=1e-15)


def test_out_of_order_and_repeated_stamps_rejected():
    c = PoseConditioner()
    feed(c, 2.0)
    feed(c, 2.01)
    assert feed(c, 2.01) is None  # repeated
    assert feed(c, 1.5) is None  # older
    assert feed(c, 2.02) is not None
    assert counts(c) == {'received': 5, 'published': 3, 'out_of_order': 2}


def test_outlier_rejected_but_a_real_fast_move_passes():
    c = PoseConditioner(ConditionerConfig(max_speed_m_s=20.0))
    x = 0.0
    for k in range(5):  # 15 m/s, below the gate: every pose passes
        x += 15.0 * DT
        assert feed(c, k * DT, x) is not None
    assert feed(c, 5 * DT, x + 25.0 * DT) is None  # a jump implying 25 m/s
    assert c.last_rejection == 'outliers'
    # The next good pose is judged against the last accepted one, over two periods.
    assert feed(c, 6 * DT, x + 2 * 15.0 * DT) is not None
    assert counts(c) == {'received': 7, 'published': 6, 'outliers': 1}


@pytest.mark.parametrize('min_interval_s, passed', [(0.005, 5), (0.0, 3)])
def test_bunched_stamps_of_a_real_flight_pass_the_gate_and_a_jump_among_them_does_not(
        min_interval_s, passed):
    """A 200 Hz, 4 m/s stream (2 cm a frame) whose sender stalled: frames 3 and 4 arrive
    0.1 ms after frame 2. Over the 5 ms minimum interval they pass (with none, they are
    outliers); a 0.5 m jump 0.1 ms later is one either way."""
    c = PoseConditioner(ConditionerConfig(max_speed_m_s=20.0, min_interval_s=min_interval_s))
    stamps = (0.0, 0.005, 0.010, 0.0101, 0.0102)
    results = [feed(c, t, 0.02 * k) is not None for k, t in enumerate(stamps)]
    assert sum(results) == passed
    assert feed(c, 0.0103, 0.6) is None and c.last_rejection == 'outliers'


def test_a_real_jump_is_reacquired_after_a_few_consistent_poses():
    """A body really moved 1 m (e.g. re-identified): the track moves to it by its 3rd pose,
    without waiting the 50 ms the speed gate would need (1 m / 20 m/s)."""
    c = PoseConditioner(ConditionerConfig(max_speed_m_s=20.0, reacquire_poses=3))
    feed(c, 0.0, 0.0)
    results = [feed(c, k * 1e-3, 1.0 + 1e-3 * k) is not None for k in range(1, 6)]
    assert results == [False, False, True, True, True]
    assert (c.counters.outliers, c.counters.reacquired) == (2, 1)


def test_stale_after_timeout_counted_once_per_episode():
    c = PoseConditioner(ConditionerConfig(stale_timeout_s=0.1))
    assert c.stale(0.0) and c.age(0.0) is None  # nothing received yet
    feed(c, 1.0, received=10.0)
    assert c.age(10.05) == pytest.approx(0.05)
    assert not c.stale(10.1)
    assert c.stale(10.1001) and c.stale(10.5)
    assert c.counters.stale_events == 1
    feed(c, 1.6, received=10.6)  # fresh again
    assert not c.stale(10.65)
    assert c.stale(10.8)
    assert c.counters.stale_events == 2


def test_stale_gap_counted_even_when_nobody_asked():
    c = PoseConditioner(ConditionerConfig(stale_timeout_s=0.1))
    feed(c, 1.0)
    feed(c, 1.05)
    feed(c, 1.5)  # a 0.45 s dropout, noticed when the stream came back
    assert c.counters.stale_events == 1


def test_age_uses_the_receive_clock_not_the_stamp():
    c = PoseConditioner(ConditionerConfig(stale_timeout_s=0.1))
    feed(c, 1.0, received=3.0)  # capture clock and host clock differ
    assert c.age(3.05) == pytest.approx(0.05) and not c.stale(3.05)


def test_rejected_poses_do_not_refresh_the_stream():
    c = PoseConditioner(ConditionerConfig(stale_timeout_s=0.1))
    feed(c, 1.0)
    c.condition(1.2, np.array([np.nan, 0, 0]), IDENTITY, received=1.2)
    assert c.stale(1.2)


def test_latency_subtracted_when_a_source_has_no_stamp():
    c = PoseConditioner(ConditionerConfig(latency_s=0.015))
    pose = c.condition(None, np.zeros(3), IDENTITY, received=2.0)
    assert pose.stamp == pytest.approx(1.985)
    assert c.age(2.0) == 0.0


def test_reset_forgets_the_track_keeps_the_counters():
    c = PoseConditioner()
    feed(c, 50.0)
    assert feed(c, 1.0) is None  # time went back: out of order
    c.reset()
    assert feed(c, 1.0) is not None
    assert counts(c) == {'received': 3, 'published': 2, 'out_of_order': 1}


def test_warning_text():
    assert stale_warning('cf1', 0.25) == 'No updated pose for cf1 for 0.250000 s.'
    assert stale_warning('cf1', None) == 'No pose received for cf1 yet.'


def test_assess_reports_stale_and_rejections_of_the_period_only():
    before = Counters(received=10, published=9, outliers=1)
    assert assess(before, before, False, 0.01, 'q') == (True, 'OK')
    now = Counters(received=14, published=10, outliers=2, non_finite=2)
    healthy, text = assess(now, before, True, 0.3, 'q')
    assert not healthy
    assert text == ('No updated pose for q for 0.300000 s. 3 poses rejected in the last period '
                    '(non_finite 2, outliers 1)')


@pytest.mark.parametrize('key, value', [('max_speed_m_s', -1.0), ('max_speed_m_s', 0.0),
                                        ('stale_timeout_s', 0.0), ('latency_s', -0.01),
                                        ('latency_s', math.nan)])
def test_config_ranges(key, value):
    with pytest.raises(ConfigError, match=key):
        parse(ConditionerConfig, {key: value}, 'bridge.yaml')


def test_config_defaults():
    assert ConditionerConfig() == ConditionerConfig(20.0, 0.1, 0.0, 0.05, 1000.0, 3, 0.005)


@pytest.mark.parametrize('key, value', [('max_future_s', -0.1), ('max_position_m', 0.0),
                                        ('reacquire_poses', 1), ('reacquire_poses', 2.5)])
def test_new_config_ranges(key, value):
    with pytest.raises(ConfigError, match=key):
        parse(ConditionerConfig, {key: value}, 'bridge.yaml')


def test_a_pose_stamped_ahead_of_the_receive_clock_is_refused():
    """Finding 1: one pose stamped +1 h was accepted, and every genuine pose after it was 'out
    of order'."""
    c = PoseConditioner(ConditionerConfig(max_future_s=0.05))
    assert feed(c, 10.0) is not None
    assert feed(c, 10.01 + 3600.0, received=10.01) is None
    assert c.last_rejection == 'future'
    assert feed(c, 10.02, 0.0) is not None  # the genuine stream goes on at once
    assert feed(c, 10.08, received=10.03) is not None  # 50 ms ahead: still taken
    assert counts(c) == {'received': 4, 'published': 3, 'future': 1}


@pytest.mark.parametrize('bad', [1e6, -1e6, 1e300, -1e300])
def test_an_absurd_position_is_refused(bad):
    c = PoseConditioner(ConditionerConfig(max_position_m=1000.0))
    assert feed(c, 1.0, bad) is None and c.last_rejection == 'out_of_range'
    assert feed(c, 1.01) is not None


@pytest.mark.parametrize('first', [1e6, 1e300, 150.0])
def test_a_bad_first_pose_does_not_lock_the_track_out(first):
    """Finding 2: a first pose at 1e6 m (or 1e300 m) made every later genuine pose an outlier.
    Absurd ones are refused outright; a plausible but wrong one (150 m) starts the track, and
    the genuine stream takes it over by its reacquire_poses-th pose."""
    c = PoseConditioner(ConditionerConfig(reacquire_poses=3))
    feed(c, 1.0, first)
    accepted = [feed(c, 1.0 + k * DT, 0.01 * k) is not None for k in range(1, 8)]
    assert accepted[2:] == [True] * 5  # by the 3rd genuine pose at the latest
    assert c.last.position[0] == pytest.approx(0.07)


def test_a_pose_stamped_just_ahead_does_not_lock_the_track_out():
    """A lie within max_future_s is taken; the genuine poses behind it are 'out of order' only
    until reacquire_poses of them agree."""
    c = PoseConditioner(ConditionerConfig(max_future_s=0.05, reacquire_poses=3))
    feed(c, 1.0, 0.0)
    assert feed(c, 1.049, 0.0, received=1.0) is not None  # 49 ms ahead
    accepted = [feed(c, 1.0 + k * DT, 0.0) is not None for k in range(1, 5)]
    assert accepted == [False, False, True, True]
    assert c.counters.out_of_order == 2


def test_poses_refused_for_other_reasons_never_move_the_track():
    """Only order and speed are candidates: three NaN-free but absurd or future poses in a row
    do not reacquire anything."""
    c = PoseConditioner(ConditionerConfig(reacquire_poses=2))
    feed(c, 1.0)
    for k in range(1, 5):
        assert feed(c, 1.0 + k * DT, 5000.0) is None  # out of range
        assert feed(c, 1.0 + k * DT + 100.0, 0.0, received=1.0 + k * DT) is None  # future
    assert c.counters.reacquired == 0 and c.last.stamp == 1.0


def test_a_reset_track_starts_on_its_next_pose():
    c = PoseConditioner()
    feed(c, 100.0, 0.0)
    c.reset()
    assert feed(c, 1.0, 500.0) is not None  # anything plausible: a new track


# --- property: whatever the bad data, the genuine stream is back within the bound --------------

RATE_HZ = 100.0
finite = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False)
anything = st.floats(allow_nan=True, allow_infinity=True)
#: A hostile sample: (stamp offset from now s, position, quaternion), any of it absurd.
hostile = st.tuples(
    st.one_of(st.floats(-1e6, 1e6), st.sampled_from([3600.0, 1e6, -1e6, 0.049, 0.0]), anything),
    st.one_of(st.tuples(finite, finite, finite), st.tuples(anything, anything, anything),
              st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-1, 3))),
    st.one_of(st.just((1.0, 0.0, 0.0, 0.0)), st.tuples(anything, anything, anything, anything)))


def genuine(k: int) -> tuple[float, np.ndarray]:
    """The k-th genuine pose: a 1.5 m/s circle, stamped on the 100 Hz grid."""
    t = 10.0 + k / RATE_HZ
    return t, np.array([np.cos(1.5 * t), np.sin(1.5 * t), 1.0])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.lists(hostile, max_size=6)), min_size=1,
                max_size=8), st.integers(2, 5))
def test_genuine_stream_back_within_reacquire_poses_whatever_the_bad_data(bursts, n):
    """Random hostile samples, alone or in bursts, interleaved with a genuine 100 Hz stream:
    once a burst ends, the genuine stream is published again by its n-th sample
    (reacquire_poses = n), every rejection counted by its reason."""
    c = PoseConditioner(ConditionerConfig(reacquire_poses=n))
    k = 0
    for genuine_before, burst in bursts + [(0, [])]:
        for _ in range(genuine_before):
            t, p = genuine(k)
            c.condition(t, p, IDENTITY, received=t)
            k += 1
        for offset, position, q in burst:
            now = genuine(k)[0]
            c.condition(now + offset, np.array(position), np.array(q), received=now)
        accepted = []
        for _ in range(n):
            t, p = genuine(k)
            accepted.append(c.condition(t, p, IDENTITY, received=t) is not None)
            k += 1
        assert accepted[-1], accepted  # back by the n-th genuine sample
        assert all(accepted[accepted.index(True):])  # and it stays
        np.testing.assert_array_equal(c.last.position, genuine(k - 1)[1])
    assert c.counters.received == c.counters.published + c.counters.rejected()



def test_on_simulation_time_stamps_are_judged_against_the_wall_clock():
    """A node on simulation time learns the time from /clock, which lags the simulator (every
    clock_every steps, late on a busy machine): a genuine stamp 0.3 s ahead of that clock is
    taken when it runs ahead of the last one no faster than the wall clock between their
    arrivals; one an hour ahead is not."""
    c = PoseConditioner(ConditionerConfig(max_future_s=0.05))
    clock = 10.0  # the node's simulation clock, stuck while /clock lags
    for k in range(30):  # the simulator at half real time: 10 ms of stamps per 20 ms of wall
        assert c.condition(10.0 + 0.01 * k, np.array([0.0, 0.0, 1.0]), IDENTITY, clock,
                           arrived=100.0 + 0.02 * k) is not None
    assert c.condition(10.3 + 3600.0, np.array([0.0, 0.0, 1.0]), IDENTITY, clock,
                       arrived=100.6) is None
    assert c.last_rejection == 'future'
    assert c.condition(10.3, np.array([0.0, 0.0, 1.0]), IDENTITY, clock, arrived=100.6)


def test_on_simulation_time_faster_than_the_wall_clock_a_gap_locks_nothing_out():
    """Lockstep at 1.5x real time across a 2.5 s mocap gap: the stamps ran 0.8 s ahead of
    the wall clock between the last pose and the next, but not ahead of the simulation clock:
    the genuine stream is taken again at once; a pose an hour ahead of both is not."""
    c = PoseConditioner(ConditionerConfig(max_future_s=0.05))
    here = np.array([0.0, 0.0, 1.0])
    assert c.condition(4.5, here, IDENTITY, 4.5, arrived=100.0) is not None
    assert c.condition(7.0 + 3600.0, here, IDENTITY, 7.0, arrived=100.0 + 2.5 / 1.5) is None
    assert c.last_rejection == 'future'
    for k in range(3):
        t = 7.0 + 0.01 * k
        assert c.condition(t, here, IDENTITY, t, arrived=100.0 + (t - 4.5) / 1.5) is not None
