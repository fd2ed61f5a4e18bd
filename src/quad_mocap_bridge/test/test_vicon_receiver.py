"""The live UDP input without the socket, and the replay schedule: allow-list, frame gaps,
occlusion (missing or repeated objects), lockstep stamps; replay timing, stamps and loops."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from quad_core.vicon_stream import ViconObject, encode
from quad_mocap_bridge import sources
from quad_mocap_bridge.replay import schedule, span_ns
from quad_mocap_bridge.vicon_receiver import UdpConfig, ViconReceiver

QUAD = ViconObject('quad', (1000.0, 2000.0, 500.0), (0.0, 0.0, math.pi / 2))
BOX = ViconObject('box', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
NEXUS = Path(__file__).parent / 'data' / 'nexus_segments.csv'


def moved(obj: ViconObject, dx: float) -> ViconObject:
    x, y, z = obj.translation_mm
    return ViconObject(obj.name, (x + dx, y, z), obj.rotation_rad)


def test_several_bodies_converted_and_refused_sources_counted():
    rx = ViconReceiver(UdpConfig(allow=('10.0.0.5',)))
    got = rx.receive(encode(1, [QUAD, BOX]), '10.0.0.5')
    assert got.frame_number == 1 and [p.body for p in got.poses] == ['quad', 'box']
    np.testing.assert_allclose(got.poses[0].position, [1.0, 2.0, 0.5])
    h = math.sqrt(0.5)
    np.testing.assert_allclose(got.poses[0].quaternion, [h, 0, 0, h], atol=1e-15)
    assert rx.receive(encode(2, [QUAD]), '10.0.0.9').poses == []
    assert rx.refused == {'10.0.0.9': 1} and rx.as_dict()['refused_sources'] == 1


def test_frame_gaps_missing_and_repeated_objects():
    rx = ViconReceiver()
    rx.receive(encode(10, [QUAD, BOX]), 'a')
    got = rx.receive(encode(13, [moved(QUAD, 1)]), 'a')  # frames 11, 12 lost; box missing
    assert [p.body for p in got.poses] == ['quad'] and got.occluded == ['box']
    got = rx.receive(encode(14, [moved(QUAD, 1), moved(BOX, 1)]), 'a')  # quad repeats
    assert [p.body for p in got.poses] == ['box'] and got.occluded == ['quad']
    assert rx.receive(encode(14, [moved(QUAD, 2)]), 'a').poses == []  # the same frame again
    flat = rx.as_dict()
    assert (flat['dropped_frames'], flat['stale_frames'], flat['missing_objects'],
            flat['repeated_poses']) == (2, 1, 1, 1)
    noiseless = ViconReceiver(UdpConfig(repeat_is_occlusion=False))
    noiseless.receive(encode(1, [QUAD]), 'a')
    assert len(noiseless.receive(encode(2, [QUAD]), 'a').poses) == 1


def test_bad_datagrams_are_counted_not_raised():
    rx = ViconReceiver()
    rx.receive(encode(1, [QUAD, BOX]), 'a')
    got = rx.receive(encode(2, [moved(QUAD, 1), BOX])[:100], 'a')  # box cut off
    assert [p.body for p in got.poses] == ['quad'] and got.occluded == []
    assert rx.receive(b'\xff' * 2000, 'a').poses == []
    assert rx.as_dict()['bad_truncated_item'] == 1 and rx.as_dict()['bad_oversized'] == 1


def test_lockstep_stamp_is_frame_number_times_period_in_integer_ns():
    rx = ViconReceiver(UdpConfig(stamp='frame', frame_period_s=0.002))
    assert rx.frame_stamp_ns(1500) == 3_000_000_000
    assert rx.frame_stamp_ns(7) == 14_000_000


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
