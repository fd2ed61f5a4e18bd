"""From one scenario to the node suite: which nodes, with which parameters, recording what.

Shared by ``./quad fly`` (separate processes) and ``launch/fly.launch.py`` (full ROS installs),
so both start exactly the same graph.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quad_smc.trajectory import build_trajectory
from quad_tools.scenario import Scenario

TRUTH = '/quad_sim/ground_truth'
POSE = '/vrpn_mocap/quad/pose'
#: The controller's telemetry at 100 Hz of a 500 Hz loop: what a 2-core machine records
#: alongside a lockstep flight at real time; commands and references go out every step.
TELEMETRY_EVERY = 5


@dataclass(frozen=True)
class NodeSpec:
    """One process of the suite."""

    #: Node name, also the key of its params file.
    name: str
    package: str
    executable: str
    params: dict[str, Any]


def _start(scenario: Scenario) -> dict[str, Any]:
    if not scenario.start_on_reference:
        return {'start_position': list(scenario.start_position), 'start_hovering': False}
    ref = build_trajectory(scenario.trajectory).sample(0.0)
    return {'start_position': ref.position[0].tolist(), 'start_velocity': ref.velocity[0].tolist(),
            'start_yaw_rad': float(ref.yaw[0]), 'start_hovering': True}


def _mocap_source(scenario: Scenario) -> dict[str, Any]:
    """The bridge's input: the simulator's PoseStamped, or its Vicon UDP stream on loopback
    when the scenario sets ``nodes: {quad_sim: {mocap_udp_port: P}}``, stamped from the frame
    numbers so that lockstep stays deterministic."""
    port = ((scenario.nodes or {}).get('quad_sim') or {}).get('mocap_udp_port', 0)
    if not port:
        return {}
    return {'source': 'udp', 'udp.address': '127.0.0.1', 'udp.port': port,
            'udp.allow': ['127.0.0.1'], 'udp.stamp': 'frame',
            'udp.frame_period_s': 1.0 / scenario.control_rate_hz,
            'udp.repeat_is_occlusion': False}  # the simulator's ideal poses may repeat


def nodes(scenario: Scenario, scenario_file: Path, bag: Path, lockstep: bool = True
          ) -> list[NodeSpec]:
    """The recorder, the bridge, the controller and the simulator (started in that order), in
    lockstep or in real time."""
    path = str(Path(scenario_file).resolve())
    # The simulator is the clock in both modes; in real time it paces itself on the wall clock.
    sim_time = {'use_sim_time': True}
    ideal = scenario.sensing.mode == 'ideal'
    specs = [
        NodeSpec('recorder', 'quad_tools', 'recorder_node',
                 {'bag_path': str(bag), 'topics': list(scenario.record)}),
        NodeSpec('quad_mocap_bridge', 'quad_mocap_bridge', 'bridge_node',
                 {'body': 'quad', **sim_time, **_mocap_source(scenario)}),
        NodeSpec('quad_smc', 'quad_smc', 'smc_node',
                 {'scenario': path, 'trigger': 'sample', 'initial_state': 'scenario',
                  'telemetry_every': TELEMETRY_EVERY,
                  'state_source': 'ground_truth' if ideal else 'estimator',
                  'initialize_from_truth': not ideal, **sim_time}),
        NodeSpec('quad_sim', 'quad_sim', 'sim_node',
                 {'scenario': path, 'lockstep': lockstep,
                  'mocap_echo_topic': '' if ideal else POSE,
                  'start_subscribers': 1 + int(TRUTH in scenario.record),
                  'start_topics': list(scenario.record),
                  'echo_subscribers': 1 + int(POSE in scenario.record),
                  **_start(scenario)}),
    ]
    overrides = scenario.nodes or {}
    return [NodeSpec(s.name, s.package, s.executable, {**s.params, **overrides.get(s.name, {})})
            for s in specs]


def params_file(spec: NodeSpec) -> dict[str, Any]:
    """The ``--params-file`` content for one node."""
    return {spec.name: {'ros__parameters': spec.params}}
