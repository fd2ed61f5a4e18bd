"""Mocap bridge speed: the Vicon UDP stream parsed and published, and a file replayed at once.

Measures, in one run:

a. UDP parse-to-publish. One sender (this process) and one subscriber (this process) with, in
   between, two relays in their own processes, both up for the whole run: the bridge
   (``bridge_node``, ``source: udp``: parse, convert, condition, publish on
   ``/vrpn_mocap/quad/pose``) and, as the baseline, a bare rclpy relay that publishes one
   prebuilt PoseStamped per datagram without reading it (on ``/bench/bare/pose``). Rounds
   alternate between them, so both meet the same machine. Latency: datagrams at ``--rate``
   Hz, send to receive on the monotonic clock, p50 and p99. Throughput: fresh datagrams offered
   at ``--offer`` per second, more than either can take; the packets each relay handled per
   second while saturated, from its own counts (the bridge's /diagnostics, the relay's
   stdout), and per CPU second of the relay's process (all its threads, from /proc), which
   the machine's other work does not move. Each round gives the bridge's ratio to the relay
   of that round; the median over rounds is the figure.
b. File replay as fast as possible: a Nexus Segments file of ``--frames`` frames read
   (``sources.read``) and replayed by the bridge node in this process (``rate_factor`` 0),
   poses per second, against a bare loop publishing prebuilt PoseStamped messages.

Only ratios within one run are comparable: the host may be busy (its load average is printed).

    ./quad bench mocap_udp [--rate 200] [--seconds 3] [--blast 2] [--rounds 3] [--frames 20000]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
from _common import host_load
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from quad_core import wire
from quad_core.vicon_stream import ViconObject, encode
from quad_mocap_bridge.conditioning import REJECTIONS
from quad_tools.fly import node_env

TOPIC = wire.mocap_topic()
BARE_TOPIC = '/bench/bare/pose'
BARE_RELAY = r"""
import socket, sys, time
import rclpy
from rclpy.qos import qos_profile_sensor_data
from geometry_msgs.msg import PoseStamped
rclpy.init()
node = rclpy.create_node('bare_relay')
pub = node.create_publisher(PoseStamped, sys.argv[2], qos_profile_sensor_data)
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
sock.bind(('127.0.0.1', int(sys.argv[1])))
msg = PoseStamped()
msg.header.frame_id = 'world'
count, mark = 0, time.monotonic()
print('ready', flush=True)
while True:
    data = sock.recv(2048)
    msg.pose.position.x = int.from_bytes(data[:4], 'little') * 1e-3
    pub.publish(msg)
    count += 1
    now = time.monotonic()
    if now - mark >= 0.25:
        print(f'count {count} {now}', flush=True)
        mark = now
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rate', type=float, default=200.0, help='latency: datagrams per s')
    parser.add_argument('--seconds', type=float, default=3.0, help='latency: seconds sent')
    parser.add_argument('--blast', type=float, default=2.0,
                        help='throughput: seconds of datagrams offered at --offer per second')
    parser.add_argument('--offer', type=float, default=20000.0,
                        help='throughput: datagrams offered per second (above what either '
                             'relay can take)')
    parser.add_argument('--rounds', type=int, default=3, help='alternating rounds per relay')
    parser.add_argument('--frames', type=int, default=20000, help='replay: frames in the file')
    return parser


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class Probe:
    """The subscriber: receive time of each pose by frame index and topic, and the bridge's
    packet counts."""

    def __init__(self, domain: int) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('mocap_bench_probe', context=self.context)
        self.received: dict[str, dict[int, int]] = {TOPIC: {}, BARE_TOPIC: {}}
        self.udp_counts: list[tuple[float, int]] = []  # (bridge clock s, packets)
        #: The bridge's last diagnostics, by status (body or 'udp').
        self.status: dict[str, dict[str, str]] = {}
        for topic in self.received:  # the bare relay's poses are of the same kind
            wire.subscribe(self.node, wire.MOCAP, lambda msg, t=topic: self._on_pose(t, msg),
                           qos_profile_sensor_data, name=topic)
        wire.subscribe(self.node, wire.DIAGNOSTICS, self._on_diag,
                       qos=QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def _on_pose(self, topic: str, msg: object) -> None:
        self.received[topic][round(msg.pose.position.x * 1e3)] = time.monotonic_ns()

    def _on_diag(self, msg: object) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.status[status.name.split(': ')[-1]] = values
            if status.name.endswith(': udp'):
                self.udp_counts.append((wire.stamp_ns(msg.header.stamp) * 1e-9,
                                        int(values['packets'])))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def datagram(index: int) -> bytes:
    """Frame ``index`` of one body moving 1 mm per frame (its x in mm is the index)."""
    return encode(index, [ViconObject('quad', (float(index), 0.0, 1000.0), (0.0, 0.0, 0.1))])


def send_paced(port: int, first: int, count: int, rate: float) -> dict[int, int]:
    """Send ``count`` frames at ``rate`` Hz; their send times (monotonic ns) by index."""
    sent: dict[int, int] = {}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        start = time.monotonic()
        for k in range(count):
            while time.monotonic() < start + k / rate:
                time.sleep(0.0002)
            index = first + k
            data = datagram(index)
            sent[index] = time.monotonic_ns()
            s.sendto(data, ('127.0.0.1', port))
    return sent


def blast(port: int, first: int, seconds: float, rate: float) -> int:
    """Send fresh frames at ``rate`` per second (in 1 ms bursts) for ``seconds``; how many."""
    buf = bytearray(datagram(first))
    k, start = 0, time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while (elapsed := time.monotonic() - start) < seconds:
            for _ in range(int(elapsed * rate) - k):
                struct.pack_into('<I', buf, 0, first + k)  # frame number
                struct.pack_into('<d', buf, 32, float(first + k))  # x, mm
                s.sendto(buf, ('127.0.0.1', port))
                k += 1
            time.sleep(0.001)
    return k


def sustained(counts: list[tuple[float, int]]) -> float:
    """Packets per second while saturated: the steepest half of the count samples."""
    if len(counts) < 3:
        return float('nan')
    t = np.array([c[0] for c in counts], dtype=float)
    n = np.array([c[1] for c in counts], dtype=float)
    rates = np.diff(n) / np.diff(t)
    return float(np.median(np.sort(rates)[len(rates) // 2:]))


def cpu_seconds(pid: int) -> float:
    """User + system time of a process, all its threads."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def wait_for(done, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        time.sleep(0.02)
    return done()


@dataclass
class Relay:
    """One relay process, the topic it publishes and how it reports its packet counts."""

    name: str
    topic: str
    port: int
    proc: subprocess.Popen
    #: (clock s, packets handled) samples, on the clock that ``now`` reads.
    counts: list[tuple[float, int]]
    now: object
    first: int
    latency: list[np.ndarray] = field(default_factory=list)
    lost: int = 0
    sent: int = 0
    rates: list[float] = field(default_factory=list)
    per_cpu: list[float] = field(default_factory=list)

    def handled(self) -> int:
        return self.counts[-1][1] if self.counts else 0

    def round(self, probe: Probe, args: argparse.Namespace) -> None:
        """Latency at --rate, then a blast: this round's figures appended."""
        received = probe.received[self.topic]
        received.clear()
        sent = send_paced(self.port, self.first, round(args.rate * args.seconds), args.rate)
        self.first += len(sent)
        time.sleep(0.5)
        got = [received[i] - t for i, t in sent.items() if i in received]
        self.latency.append(np.array(got) * 1e-6)
        self.lost, self.sent = self.lost + len(sent) - len(got), self.sent + len(sent)
        mark, cpu, before = self.now(), cpu_seconds(self.proc.pid), self.handled()
        offered = blast(self.port, self.first, args.blast, args.offer)
        self.first += offered
        # Drained: the counts stop growing (or every datagram is counted).
        last = -1
        while self.handled() != last and self.handled() - before < offered:
            last = self.handled()
            time.sleep(0.6)
        self.per_cpu.append((self.handled() - before) / (cpu_seconds(self.proc.pid) - cpu))
        self.rates.append(sustained([c for c in self.counts if c[0] >= mark]))


def _read_counts(proc: subprocess.Popen, counts: list) -> None:
    for line in proc.stdout:
        if line.startswith('count '):
            _, n, t = line.split()
            counts.append((float(t), int(n)))


def start_relays(env: dict, probe: Probe) -> list[Relay]:
    bare_port, bridge_port = free_port(), free_port()
    bare = subprocess.Popen([sys.executable, '-c', BARE_RELAY, str(bare_port), BARE_TOPIC],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    bare_counts: list[tuple[float, int]] = []
    threading.Thread(target=_read_counts, args=(bare, bare_counts), daemon=True).start()
    bridge = subprocess.Popen(
        [sys.executable, '-m', 'quad_mocap_bridge.bridge_node', '--ros-args',
         '-p', 'source:=udp', '-p', 'udp.address:=127.0.0.1', '-p', 'udp.allow:=[127.0.0.1]',
         '-p', f'udp.port:={bridge_port}', '-p', 'udp.stamp:=frame',
         '-p', 'udp.frame_period_s:=0.001', '-p', 'max_speed_m_s:=1000.0',
         '-p', 'max_position_m:=1e7',  # x is the frame index in mm
         '-p', 'diagnostics_period_s:=0.25'],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return [Relay('bare rclpy relay', BARE_TOPIC, bare_port, bare, bare_counts, time.monotonic,
                  0),
            Relay('bridge', TOPIC, bridge_port, bridge, probe.udp_counts, time.time,
                  10_000_000)]


def udp_part(args: argparse.Namespace) -> None:
    env = node_env()
    domain = int(env['ROS_DOMAIN_ID'])
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    probe = Probe(domain)
    relays = start_relays(env, probe)
    try:
        for relay in relays:
            if not wait_for(lambda r=relay: probe.node.count_publishers(r.topic) > 0, 60.0):
                raise RuntimeError(f'{relay.name}: no publisher on {relay.topic}')
        time.sleep(1.0)  # discovery settles on both sides
        for relay in relays:  # warm up (numba kernels load from the cache)
            send_paced(relay.port, relay.first, 20, args.rate)
            relay.first += 20
        time.sleep(0.5)
        for _ in range(args.rounds):
            for relay in relays:
                relay.round(probe, args)
    finally:
        for relay in relays:
            relay.proc.send_signal(signal.SIGINT)
            try:
                relay.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                relay.proc.kill()
                relay.proc.wait()
        probe.close()
    print(f'a. UDP parse-to-publish: {args.rounds} alternating rounds of {args.rate:g} Hz for '
          f'{args.seconds:g} s, one body per datagram, then {args.blast:g} s offered at '
          f'{args.offer:g}/s')
    for r in relays:
        lat = np.concatenate(r.latency)
        print(f'   {r.name:18s} latency p50 {np.percentile(lat, 50):6.3f} ms  p99 '
              f'{np.percentile(lat, 99):6.3f} ms  ({r.lost} of {r.sent} lost)   sustained '
              + ' '.join(f'{x:6.0f}' for x in r.rates) + ' packets/s; '
              + ' '.join(f'{x:6.0f}' for x in r.per_cpu) + ' per CPU s')
    bare, bridge = relays
    wall = [b / a for a, b in zip(bare.rates, bridge.rates)]
    cpu = [b / a for a, b in zip(bare.per_cpu, bridge.per_cpu)]
    added = [np.percentile(np.concatenate(bridge.latency), q)
             - np.percentile(np.concatenate(bare.latency), q) for q in (50, 99)]
    refused = {k: v for k, v in {**probe.status.get('quad', {}),
                                 **probe.status.get('udp', {})}.items()
               if k in ('received', 'published', *REJECTIONS, 'reacquired', 'frame_jumps',
                        'reanchors', 'restarts', 'bad_packets', 'rearms') and v != '0'}
    print(f'   the bridge\'s counts: {refused}')
    print(f'   bridge adds {added[0]:.3f} ms at p50, {added[1]:.3f} ms at p99; sustains '
          f'{np.median(wall):.2f}x the bare relay\'s packets/s (rounds: '
          f'{", ".join(f"{x:.2f}" for x in wall)}), {np.median(cpu):.2f}x per CPU second '
          f'({", ".join(f"{x:.2f}" for x in cpu)})')


def write_nexus(path: Path, frames: int) -> None:
    rows = ['Segments', '100', ',,quad:quad,,,,,', 'Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ',
            ',,deg,deg,deg,mm,mm,mm']
    rows += [f'{k + 1},0,0,0,{k % 360},{k * 0.5:.1f},0,1000' for k in range(frames)]
    path.write_text('\n'.join(rows) + '\n')


def replay_part(args: argparse.Namespace) -> None:
    from quad_mocap_bridge import sources
    from quad_mocap_bridge.bridge_node import BridgeNode

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'long.csv'
        write_nexus(path, args.frames)
        start = time.perf_counter()
        sources.read(path)
        read_s = time.perf_counter() - start
        rclpy.init(args=['--ros-args', '-p', 'source:=replay', '-p', f'replay.path:={path}',
                         '-p', 'replay.rate_factor:=0.0', '-p', 'diagnostics_period_s:=60.0'])
        try:
            node = BridgeNode()
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            start = time.perf_counter()
            while not node.input.done:
                executor.spin_once(timeout_sec=0.01)
            replay_s = time.perf_counter() - start
            msg = wire.encode_pose(0.0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
            start = time.perf_counter()
            pub = node.track('quad').pub
            for _ in range(args.frames):
                pub.publish(msg)
            bare_s = time.perf_counter() - start
            node.destroy_node()
        finally:
            rclpy.try_shutdown()
    print(f'b. replay as fast as possible: {args.frames} frames of one body (Nexus CSV), '
          f'no subscriber')
    print(f'   read the file              {args.frames / read_s:9.0f} poses/s')
    print(f'   replay (read done)         {args.frames / replay_s:9.0f} poses/s  '
          f'(condition + build + publish)')
    print(f'   bare publish of a prebuilt {args.frames / bare_s:9.0f} poses/s  '
          f'(replay at {bare_s / replay_s:.2f}x of it)')


def main() -> int:
    args = _parser().parse_args()
    sys.stdout.reconfigure(line_buffering=True)
    print(f'python {sys.version.split()[0]}; {host_load()}')
    udp_part(args)
    replay_part(args)
    print(f'({host_load()} at the end)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
