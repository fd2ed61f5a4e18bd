"""``smc_node``'s outputs over real DDS.

- ``output.level``: the node announces its level (latched) and, at ``rates_thrust``, publishes
  the attitude stage's body-rate setpoint with the thrust, paired by stamp; the values are those
  of the same onboard stack run here on the same ground truth.
- The paths: bounded to ``path_length`` poses, and published only while subscribed (a path costs
  the control loop 5-11 us a pose to publish)."""

from __future__ import annotations

import json
import re
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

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


@contextmanager
def running_smc(tmp_path, env, params: dict) -> Iterator[tuple[rclpy.node.Node,
                                                                Callable[..., None], Path,
                                                                SmcScenario]]:
    """smc_node on ground truth (``trigger: sample``, flying its mission); a probe node, the
    probe's ``spin_until(done, timeout_s)``, the node's log and its scenario. The node is stopped
    (SIGTERM) on leaving."""
    scenario = tmp_path / 'scenario.yaml'
    scenario.write_text(yaml.safe_dump(SCENARIO))
    spec = NodeSpec('quad_smc', 'quad_smc', 'smc_node', {
        'scenario': str(scenario), 'state_source': 'ground_truth', 'trigger': 'sample',
        'initial_state': 'mission', **params})
    file = tmp_path / 'quad_smc.yaml'
    file.write_text(yaml.safe_dump(params_file(spec)))
    log = tmp_path / 'quad_smc.log'
    proc = subprocess.Popen([*executable(spec), '--ros-args', '--params-file', str(file)],
                            stdout=log.open('w'), stderr=subprocess.STDOUT, env=env)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('smc_probe', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin_until(done: Callable[[], object], timeout_s: float = ANSWER_S) -> None:
        """Spin the probe until ``done()``, the node still running (the bound: a hang)."""
        deadline = time.monotonic() + timeout_s
        while not done():
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, log.read_text()
            executor.spin_once(timeout_sec=0.05)
    try:
        yield node, spin_until, log, load_sections(SmcScenario, scenario)
    finally:
        proc.terminate()
        proc.wait(10)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def start_of_mission(smc: SmcScenario) -> np.ndarray:
    return Onboard(smc, FlightConfig(), False, FlightPlan()).law.trajectory.sample(
        0.0).position[0]


def test_rates_thrust_publishes_the_attitude_stages_body_rates_with_the_thrust(tmp_path, env):
    got: dict[str, list] = {'level': [], 'rates': [], 'wrench': []}
    with running_smc(tmp_path, env, {'output.level': 'rates_thrust'}) as (node, spin_until, _,
                                                                          smc):
        wire.subscribe(node, wire.OUTPUT_LEVEL, got['level'].append)
        wire.subscribe(node, wire.BODY_RATE, got['rates'].append)
        wire.subscribe(node, wire.WRENCH, got['wrench'].append)
        truth = wire.advertise(node, wire.TRUTH)
        sent = truths(start_of_mission(smc))
        spin_until(lambda: truth.get_subscription_count() and got['level'], LOAD_S)
        for msg in sent:  # each a control step (trigger: sample); reliable, in order
            truth.publish(msg)
        spin_until(lambda: len(got['rates']) >= STEPS and len(got['wrench']) >= STEPS)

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


def test_the_paths_keep_their_last_path_length_poses_and_go_out_only_while_subscribed(
        tmp_path, env):
    """A path costs the 1 kHz loop 5-11 us a pose to publish: it keeps its last
    ``path_length`` poses (a pose every 0.1 s), and one no one subscribes to is not published."""
    paths: list = []
    params = {'path_length': 3, 'path_rate_hz': 50.0}
    with running_smc(tmp_path, env, params) as (node, spin_until, log, smc):
        wire.subscribe(node, wire.PATH_ACTUAL, paths.append)  # not the desired path
        truth = wire.advertise(node, wire.TRUTH)
        start, level, still = start_of_mission(smc), (1.0, 0.0, 0.0, 0.0), np.zeros(3)
        spin_until(truth.get_subscription_count, LOAD_S)
        for k in range(60):  # 1.18 s of hovering at the mission's start, 50 Hz
            truth.publish(wire.encode_odometry(0.02 * k, start, level, still, still))
        spin_until(lambda: paths and wire.from_time(paths[-1].poses[-1].header.stamp) > 1.0)

    assert all(1 <= len(path.poses) <= 3 for path in paths)
    stamps = [wire.from_time(pose.header.stamp) for pose in paths[-1].poses]
    assert len(stamps) == 3 and stamps[-1] > 1.0  # the last three
    assert all(b - a > 0.1 - 1e-9 for a, b in zip(stamps, stamps[1:]))
    sent = json.loads(re.search(r'sent: (\{.*?\});', log.read_text()).group(1))
    assert sent[wire.PATH_DESIRED.name] == 0 and sent[wire.PATH_ACTUAL.name] > 0
