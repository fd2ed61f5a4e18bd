"""``smc_node`` behind its IMU: the samples that queued up while it was busy are answered one
by one, in order, but for those more than ``BACKLOG_S`` older than the newest, which only feed
the estimator (so that a node slower than its IMU keeps its latency bounded).

The node runs in this process over real Fast DDS, with synchronous publication: a sample is
in the node's queue when ``publish`` returns, so the backlog is exactly the one published
before the node's executor runs, whatever the machine's speed.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import rclpy
import yaml

from quad_core import wire
from quad_smc.onboard import BACKLOG_S
from quad_smc.smc_node import SmcNode

SCENARIO = {
    'airframe': 'paper_table1', 'controller': 'paper_robust', 'duration_s': 5.0,
    'control_rate_hz': 1000.0, 'plant_step_s': 0.001,
    'trajectory': {'type': 'hover', 'position': [0.0, 0.0, 1.0]},
    'sensing': {'mode': 'realistic', 'imu': {'rate_hz': 1000.0}},
}
#: The backlog: 12 samples 1 ms apart, after the pose that starts the estimator.
SAMPLES, PERIOD_S = 12, 1e-3
#: A bound that only fires on a hang.
ANSWER_S = 60.0
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')


@pytest.fixture
def smc(tmp_path, env, monkeypatch):
    """smc_node in this process (estimator, ``trigger: sample``, reliable sensors, so the whole
    backlog queues), with the stamps its estimator is fed."""
    monkeypatch.setenv('RMW_FASTRTPS_PUBLICATION_MODE', 'SYNCHRONOUS')
    scenario = tmp_path / 'scenario.yaml'
    scenario.write_text(yaml.safe_dump(SCENARIO))
    params = {'scenario': str(scenario), 'trigger': 'sample', 'initial_state': 'mission',
              'state_source': 'estimator', 'sensor_qos': 'reliable'}
    rclpy.init(domain_id=int(env['ROS_DOMAIN_ID']),
               args=['--ros-args', *(a for k, v in params.items() for a in ('-p', f'{k}:={v}'))])
    try:
        node = SmcNode()
        fed: list[int] = []
        on_imu = node.onboard.on_imu

        def feed(t: float, gyro: np.ndarray, accel: np.ndarray) -> None:
            fed.append(wire.ns_of(t))
            on_imu(t, gyro, accel)
        node.onboard.on_imu = feed
        yield node, fed
        node.destroy_node()
    finally:
        rclpy.shutdown()


def test_a_backlog_is_answered_sample_by_sample_and_one_too_old_only_feeds_the_estimator(smc):
    node, fed = smc
    driver = rclpy.create_node('backlog_driver')
    reliable = wire.SENSOR_QOS['reliable']
    pub_pose = wire.advertise(driver, wire.MOCAP, reliable, name=wire.mocap_topic())
    pub_imu = wire.advertise(driver, wire.IMU, reliable)
    answered: list[int] = []
    wire.subscribe(driver, wire.MOTOR,
                   lambda msg: answered.append(wire.stamp_ns(msg.header.stamp)))
    executor = rclpy.executors.SingleThreadedExecutor()
    executor.add_node(driver)
    deadline = time.monotonic() + ANSWER_S
    while (pub_imu.get_subscription_count() == 0 or pub_pose.get_subscription_count() == 0
           or driver.count_publishers(wire.MOTOR.name) == 0):
        assert time.monotonic() < deadline
        executor.spin_once(timeout_sec=0.05)
    stamps = [k * PERIOD_S for k in range(1, SAMPLES + 1)]
    pub_pose.publish(wire.encode_pose(0.0, np.array([0.0, 0.0, 1.0]),
                                      np.array([1.0, 0.0, 0.0, 0.0])))
    for k, t in enumerate(stamps):  # moving: a sample repeated bit for bit means a stuck IMU
        pub_imu.publish(wire.encode_imu(t, np.array([1e-4 * k, 0.0, 0.0]),
                                        np.array([0.0, 0.0, 9.81])))
    executor.add_node(node)  # only now: the whole backlog is queued
    due = [wire.ns_of(t) for t in stamps if stamps[-1] - t <= BACKLOG_S + 1e-9]
    while len(answered) < len(due):
        assert time.monotonic() < deadline, (answered, due)
        executor.spin_once(timeout_sec=0.05)
    executor.spin_once(timeout_sec=0.2)  # nothing more comes
    assert fed == [wire.ns_of(t) for t in stamps]  # every sample fed the estimator, in order
    assert answered == due and len(due) == 6  # the newest 5 ms, in order, each once
    executor.remove_node(node)
    driver.destroy_node()
