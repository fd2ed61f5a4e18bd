"""Controller node at 1 kHz: sensor-to-command latency and missed cycles, beside a bare echo.

A driver (this process) streams an IMU sample every 1 ms on the wall clock, and a mocap pose
every 10 ms, over Fast DDS (SensorDataQoS, LOCALHOST discovery), to

a. a bare rclpy echo node (the floor: it answers each IMU sample with a JointState carrying its
   stamp and does nothing else), then
b. ``smc_node`` as flown (``trigger: sample``: the estimator and the SMC on every IMU sample, the
   scenario's control rate 1 kHz, telemetry at 100 Hz).

For each it reports the latency from sending a sample to receiving the command stamped with it
(p50, p99, max; arrival as the middleware stamps it), the cycles missed (no command before the
next sample was sent) and the samples never answered (lost, or for ``smc_node`` folded: one
that queued up more than 5 ms behind the newest only feeds its estimator). Both run in the
same invocation, one after the other; only their ratio is comparable across machines (the
host may be busy). It ends with the bounds issue 11 sets against the echo: late answers at
most 2 percentage points more, no sample lost that the echo answered, p99 within 1.3x.

Run from the repository root::

    ./quad bench node_latency [--seconds 60]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
import yaml
from _common import serve_echo

from quad_core import wire
from quad_tools.fly import executable, node_env
from quad_tools.wiring import NodeSpec, params_file

PERIOD_S = 1e-3
#: The bounds against the echo in the same run: late answers (percentage points more), p99.
LATE_POINTS, P99_RATIO = 2.0, 1.3
#: The sensor topics as in real time.
SENSOR_DATA = wire.SENSOR_QOS['sensor_data']
POSE_EVERY = 10
SCENARIO = {
    'airframe': 'paper_table1', 'controller': 'paper_robust', 'duration_s': 3600.0,
    'control_rate_hz': 1000.0, 'plant_step_s': 0.001,
    'trajectory': {'type': 'hover', 'position': [0.0, 0.0, 1.0]},
    'sensing': {'mode': 'realistic', 'imu': {'rate_hz': 1000.0}},
}


def echo_main() -> None:
    """The bare echo node: each IMU sample answered at once with its stamp."""
    serve_echo('bare_echo', wire.IMU.type, wire.IMU.name, SENSOR_DATA, wire.MOTOR.name,
               lambda: wire.encode_motor(0.0, np.zeros(4), np.zeros(4)))


class Driver:
    """Streams pose and IMU on the wall clock; times the answers."""

    def __init__(self) -> None:
        self.node = rclpy.create_node('latency_driver')
        self.pub_imu = wire.advertise(self.node, wire.IMU, SENSOR_DATA)
        self.pub_pose = wire.advertise(self.node, wire.MOCAP, SENSOR_DATA, name=wire.mocap_topic())
        self.answered: dict[int, float] = {}
        wire.subscribe(self.node, wire.MOTOR, self._on_command)
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def _on_command(self, msg: object, info: dict) -> None:
        # The middleware's arrival time, not when this busy loop got round to it.
        self.answered.setdefault(wire.stamp_ns(msg.header.stamp),
                                 info['received_timestamp'] * 1e-9)

    def wait_for_peer(self) -> None:
        deadline = time.monotonic() + 60
        while (self.pub_imu.get_subscription_count() == 0
               or self.node.count_publishers(wire.MOTOR.name) == 0):
            self.executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                sys.exit('the node under test did not come up')

    def run(self, seconds: float) -> dict[str, float]:
        steps = int(seconds / PERIOD_S)
        sent = np.zeros(steps)
        self.answered.clear()
        start = time.perf_counter()
        for k in range(steps):
            deadline = start + k * PERIOD_S
            while (now := time.perf_counter()) < deadline:
                self.executor.spin_once(timeout_sec=max(0.0, deadline - now))
            t = k * PERIOD_S
            if k % POSE_EVERY == 0:
                self.pub_pose.publish(wire.encode_pose(t, np.array([0.0, 0.0, 1.0]),
                                                       np.array([1.0, 0.0, 0.0, 0.0])))
            sent[k] = time.time()  # the clock of the arrival times
            self.pub_imu.publish(wire.encode_imu(t, np.zeros(3), np.array([0.0, 0.0, 9.81])))
        end = time.perf_counter() + 0.5
        while time.perf_counter() < end:
            self.executor.spin_once(timeout_sec=0.01)
        return summarize(sent, self.answered)


def summarize(sent: np.ndarray, answered: dict[int, float]) -> dict[str, float]:
    stamps = np.round(np.arange(len(sent)) * PERIOD_S * 1e9).astype(np.int64)
    got = np.array([answered.get(int(s), np.nan) for s in stamps])
    latency = got - sent
    ok = np.isfinite(latency)
    next_sent = np.append(sent[1:], np.inf)
    return {'samples': len(sent), 'p50_us': float(np.percentile(latency[ok], 50) * 1e6),
            'p99_us': float(np.percentile(latency[ok], 99) * 1e6),
            'max_us': float(latency[ok].max() * 1e6),
            'missed': int(np.sum(~ok | (got > next_sent))), 'lost': int(np.sum(~ok))}


def measure(driver: Driver, command: list[str], env: dict[str, str], seconds: float,
            log: Path) -> dict[str, float]:
    with log.open('w') as out:
        proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=env)
    try:
        driver.wait_for_peer()
        driver.run(1.0)  # warm-up: discovery settled, kernels loaded
        return driver.run(seconds)
    finally:
        proc.send_signal(signal.SIGINT)  # as the suite's nodes are stopped
        proc.wait(10)
        # Let the graph forget it before the next node comes up.
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            driver.executor.spin_once(timeout_sec=0.05)


def smc_command(folder: Path) -> list[str]:
    scenario = folder / 'latency.yaml'
    scenario.write_text(yaml.safe_dump(SCENARIO))
    spec = NodeSpec('quad_smc', 'quad_smc', 'smc_node', {
        'scenario': str(scenario), 'trigger': 'sample', 'initial_state': 'mission',
        'state_source': 'estimator', 'telemetry_every': 10})
    params = folder / 'quad_smc.yaml'
    params.write_text(yaml.safe_dump(params_file(spec)))
    return [*executable(spec), '--ros-args', '--params-file', str(params)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--echo', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        return echo_main()
    os.environ.update(node_env())
    env = dict(os.environ)
    rclpy.init()
    driver = Driver()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        print(f'1 kHz IMU (+100 Hz pose) for {args.seconds:g} s each ...', file=sys.stderr)
        results = {
            'bare rclpy echo': measure(driver, [sys.executable, __file__, '--echo'], env,
                                       args.seconds, folder / 'echo.log'),
            'smc_node': measure(driver, smc_command(folder), env, args.seconds,
                                folder / 'smc.log'),
        }
    print(f"{'node':<18}{'samples':>9}{'p50 µs':>9}{'p99 µs':>9}{'max µs':>10}"
          f"{'missed':>8}{'lost':>7}")
    for name, r in results.items():
        print(f"{name:<18}{r['samples']:>9}{r['p50_us']:>9.0f}{r['p99_us']:>9.0f}"
              f"{r['max_us']:>10.0f}{r['missed']:>8}{r['lost']:>7}")
    report_bounds(results['bare rclpy echo'], results['smc_node'])


def report_bounds(floor: dict[str, float], smc: dict[str, float]) -> None:
    """The ratios against the echo, each with the bound issue 11 sets and whether it holds."""
    late = {name: 100.0 * r['missed'] / r['samples'] for name, r in (('echo', floor),
                                                                      ('smc', smc))}
    extra, p99 = late['smc'] - late['echo'], smc['p99_us'] / floor['p99_us']
    checks = [
        (f"late: {late['smc']:.1f} % against the echo's {late['echo']:.1f} % "
         f'({extra:+.1f} points; bound +{LATE_POINTS:g})', extra <= LATE_POINTS),
        (f"lost: {smc['lost']} against the echo's {floor['lost']} (bound: no more)",
         smc['lost'] <= floor['lost']),
        (f'p99: {p99:.2f}x the echo\'s (bound {P99_RATIO:g}x)', p99 <= P99_RATIO),
    ]
    print(f"smc_node / bare echo: p50 {smc['p50_us'] / floor['p50_us']:.2f}x")
    for text, holds in checks:
        print(f"  {text}: {'holds' if holds else 'MISSED'}")


if __name__ == '__main__':
    main()
