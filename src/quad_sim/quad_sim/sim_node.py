"""``ros2 run quad_sim sim_node``: the plant over DDS, in real time or in lockstep.

Each control period it publishes ``/clock``, the ground truth, its emulated mocap and the IMU,
all stamped with the simulation time, then integrates the plant under the latest motor command.
In lockstep it advances only once the command computed for the current step has arrived
(matched by ``header.stamp``), every sensor topic is reliable, so that no sample is lost to
the controller or the recorder, and past ``lockstep_timeout_s`` without an answer it reports
the controller lost and exits: it never hangs. In real time it steps as the wall clock goes,
under whatever command came last, with SensorDataQoS sensors, and is the other nodes' clock
(``/clock``). In both modes the first step waits until the suite is ready
(:class:`quad_core.nodes.Readiness`: each of its publishers matched, the other nodes ready).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from quad_core import wire
from quad_core.airframe import load_airframe
from quad_core.config import spec
from quad_core.nodes import SuiteNode, run
from quad_core.params import declare
from quad_core.scenario import load_sections
from quad_sim import params
from quad_sim.disturbance import PULSE, schedule
from quad_sim.plant import ROTOR, Plant
from quad_sim.scenario import SimScenario
from quad_sim.sensors import SensorSuite, true_imu, true_pose
from quad_sim.vicon_emitter import ViconEmitter

#: Exit codes: the controller stopped answering in lockstep; the suite never became ready.
CONTROLLER_LOST, NOT_READY = 3, 4
#: In real time, steps taken at once to catch up with the wall clock; past that the simulator
#: falls behind real time instead of sprinting (the closing realtime_factor tells).
MAX_CATCH_UP = 5


@dataclass(frozen=True)
class SimParams:
    """The node's parameters; the plant itself comes from the scenario file."""

    RUNTIME = ('impulse_width_s', 'lockstep_timeout_s')
    scenario: str = spec()
    start_position: tuple[float, ...] = spec((0.0, 0.0, 0.0), low=-1e4, high=1e4, length=3,
                                             unit='m')
    start_velocity: tuple[float, ...] = spec((0.0, 0.0, 0.0), low=-100.0, high=100.0,
                                             length=3, unit='m/s')
    start_yaw_rad: float = spec(0.0, low=-3.2, high=3.2, unit='rad')
    #: Start with the rotors at hover speed (in the air); otherwise stopped.
    start_hovering: bool = spec(False)
    lockstep: bool = spec(True)
    lockstep_timeout_s: float = spec(5.0, low=0.01, high=600.0, unit='s')
    #: Give up (exit 4) when the suite is not ready to fly within this long of this node being
    #: loaded (see ``ready_subscribers`` and ``ready_nodes``).
    start_timeout_s: float = spec(60.0, low=1.0, high=3600.0, unit='s')
    #: Width of the half-sine impulses injected on /quad_sim/disturbance.
    impulse_width_s: float = spec(0.1, low=1e-3, high=10.0, unit='s')
    #: In lockstep, hold the IMU of a step until the bridge has relayed its mocap frame here,
    #: so the controller sees the same samples every run; empty: do not wait.
    mocap_echo_topic: str = spec(wire.mocap_topic())
    #: Publish /clock every this many steps (the nodes' clocks need less than the loop rate).
    clock_every: int = spec(5, low=1, high=1000)
    #: Send the mocap as a Vicon UDP Object Stream to this loopback port instead of
    #: PoseStamped on /quad_sim/mocap/pose; 0: off.
    mocap_udp_port: int = spec(0, low=0, high=65535)
    #: The object name in that stream.
    mocap_udp_body: str = spec('quad')


def build(sc: SimScenario, cfg: SimParams) -> tuple[Plant, np.ndarray, SensorSuite]:
    """The plant, its initial state and the sensors of a flight, as the node flies them."""
    true = sc.true_params.apply(load_airframe(sc.airframe))
    plant = Plant(sc.plant, params.pack([true]), schedule(sc.disturbances), sc.plant_step_s,
                  sc.ground_contact, sc.propulsion_faults)
    x = plant.initial_state(np.asarray(cfg.start_position), np.asarray(cfg.start_velocity),
                            cfg.start_yaw_rad, cfg.start_hovering)
    return plant, x, SensorSuite(sc.sensing, plant, sc.control_rate_hz)


