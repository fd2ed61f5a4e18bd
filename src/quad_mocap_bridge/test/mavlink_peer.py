"""A stand-in autopilot for the MAVLink link tests: pymavlink on loopback, as PX4 or a ground
station would use it, in a process of its own.

It binds ``udpin:127.0.0.1:0`` and prints ``PORT <n>``. Until its stdin closes, and then all
that is still queued, it decodes every frame that comes in and records it: its type and
fields, whether it carries a signature block, whether that signature verified against
``--key``, its link id and arrival time (monotonic).
With ``--key`` it signs what it sends and rejects unsigned or badly signed frames (pymavlink
then hands them over as BAD_DATA, recorded too).

What it sends, all from system 1, component 1: a PX4 quadrotor HEARTBEAT for each HEARTBEAT of
the link; after the first datagram, one more and a TIMESYNC request (ts1 = its own monotonic
clock, ns), then two unsigned heartbeats and two signed with ``--wrong-key`` (when given), on
the genuine stream's link id with timestamps an hour ahead; for a DO_SET_MODE command, a forged
"denied" COMMAND_ACK in each of those two ways, then the real answer (``--ack``). From the
TIMESYNC answer it maps the link's clock onto its own as PX4 does: offset = tc1 − (ts1 + t_rx)/2
over the round trip t_rx − ts1. On exit it prints one JSON document:
``{"records": [...], "sent": {"good": n, "unsigned": n, "wrong_key": n},
"timesync": {"ts1": ns, "offset_ns": link − peer, "rtt_ns": round trip} or null}``.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import sys
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

os.environ['MAVLINK20'] = '1'
mavutil.set_dialect(mavutil.current_dialect)
mav = mavutil.mavlink
SIGNED_FLAG = 0x01


def signer(key: bytes | None, link_id: int, ahead_s: float = 0.0) -> Any:
    """A MAVLink encoder of system 1 / component 1, signing with ``key`` when given, its
    signature timestamps ``ahead_s`` in the future."""
    encoder = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        encoder.signing.secret_key = key
        encoder.signing.sign_outgoing = True
        encoder.signing.link_id = link_id
        encoder.signing.timestamp = int((time.time() + ahead_s - 1420070400) * 1e5)
    return encoder


def record(msg: Any) -> dict:
    """What the tests check of one received frame."""
    kind = msg.get_type()
    if kind == 'BAD_DATA':
        return {'type': kind, 'reason': str(msg.reason), 't': time.monotonic()}
    fields = {k: v for k, v in msg.to_dict().items() if k != 'mavpackettype'}
    buf = msg.get_msgbuf()
    now_ns = time.monotonic_ns()
    return {'type': kind, 't': now_ns * 1e-9, 't_ns': now_ns, 'fields': fields,
            'signature_block': bool(buf[2] & SIGNED_FLAG), 'verified': msg.get_signed(),
            'link_id': msg.get_link_id(), 'version2': buf[0] == mav.PROTOCOL_MARKER_V2,
            'src': [msg.get_srcSystem(), msg.get_srcComponent()]}


class Peer:
    """The autopilot side: one udpin connection and the encoders it forges with."""

    def __init__(self, key: bytes | None, wrong_key: bytes | None, ack: str) -> None:
        self.conn = mavutil.mavlink_connection('udpin:127.0.0.1:0', source_system=1,
                                               source_component=1)
        self.good = signer(key, 3)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None,
                                    link_id=3)
        self.forgers = {'unsigned': signer(None, 0)}
        if wrong_key is not None:  # on the genuine stream, far ahead: must not block it
            self.forgers['wrong_key'] = signer(wrong_key, 3, ahead_s=3600.0)
        self.ack = ack
        self.sent = {'good': 0, 'unsigned': 0, 'wrong_key': 0}
        self.records: list[dict] = []
        self.injected = False
        self.timesync: dict | None = None

    def send(self, msg: Any, how: str = 'good') -> None:
        encoder = self.good if how == 'good' else self.forgers[how]
        self.conn.write(msg.pack(encoder))
        self.sent[how] += 1

    def forge(self, msg: Any) -> None:
        for how in self.forgers:
            self.send(msg, how)

    def heartbeat(self) -> Any:
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                                             0, 0, mav.MAV_STATE_STANDBY, 3)

    def on_message(self, msg: Any) -> None:
        got = record(msg)
        self.records.append(got)
        if not self.injected:
            self.injected = True
            self.send(self.heartbeat())
            self.timesync = {'ts1': time.monotonic_ns()}
            self.send(mav.MAVLink_timesync_message(0, self.timesync['ts1']))
            for _ in range(2):
                self.forge(self.heartbeat())
        kind = msg.get_type()
        if kind == 'TIMESYNC' and self.timesync and msg.ts1 == self.timesync['ts1']:
            ts1, rx = self.timesync['ts1'], got['t_ns']
            self.timesync.update(offset_ns=msg.tc1 - (ts1 + rx) // 2, rtt_ns=rx - ts1)
        if kind == 'HEARTBEAT':
            self.send(self.heartbeat())
        elif kind == 'COMMAND_LONG' and msg.command == mav.MAV_CMD_DO_SET_MODE:
            self.forge(mav.MAVLink_command_ack_message(msg.command, mav.MAV_RESULT_DENIED))
            if self.ack != 'none':
                result = mav.MAV_RESULT_ACCEPTED if self.ack == 'accept' else \
                    mav.MAV_RESULT_DENIED
                self.send(mav.MAVLink_command_ack_message(msg.command, result))

    def run(self) -> None:
        print(f'PORT {self.conn.port.getsockname()[1]}', flush=True)
        done = False
        while not done:
            ready, _, _ = select.select([self.conn.port, sys.stdin], [], [], 1.0)
            done = sys.stdin in ready and not sys.stdin.readline()
            # drained before leaving too: all that was sent before stdin closed is recorded
            while (msg := self.conn.recv_msg()) is not None:
                self.on_message(msg)
        print(json.dumps({'records': self.records, 'sent': self.sent,
                          'timesync': self.timesync}, default=str), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--key', type=Path)
    parser.add_argument('--wrong-key', type=Path)
    parser.add_argument('--ack', choices=('accept', 'deny', 'none'), default='accept')
    args = parser.parse_args()
    key = args.key.read_bytes() if args.key else None
    wrong = args.wrong_key.read_bytes() if args.wrong_key else None
    Peer(key, wrong, args.ack).run()


if __name__ == '__main__':
    main()
