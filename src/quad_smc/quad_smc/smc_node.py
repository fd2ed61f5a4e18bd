"""``ros2 run quad_smc smc_node``: the onboard controller.

It subscribes to the mocap pose and the IMU (SensorDataQoS), runs the estimator, the flight
states and the SMC, and publishes motor commands stamped with the state they were computed
from. With ``trigger: sample`` it computes once per IMU sample (or ground-truth message), as a
flight controller runs its loop on the gyro, and as lockstep needs; with ``trigger: timer``, on
a timer at the control rate on the node's clock.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from nav_msgs.msg import Path
from std_srvs.srv import Trigger

from quad_core import wire
from quad_core.config import spec
from quad_core.nodes import SuiteNode, run, take_all
from quad_core.params import declare
from quad_core.rotation import quat_from_euler
from quad_core.scenario import load_sections
from quad_core.types import OUTPUT_LEVELS, VehicleState
from quad_smc.flight import STATES, FlightConfig, FlightPlan
from quad_smc.onboard import Onboard, Step, answered
from quad_smc.scenario import SmcScenario

COMMANDS = ('arm', 'takeoff', 'start_mission', 'hold', 'land', 'disarm', 'kill')
#: The reasons of the flight manager's failsafe transitions.
FAILSAFES = ('pose stale', 'pose lost', 'geofence')
#: The estimate's body rates: not estimated (the Odometry's twist.angular).
NO_RATE = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class OutputConfig:
    """``output.*``: what a flight controller is handed, announced latched on
    ``/quad_smc/output_level`` so that the bridge's MAVLink setpoints follow it. The motor
    command goes out at every level (the simulator flies it); ``rates_thrust`` adds the attitude
    stage's body-rate setpoint (``/quad_smc/body_rate_setpoint``) to the telemetry (the topics:
    :mod:`quad_core.wire`)."""

    level: str = spec('attitude_thrust', choices=OUTPUT_LEVELS)


@dataclass(frozen=True)
class SmcParams:
    """The node's parameters; the controller and mission come from the scenario file."""

    #: Safe to change in flight: telemetry, and the limits the failsafes and the takeoff and
    #: landing use from their next step on.
    RUNTIME = ('telemetry_every', *(f'flight.{f.name}' for f in fields(FlightConfig)))
    scenario: str = spec()
    #: 'estimator' (pose + IMU) or 'ground_truth' (simulation only: /quad_sim/ground_truth).
    state_source: str = spec('estimator', choices=('estimator', 'ground_truth'))
    #: With the estimator in simulation: start it from the first ground-truth message, as
    #: the headless runner does, instead of from the first pose.
    initialize_from_truth: bool = spec(False)
    #: Flight state at start: 'mission' flies at once (simulation), 'disarmed' waits for arm;
    #: 'scenario' follows the scenario's flight_plan, its start state and its scripted operator
    #: commands (simulation, as the headless runner does).
    initial_state: str = spec('disarmed', choices=('disarmed', 'mission', 'scenario'))
    #: 'sample': compute on each IMU sample (or ground truth); 'timer': at the control rate.
    trigger: str = spec('timer', choices=('sample', 'timer'))
    pose_topic: str = spec(wire.mocap_topic())
    imu_topic: str = spec(wire.IMU.name)
    path_rate_hz: float = spec(2.0, low=0.1, high=50.0, unit='Hz')
    #: The paths' last this many poses (a pose every 0.1 s: 30 s by default). Publishing a path
    #: takes 5-11 us a pose from the control loop (./quad bench path_publish: 10-21 ms at 2000,
    #: that many samples unanswered at 1 kHz), so a path no one subscribes to is not published.
    path_length: int = spec(300, low=2, high=100_000)
    #: Publish the wrench, setpoint, surfaces and estimate every this many control steps (the
    #: motor command and the reference go out every step).
    telemetry_every: int = spec(1, low=1, high=1000)
    flight: FlightConfig = spec(FlightConfig())
    output: OutputConfig = spec(OutputConfig())


