"""PoseConditioner: each rejection path counted, renormalisation, the outlier gate against a real
fast move, staleness on the receive clock, latency for stamp-less sources, the config ranges."""

from __future__ import annotations

import math

import numpy as np
import pytest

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


def test_outlier_gate_heals_once_the_jump_is_plausible():
    """A body really moved 1 m (e.g. re-identified): accepted once 1 m / 20 m/s = 50 ms pass."""
    c = PoseConditioner(ConditionerConfig(max_speed_m_s=20.0))
    feed(c, 0.0, 0.0)
    results = [feed(c, k * DT, 1.0) is not None for k in range(1, 8)]
    assert results == [False] * 4 + [True] * 3
    assert c.counters.outliers == 4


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
    feed(c, 1000.0, received=3.0)  # capture clock and host clock differ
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
    assert ConditionerConfig() == ConditionerConfig(20.0, 0.1, 0.0)
