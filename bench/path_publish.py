"""What publishing smc_node's paths costs its control loop: one ``nav_msgs/Path`` of N poses
published, against one PoseStamped (the baseline, in the same run), each on its smc_node
topic with the wire contract's QoS (reliable, keep last 1000).

smc_node publishes its paths from the thread that answers the 1 kHz IMU, so the time a path
takes is time the loop does not answer; hence ``path_length`` and publishing only while
subscribed. Run from the repository root::

    ./quad bench path_publish [--repeats 20]
"""

from __future__ import annotations

import argparse
import time

import rclpy
from _common import host_load
from nav_msgs.msg import Path

from quad_core import wire

POSES = (1, 100, 300, 600, 2000)
LEVEL = (1.0, 0.0, 0.0, 0.0)


def per_publish(pub: rclpy.publisher.Publisher, msg: object, repeats: int) -> float:
    """Best of ``repeats`` timings of one publish, s."""
    best = float('inf')
    for _ in range(repeats):
        start = time.perf_counter()
        pub.publish(msg)
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=20)
    args = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node('path_publish_bench')
    pose_pub = wire.advertise(node, wire.REFERENCE)
    path_pub = wire.advertise(node, wire.PATH_ACTUAL)
    base = per_publish(pose_pub, wire.encode_pose(0.0, [0.0, 0.0, 1.0], LEVEL), args.repeats)
    print(f'{host_load()}; one PoseStamped: {base * 1e6:.1f} us')
    print(f'{"poses":>6} {"ms a publish":>13} {"us a pose":>10} {"x PoseStamped":>14}')
    for n in POSES:
        path = Path(poses=[wire.encode_pose(0.1 * i, [0.0, 0.0, 1.0], LEVEL) for i in range(n)])
        path.header = path.poses[-1].header
        t = per_publish(path_pub, path, args.repeats)
        print(f'{n:>6} {t * 1e3:>13.2f} {t / n * 1e6:>10.1f} {t / base:>14.0f}')
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
