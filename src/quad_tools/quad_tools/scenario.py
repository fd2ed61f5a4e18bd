"""Scenarios (``config/scenarios/*.yaml``): airframe, plant, controller, trajectory, forces."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from quad_core import config
from quad_core.airframe import Airframe
from quad_core.config import spec
from quad_sim.disturbance import Disturbance
from quad_sim.sensors import Sensing
from quad_smc.estimator import EstimatorConfig
from quad_smc.gains import Uncertainty
from quad_smc.trajectory import TrajectoryConfig

_FACTOR = {'low': 0.1, 'high': 10.0}


@dataclass(frozen=True)
class TrueParams:
    """The plant's true parameters, as factors of the nominal airframe's."""

    mass: float = spec(1.0, **_FACTOR)
    inertia: float = spec(1.0, **_FACTOR)
    drag: float = spec(1.0, **_FACTOR)
    c_tau: float = spec(1.0, **_FACTOR)

    def apply(self, nominal: Airframe) -> Airframe:
        """The true airframe."""
        return nominal.scaled(self.mass, self.inertia, self.drag, self.c_tau)


@dataclass(frozen=True)
class Scenario:
    """One experiment: everything ``./quad sim`` needs."""

    airframe: str = spec()
    controller: str = spec()
    trajectory: TrajectoryConfig = spec()
    duration_s: float = spec(low=0.0, low_open=True, high=1e5, unit='s')
    #: Errata item 10: 'rigid_body' (default) or the paper's near-hover eq. (1).
    plant: str = spec('rigid_body', choices=('rigid_body', 'paper'))
    plant_step_s: float = spec(1e-3, low=1e-5, high=0.1, unit='s')
    control_rate_hz: float = spec(500.0, low=1.0, high=10000.0, unit='Hz')
    #: max_error_m and yaw_max_error_rad count from here on.
    settle_s: float = spec(0.0, low=0.0, unit='s')
    #: Start hovering on the reference at t = 0; otherwise at rest at start_position.
    start_on_reference: bool = spec(True)
    start_position: tuple[float, ...] = spec((0.0, 0.0, 0.0), low=-1e4, high=1e4, length=3,
                                             unit='m')
    #: Eq. (1) has no ground; the default plant rests on z = 0.
    ground_contact: bool = spec(True)
    disturbances: tuple[Disturbance, ...] = spec(())
    #: The ranges Monte Carlo samples draw from, and gain synthesis covers.
    uncertainty: Uncertainty = spec(Uncertainty())
    true_params: TrueParams = spec(TrueParams())
    #: What the controller sees: the true state ('ideal'), or the estimate from the IMU and
    #: mocap models ('realistic').
    sensing: Sensing = spec(Sensing())
    #: The onboard state estimator, with realistic sensing.
    estimator: EstimatorConfig = spec(EstimatorConfig())
    #: A 3D error above this (or a non-finite state) counts as diverged.
    divergence_m: float = spec(1.0, low=0.0, low_open=True, unit='m')

    def __post_init__(self) -> None:
        substeps = round(1.0 / self.control_rate_hz / self.plant_step_s)
        if substeps < 1 or abs(substeps * self.plant_step_s * self.control_rate_hz - 1) > 1e-9:
            raise ValueError(f'plant_step_s: must divide the control period '
                             f'1/{self.control_rate_hz:g} Hz into whole steps, '
                             f'got {self.plant_step_s:g} s')
        if self.sensing.mode == 'realistic':
            self._check_sensing()
        if self.settle_s >= self.duration_s:
            raise ValueError(f'settle_s: must be below duration_s ({self.duration_s:g} s), '
                             f'got {self.settle_s:g}')

    def _check_sensing(self) -> None:
        for name, rate in (('imu', self.sensing.imu.rate_hz),
                           ('mocap', self.sensing.mocap.rate_hz)):
            if rate > self.control_rate_hz * (1 + 1e-9):
                raise ValueError(f'sensing.{name}.rate_hz: must be at most control_rate_hz '
                                 f'({self.control_rate_hz:g} Hz), got {rate:g}')
        window = self.estimator.history_length / self.sensing.imu.rate_hz
        if window <= self.sensing.mocap.latency_s:
            raise ValueError(f'estimator.history_length: {self.estimator.history_length} IMU '
                             f'samples ({window:g} s) must span the mocap latency '
                             f'{self.sensing.mocap.latency_s:g} s')

    @property
    def substeps(self) -> int:
        """Plant steps per control period."""
        return round(1.0 / self.control_rate_hz / self.plant_step_s)


def load_scenario(name_or_path: str | Path) -> tuple[Scenario, Path]:
    """Load ``config/scenarios/<name>.yaml`` or a path; returns the scenario and its file."""
    path = config.resolve(str(name_or_path), 'scenarios')
    return config.load(Scenario, path), path
