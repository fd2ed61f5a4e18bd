"""``./quad replay BAG --out DIR``: a recorded flight's pose and IMU into a fresh controller.

For regression-testing controller changes on flight logs. The recorded inputs of ``quad_smc``
(the mocap pose and the IMU, and the ground truth when the flight used it) are published to a
fresh ``smc_node`` process, step by step, at the recorded timing (``--rate`` scales it; 0 is as
fast as the controller answers), over reliable topics as in a lockstep flight. A step is every
message received up to one trigger sample (an IMU sample, or a ground-truth message for a
controller on ground truth), the trigger last; the node answers each with a motor command
stamped like that sample, which the replay waits for before the next. It starts once each of
its publishers has matched the controller and the controller says it is ready (its command
publisher matched the replay's subscription). The new commands are then compared with
the recorded ones, stamp by stamp: ``DIR/replay.json``, ``DIR/replay.csv`` and
``DIR/plots/replay_voltages.png``.

The bag tells when each message was sent, not when the recorded controller took it: a pose that
reached it a step after its IMU sample makes a few steps differ (by up to a tenth of a volt, then
decaying as the next poses come) with an unchanged controller. So the verdict allows a small
share of differing steps (``--max-differing``); a changed controller differs on most of them.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from quad_core import wire
from quad_core.config import ConfigError, load_yaml
from quad_core.nodes import READY
from quad_smc.smc_node import SmcParams
from quad_tools import plots, report
from quad_tools.bag import NotABagError
from quad_tools.bag.reader import iter_raw, message_class
from quad_tools.fly import node_env, start_node, stop_nodes
from quad_tools.wiring import NodeSpec

#: The contract's topic of each input role (under the names the controller was given).
INPUTS = {'pose': wire.MOCAP, 'imu': wire.IMU, 'truth': wire.TRUTH}
#: Seconds without an answer before the controller counts as lost, and for it to get ready.
LOST_S, READY_S = 5.0, 900.0
#: Default largest per-motor voltage difference that counts as the same command, V.
TOLERANCE_V = 1e-3
#: Default largest share of differing steps that still counts as the same controller.
MAX_DIFFERING = 0.05


@dataclass
class Step:
    """The messages the controller received up to one trigger sample, in send order."""

    #: When the trigger sample was sent (ns, the publisher's clock): the replay's timing.
    sent_ns: int
    messages: list[tuple[str, bytes]]
    #: The trigger sample's header stamp, which the answering command carries.
    stamp_ns: int


@dataclass
class Flight:
    """What a replay needs of a bag: the steps, the recorded commands and the node's params."""

    steps: list[Step]
    recorded: dict[int, np.ndarray]
    params: dict[str, Any]
    inputs: dict[str, str] = field(default_factory=dict)


def node_params(bag: Path, scenario: str | None) -> dict[str, Any]:
    """The recorded controller's parameters (``params/quad_smc.yaml`` beside a ``quad fly``
    bag), with ``--scenario`` replacing its scenario; a bag from elsewhere needs ``--scenario``."""
    beside = bag.resolve().parent / 'params' / 'quad_smc.yaml'
    params: dict[str, Any] = {}
    if beside.exists():
        data = load_yaml(beside)
        try:
            params = dict(data['quad_smc']['ros__parameters'])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f'{beside}: quad_smc.ros__parameters: missing or not a '
                              'mapping') from exc
    if scenario:
        params['scenario'] = str(Path(scenario).resolve()) if Path(scenario).exists() \
            else scenario
    if 'scenario' not in params:
        raise ConfigError(f'{bag}: no params/quad_smc.yaml beside the bag; give --scenario')
    return params


def input_topics(params: dict[str, Any]) -> dict[str, str]:
    """Topic → role ('pose', 'imu', 'truth') of what the controller subscribes to."""
    p = {**{f.name: f.default for f in dataclasses.fields(SmcParams)}, **params}
    if p['state_source'] == 'ground_truth':
        return {wire.TRUTH.name: 'truth'}
    topics = {p['pose_topic']: 'pose', p['imu_topic']: 'imu'}
    if p['initialize_from_truth']:
        topics[wire.TRUTH.name] = 'truth'
    return topics


