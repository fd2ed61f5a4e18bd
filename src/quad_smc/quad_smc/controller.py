"""SMC presets (``config/controllers/*.yaml``) and the controller behind the common interface."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quad_core import config
from quad_core.airframe import Airframe
from quad_core.config import spec
from quad_core.mixer import rotor_params
from quad_core.types import COMMAND, VehicleState
from quad_smc import smc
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


class KernelController:
    """A controller whose law is a numba kernel over a batch: parameters, per-vehicle memory
    and its COMMAND records, alone (:meth:`update`) or in the flight manager's kernel
    (:attr:`fused`). Subclasses name their kernels and memory record."""

    #: Per-vehicle memory record.
    MEMORY: np.dtype
    #: (serial, parallel) builds of the law alone and of the flight manager's step with it.
    CONTROL: tuple
    FLY: tuple
    #: One vehicle's flight-manager step and then the law (``fly_vehicle``), for a compiled
    #: loop over many steps (quad_tools.compiled_loop).
    VEHICLE: Callable

    def __init__(self, name: str, params: np.ndarray, rotors: np.ndarray) -> None:
        self.name = name
        #: The (1,) parameter record of the law.
        self.params = params
        #: The (1,) :data:`quad_core.mixer.ROTORS` record.
        self.rotors = rotors
        self.reset(1)

    def reset(self, n: int) -> None:
        """Clear the filters and integrals of n vehicles."""
        self.memory = np.zeros(n, self.MEMORY)
        #: The newest COMMAND records (valid until the next step).
        self.command = np.empty(n, COMMAND)
        parallel = int(n >= PARALLEL_FROM)
        self._control, self._fly = self.CONTROL[parallel], self.FLY[parallel]

    def restart(self, rows: np.ndarray) -> None:
        """Start the filters and integrals of these vehicles afresh at their next step."""
        self.memory['started'][rows] = False

    def update(self, t: float, state: VehicleState, ref: np.ndarray,
               active: np.ndarray) -> np.ndarray:
        """One control step at t, each vehicle on its own reference record; the records are
        this controller's, valid until its next step."""
        self._control(self.params, self.rotors, t, state.position, state.velocity, state.euler,
                      state.euler_rate, ref, active, self.memory, self.command)
        return self.command

    @property
    def fused(self) -> tuple:
        """This law in the flight manager's kernel (:data:`quad_smc.flight.Fused`), writing
        :attr:`command`; valid until the next :meth:`reset`."""
        return self._fly, (self.params, self.rotors, self.memory, self.command)


class SlidingModeController(KernelController):
    """The paper's SMC for a batch of vehicles sharing one nominal model."""

    MEMORY = smc.MEMORY
    CONTROL = (smc.control_serial, smc.control_parallel)
    FLY = (smc.fly_serial, smc.fly_parallel)
    VEHICLE = smc.fly_vehicle

    def __init__(self, name: str, params: np.ndarray, rotors: np.ndarray, check: dict) -> None:
        super().__init__(name, params, rotors)
        #: Per channel: configured β, its eq. (13) bound and whether it holds.
        self.gain_check = check


def pack_params(preset: SmcPreset, nominal: Airframe, beta: np.ndarray,
                max_step_s: float) -> np.ndarray:
    """The (1,) :data:`quad_smc.smc.PARAMS` record the kernels read."""
    p = np.zeros(1, smc.PARAMS)
    p['mass'], p['gravity'] = nominal.mass_kg, nominal.gravity_m_s2
    p['inertia'], p['drag'] = nominal.inertia_kg_m2, nominal.drag_n_s_m
    p['lam'], p['beta'] = preset.lambdas, beta
    p['shape'] = preset.law_shape or np.ones(6)
    p['law'] = LAWS[preset.reaching_law]
    p['filter_frequency'] = preset.command_filter.natural_frequency_rad_s
    p['filter_damping'] = preset.command_filter.damping
    p['tilt_max'] = preset.tilt_max_rad
    p['fz_min'] = preset.min_vertical_force * nominal.mass_kg * nominal.gravity_m_s2
    p['max_step'] = max_step_s
    return p


def build_smc(preset: SmcPreset, nominal: Airframe, uncertainty: Uncertainty,
              v_bar: np.ndarray, a_bar: np.ndarray, max_step_s: float,
              yaw_accel_bar: float = 0.0) -> SlidingModeController:
    """A controller for the nominal airframe, with β fixed or synthesized from eq. (13);
    steps longer than ``max_step_s`` are gaps (:func:`quad_core.jit.control_dt`)."""
    bound = switching_gain_bounds(nominal, np.asarray(preset.lambdas), uncertainty,
                                  preset.synthesis, v_bar, a_bar, yaw_accel_bar)
    beta = bound if preset.gains == 'synthesize' else np.asarray(preset.beta)
    check = gain_check(beta, bound)
    warn_low_gains(check, preset.name)
    return SlidingModeController(preset.name, pack_params(preset, nominal, beta, max_step_s),
                                 rotor_params(nominal.mixer, nominal.propulsion), check)
