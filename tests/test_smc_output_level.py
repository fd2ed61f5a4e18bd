"""``smc_node``'s ``output.level`` over real DDS: the node announces its level (latched) and, at
``rates_thrust``, publishes the attitude stage's body-rate setpoint with the thrust, paired by
stamp; the values are those of the same onboard stack run here on the same ground truth."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
import rclpy
import yaml

from quad_core import wire
from quad_core.rotation import quat_from_euler
from quad_core.scenario import load_sections
from quad_smc.flight import FlightConfig, FlightPlan
from quad_smc.onboard import Onboard
from quad_smc.scenario import SmcScenario
from quad_smc.smc_node import _truth_state
from quad_tools.fly import executable
from quad_tools.wiring import NodeSpec, params_file

SCENARIO = {'airframe': 'paper_table1', 'controller': 'paper_robust', 'duration_s': 5.0,
            'trajectory': {'type': 'helix'}}
#: Bounds that only fire on a hang: a node loading (a cold numba cache), an answer.
LOAD_S, ANSWER_S = 900.0, 60.0
STEPS = 20
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')


def truths(start: np.ndarray) -> list:
    """Ground truth near the helix's start, every value moving, at 500 Hz."""
    out = []
    for k in range(STEPS):
        r = 0.01 * k
        out.append(wire.encode_odometry(0.002 * k, start + [0.05 - r, 0.02, -0.03 + r],
                                  quat_from_euler(0.02 + r, -0.01, 0.1 - r),
                                  np.array([0.1, -r, 0.05]), np.array([r, 0.02, -0.01])))
    return out


def test_rates_thrust_publishes_the_attitude_stages_body_rates_with_the_thrust(tmp_path, env):
    scenario = tmp_path / 'scenario.yaml'
    scenario.write_text(yaml.safe_dump(SCENARIO))
    spec = NodeSpec('quad_smc', 'quad_smc', 'smc_node', {
        'scenario': str(scenario), 'state_source': 'ground_truth', 'trigger': 'sample',
        'initial_state': 'mission', 'output.level': 'rates_thrust'})
    params = tmp_path / 'quad_smc.yaml'
    params.write_text(yaml.safe_dump(params_file(spec)))
    log = tmp_path / 'quad_smc.log'
    proc = subprocess.Popen([*executable(spec), '--ros-args', '--params-file', str(params)],
                            stdout=log.open('w'), stderr=subprocess.STDOUT, env=env)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('output_level_probe', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    got: dict[str, list] = {'level': [], 'rates': [], 'wrench': []}
    wire.subscribe(node, wire.OUTPUT_LEVEL, got['level'].append)
    wire.subscribe(node, wire.BODY_RATE, got['rates'].append)
    wire.subscribe(node, wire.WRENCH, got['wrench'].append)
    truth = wire.advertise(node, wire.TRUTH)
    smc = load_sections(SmcScenario, scenario)
    sent = truths(Onboard(smc, FlightConfig(), False, FlightPlan()).law.trajectory.sample(
        0.0).position[0])
    try:
        deadline = time.monotonic() + LOAD_S
        while truth.get_subscription_count() == 0 or not got['level']:
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            executor.spin_once(timeout_sec=0.05)
        for msg in sent:  # each a control step (trigger: sample); reliable, in order
            truth.publish(msg)
        deadline = time.monotonic() + ANSWER_S
        while len(got['rates']) < STEPS or len(got['wrench']) < STEPS:
            assert time.monotonic() < deadline, (len(got['rates']), log.read_text())
            executor.spin_once(timeout_sec=0.05)
    finally:
        proc.terminate()
        proc.wait(10)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)

    assert [wire.decode_text(s, wire.OUTPUT_LEVEL) for s in got['level']] == ['rates_thrust']
    onboard = Onboard(smc, FlightConfig(), False, FlightPlan(initial_state='mission'))
    onboard.warm_up()
    for msg, rates, wrench in zip(sent, got['rates'], got['wrench']):
        t, state = _truth_state(msg)
        onboard.on_truth(t, state)
        cmd = onboard.step(t).command[0]
        assert wire.stamp_ns(rates.header.stamp) == wire.stamp_ns(wrench.header.stamp) == \
            round(t * 1e9)
        assert rates.header.frame_id == 'base_link'  # FLU, REP-103
        np.testing.assert_allclose(wire.decode_body_rate(rates)[1], cmd['body_rate'], rtol=1e-12,
                                   atol=1e-12)
        assert wire.decode_wrench(wrench)[1] == cmd['thrust']
    assert np.ptp([r.vector.x for r in got['rates']]) > 0.01  # the rates follow the state
