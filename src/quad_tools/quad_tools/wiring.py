"""From one scenario to the node suite: which nodes, with which parameters, recording what.

Shared by ``./quad fly`` (separate processes) and ``launch/fly.launch.py`` (full ROS installs),
so both start exactly the same graph. The topics are the wire contract's (:mod:`quad_core.wire`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from quad_core import wire
from quad_core.config import ConfigError
from quad_smc.smc_node import OutputConfig
from quad_smc.trajectory import build_trajectory
from quad_tools.scenario import Scenario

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


def _flight(scenario: Scenario) -> dict[str, Any]:
    """The scenario's flight settings as ``smc_node``'s ``flight.*`` parameters."""
    return {f'flight.{k}': list(v) if isinstance(v, tuple) else v
            for k, v in dataclasses.asdict(scenario.flight).items()}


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
    lockstep or in real time, each with its start handshake (``ready_subscribers``: what each
    of its publishers waits for; the simulator waits for the others to be ready).

    Raises ConfigError when ``record:`` names a topic that no node of this wiring publishes.
    """
    path = str(Path(scenario_file).resolve())
    # The simulator is the clock in both modes; in real time it paces itself on the wall clock.
    sim_time = {'use_sim_time': True}
    ideal = scenario.sensing.mode == 'ideal'
    specs = [
        NodeSpec('recorder', 'quad_tools', 'recorder_node',
                 # The suite's nodes may take minutes to load on a cold numba cache.
                 {'bag_path': str(bag), 'topics': list(scenario.record),
                  'discovery_timeout_s': 3600.0}),
        NodeSpec('quad_mocap_bridge', 'quad_mocap_bridge', 'bridge_node',
                 {'body': wire.DEFAULT_BODY, **sim_time, **_mocap_source(scenario)}),
        NodeSpec('quad_smc', 'quad_smc', 'smc_node',
                 {'scenario': path, 'trigger': 'sample', 'initial_state': 'scenario',
                  'telemetry_every': TELEMETRY_EVERY,
                  'state_source': 'ground_truth' if ideal else 'estimator',
                  'initialize_from_truth': not ideal, **_flight(scenario), **sim_time}),
        NodeSpec('quad_sim', 'quad_sim', 'sim_node',
                 {'scenario': path, 'lockstep': lockstep,
                  'mocap_echo_topic': '' if ideal else wire.mocap_topic(), **_start(scenario)}),
    ]
    overrides = scenario.nodes or {}
    merged = {s.name: {**s.params, **overrides.get(s.name, {})} for s in specs}
    endpoints = {name: _endpoints(name, params) for name, params in merged.items()}
    _check_recorded(scenario.record, endpoints)
    handshake = _handshake(endpoints, lockstep)
    return [NodeSpec(s.name, s.package, s.executable,
                     {**s.params, **handshake[s.name], **overrides.get(s.name, {})})
            for s in specs]


def _endpoints(name: str, p: dict[str, Any]) -> tuple[set[str], set[str]]:
    """(published, subscribed) topics of one node of the suite, from its parameters (each
    node's ``/<node>/ready`` aside: :mod:`quad_core.nodes` gives every node its own)."""
    clock = {wire.CLOCK.name} if p.get('use_sim_time') else set()
    if name == 'recorder':
        return set(), set(p['topics'])
    if name == 'quad_mocap_bridge':
        return _bridge_endpoints(p, clock)
    if name == 'quad_smc':
        return _smc_endpoints(p, clock)
    mocap = set() if p.get('mocap_udp_port') else {wire.SIM_MOCAP.name}
    echo = {p['mocap_echo_topic']} if p['lockstep'] and p['mocap_echo_topic'] else set()
    return {wire.CLOCK.name, wire.TRUTH.name, wire.IMU.name} | mocap, \
        {wire.MOTOR.name, wire.DISTURBANCE.name} | echo


#: What the controller publishes at every output level; ``rates_thrust`` adds its body rates.
SMC_PUBLISHED = tuple(t.name for t in wire.TOPICS.values()
                      if 'quad_smc' in t.publishers and t is not wire.BODY_RATE
                      and t is not wire.READY)


def _smc_endpoints(p: dict[str, Any], clock: set[str]) -> tuple[set[str], set[str]]:
    truth = wire.TRUTH.name
    if p['state_source'] == 'ground_truth':
        inputs = {truth}
    else:
        inputs = {p.get('pose_topic', wire.mocap_topic()), p.get('imu_topic', wire.IMU.name)} | (
            {truth} if p.get('initialize_from_truth') else set())
    rates = p.get('output.level', OutputConfig().level) == 'rates_thrust'
    return set(SMC_PUBLISHED) | ({wire.BODY_RATE.name} if rates else set()), clock | inputs


def _bridge_endpoints(p: dict[str, Any], clock: set[str]) -> tuple[set[str], set[str]]:
    """The bridge's topics; with MAVLink setpoints, the controller's output level (the level's
    setpoint topics are subscribed once it is heard, so they are no part of the start)."""
    bodies = {p.get('output_topic') or wire.mocap_topic(p['body'])} | {
        wire.mocap_topic(b) for b in p.get('udp.bodies', ())}
    source = {p.get('input_topic', wire.SIM_MOCAP.name)} \
        if p.get('source', 'topic') == 'topic' else set()
    level = {p.get('mavlink.level_topic', wire.OUTPUT_LEVEL.name)} \
        if p.get('mavlink.url') and p.get('mavlink.setpoints') else set()
    return bodies | {wire.DIAGNOSTICS.name}, clock | source | level


def _check_recorded(record: tuple[str, ...], endpoints: dict[str, tuple[set, set]]) -> None:
    published = set().union(*(pub for pub, _ in endpoints.values()))
    missing = [t for t in record if t not in published]
    if missing:
        raise ConfigError(f"record: {', '.join(missing)}: published by no node of this wiring "
                          f"(the flight would wait for it); the nodes publish "
                          f"{', '.join(sorted(published))}")


def _handshake(endpoints: dict[str, tuple[set, set]], lockstep: bool
               ) -> dict[str, dict[str, Any]]:
    """Per node: ``ready_subscribers`` (each publisher's subscriber count in this wiring) and,
    for the bridge and the controller, ``sensor_qos``; the simulator waits for the others."""
    params: dict[str, dict[str, Any]] = {}
    for name, (published, _) in endpoints.items():
        counts = {t: sum(t in subs for other, (_, subs) in endpoints.items() if other != name)
                  for t in sorted(published)}
        params[name] = {'ready_subscribers': [f'{t}={n}' for t, n in counts.items() if n]}
    for name in ('quad_mocap_bridge', 'quad_smc'):
        params[name]['sensor_qos'] = 'reliable' if lockstep else 'sensor_data'
    params['quad_sim']['ready_nodes'] = ['quad_mocap_bridge', 'quad_smc']
    return params


def params_file(spec: NodeSpec) -> dict[str, Any]:
    """The ``--params-file`` content for one node."""
    return {spec.name: {'ros__parameters': spec.params}}
