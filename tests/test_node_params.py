"""Run-time parameters of the simulator and the controller nodes, over real DDS.

Each node runs alone in its own process (lockstep, so neither starts flying); the test sets its
parameters as ``ros2 param set`` would: out of range and read-only sets are refused, naming the
parameter, and an accepted one is applied.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import rclpy
import yaml
from geometry_msgs.msg import WrenchStamped
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from quad_tools.fly import executable
from quad_tools.wiring import NodeSpec, params_file

SCENARIO = {'airframe': 'paper_table1', 'controller': 'paper_robust', 'duration_s': 5.0,
            'trajectory': {'type': 'helix'}}
#: Time-outs that only fire on a real hang: a node loading, and an answer.
LOAD_S, ANSWER_S = 900.0, 60.0


@pytest.fixture
def node(env) -> Iterator[rclpy.node.Node]:
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = rclpy.create_node('param_probe', context=context)
    yield probe
    probe.destroy_node()
    rclpy.shutdown(context=context)


def start(tmp_path: Path, env: dict[str, str], spec: NodeSpec) -> tuple[subprocess.Popen, Path]:
    scenario = tmp_path / 'scenario.yaml'
    scenario.write_text(yaml.safe_dump(SCENARIO))
    spec = NodeSpec(spec.name, spec.package, spec.executable,
                    {'scenario': str(scenario), **spec.params})
    params = tmp_path / f'{spec.name}.yaml'
    params.write_text(yaml.safe_dump(params_file(spec)))
    log = tmp_path / f'{spec.name}.log'
    proc = subprocess.Popen([*executable(spec), '--ros-args', '--params-file', str(params)],
                            stdout=log.open('w'), stderr=subprocess.STDOUT, env=env)
    # Its parameter services exist once it is loaded (minutes on a cold numba cache).
    assert wait_for_line(log, 'loaded in ', LOAD_S), log.read_text()
    return proc, log


def spin_until(node: rclpy.node.Node, future, timeout: float = ANSWER_S):
    executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    executor.spin_until_future_complete(future, timeout)
    executor.remove_node(node)
    assert future.done(), 'no answer'
    return future.result()


def set_one(node: rclpy.node.Node, target: str, name: str, value) -> tuple[bool, str]:
    client = AsyncParameterClient(node, target)
    assert client.wait_for_services(timeout_sec=ANSWER_S), f'{target} has no parameter services'
    result = spin_until(node, client.set_parameters([Parameter(name, value=value)]))
    return result.results[0].successful, result.results[0].reason


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def wait_for_line(log: Path, text: str, timeout: float = ANSWER_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in log.read_text():
            return True
        time.sleep(0.05)
    return False


def test_simulator_refuses_bad_sets_and_applies_good_ones(tmp_path, env, node):
    proc, log = start(tmp_path, env, NodeSpec('quad_sim', 'quad_sim', 'sim_node', {}))
    try:
        ok, reason = set_one(node, 'quad_sim', 'impulse_width_s', -1.0)
        assert not ok and 'impulse_width_s' in reason
        assert not set_one(node, 'quad_sim', 'start_yaw_rad', 1.0)[0]  # read-only
        assert set_one(node, 'quad_sim', 'impulse_width_s', 0.3)[0]
        # Applied: the next injected impulse is 0.3 s wide.
        pub = node.create_publisher(WrenchStamped, '/quad_sim/disturbance', 10)
        impulse = WrenchStamped()
        impulse.wrench.force.x = 2.0
        deadline = time.monotonic() + ANSWER_S
        while time.monotonic() < deadline and 'N, 0.3 s' not in log.read_text():
            pub.publish(impulse)
            time.sleep(0.1)
        assert 'N, 0.3 s' in log.read_text(), log.read_text()
    finally:
        stop(proc)


def test_controller_refuses_bad_sets_and_applies_good_ones(tmp_path, env, node):
    proc, log = start(tmp_path, env, NodeSpec('quad_smc', 'quad_smc', 'smc_node', {}))
    try:
        ok, reason = set_one(node, 'quad_smc', 'flight.pose_timeout_s', -1.0)
        assert not ok and 'pose_timeout_s' in reason
        assert not set_one(node, 'quad_smc', 'telemetry_every', 0)[0]
        assert not set_one(node, 'quad_smc', 'state_source', 'ground_truth')[0]  # read-only
        assert set_one(node, 'quad_smc', 'flight.land_speed_m_s', 1.5)[0]
        assert wait_for_line(log, 'land_speed_m_s=1.5'), log.read_text()
    finally:
        stop(proc)