def load_flight(bag: Path, params: dict[str, Any]) -> Flight:
    """The replay steps and the recorded commands (by stamp) of a bag, in one pass over it."""
    from rclpy.serialization import deserialize_message

    inputs = input_topics(params)
    trigger = 'truth' if 'imu' not in inputs.values() else 'imu'
    raw, recorded = [], {}
    for channel, schema, msg in iter_raw(bag, [*inputs, wire.MOTOR.name]):
        if schema is None:
            raise NotABagError(f'{channel.topic}: channel without a schema, type unknown')
        decoded = None  # only what needs a stamp or values is deserialized
        if channel.topic == wire.MOTOR.name or inputs[channel.topic] == trigger:
            decoded = deserialize_message(msg.data, message_class(schema.name))
        if channel.topic == wire.MOTOR.name:
            recorded[wire.stamp_ns(decoded.header.stamp)] = wire.decode_motor(decoded)[1]
        else:
            stamp = 0 if decoded is None else wire.stamp_ns(decoded.header.stamp)
            raw.append((msg.publish_time, msg.log_time, channel.topic, bytes(msg.data), stamp))
    # In send order (the publishers' clock): the order the controller got them in. The
    # recorder's receive order can swap a relayed pose and the next IMU sample.
    raw.sort(key=lambda item: item[:2])
    steps, pending = [], []
    for sent_ns, _, topic, data, stamp in raw:
        pending.append((topic, data))
        if inputs[topic] == trigger:
            steps.append(Step(sent_ns, pending, stamp))
            pending = []
    if not steps:
        raise NotABagError(f'{bag}: no {trigger} messages on {", ".join(inputs)} to replay')
    return Flight(steps, recorded, params, inputs)


def compare(steps: list[Step], recorded: dict[int, np.ndarray],
            replayed: dict[int, np.ndarray], tolerance_v: float = TOLERANCE_V,
            max_differing: float = MAX_DIFFERING) -> dict[str, Any]:
    """Recorded against replayed commands at the stamps both have."""
    common = [s.stamp_ns for s in steps if s.stamp_ns in recorded and s.stamp_ns in replayed]
    result: dict[str, Any] = {
        'steps': len(steps), 'answered': sum(s.stamp_ns in replayed for s in steps),
        'recorded': len(recorded), 'compared': len(common), 'tolerance_v': tolerance_v,
        'max_differing': max_differing}
    if not common:
        return {**result, 'same': False}
    diff = np.abs(np.array([replayed[k] - recorded[k] for k in common]))
    worst = diff.max(axis=1)
    over = np.flatnonzero(worst > tolerance_v)
    return {**result, 'max_abs_diff_v': float(worst.max()),
            'rms_diff_v': np.sqrt((diff ** 2).mean(axis=0)).tolist(),
            'differing_steps': len(over),
            'first_difference_t': common[over[0]] * 1e-9 if len(over) else None,
            'same': len(over) <= max_differing * len(steps) and len(common) == len(steps)}


# --- the replaying node ----------------------------------------------------------------------

class Replayer:
    """An rclpy node that publishes the steps and collects the controller's answers."""

    def __init__(self, inputs: dict[str, str]) -> None:
        import rclpy

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(wire.REPLAY_NODE, context=self.context)
        # Reliable, as the sensor topics are in lockstep: the controller sees every sample.
        reliable = wire.SENSOR_QOS['reliable']
        self.pubs = {topic: wire.advertise(self.node, INPUTS[role], reliable, name=topic)
                     for topic, role in inputs.items()}
        self.clock = wire.advertise(self.node, wire.CLOCK)
        self.answers: dict[int, np.ndarray] = {}
        #: Why answers were not taken (the first few), for the report on stderr.
        self.malformed: list[str] = []
        wire.subscribe(self.node, wire.MOTOR, self._on_command)
        self.controller = ''
        self._ready = wire.READY.renamed(wire.ready_topic('quad_smc'))
        wire.subscribe(self.node, wire.READY, self._on_ready, name=self._ready.name)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_command(self, msg: Any) -> None:
        try:
            _, voltage, _ = wire.decode_motor(msg)
        except wire.WireError as exc:
            self.malformed.append(str(exc))
            return
        self.answers[wire.stamp_ns(msg.header.stamp)] = voltage

    def _on_ready(self, msg: Any) -> None:
        self.controller = wire.decode_text(msg, self._ready)

    def ready(self) -> bool:
        """Each input publisher matched the controller, and the controller says it is ready."""
        return self.controller == READY and all(
            p.get_subscription_count() > 0 for p in [self.clock, *self.pubs.values()])

    def spin_until(self, done, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.002)
        return done()

    def play(self, step: Step) -> bool:
        """Send one step, the trigger sample last (the controller applies what was delivered
        before it: from this one process, in order), and wait for its answer; False when the
        controller stays silent."""
        self.clock.publish(wire.encode_clock(step.stamp_ns * 1e-9))
        for topic, data in step.messages:
            self.pubs[topic].publish(data)
        return self.spin_until(lambda: step.stamp_ns in self.answers, LOST_S)

    def close(self) -> None:
        import rclpy
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def replay(flight: Flight, out: Path, rate: float, progress=None) -> dict[int, np.ndarray]:
    """Run a fresh smc_node on the flight's inputs; its commands by stamp."""
    env = node_env()
    # The replaying node lives in this process: it must join the same domain as the node.
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    params = {**flight.params, 'trigger': 'sample', 'use_sim_time': True,
              'sensor_qos': 'reliable', 'ready_subscribers': [f'{wire.MOTOR.name}=1']}
    replayer = Replayer(flight.inputs)
    procs = {'quad_smc': start_node(NodeSpec('quad_smc', 'quad_smc', 'smc_node', params),
                                    out, env)}
    try:
        if not replayer.spin_until(replayer.ready, READY_S):
            raise ConfigError(f'quad_smc did not get ready within {READY_S:g} s '
                              f'({replayer.controller or "not heard from"}): see '
                              f'{out}/logs/quad_smc.log')
        _play_all(replayer, flight.steps, rate, progress)
    finally:
        stop_nodes(procs)
        replayer.close()
    if replayer.malformed:
        print(f'replay: {len(replayer.malformed)} malformed motor commands not compared, the '
              f'first: {replayer.malformed[0]}', file=sys.stderr)
    return replayer.answers


