"""The bridge's ``udp`` and ``replay`` inputs: the ROS side (socket, timers) of
:mod:`~quad_mocap_bridge.vicon_receiver` and :mod:`~quad_mocap_bridge.replay`.

Each hands poses to the node's ``on_sample(body, stamp_ns, position, quaternion,
received_ns)`` and lost samples to ``on_occluded(body)``, always from the executor's thread. A
watcher thread only waits for the UDP socket to become readable, wakes the executor through a
guard condition, and sleeps until the executor has emptied the socket: the two never contend
for the GIL, which under a flood of datagrams would cut the throughput tenfold. Should a wake-up
go unanswered for :data:`REARM_S`, the watcher wakes the executor again (counted: ``rearms``):
a wake-up can be lost (below), and then costs a few milliseconds, never the stream.

Each datagram's receive time is the kernel's (``SO_TIMESTAMPNS``, read with ``recvmsg``), not
the moment the executor got to it, so a backlog on a busy machine keeps the spacing the speed
gate sees.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from typing import Any

from rclpy.clock import Clock, ClockType

from quad_core.config import ConfigError
from quad_core.vicon_stream import ViconObject, pose_floats
from quad_mocap_bridge import sources
from quad_mocap_bridge.capture import MAX_DATAGRAM, CaptureWriter
from quad_mocap_bridge.replay import map_body, schedule
from quad_mocap_bridge.vicon_receiver import ViconReceiver

#: Replay: how often due frames are sent, and at most how many per tick when as fast as
#: possible (so the diagnostics and the stale watch still get their turns).
REPLAY_TICK_S = 0.001
REPLAY_BATCH = 500
#: Datagrams handled per executor turn (the diagnostics and the stale watch get theirs).
DRAIN_BATCH = 200
#: Socket receive buffer: about a second of a 100-body, 1 kHz stream.
RECEIVE_BUFFER = 1 << 22
#: rmw_fastrtps 8.4 (Jazzy) loses a guard condition triggered from another thread while the
#: executor, woken by something else, reads and resets its guard conditions (the check and the
#: reset are not one step; ros2/rmw_fastrtps#895): the drain never came and the stream froze
#: for good. So a wake-up unanswered this long is sent again: a lost one costs this much
#: latency, not the stream.
REARM_S = 0.005
#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS), which Python 3.11 does not export; its
#: ancillary data is a struct timespec on the system (real-time) clock.
SO_TIMESTAMPNS = getattr(socket, 'SO_TIMESTAMPNS', 35)
_TIMESPEC = struct.Struct('@qq')
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)


def kernel_stamp_ns(ancillary: list[tuple[int, int, bytes]]) -> int | None:
    """The receive time (Unix ns) in a datagram's ancillary data, if the kernel gave one."""
    for level, kind, data in ancillary:
        if kind == SO_TIMESTAMPNS and level == socket.SOL_SOCKET and len(data) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec * 1_000_000_000 + nsec
    return None