def readings(sc: SimScenario, plant: Plant, sensors: SensorSuite, t: float, x: np.ndarray
             ) -> tuple[Odometry, list[PoseStamped], list[Imu]]:
    """The ground truth, the mocap poses and the IMU samples of one step at t."""
    position, quaternion = true_pose(plant, x)
    gyro, accel = true_imu(plant, x, t)
    stamp = wire.to_time(t)
    truth = wire.encode_odometry(stamp, position[0], quaternion[0], x[0, 3:6], gyro[0])
    due = sensors.step(t, x)
    if sc.sensing.mode == 'ideal':  # true values, at the sensors' rates
        return truth, [wire.encode_pose(stamp, position[0], quaternion[0])] if due.mocap else [], \
            [wire.encode_imu(stamp, gyro[0], accel[0])] if due.imu else []
    return truth, [wire.encode_pose(f.stamp, f.position[0], f.quaternion[0])
                   for f in due.mocap if f.valid[0]], \
        [wire.encode_imu(s.t, s.gyro[0], s.accel[0]) for s in due.imu]


def rehearse(sc: SimScenario, steps: int = 3) -> None:
    """A few steps of a throwaway plant and sensors built as a flight builds them, so that every
    kernel the flight calls is loaded from numba's cache (or compiled) now, not mid-flight."""
    plant, x, sensors = build(sc, SimParams(scenario=''))
    voltage = x[:, ROTOR:ROTOR + 4] / plant.params[0, params.KV]
    period = 1.0 / sc.control_rate_hz
    for k in range(steps):
        readings(sc, plant, sensors, k * period, x)
        plant.advance(x, voltage, k * period, sc.substeps)


