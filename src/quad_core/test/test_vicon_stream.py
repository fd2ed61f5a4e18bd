"""Vicon UDP Object Stream: round trip, the documented byte layout, unknown items skipped, and a
hypothesis fuzz: arbitrary, truncated, oversized and mutated datagrams never raise, and every
bad packet is counted with its reason."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quad_core.vicon_stream import (
    MAX_PACKET,
    OBJECT_SIZE,
    REASONS,
    Packet,
    StreamCounters,
    ViconObject,
    encode,
    object_of,
    parse,
    pose_of,
)

QUAD = ViconObject('quad', (1000.5, -250.25, 1200.0), (0.1, -0.2, 0.3))
BOX = ViconObject('box_2', (0.0, 1.0, 2.0), (0.0, 0.0, -3.1))


def test_layout_is_the_documented_one():
    data = encode(7, [QUAD, BOX])
    assert len(data) == 256  # the smallest Tracker block
    assert data[:5] == struct.pack('<IB', 7, 2)
    assert data[5:8] == struct.pack('<BH', 0, 72)  # item 1 starts at byte 5
    assert data[8:32] == b'quad' + b'\0' * 20
    assert struct.unpack_from('<6d', data, 32) == (*QUAD.translation_mm, *QUAD.rotation_rad)
    assert data[80:83] == struct.pack('<BH', 0, 72)  # each object item takes 75 bytes
    assert data[5 + 2 * 75:] == bytes(256 - 155)


def test_round_trip_several_objects_and_block_sizes():
    objects = [ViconObject(f'body_{i}', (i, 2.0 * i, -i), (0.01 * i, 0.0, -0.02 * i))
               for i in range(13)]  # 5 + 13 × 75 = 980 bytes: the 1024 block
    data = encode(123456, objects)
    assert len(data) == 1024
    assert parse(data) == Packet(123456, tuple(objects))
    assert len(encode(1, objects[:4])) == 512
    with pytest.raises(ValueError, match='do not fit'):
        encode(1, objects + objects[:1])
    with pytest.raises(ValueError, match='name'):
        encode(1, [ViconObject('x' * 25, (0, 0, 0), (0, 0, 0))])


def test_unknown_items_are_skipped_by_their_size():
    unknown = struct.pack('<BH', 5, 3) + b'abc'
    obj = encode(9, [QUAD])[5:5 + 75]
    data = struct.pack('<IB', 9, 3) + unknown + obj + struct.pack('<BH', 200, 0)
    assert parse(data) == Packet(9, (QUAD,), None, skipped_items=2)


@pytest.mark.parametrize('data, reason, kept', [
    (b'\x01\x00\x00', 'truncated_header', 0),
    (encode(3, [QUAD, BOX])[:5 + 75 + 40], 'truncated_item', 1),
    (encode(3, [QUAD])[:6], 'truncated_item', 0),
    (encode(3, [QUAD]) + bytes(MAX_PACKET), 'oversized', 0),
    (struct.pack('<IBBH', 3, 1, 0, 71) + bytes(71), 'bad_object_size', 0),
    (struct.pack('<IBBH', 3, 1, 0, 72) + bytes(72), 'bad_name', 0),
    (struct.pack('<IBBH', 3, 1, 0, 72) + b'\xff\xfe' + bytes(70), 'bad_name', 0),
])
def test_bad_packets_give_their_reason_and_what_was_read(data, reason, kept):
    packet = parse(data)
    assert packet.error == reason
    assert packet.objects == (QUAD,)[:kept]


def test_counters_frame_gaps_duplicates_and_restarts():
    counters = StreamCounters()
    new = [counters.count(parse(encode(n, [QUAD]))) for n in (1000, 1001, 1004, 1004,
                                                                 1003, 1005, 2, 3)]
    assert new == [True, True, True, False, False, True, True, True]
    assert (counters.dropped_frames, counters.stale_frames, counters.restarts) == (2, 2, 1)
    assert counters.packets == 8 and counters.bad_packets() == 0


def _check(data: bytes) -> None:
    counters = StreamCounters()
    packet = parse(data)  # must not raise
    counters.count(packet)
    assert packet.error is None or packet.error in REASONS
    assert counters.bad_packets() == (packet.error is not None)
    assert all(isinstance(o.name, str) and o.name for o in packet.objects)
    if len(data) > MAX_PACKET:
        assert packet == Packet(None, (), 'oversized')
    if packet.error is None:
        n_items = data[4]
        assert len(packet.objects) + packet.skipped_items == n_items
        assert all(len(o.translation_mm) == 3 and len(o.rotation_rad) == 3
                   for o in packet.objects)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=MAX_PACKET + 64))
def test_fuzz_arbitrary_bytes(data):
    _check(data)


names = st.text(st.characters(codec='utf-8', exclude_characters='\0'), min_size=1,
                max_size=6)
floats = st.floats(allow_nan=True, allow_infinity=True)
objects = st.builds(ViconObject, names, st.tuples(floats, floats, floats),
                    st.tuples(floats, floats, floats))


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(objects, max_size=13), st.data())
def test_fuzz_truncated_oversized_and_mutated_packets(frame, objs, data):
    packet = encode(frame, objs)
    good = parse(packet)
    assert good.error is None and good.frame_number == frame
    assert [o.name for o in good.objects] == [o.name for o in objs]
    for got, sent in zip(good.objects, objs):  # bit-exact floats, NaN included
        assert [struct.pack('<d', v) for v in got.translation_mm + got.rotation_rad] == \
            [struct.pack('<d', v) for v in sent.translation_mm + sent.rotation_rad]
    cut = data.draw(st.integers(0, len(packet)))
    _check(packet[:cut])
    if cut < 5 + 75 * len(objs):  # the cut took part of the header or an item
        assert parse(packet[:cut]).error in ('truncated_header', 'truncated_item')
    _check(packet + data.draw(st.binary(min_size=1, max_size=MAX_PACKET)))
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(packet) - 1), st.integers(0, 255)),
                               min_size=1, max_size=8))
    mutated = bytearray(packet)
    for at, value in flips:
        mutated[at] = value
    _check(bytes(mutated))


def test_every_reason_is_counted_once_per_packet():
    counters = StreamCounters()
    bad = [b'', encode(1, [QUAD])[:40], encode(1, [QUAD]) * 5,
           struct.pack('<IBBH', 2, 1, 0, OBJECT_SIZE - 1) + bytes(80),
           struct.pack('<IBBH', 3, 1, 0, OBJECT_SIZE) + bytes(80)]
    for data in bad:
        counters.count(parse(data))
    assert counters.bad_packets() == len(bad)
    flat = counters.as_dict()
    assert {r: flat[f'bad_{r}'] for r in REASONS} == {
        'oversized': 1, 'truncated_header': 1, 'truncated_item': 1, 'bad_object_size': 1,
        'bad_name': 1}
    assert flat['packets'] == len(bad) and flat['objects'] == 0


def test_pose_of_converts_mm_and_euler_xyz_and_object_of_inverts_it():
    position, q = pose_of(ViconObject('a', (1500.0, -20.0, 3.0), (math.pi / 2, 0.0, 0.0)))
    np.testing.assert_allclose(position, [1.5, -0.02, 0.003], rtol=0, atol=1e-15)
    np.testing.assert_allclose(q, [math.sqrt(0.5), math.sqrt(0.5), 0, 0], atol=1e-15)
    back = parse(encode(1, [object_of('a', position, q)])).objects[0]
    np.testing.assert_allclose(back.translation_mm, [1500.0, -20.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(back.rotation_rad, [math.pi / 2, 0.0, 0.0], atol=1e-15)