class UdpInput:
    """The live Vicon Tracker UDP Object Stream on ``udp.address:udp.port``."""

    def __init__(self, node: Any) -> None:
        cfg = node.cfg.udp
        if cfg.open_to_anyone() and not cfg.allow_any:
            raise ConfigError(f'udp.allow: empty, and udp.address {cfg.address} is not '
                              f'loopback: list the senders, or set udp.allow_any: true to '
                              f'take datagrams from anyone on the network')
        self.node, self.config = node, cfg
        self.receiver = ViconReceiver(cfg, {node.cfg.body},
                                      round(node.cfg.max_future_s * 1e9),
                                      node.cfg.reacquire_poses)
        pose_floats(ViconObject('warm_up', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))  # numba, now
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        try:
            self.sock.bind((cfg.address, cfg.port))
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f'udp.address, udp.port: cannot bind {cfg.address}:{cfg.port}: '
                              f'{exc.strerror}') from exc
        self.sock.setblocking(False)
        self.capture = CaptureWriter(cfg.capture_path) if cfg.capture_path else None
        #: Wake-ups sent again because the executor left one unanswered for REARM_S.
        self.rearms = 0
        self._stop = threading.Event()
        #: Set while the socket is the watcher's to wait on (the executor has emptied it).
        self._idle = threading.Event()
        self._idle.set()
        self._guard = node.create_guard_condition(self._drain)
        self._thread = threading.Thread(target=self._watch, name='vicon_udp', daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        poller = select.poll()  # not select(): it fails on descriptors above 1023
        poller.register(self.sock, select.POLLIN)
        while not self._stop.is_set():
            if not self._idle.wait(REARM_S):
                self.rearms += 1  # the drain is late: its wake-up may have been lost
                self._wake()
                continue
            try:
                readable = poller.poll(200)
            except OSError:
                return  # closed
            if readable and not self._stop.is_set():
                self._idle.clear()
                self._wake()

    def _wake(self) -> None:
        self._guard.trigger()

    def _drain(self) -> None:
        """Read and handle datagrams, a batch per executor turn so timers still run under a
        flood; hand the socket back to the watcher once it is empty."""
        clock = self.node.get_clock()
        # Kernel stamps are on the system clock; simulation time is shifted to it, and the
        # arrival on the monotonic clock is kept beside (the frame numbering and the future
        # check judge elapsed time by it: a step of the system clock is no time passing).
        sim = clock.ros_time_is_active
        real = time.time_ns()
        shift = clock.now().nanoseconds - real if sim else 0
        to_monotonic = time.monotonic_ns() - real
        latency_ns = round(self.node.cfg.latency_s * 1e9)
        recvmsg, handle = self.sock.recvmsg, self.handle
        for _ in range(DRAIN_BATCH):
            try:
                datagram, ancillary, _, source = recvmsg(MAX_DATAGRAM, _ANCILLARY)
            except (BlockingIOError, InterruptedError):
                self._idle.set()
                return
            except OSError as exc:
                self.node.warn('udp receive', lambda e=exc: f'udp: receive failed: {e}')
                self._idle.set()
                return
            arrived = kernel_stamp_ns(ancillary) or time.time_ns()
            handle(datagram, source[0], max(arrived + shift, 0), latency_ns,
                   arrived + to_monotonic if sim else None)
        self._wake()

    def handle(self, datagram: bytes, host: str, received_ns: int, latency_ns: int = 0,
               arrived_ns: int | None = None) -> None:
        """One datagram received at ``received_ns`` on the node's clock (and ``arrived_ns`` on
        the wall clock, where the node runs on simulation time): captured if asked, parsed, its
        poses conditioned and published."""
        if self.capture is not None and self.receiver.allowed(host):
            self.capture.write(received_ns, datagram)
        got = self.receiver.receive(datagram, host, received_ns, latency_ns, arrived_ns)
        if got.refusal is not None:
            self._warn(host, got.refusal)
        if got.reanchored:
            self.node.reset_tracks(f'the frame numbering restarted at {got.frame_number}')
        on_sample, stamp = self.node.on_sample, got.stamp_ns
        for body, position, quaternion in got.poses:
            on_sample(body, stamp, position, quaternion, received_ns, arrived_ns)
        for body in got.occluded:
            self.node.on_occluded(body)

    def _warn(self, host: str, refusal: str) -> None:
        def message() -> str:
            counts = {k: v for k, v in self.as_dict().items()
                      if v and k not in ('packets', 'objects', 'bodies', 'dropped_frames')}
            return f'udp: dropped from {host}: {refusal} ({counts} so far)'
        self.node.warn('udp', message)

    def close(self) -> None:
        self._stop.set()
        self._idle.set()
        self._thread.join(timeout=1.0)
        self.sock.close()
        if self.capture is not None:
            self.capture.close()

    def as_dict(self) -> dict[str, int]:
        return {**self.receiver.as_dict(), 'rearms': self.rearms}


class ReplayInput:
    """A recorded file, published at its recorded timing (scaled, looped) or at once."""

    def __init__(self, node: Any) -> None:
        cfg = node.cfg.replay
        self.node, self.config = node, cfg
        if not cfg.path:
            raise ConfigError('replay.path: required with source replay')
        try:
            self.recording, renamed = map_body(sources.read(
                cfg.path, cfg.format, cfg.up, cfg.euroc_body, cfg.nexus_rotation, cfg.topics),
                node.cfg.body)
        except (sources.MocapFileError, ValueError) as exc:
            raise ConfigError(f'replay.path: {exc}') from exc
        log = node.get_logger()
        if renamed:
            log.warning(renamed)
        for note in self.recording.notes:
            log.warning(note)
        rec = self.recording
        if rec.gaps:
            log.warning(f'{rec.path}: {len(rec.gaps)} occluded samples (empty cells), the '
                        f'first of {rec.gaps[0].body} at line {rec.gaps[0].line}')
        log.info(f'replaying {rec.path} ({rec.format}): {len(rec.frames)} frames of '
                 f'{", ".join(rec.bodies)}, rate factor {cfg.rate_factor:g}'
                 f'{", looped" if cfg.loop else ""}')
        # Every body's publisher from the start, so that subscribers match before its first pose.
        self._pubs = [node.track(body).pub for body in (node.cfg.body, *rec.bodies)]
        self.frames_sent = self.poses_sent = self.poses_accepted = self.gaps_sent = 0
        self.loops, self.done = 0, False
        self._schedule = None
        self._gap = 0
        self._next = None
        self._start = 0.0
        #: When the subscribers asked for were first there.
        self._matched: float | None = None
        node.create_timer(REPLAY_TICK_S, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _tick(self) -> None:
        if self.done:
            return
        if self._schedule is None and not self._begin():
            return
        sent, elapsed = 0, time.monotonic() - self._start
        while self._next is not None and sent < REPLAY_BATCH and self._next.due_s <= elapsed:
            self._publish(self._next)
            self._next, sent = next(self._schedule, None), sent + 1
        if self._next is None:
            self.done = True
            self.node.get_logger().info(
                f'replay finished: {self.frames_sent} frames, {self.poses_accepted} of '
                f'{self.poses_sent} poses published, {self.gaps_sent} occluded samples')

    def _begin(self) -> bool:
        clock = self.node.get_clock()
        now = clock.now().nanoseconds
        if clock.ros_time_is_active and now == 0:
            return False  # simulation time has not started
        if min(p.get_subscription_count() for p in self._pubs) < self.config.wait_subscribers:
            return False
        if self._matched is None:
            self._matched = time.monotonic()
        if time.monotonic() - self._matched < self.config.start_delay_s:
            return False
        self._schedule = schedule(self.recording, self.config.rate_factor, self.config.loop,
                                  now, self.node.cfg.latency_s)
        self._next, self._start = next(self._schedule, None), time.monotonic()
        return True

    def _publish(self, item: Any) -> None:
        if item.loop != self.loops:
            self.loops, self._gap = item.loop, 0
        gaps = self.recording.gaps
        while self._gap < len(gaps) and gaps[self._gap].t_ns <= item.frame.t_ns:
            self.node.on_occluded(gaps[self._gap].body)
            self._gap, self.gaps_sent = self._gap + 1, self.gaps_sent + 1
        received = self.node.get_clock().now().nanoseconds
        for pose in item.frame.poses:
            self.poses_sent += 1
            self.poses_accepted += self.node.on_sample(pose.body, item.stamp_ns, pose.position,
                                                       pose.quaternion, received)
        self.frames_sent += 1

    def as_dict(self) -> dict[str, Any]:
        return {'path': str(self.recording.path), 'format': self.recording.format,
                'frames': len(self.recording.frames), 'frames_sent': self.frames_sent,
                'poses_sent': self.poses_sent, 'poses_published': self.poses_accepted,
                'gaps': self.gaps_sent, 'loops': self.loops, 'done': self.done}
