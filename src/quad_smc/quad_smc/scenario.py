"""The controller's sections of a scenario: the preset, the mission, the estimator, the control
loop's timing and the flight plan."""

from __future__ import annotations

from dataclasses import dataclass

from quad_core.config import spec
from quad_core.scenario import ScenarioBase
from quad_smc.estimator import EstimatorConfig
from quad_smc.flight import FlightConfig, FlightPlan
from quad_smc.gains import Uncertainty
from quad_smc.trajectory import TrajectoryConfig


@dataclass(frozen=True, kw_only=True)
class SmcScenario(ScenarioBase):
    """What the onboard controller needs of a scenario."""

    controller: str = spec()
    trajectory: TrajectoryConfig = spec()
    #: The ranges Monte Carlo samples draw from, and gain synthesis covers.
    uncertainty: Uncertainty = spec(Uncertainty())
    #: The onboard state estimator, with realistic sensing.
    estimator: EstimatorConfig = spec(EstimatorConfig())
    #: A longer step between two control calls is a gap: the controllers' integrators advance
    #: this much at most and their command and derivative filters restart.
    max_control_step_s: float = spec(0.05, low=1e-4, high=1.0, unit='s')
    #: The flight state at start and the operator's commands (simulation).
    flight_plan: FlightPlan = spec(FlightPlan())
    #: Takeoff, landing, land detector and failsafe settings (``smc_node``'s ``flight.*``).
    flight: FlightConfig = spec(FlightConfig())
