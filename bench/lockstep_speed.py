"""Lockstep with full recording: the paper's 60 s helix at 500 Hz, beside a bare ping-pong.

a. A bare rclpy ping-pong between two processes over Fast DDS (LOCALHOST): the ping sends an
   ``Odometry`` and waits for the pong's ``JointState`` before the next, as the simulator waits
   for the controller's command. Its rate, as a real-time factor of a 500 Hz loop, is the
   ceiling of any rclpy lockstep loop on this machine: once with rclpy's Python
   SingleThreadedExecutor on both sides (the ceiling this bench always quoted), once with its
   C++ events executor, which the suite's nodes spin with (``quad_core.nodes``).
b. ``./quad fly`` of ``config/scenarios/paper_helix.yaml`` (``paper`` plant, 500 Hz control,
   ideal sensing): four processes, every topic of the scenario recorded to the bag. The factor
   is the simulator's own (simulated seconds over wall seconds while stepping), and its
   fraction of each ceiling.

All in the same invocation; only their ratios are comparable across machines (the host may be
busy: its load average is printed). The target is (b) >= 1x real time.

Run from the repository root::

    ./quad bench lockstep_speed [--scenario paper_helix] [--pings 10000]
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

import rclpy
from _common import executor, host_load, serve_echo
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from quad_core import wire
from quad_core.wire import RELIABLE
from quad_tools.fly import fly, node_env
from quad_tools.scenario import load_scenario

PERIOD_S = 1 / 500
ZERO, IDENTITY = [0.0] * 3, [1.0, 0.0, 0.0, 0.0]


def pong_main(events: bool) -> None:
    serve_echo('bare_pong', Odometry, '/ping', RELIABLE, '/pong',
               lambda: JointState(effort=[0.0] * 4), events)


def ping_pong(count: int, env: dict[str, str], events: bool) -> float:
    """Round trips per second between this process and a pong process."""
    pong = subprocess.Popen([sys.executable, __file__, '--pong',
                             *(['--events'] if events else [])], env=env)
    rclpy.init()
    node = rclpy.create_node('bare_ping')
    pub = node.create_publisher(Odometry, '/ping', RELIABLE)
    got: list[int] = []
    pongs = node.create_subscription(
        JointState, '/pong', lambda msg: got.append(wire.stamp_ns(msg.header.stamp)), RELIABLE)
    spinner = executor(events)
    spinner.add_node(node)
    try:
        while pub.get_subscription_count() == 0 or pongs.get_publisher_count() == 0:
            spinner.spin_once(timeout_sec=0.05)
        start = time.perf_counter()
        for k in range(count):
            msg = wire.encode_odometry(k * PERIOD_S, ZERO, IDENTITY, ZERO, ZERO)
            pub.publish(msg)
            want = wire.stamp_ns(msg.header.stamp)
            while not got or got[-1] != want:
                spinner.spin_once(timeout_sec=1.0)
        return count / (time.perf_counter() - start)
    finally:
        pong.send_signal(signal.SIGINT)  # as the suite stops its nodes
        pong.wait(10)
        spinner.shutdown()
        node.destroy_node()
        rclpy.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--scenario', default='paper_helix')
    parser.add_argument('--pings', type=int, default=10000)
    parser.add_argument('--pong', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--events', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.pong:
        return pong_main(args.events)
    os.environ.update(node_env())
    ceilings = {}
    for events, name in ((False, 'SingleThreadedExecutor'), (True, 'events executor')):
        rate = ping_pong(args.pings, dict(os.environ), events)
        ceilings[name] = rate * PERIOD_S
        print(f'bare rclpy ping-pong, {name}: {rate:.0f} round trips/s = '
              f'{rate * PERIOD_S:.2f}x real time for a 500 Hz lockstep loop ({host_load()})',
              flush=True)
    scenario, path = load_scenario(args.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        print(f'flying {path.stem} ({scenario.duration_s:g} s, {len(scenario.record)} topics '
              f'recorded) ...', file=sys.stderr, flush=True)
        flight = fly(scenario, path, Path(tmp))
    if flight.outcome != 'completed' or flight.realtime_factor is None:
        sys.exit(f'the flight did not complete: {flight.outcome} {flight.exit_codes}')
    factor = flight.realtime_factor
    fractions = ', '.join(f'{factor / ceiling:.2f} of the {name} ceiling'
                          for name, ceiling in ceilings.items())
    print(f'./quad fly {path.stem}, full recording: {factor:.2f}x real time '
          f'({flight.wall_s:.1f} s wall in all; {host_load()}); {fractions}')


if __name__ == '__main__':
    main()