class SimNode(SuiteNode):
    """Thin wrapper: parameters, topics and timing around the plant and sensor models."""

    def __init__(self) -> None:
        super().__init__('quad_sim')
        self.cfg: SimParams = declare(self, SimParams, self._reconfigure)
        self.scenario: SimScenario = load_sections(SimScenario, self.cfg.scenario)
        rehearse(self.scenario)
        self.plant, self.x, self.sensors = build(self.scenario, self.cfg)
        self.voltage = self.x[:, ROTOR:ROTOR + 4] / self.plant.params[0, params.KV]
        self.period = 1.0 / self.scenario.control_rate_hz
        self.k, self.bad_commands = 0, 0
        self._started = False
        self._held_imu: list = []
        self._echo_ns: int | None = None
        self._sent_wall = self._first_wall = time.monotonic()
        self._start_wall: float | None = None
        self._interfaces()
        if self.cfg.lockstep:
            self.create_timer(0.01, self._watchdog)
        else:
            self.create_timer(self.period, self._realtime_tick)
        self._loaded_wall = time.monotonic()

    def _interfaces(self) -> None:
        sensors = wire.SENSOR_QOS['reliable' if self.cfg.lockstep else 'sensor_data']
        self.pub_clock = wire.advertise(self, wire.CLOCK)
        self.pub_truth = wire.advertise(self, wire.TRUTH)
        self.pub_imu = wire.advertise(self, wire.IMU, sensors)
        if self.cfg.mocap_udp_port:
            self.pub_mocap = ViconEmitter(self.cfg.mocap_udp_port, self.cfg.mocap_udp_body,
                                          self.period)
        else:
            self.pub_mocap = wire.advertise(self, wire.SIM_MOCAP, sensors)
        self._commands = wire.subscribe(self, wire.MOTOR, self._on_command)
        wire.subscribe(self, wire.DISTURBANCE, self._on_impulse)
        if self.cfg.lockstep and self.cfg.mocap_echo_topic:
            wire.subscribe(self, wire.MOCAP, self._on_echo, sensors,
                           name=self.cfg.mocap_echo_topic)

    @property
    def t(self) -> float:
        return self.k * self.period

    # --- one step ---------------------------------------------------------------------------

    def _publish_step(self) -> None:
        truth, mocap, imu = readings(self.scenario, self.plant, self.sensors, self.t, self.x)
        self.pub_truth.publish(truth)
        if self.k % self.cfg.clock_every == 0:
            self.pub_clock.publish(wire.encode_clock(self.t))
        for msg in mocap:
            self.pub_mocap.publish(msg)
        self._started, self._sent_wall = True, time.monotonic()
        if self.cfg.lockstep and self.cfg.mocap_echo_topic and mocap:
            self._held_imu = imu
            self._echo_ns = wire.stamp_ns(mocap[-1].header.stamp)
        else:
            self._release(imu)

    def _release(self, imu: list) -> None:
        for msg in imu:
            self.pub_imu.publish(msg)
        self._held_imu, self._echo_ns = [], None

    def _advance(self) -> bool:
        """Integrate one step; False once the flight is over."""
        self.plant.advance(self.x, self.voltage, self.t, self.scenario.substeps)
        self.k += 1
        tenth = int(10 * self.t / self.scenario.duration_s)
        if tenth > int(10 * (self.t - self.period) / self.scenario.duration_s):
            self.get_logger().info(f'progress: {10 * tenth} % (t = {self.t:.1f} s)')
        if self.k == 1:
            self._first_wall = time.monotonic()
        if self.t >= self.scenario.duration_s - 1e-9:
            wall = time.monotonic() - self._first_wall
            self.get_logger().info(f'done: {self.t:.3f} s simulated in {wall:.3f} s '
                                   f'(realtime_factor: {self.t / max(wall, 1e-9):.3f})')
            self.finish(0)
        return self.exit_code is None

    def _realtime_tick(self) -> None:
        """Real time: once the suite is ready, the steps the wall clock says are due."""
        if self.exit_code is not None:
            return
        now = time.monotonic()
        if self._start_wall is None:
            if not self._ready():
                return self._check_start(now)
            self._start_wall = now
        due = int((now - self._start_wall) / self.period) + 1 - self.k
        if due > MAX_CATCH_UP:  # too far behind: give the lost time up rather than sprint
            self._start_wall += (due - MAX_CATCH_UP) * self.period
            due = MAX_CATCH_UP
        for _ in range(due):
            self._publish_step()
            if not self._advance():
                return

    def _ready(self) -> bool:
        """The suite is ready, and a controller's commands reach this node."""
        return self.readiness.ready and self._commands.get_publisher_count() > 0

    def _check_start(self, now: float) -> None:
        if now - self._loaded_wall > self.cfg.start_timeout_s:
            waiting = self.readiness.waiting_for()
            if not self._commands.get_publisher_count():
                waiting.append('a controller publishing motor commands')
            self.get_logger().error(
                f'not ready within start_timeout_s {self.cfg.start_timeout_s:g} s: waiting '
                f'for {", ".join(waiting)}')
            self.finish(NOT_READY)

    def _watchdog(self) -> None:
        """Lockstep: start once the suite is ready; give up past the timeout."""
        if self.exit_code is not None:
            return
        now = time.monotonic()
        if not self._started:
            if self._ready():
                return self._publish_step()
            return self._check_start(now)
        if now - self._sent_wall > self.cfg.lockstep_timeout_s:
            self.get_logger().error(f'controller lost: no motor command for t = {self.t:.3f} s '
                                    f'within {self.cfg.lockstep_timeout_s:g} s')
            self.finish(CONTROLLER_LOST)

    # --- inputs -----------------------------------------------------------------------------

    def _reconfigure(self, cfg: SimParams) -> None:
        self.cfg = cfg
        self.get_logger().info(f'parameters set: impulse_width_s {cfg.impulse_width_s:g} s, '
                               f'lockstep_timeout_s {cfg.lockstep_timeout_s:g} s')

    def _on_echo(self, msg: Any) -> None:
        if self._echo_ns is not None and wire.stamp_ns(msg.header.stamp) == self._echo_ns:
            self._release(self._held_imu)

    def destroy_node(self) -> None:
        if isinstance(self.pub_mocap, ViconEmitter):
            self.get_logger().info(f'udp: {self.pub_mocap.sent} mocap datagrams sent')
        super().destroy_node()

    def _on_command(self, msg: Any) -> None:
        try:
            _, voltage, _ = wire.decode_motor(msg)
        except wire.WireError as exc:
            return self._bad_command(f'malformed ({exc})')
        if not wire.finite(voltage):
            return self._bad_command('non-finite')
        self.voltage = voltage[None, :]
        if self.cfg.lockstep and wire.stamp_ns(msg.header.stamp) == \
                wire.stamp_ns(wire.to_time(self.t)) and self._advance():
            self._publish_step()

    def _bad_command(self, why: str) -> None:
        self.bad_commands += 1
        self.get_logger().warn(f'dropped a {why} motor command ({self.bad_commands} so far)',
                               throttle_duration_sec=1.0)

    def _on_impulse(self, msg: Any) -> None:
        """A half-sine impulse from now on, peaking at the message's force (world frame, N)."""
        try:
            _, force = wire.decode_disturbance(msg)
        except wire.WireError as exc:
            self.get_logger().warn(f'dropped a malformed disturbance ({exc})')
            return
        if not np.all(np.isfinite(force)):
            self.get_logger().warn('dropped a non-finite disturbance')
            return
        row = np.array([[PULSE, self.t, self.cfg.impulse_width_s, *force]])
        self.plant.disturbances = np.vstack([self.plant.disturbances, row])
        self.get_logger().info(f'impulse {force.tolist()} N, {self.cfg.impulse_width_s:g} s, '
                               f'at t = {self.t:.3f} s')


def main(args: list[str] | None = None) -> int:
    """Spin until the scenario's duration, a lost controller, or Ctrl-C."""
    return run(SimNode, 'quad_sim', args)


if __name__ == '__main__':
    sys.exit(main())
