"""The simulator's sections of a scenario: the true vehicle, the plant, forces and sensors."""

from __future__ import annotations

from dataclasses import dataclass

from quad_core.airframe import Airframe
from quad_core.config import spec
from quad_core.scenario import ScenarioBase
from quad_sim.disturbance import Disturbance
from quad_sim.plant import PropulsionFault
from quad_sim.sensors import Sensing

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


@dataclass(frozen=True, kw_only=True)
class SimScenario(ScenarioBase):
    """What the plant needs of a scenario."""

    #: Errata item 10: 'rigid_body' (default) or the paper's near-hover eq. (1).
    plant: str = spec('rigid_body', choices=('rigid_body', 'paper'))
    plant_step_s: float = spec(1e-3, low=1e-5, high=0.1, unit='s')
    #: Eq. (1) has no ground; the default plant rests on z = 0.
    ground_contact: bool = spec(True)
    disturbances: tuple[Disturbance, ...] = spec(())
    true_params: TrueParams = spec(TrueParams())
    #: Injected propulsion faults: a weak rotor, a sagging battery (``./quad faults``).
    propulsion_faults: tuple[PropulsionFault, ...] = spec(())
    #: What the controller sees: the true state ('ideal'), or the estimate from the IMU and
    #: mocap models ('realistic').
    sensing: Sensing = spec(Sensing())

    @property
    def substeps(self) -> int:
        """Plant steps per control period."""
        return round(1.0 / self.control_rate_hz / self.plant_step_s)
