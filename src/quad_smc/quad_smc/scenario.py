"""The controller's sections of a scenario: the preset, the mission and the estimator."""

from __future__ import annotations

from dataclasses import dataclass

from quad_core.config import spec
from quad_core.scenario import ScenarioBase
from quad_smc.estimator import EstimatorConfig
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