def _play_all(replayer: Replayer, steps: list[Step], rate: float, progress) -> None:
    start_wall, first = time.monotonic(), steps[0].sent_ns
    for k, step in enumerate(steps):
        if rate > 0:
            lag = start_wall + (step.sent_ns - first) * 1e-9 / rate - time.monotonic()
            if lag > 0:
                replayer.spin_until(lambda: False, lag)
        if not replayer.play(step):
            print(f'replay: the controller did not answer t = {step.stamp_ns * 1e-9:.3f} s '
                  f'within {LOST_S:g} s; stopping', file=sys.stderr)
            return
        if progress is not None:
            progress(k / len(steps))


# --- output and command line -----------------------------------------------------------------

def write_csv(steps: list[Step], recorded: dict[int, np.ndarray],
              replayed: dict[int, np.ndarray], path: Path) -> None:
    nan = np.full(4, np.nan)
    with path.open('w', newline='') as f:
        out = csv.writer(f)
        out.writerow(['t', *(f'recorded_v{i}' for i in range(1, 5)),
                      *(f'replayed_v{i}' for i in range(1, 5))])
        for s in steps:
            out.writerow([f'{s.stamp_ns * 1e-9:.9f}',
                          *(f'{v:.9g}' for v in recorded.get(s.stamp_ns, nan)),
                          *(f'{v:.9g}' for v in replayed.get(s.stamp_ns, nan))])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``quad replay`` arguments."""
    parser.add_argument('bag', type=Path, help='rosbag2 bag folder of a flight')
    parser.add_argument('--out', type=Path, required=True, help='output folder (replaced)')
    parser.add_argument('--scenario', help='the controller to replay (default: the one '
                                           'recorded, from params/quad_smc.yaml beside the bag)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='timing factor on the recorded timing; 0: as fast as answered')
    parser.add_argument('--tolerance', type=float, default=TOLERANCE_V,
                        help='largest voltage difference that counts as the same command, V')
    parser.add_argument('--max-differing', type=float, default=MAX_DIFFERING,
                        help='share of steps that may differ and still count as the same')
    parser.add_argument('--check', action='store_true',
                        help='exit 1 when the commands are not the same (see above)')


def main_replay(args: argparse.Namespace, progress=None) -> int:
    """Run ``quad replay``; 0 (1 with --check and a difference), 2 on bad input."""
    try:
        if args.rate < 0:
            raise ConfigError(f'--rate: must be >= 0, got {args.rate:g}')
        flight = load_flight(args.bag, node_params(args.bag, args.scenario))
        report.replace_output(args.out, 'replay.json')
    except (ConfigError, NotABagError, FileNotFoundError, wire.WireError) as exc:
        print(f'quad replay: error: {exc}', file=sys.stderr)
        return 2
    result = {'bag': str(args.bag), 'scenario': flight.params['scenario']}
    try:
        replayed = replay(flight, args.out, args.rate, progress)
    except ConfigError as exc:
        report.write_report({**result, 'error': str(exc)}, args.out / 'replay.json')
        print(f'quad replay: error: {exc}', file=sys.stderr)
        return 2
    result.update(compare(flight.steps, flight.recorded, replayed, args.tolerance,
                          args.max_differing))
    report.write_report(result, args.out / 'replay.json')
    write_csv(flight.steps, flight.recorded, replayed, args.out / 'replay.csv')
    (args.out / 'plots').mkdir(exist_ok=True)
    plots.replay_voltages(args.out / 'replay.csv', args.out / 'plots' / 'replay_voltages.png')
    print(_headline(result))
    print(f'wrote {args.out}/replay.json, replay.csv and plots/replay_voltages.png')
    return 1 if args.check and not result['same'] else 0


def _headline(r: dict[str, Any]) -> str:
    if not r['compared']:
        return f"replayed {r['answered']}/{r['steps']} steps; no command to compare"
    verdict = 'same commands' if r['same'] else 'commands differ'
    first = r['first_difference_t']
    return (f"replayed {r['answered']}/{r['steps']} steps, compared {r['compared']}: {verdict}"
            f" ({r['differing_steps']} steps beyond {r['tolerance_v']:g} V"
            + (f', the first at t = {first:.3f} s' if first is not None else '')
            + f", max |dV| {r['max_abs_diff_v']:.3g} V)")

