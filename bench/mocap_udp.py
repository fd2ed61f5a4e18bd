"""Mocap bridge speed: the Vicon UDP stream parsed and published, and a file replayed at once.

Measures, in one run:

a. UDP parse-to-publish. One sender (this process) and one subscriber (this process, on
   ``/vrpn_mocap/quad/pose``) with, in between and in turn, two relays in their own processes:
   the bridge (``bridge_node``, ``source: udp``: parse, convert, condition, publish) and, as the
   baseline, a bare rclpy relay that publishes one prebuilt PoseStamped per datagram without
   reading it. Latency: datagrams at ``--rate`` Hz, send to receive on the monotonic clock,
   p50 and p99, and the bridge's added p99 over the bare relay's. Throughput: fresh datagrams
   offered at ``--offer`` per second, more than either can take; the packets each relay
   handled per second while saturated, from its own counts (the bridge's /diagnostics, the
   relay's stdout) against its own clock.
b. File replay as fast as possible: a Nexus Segments file of ``--frames`` frames read
   (``sources.read``) and replayed by the bridge node in this process (``rate_factor`` 0),
   poses per second, against a bare loop publishing prebuilt PoseStamped messages.

Only ratios within one run are comparable: the host may be busy (its load average is printed).

    ./quad bench mocap_udp [--rate 200] [--seconds 5] [--frames 20000]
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
from pathlib import Path

import numpy as np
import rclpy
from _common import host_load
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from quad_core import messages as m
from quad_core.vicon_stream import ViconObject, encode
from quad_tools.fly import node_env

TOPIC = '/vrpn_mocap/quad/pose'
BARE_RELAY = r'''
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
'''


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rate', type=float, default=200.0, help='latency: datagrams per s')
    parser.add_argument('--seconds', type=float, default=5.0, help='latency: seconds sent')
    parser.add_argument('--blast', type=float, default=3.0,
                        help='throughput: seconds of datagrams offered at --offer per second')
    parser.add_argument('--offer', type=float, default=20000.0,
                        help='throughput: datagrams offered per second (above what either '
                             'relay can take)')
    parser.add_argument('--frames', type=int, default=20000, help='replay: frames in the file')
    return parser


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class Probe:
    """The subscriber: receive time of each pose by frame index, and the bridge's counts."""

    def __init__(self, domain: int) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('mocap_bench_probe', context=self.context)
        self.received: dict[int, int] = {}
        self.udp_counts: list[tuple[int, int]] = []  # (bridge clock ns, packets)
        self.node.create_subscription(PoseStamped, TOPIC, self._on_pose,
                                      qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      QoSProfile(depth=100,
                                                 reliability=ReliabilityPolicy.RELIABLE))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def _on_pose(self, msg: PoseStamped) -> None:
        self.received[round(msg.pose.position.x * 1e3)] = time.monotonic_ns()

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.endswith(': udp'):
                values = {kv.key: kv.value for kv in status.values}
                self.udp_counts.append((m.stamp_ns(msg.header.stamp), int(values['packets'])))

    def publishers(self) -> int:
        return self.node.count_publishers(TOPIC)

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


def latency(probe: Probe, sent: dict[int, int]) -> tuple[np.ndarray, int]:
    """(latencies in ms of the poses received, how many were lost)."""
    got = [probe.received[i] - t for i, t in sent.items() if i in probe.received]
    return np.array(got) * 1e-6, len(sent) - len(got)


def sustained(counts: list[tuple[float, int]]) -> float:
    """Packets per second while saturated: the steepest half of the count samples."""
    if len(counts) < 3:
        return float('nan')
    t = np.array([c[0] for c in counts], dtype=float)
    n = np.array([c[1] for c in counts], dtype=float)
    rates = np.diff(n) / np.diff(t)
    return float(np.median(np.sort(rates)[len(rates) // 2:]))


def wait_for(done, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        time.sleep(0.02)
    return done()


def run_relay(name: str, cmd: list[str], env: dict, probe: Probe, port: int,
              args: argparse.Namespace, first: int) -> dict:
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    counts: list[tuple[float, int]] = []
    reader = threading.Thread(target=_read_counts, args=(proc, counts), daemon=True)
    reader.start()
    try:
        if not wait_for(lambda: probe.publishers() > 0, 20.0):
            raise RuntimeError(f'{name}: no publisher on {TOPIC}')
        time.sleep(1.0)  # discovery settles on both sides
        send_paced(port, first, 20, args.rate)  # warm up (numba kernels load from the cache)
        time.sleep(0.5)
        probe.received.clear()
        sent = send_paced(port, first + 20, round(args.rate * args.seconds), args.rate)
        time.sleep(0.5)
        lat, lost = latency(probe, sent)
        probe.udp_counts.clear()
        offered = blast(port, first + 20 + len(sent), args.blast, args.offer)
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if name == 'bridge':
        counts = [(ns * 1e-9, n) for ns, n in probe.udp_counts]
    return {'latency': lat, 'lost': lost, 'sent': len(sent), 'offered': offered / args.blast,
            'sustained': sustained(counts)}


def _read_counts(proc: subprocess.Popen, counts: list) -> None:
    for line in proc.stdout:
        if line.startswith('count '):
            _, n, t = line.split()
            counts.append((float(t), int(n)))


def udp_part(args: argparse.Namespace) -> None:
    env = node_env()
    domain = int(env['ROS_DOMAIN_ID'])
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    probe = Probe(domain)
    results = {}
    try:
        port = free_port()
        bare = [sys.executable, '-c', BARE_RELAY, str(port), TOPIC]
        results['bare rclpy relay'] = run_relay('bare', bare, env, probe, port, args, 0)
        port = free_port()
        bridge = [sys.executable, '-m', 'quad_mocap_bridge.bridge_node', '--ros-args',
                  '-p', 'source:=udp', '-p', f'udp.port:={port}', '-p', 'udp.stamp:=frame',
                  '-p', 'udp.frame_period_s:=0.001', '-p', 'max_speed_m_s:=1000.0',
                  '-p', 'diagnostics_period_s:=0.25']
        results['bridge'] = run_relay('bridge', bridge, env, probe, port, args, 10_000_000)
    finally:
        probe.close()
    print(f'a. UDP parse-to-publish: {args.rate:g} Hz for {args.seconds:g} s, one body per '
          f'datagram; then {args.blast:g} s offered at {args.offer:g}/s')
    for name, r in results.items():
        lat = r['latency']
        print(f'   {name:18s} latency p50 {np.percentile(lat, 50):6.3f} ms  p99 '
              f'{np.percentile(lat, 99):6.3f} ms  ({r["lost"]} of {r["sent"]} lost)   '
              f'sustained {r["sustained"]:8.0f} packets/s (offered {r["offered"]:.0f}/s)')
    bare_r, bridge_r = results['bare rclpy relay'], results['bridge']
    added = [np.percentile(bridge_r['latency'], q) - np.percentile(bare_r['latency'], q)
             for q in (50, 99)]
    print(f'   bridge adds {added[0]:.3f} ms at p50, {added[1]:.3f} ms at p99; sustains '
          f'{bridge_r["sustained"] / bare_r["sustained"]:.2f}x the bare relay\'s packets/s')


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
            msg = m.pose_msg(0.0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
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
