"""SMC presets (``config/controllers/*.yaml``) and the controller behind the common interface."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quad_core import config
from quad_core.airframe import Airframe
from quad_core.config import spec
from quad_core.mixer import allocation_matrix
from quad_core.types import ControlCommand, ReferenceSample, VehicleState
from quad_smc import smc
from quad_smc.differentiator import command_filter
from quad_smc.gains import (
    SynthesisBounds,
    Uncertainty,
    gain_check,
    switching_gain_bounds,
    warn_low_gains,
)
from quad_smc.reaching import LAWS

#: Batches at least this large run on all cores.
PARALLEL_FROM = 64


@dataclass(frozen=True)
class CommandFilterConfig:
    """The second-order filter that yields θ̇_d, θ̈_d, φ̇_d, φ̈_d (errata item 8)."""

    natural_frequency_rad_s: float = spec(40.0, low=0.1, high=2000.0, unit='rad/s')
    damping: float = spec(1.0, low=0.1, high=5.0)


@dataclass(frozen=True)
class SmcPreset:
    """One controller preset: λ of eq. (7), β of eq. (11) and the reaching law."""

    name: str = spec()
    #: λ1 … λ6 of eq. (7), for (x, y, z, θ, φ, ψ).
    lambdas: tuple[float, ...] = spec(low=0.0, low_open=True, high=1000.0, length=6,
                                      unit='1/s')
    #: 'fixed' uses ``beta``; 'synthesize' computes β from eq. (13) (errata item 5).
    gains: str = spec('fixed', choices=('fixed', 'synthesize'))
    #: β per channel: N for x, y, z; N·m for θ, φ, ψ.
    beta: tuple[float, ...] | None = spec(None, low=0.0, high=1e4, length=6)
    synthesis: SynthesisBounds = spec(SynthesisBounds())
    reaching_law: str = spec('sign', choices=tuple(LAWS))
    #: Per channel: boundary layer Φ (sat, tanh), k (proportional) or α (super_twisting).
    law_shape: tuple[float, ...] | None = spec(None, low=0.0, low_open=True, high=1e4,
                                               length=6)
    command_filter: CommandFilterConfig = spec(CommandFilterConfig())
    tilt_max_rad: float = spec(0.6, low=0.01, high=1.4, unit='rad')
    #: Floor on Fz in eq. (4), as a fraction of the nominal weight m̂ g.
    min_vertical_force: float = spec(0.1, low=0.01, high=1.0)

    def __post_init__(self) -> None:
        if self.gains == 'fixed' and self.beta is None:
            raise ValueError("beta: required when gains is 'fixed' (a list of 6 values >= 0)")
        if self.reaching_law != 'sign' and self.law_shape is None:
            raise ValueError(f'law_shape: required for reaching_law {self.reaching_law} '
                             '(a list of 6 values > 0)')


def load_preset(name_or_path: str | Path) -> SmcPreset:
    """Load ``config/controllers/<name>.yaml`` or a path."""
    return config.load(SmcPreset, config.resolve(str(name_or_path), 'controllers'))


class SlidingModeController:
    """The paper's SMC for a batch of vehicles sharing one nominal model and one reference."""

    def __init__(self, name: str, row: np.ndarray, check: dict) -> None:
        self.name = name
        self.row = row
        #: Per channel: configured β, its eq. (13) bound and whether it holds.
        self.gain_check = check
        self.reset(1)

    def reset(self, n: int) -> None:
        """Clear the command filters and super-twisting integrals for n vehicles."""
        self._filter = np.zeros((n, smc.FILTER_STATE))
        self._integral = np.zeros((n, 6))
        self._run = smc.control_parallel if n >= PARALLEL_FROM else smc.control_serial

    def update(self, t: float, state: VehicleState, ref: ReferenceSample) -> ControlCommand:
        """One control period: the reference is shared by every vehicle of the batch."""
        out = np.empty((state.position.shape[0], 21))
        self._run(self.row, state.position, state.velocity, state.euler, state.euler_rate,
                  ref.position, ref.velocity, ref.acceleration, float(ref.yaw),
                  float(ref.yaw_rate), float(ref.yaw_acceleration), self._filter,
                  self._integral, out)
        return ControlCommand(out[:, :4], out[:, 4:8], out[:, 8:12], out[:, 12:15],
                              out[:, 15:21])


def pack_row(preset: SmcPreset, nominal: Airframe, beta: np.ndarray,
             control_rate_hz: float) -> np.ndarray:
    """The flat parameter row the kernels of :mod:`quad_smc.smc` read."""
    dt = 1.0 / control_rate_hz
    f = preset.command_filter
    wn = f.natural_frequency_rad_s
    prop = nominal.propulsion
    row = np.zeros(smc.SIZE)
    row[:smc.LAMBDA] = (nominal.mass_kg, nominal.gravity_m_s2, *nominal.inertia_kg_m2,
                        *nominal.drag_n_s_m)
    row[smc.LAMBDA:smc.BETA] = preset.lambdas
    row[smc.BETA:smc.SHAPE] = beta
    row[smc.SHAPE:smc.LAW] = preset.law_shape or np.ones(6)
    row[smc.LAW] = LAWS[preset.reaching_law]
    row[smc.FILTER:smc.FILTER + 6] = command_filter(wn, f.damping, dt).ravel()
    row[smc.FILTER + 6:smc.FILTER + 8] = wn**2, 2.0 * f.damping * wn
    row[smc.TILT_MAX] = preset.tilt_max_rad
    row[smc.FZ_MIN] = preset.min_vertical_force * nominal.mass_kg * nominal.gravity_m_s2
    row[smc.KF:smc.DT] = prop.thrust_coefficient, prop.kv_rad_s_per_v, prop.voltage_max_v
    row[smc.DT] = dt
    row[smc.ALLOC:] = allocation_matrix(nominal.mixer).ravel()
    return row


def build_smc(preset: SmcPreset, nominal: Airframe, uncertainty: Uncertainty,
              v_bar: np.ndarray, a_bar: np.ndarray, control_rate_hz: float,
              yaw_accel_bar: float = 0.0) -> SlidingModeController:
    """A controller for the nominal airframe, with β fixed or synthesized from eq. (13)."""
    bound = switching_gain_bounds(nominal, np.asarray(preset.lambdas), uncertainty,
                                  preset.synthesis, v_bar, a_bar, yaw_accel_bar)
    beta = bound if preset.gains == 'synthesize' else np.asarray(preset.beta)
    check = gain_check(beta, bound)
    warn_low_gains(check, preset.name)
    return SlidingModeController(preset.name, pack_row(preset, nominal, beta, control_rate_hz),
                                 check)