class SmcNode(SuiteNode):
    """Thin wrapper around :class:`quad_smc.onboard.Onboard`."""

    def __init__(self) -> None:
        super().__init__('quad_smc')
        self.cfg: SmcParams = declare(self, SmcParams, self._reconfigure)
        self.scenario = load_sections(SmcScenario, self.cfg.scenario)
        plan = (self.scenario.flight_plan if self.cfg.initial_state == 'scenario'
                else FlightPlan(initial_state=self.cfg.initial_state))
        self.onboard = Onboard(self.scenario, self.cfg.flight,
                               self.cfg.state_source == 'estimator', plan)
        self.onboard.warm_up()
        self._logged = 0
        self.dropped = {'pose': 0, 'imu': 0, 'truth': 0}
        self._paths = (Path(), Path())
        #: The messages of every step (and of the telemetry), serialised in place.
        self._motor = wire.Serialized(wire.encode_motor, 4, 4)
        self._reference = wire.Serialized(wire.encode_pose, 3, 4)
        self._wrench = wire.Serialized(wire.encode_wrench, None, 3)
        self._surfaces = wire.Serialized(wire.encode_surfaces, 3, 3)
        self._estimate = wire.Serialized(wire.encode_odometry, 3, 4, 3, 3)
        self._attitude = wire.Serialized(wire.encode_attitude, 4)
        self._body_rate = wire.Serialized(wire.encode_body_rate, 3)
        self._interfaces()

    def _interfaces(self) -> None:
        cfg = self.cfg
        pub = functools.partial(wire.advertise, self)
        self.pub_motor = pub(wire.MOTOR)
        self.pub_wrench = pub(wire.WRENCH)
        self.pub_attitude = pub(wire.ATTITUDE)
        self.pub_reference = pub(wire.REFERENCE)
        self.pub_surfaces = pub(wire.SURFACES)
        self.pub_estimate = pub(wire.ESTIMATE)
        self.pub_state = pub(wire.FLIGHT_STATE)
        self.pub_level = pub(wire.OUTPUT_LEVEL)
        self.pub_level.publish(wire.encode_text(cfg.output.level))
        self.pub_body_rate = (pub(wire.BODY_RATE) if cfg.output.level == 'rates_thrust'
                              else None)
        self.pub_paths = (pub(wire.PATH_DESIRED), pub(wire.PATH_ACTUAL))
        sensors = self.sensor_qos()
        #: The inputs under the names given, for the errors that name them.
        self.inputs = {'pose': wire.MOCAP.renamed(cfg.pose_topic),
                       'imu': wire.IMU.renamed(cfg.imu_topic)}
        if cfg.state_source == 'estimator':
            self._pose_sub = wire.subscribe(self, self.inputs['pose'], self._on_pose, sensors)
            self._imu_sub = wire.subscribe(self, self.inputs['imu'], self._on_imu, sensors)
        if cfg.state_source == 'ground_truth' or cfg.initialize_from_truth:
            self._truth_sub = wire.subscribe(self, wire.TRUTH, self._on_truth)
        for name in COMMANDS:
            self.create_service(Trigger, f'~/{name}', self._service(name))
        if cfg.trigger == 'timer':
            self.create_timer(1.0 / self.scenario.control_rate_hz, self._on_timer)
        self.create_timer(1.0 / cfg.path_rate_hz, self._publish_paths)
        self._flight_state = None
        self._steps = 0
        self._initialized = False

    # --- inputs -----------------------------------------------------------------------------

    def _reconfigure(self, cfg: SmcParams) -> None:
        self.cfg = cfg
        self.onboard.flight.config = cfg.flight
        self.get_logger().info(f'parameters set: telemetry_every {cfg.telemetry_every}, '
                               f'flight {cfg.flight}')

    def _drop(self, what: str, error: wire.WireError | None = None) -> None:
        """Count and log a dropped input: non-finite, or off the wire contract (``error``)."""
        self.dropped[what] += 1
        why = f'malformed {what} message ({error})' if error else f'non-finite {what} message'
        self.get_logger().warn(f'dropped a {why} ({self.dropped[what]} so far)',
                               throttle_duration_sec=1.0)

    def _on_pose(self, msg: Any) -> None:
        try:
            stamp, position, quaternion = wire.decode_pose(msg, self.inputs['pose'])
        except wire.WireError as exc:
            return self._drop('pose', exc)
        if not wire.finite(position, quaternion):
            return self._drop('pose')
        self.onboard.on_pose(stamp, position, quaternion)

    def _on_imu(self, msg: Any) -> None:
        first = self._read_imu(msg)
        if first is None:
            return
        if self.cfg.trigger != 'sample':
            return self.onboard.on_imu(*first)
        # Behind (real time on a busy machine): the samples that queued up are answered one
        # by one, in order, as the headless runner answers them; one more than BACKLOG_S older
        # than the newest only feeds the estimator, so that a node slower than its IMU keeps
        # its latency bounded. Apply every pose already delivered after the first: the
        # simulator sends a step's pose before its IMU sample, and this keeps that order
        # whichever ready subscription the executor would serve first.
        queued = (self._read_imu(queued) for queued, _ in take_all(self._imu_sub))
        samples = [first, *(sample for sample in queued if sample is not None)]
        newest = samples[-1][0]
        for i, (t, gyro, accel) in enumerate(samples):
            self.onboard.on_imu(t, gyro, accel)
            if i == 0:
                for pose, _ in take_all(self._pose_sub):
                    self._on_pose(pose)
            if answered(t, newest):
                self._control(t)

    def _read_imu(self, msg: Any) -> tuple[float, np.ndarray, np.ndarray] | None:
        """One IMU sample (t, gyro, accel), or None if it is not used (counted, logged)."""
        try:
            t, gyro, accel = wire.decode_imu(msg, self.inputs['imu'])
        except wire.WireError as exc:
            self._drop('imu', exc)
            return None
        if not wire.finite(gyro, accel):
            self._drop('imu')
            return None
        if self.cfg.initialize_from_truth and not self._initialized:
            # The simulator sent this step's ground truth first; the executor may serve the
            # IMU before it.
            for truth, _ in take_all(self._truth_sub):
                self._on_truth(truth)
            if not self._initialized:
                return None
        return t, gyro, accel

    def _on_truth(self, msg: Any) -> None:
        try:
            t, state = _truth_state(msg)
        except wire.WireError as exc:
            return self._drop('truth', exc)
        if not wire.finite(state.position, state.velocity, state.euler, state.euler_rate):
            return self._drop('truth')
        if self.cfg.state_source == 'estimator':
            if not self._initialized:
                self.onboard.initialize(t, state)
                self._initialized = True
            return
        self.onboard.on_truth(t, state)
        if self.cfg.trigger == 'sample':
            self._control(t)

    def _on_timer(self) -> None:
        self._control(self.get_clock().now().nanoseconds * 1e-9)

    def _service(self, name: str):
        def handle(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            now = self.get_clock().now().nanoseconds * 1e-9
            response.success, response.message = self.onboard.command(name, now)
            self.get_logger().info(f'{name}: {response.message}')
            return response
        return handle

    # --- outputs ----------------------------------------------------------------------------

    def _control(self, t: float) -> None:
        step = self.onboard.step(t)
        cmd, ref = step.command[0], step.reference[0]
        # Serialised in place: these two go out on every sample.
        stamp_ns = wire.ns_of(t)
        self.pub_motor.publish(self._motor.encode(stamp_ns, cmd['voltage'].tolist(),
                                                  cmd['rotor_speed'].tolist()))
        if step.active[0]:
            yaw_q = quat_from_euler(0.0, 0.0, float(ref['yaw']))
            self.pub_reference.publish(self._reference.encode(
                stamp_ns, ref['position'].tolist(), yaw_q))
        self._steps += 1
        if self._steps % self.cfg.telemetry_every == 0 and step.active[0]:
            self._publish_telemetry(step)
        if len(self.onboard.flight.events) > self._logged:
            self._log_transitions()
        state = STATES[step.flight_state[0]]
        if state != self._flight_state:
            self._flight_state = state
            self.pub_state.publish(wire.encode_text(state.value))

    def _log_transitions(self) -> None:
        """``flight state: A -> B at t = T s (reason)`` for each new transition (./quad fly
        reads these lines for its outcome), a failsafe's as a warning."""
        events = self.onboard.flight.events
        for e in events[self._logged:]:
            line = f'flight state: {e.before} -> {e.after} at t = {e.t:.6f} s ({e.reason})'
            if e.reason in FAILSAFES:
                self.get_logger().warning(line)
            else:
                self.get_logger().info(line)
        self._logged = len(events)

    def _publish_telemetry(self, step: Step) -> None:
        t, cmd, ns = step.t, step.command[0], wire.ns_of(step.t)
        self.pub_wrench.publish(self._wrench.encode(ns, float(cmd['thrust']),
                                                    cmd['torque'].tolist()))
        self.pub_surfaces.publish(self._surfaces.encode(ns, cmd['position_surface'].tolist(),
                                                        cmd['attitude_surface'].tolist()))
        state = step.state
        position = state.position[0].tolist()
        attitude = quat_from_euler(*state.euler[0].tolist())
        self.pub_estimate.publish(self._estimate.encode(ns, position, attitude,
                                                        state.velocity[0].tolist(), NO_RATE))
        ref = step.reference[0]
        yaw_q = quat_from_euler(0.0, 0.0, float(ref['yaw']))
        setpoint = quat_from_euler(*cmd['attitude_setpoint'].tolist())
        self.pub_attitude.publish(self._attitude.encode(ns, setpoint))
        if self.pub_body_rate is not None:  # the attitude stage's (p, q, r), FLU
            self.pub_body_rate.publish(self._body_rate.encode(ns, cmd['body_rate'].tolist()))
        self._grow_paths(t, ref['position'], state.position[0], yaw_q, attitude)

    def _grow_paths(self, t: float, desired: np.ndarray, actual: np.ndarray, yaw_q: tuple,
                    attitude: tuple) -> None:
        for path, position, q in zip(self._paths, (desired, actual), (yaw_q, attitude)):
            if path.poses and t - wire.from_time(path.poses[-1].header.stamp) < 0.1:
                continue
            path.poses.append(wire.encode_pose(t, position, q))
            del path.poses[:-self.cfg.path_length]

    def _publish_paths(self) -> None:
        for pub, path in zip(self.pub_paths, self._paths):
            if path.poses and pub.get_subscription_count():
                path.header = path.poses[-1].header
                pub.publish(path)


def rehearse(scenario: SmcScenario, steps: int = 3) -> None:
    """A few steps of throwaway onboard stacks, on the estimator and on ground truth, fed as
    the node feeds them, so that every kernel a flight calls is loaded from numba's cache (or
    compiled) now."""
    level, gravity = np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 9.81])
    period = 1.0 / scenario.control_rate_hz
    for use_estimator in (True, False):
        onboard = Onboard(scenario, FlightConfig(), use_estimator, FlightPlan())
        still = np.zeros((1, 3))
        start = onboard.law.trajectory.sample(0.0).position[0]
        # Through the message, as a ground-truth flight gets it (decoding calls kernels too).
        _, truth = _truth_state(wire.encode_odometry(0.0, start, level, still[0], still[0]))
        onboard.warm_up()
        onboard.initialize(0.0, truth)
        for k in range(steps):
            t = k * period
            onboard.on_truth(t, truth)
            onboard.on_pose(t, truth.position[0], level)
            onboard.on_imu(t, np.zeros(3), gravity)
            onboard.step(t)


def _truth_state(msg: Any) -> tuple[float, VehicleState]:
    """Ground truth as the controller's VehicleState (Euler angles and Euler rates)."""
    t, row = wire.decode_state(msg)
    return t, VehicleState(*(row[None, i:i + 3] for i in (0, 3, 6, 9)))


def main(args: list[str] | None = None) -> int:
    """Spin until Ctrl-C; 2 on bad parameters or a bad scenario."""
    return run(SmcNode, 'quad_smc', args)


if __name__ == '__main__':
    sys.exit(main())
