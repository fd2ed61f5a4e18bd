"""Vicon UDP Object Stream: round trip, the documented byte layout, unknown items skipped, what
the format fixes checked (block size, item sizes, padding, names), the frame numbering judged
against the receive clock (gaps, duplicates, restarts, jumps, re-anchoring), and a hypothesis
fuzz: arbitrary, truncated, oversized and mutated datagrams never raise, every bad one is
counted with its reason and moves no other counter."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quad_core.vicon_stream import (
    BLOCK_SIZES,
    CONSENSUS,
    MAX_PACKET,
    OBJECT_SIZE,
    REASONS,
    USED,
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


def block(data: bytes, size: int = 256) -> bytes:
    """``data`` zero-padded to a Tracker block."""
    return data.ljust(size, b'\0')


def test_unknown_items_are_skipped_by_their_size():
    unknown = struct.pack('<BH', 5, 3) + b'abc'
    obj = encode(9, [QUAD])[5:5 + 75]
    data = block(struct.pack('<IB', 9, 3) + unknown + obj + struct.pack('<BH', 200, 0))
    assert parse(data) == Packet(9, (QUAD,), None, skipped_items=2)


ONE = encode(3, [QUAD])
OBJ = struct.pack('<IBBH', 3, 1, 0, 72)


@pytest.mark.parametrize('data, reason', [
    (b'\x01\x00\x00', 'truncated_header'),
    (ONE + bytes(MAX_PACKET), 'oversized'),
    (ONE[:5 + 75 + 40], 'bad_block_size'),  # cut short
    (ONE + b'\0', 'bad_block_size'),  # one byte too many
    (ONE[:255], 'bad_block_size'),
    (encode(3, [QUAD] * 4)[:256], 'truncated_item'),  # the 4th item is past the block
    (block(struct.pack('<IB', 3, 1) + struct.pack('<BH', 7, 300)), 'truncated_item'),
    (block(struct.pack('<IBBH', 3, 1, 0, 71) + bytes(71)), 'bad_object_size'),
    (block(struct.pack('<IBBH', 3, 1, 0, 73) + ONE[8:80] + b'\0'), 'bad_object_size'),
    (block(OBJ + bytes(72)), 'bad_name'),  # empty
    (block(OBJ + b'\xff\xfe' + bytes(70)), 'bad_name'),  # not UTF-8
    (block(OBJ + b'quad\0x' + bytes(66)), 'bad_name'),  # not NUL-padded
    (ONE[:-1] + b'\x01', 'bad_padding'),  # a stray byte after the last item
    (block(struct.pack('<IB', 3, 1) + encode(3, [QUAD, BOX])[5:155]), 'bad_padding'),  # 1 of 2
])
def test_bad_datagrams_give_their_reason_and_nothing_else(data, reason):
    assert parse(data) == Packet(None, (), reason)
    counters = StreamCounters()
    assert counters.count(parse(data), 0) == 'bad'
    flat = counters.as_dict()
    assert {k: v for k, v in flat.items() if v} == {'bad_packets': 1, f'bad_{reason}': 1}
    assert counters.last is None  # the numbering did not move


@pytest.mark.parametrize('size', BLOCK_SIZES)
def test_every_block_size_reads(size):
    assert parse(encode(11, [QUAD, BOX], block_size=size)) == Packet(11, (QUAD, BOX))


def test_a_full_24_byte_name_needs_no_nul():
    name = ViconObject('x' * 24, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    assert parse(encode(1, [name])).objects == (name,)


MS = 1_000_000


def run(counters: StreamCounters, frames_at: list[tuple[int, int]]) -> list[str]:
    """Verdicts of packets of one object with these (frame number, receive ms)."""
    return [counters.count(parse(encode(n, [QUAD])), t * MS) for n, t in frames_at]


def test_counters_frame_gaps_duplicates_and_restarts():
    counters = StreamCounters(frame_period_ns=10 * MS)
    got = run(counters, [(1000, 0), (1001, 10), (1004, 40), (1004, 45), (1003, 46),
                         (1005, 50), (2, 60), (3, 70)])
    assert got == ['first', 'new', 'new', 'stale', 'stale', 'new', 'restart', 'new']
    assert (counters.dropped_frames, counters.stale_frames, counters.restarts) == (2, 2, 1)
    assert counters.packets == 8 and counters.bad_packets() == 0 and counters.last_frame == 3


def test_a_frame_number_ahead_of_the_clock_is_refused_and_moves_nothing():
    """Finding 1: one datagram 2^24 frames ahead took the numbering with it, and every genuine
    frame after it was a 'restart' (or, stamped by frame, 93 hours in the past)."""
    counters = StreamCounters(frame_period_ns=10 * MS, slack_ns=50 * MS)
    assert run(counters, [(500, 0), (501, 10), (501 + 2**24, 15)]) == ['first', 'new', 'jump']
    assert run(counters, [(502, 20), (503, 30)]) == ['new', 'new']  # not a frame lost
    assert (counters.frame_jumps, counters.dropped_frames, counters.restarts) == (1, 0, 0)
    # A real gap is taken: 30 frames over 0.3 s, and up to the slack ahead of the clock.
    assert run(counters, [(533, 330), (539, 340)]) == ['new', 'new']
    assert run(counters, [(546, 345)]) == ['jump']  # 70 ms ahead in 5 ms
    assert counters.dropped_frames == 29 + 5


def test_consistent_refused_frames_re_anchor_the_numbering():
    """A source whose numbering really jumped (another Tracker, a bad anchor) is taken again by
    its CONSENSUS-th packet."""
    counters = StreamCounters(frame_period_ns=10 * MS)
    run(counters, [(0, 0), (1, 10)])
    got = run(counters, [(10**6 + k, 20 + 10 * k) for k in range(CONSENSUS + 1)])
    assert got == ['jump'] * (CONSENSUS - 1) + ['reanchor', 'new']
    assert counters.reanchors == 1 and counters.anchor == (10**6 + CONSENSUS - 1,
                                                           (20 + 10 * (CONSENSUS - 1)) * MS)
    # A frame ahead of the anchor by its own lead again is refused again.
    assert run(counters, [(10**7, 70)]) == ['jump']


def test_a_lead_taken_by_a_bad_frame_costs_at_most_consensus_packets():
    """A frame slightly ahead (within the slack) is taken; the genuine ones behind it are
    repeated frames only until CONSENSUS of them agree."""
    counters = StreamCounters(frame_period_ns=10 * MS, slack_ns=50 * MS)
    run(counters, [(100, 0), (101, 10)])
    assert run(counters, [(106, 11)]) == ['new']  # 4 frames ahead: within the slack
    got = run(counters, [(102, 20), (103, 30), (104, 40), (105, 50)])
    assert got == ['stale'] * (CONSENSUS - 1) + ['reanchor', 'new']


def test_resent_frames_never_re_anchor():
    """The simulator re-sends an unanswered frame: repeats never agree into a new anchor."""
    counters = StreamCounters(frame_period_ns=2 * MS)
    run(counters, [(7, 14)])
    assert run(counters, [(7, 14 + 200 * k) for k in range(1, 10)]) == ['stale'] * 9
    assert counters.reanchors == 0


def _check(data: bytes) -> None:
    counters = StreamCounters()
    packet = parse(data)  # must not raise
    verdict = counters.count(packet, 0)
    assert packet.error is None or packet.error in REASONS
    assert counters.bad_packets() == (packet.error is not None)
    assert all(isinstance(o.name, str) and o.name for o in packet.objects)
    if packet.error is not None:
        assert packet == Packet(None, (), packet.error) and verdict == 'bad'
        assert counters.packets == counters.objects == 0 and counters.last is None
    if len(data) > MAX_PACKET:
        assert packet == Packet(None, (), 'oversized')
    if len(data) not in BLOCK_SIZES:
        assert packet.error is not None
    if packet.error is None:
        assert verdict in USED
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
    if cut < len(packet):  # anything cut from a block is refused (a smaller block: its items)
        assert parse(packet[:cut]).error in ('truncated_header', 'bad_block_size',
                                             'truncated_item')
    _check(packet + data.draw(st.binary(min_size=1, max_size=MAX_PACKET)))
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(packet) - 1), st.integers(0, 255)),
                               min_size=1, max_size=8))
    mutated = bytearray(packet)
    for at, value in flips:
        mutated[at] = value
    _check(bytes(mutated))


def test_every_reason_is_counted_once_per_packet():
    counters = StreamCounters()
    bad = [b'', encode(1, [QUAD])[:40], encode(1, [QUAD]) * 5, encode(1, [QUAD]) * 3,
           encode(1, [QUAD] * 4)[:256],
           block(struct.pack('<IBBH', 2, 1, 0, OBJECT_SIZE - 1) + bytes(80)),
           block(struct.pack('<IBBH', 3, 1, 0, OBJECT_SIZE) + bytes(80)),
           encode(4, [QUAD])[:-1] + b'x']
    for data in bad:
        counters.count(parse(data), 0)
    assert counters.bad_packets() == len(bad)
    flat = counters.as_dict()
    assert {r: flat[f'bad_{r}'] for r in REASONS} == {
        'oversized': 1, 'truncated_header': 1, 'bad_block_size': 2, 'truncated_item': 1,
        'bad_object_size': 1, 'bad_name': 1, 'bad_padding': 1}
    assert flat['packets'] == flat['objects'] == flat['dropped_frames'] == 0


def test_pose_of_converts_mm_and_euler_xyz_and_object_of_inverts_it():
    position, q = pose_of(ViconObject('a', (1500.0, -20.0, 3.0), (math.pi / 2, 0.0, 0.0)))
    np.testing.assert_allclose(position, [1.5, -0.02, 0.003], rtol=0, atol=1e-15)
    np.testing.assert_allclose(q, [math.sqrt(0.5), math.sqrt(0.5), 0, 0], atol=1e-15)
    back = parse(encode(1, [object_of('a', position, q)])).objects[0]
    np.testing.assert_allclose(back.translation_mm, [1500.0, -20.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(back.rotation_rad, [math.pi / 2, 0.0, 0.0], atol=1e-15)
