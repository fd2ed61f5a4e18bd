"""Airframe parameters: the nominal vehicle model shared by the plant and the controller."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quad_core import config
from quad_core.config import spec
from quad_core.mixer import allocation_matrix, mixer_matrix, plus_layout


@dataclass(frozen=True)
class RotorMount:
    """One rotor's place in the body FLU frame and its spin seen from above."""

    x_m: float = spec(low=-10.0, high=10.0, unit='m')
    y_m: float = spec(low=-10.0, high=10.0, unit='m')
    spin: str = spec(choices=('ccw', 'cw'))


@dataclass(frozen=True)
class Propulsion:
    """Motor and propeller group: ω = KV·V with a first-order lag, lift f = k_f ω²."""

    thrust_coefficient: float = spec(low=0.0, low_open=True, high=1.0, unit='N/(rad/s)^2')
    kv_rad_s_per_v: float = spec(low=0.0, low_open=True, high=10000.0, unit='rad/s/V')
    time_constant_s: float = spec(low=1e-4, high=1.0, unit='s')
    voltage_max_v: float = spec(11.1, low=0.0, low_open=True, high=100.0, unit='V')

    @property
    def max_lift_n(self) -> float:
        """Per-rotor lift at the voltage limit."""
        return self.thrust_coefficient * (self.kv_rad_s_per_v * self.voltage_max_v) ** 2


@dataclass(frozen=True)
class Airframe:
    """Model parameters of eq. (1)–(2), in SI units (errata item 4)."""

    name: str = spec()
    mass_kg: float = spec(low=0.0, low_open=True, high=1000.0, unit='kg')
    inertia_kg_m2: tuple[float, ...] = spec(low=0.0, low_open=True, high=1000.0, length=3,
                                            unit='kg·m² (Ix, Iy, Iz)')
    drag_n_s_m: tuple[float, ...] = spec(low=0.0, high=100.0, length=3,
                                         unit='N·s/m (kx, ky, kz)')
    arm_m: float = spec(low=0.0, low_open=True, high=10.0, unit='m')
    torque_coefficient_m: float = spec(low=0.0, low_open=True, high=1.0, unit='m')
    propulsion: Propulsion = spec()
    gravity_m_s2: float = spec(9.80665, low=0.0, high=100.0, unit='m/s²')
    #: Optional rotor layout; the paper's "+" frame of errata item 1 when omitted.
    rotors: tuple[RotorMount, ...] | None = spec(None, length=4)

    def __post_init__(self) -> None:
        try:
            allocation_matrix(self.mixer)
        except ValueError as exc:
            raise ValueError(f'rotors: {exc}; it needs rotors spinning both ways and placed '
                             'about both body axes') from exc
        hover = self.mass_kg * self.gravity_m_s2 / 4
        if self.propulsion.max_lift_n <= hover:
            raise ValueError(
                f'propulsion: the lift at {self.propulsion.voltage_max_v:g} V is '
                f'{self.propulsion.max_lift_n:.3g} N per rotor, must exceed the hover lift '
                f'{hover:.3g} N')

    @property
    def layout(self) -> tuple[np.ndarray, np.ndarray]:
        """Rotor positions (4, 2) in m and spins (4,), −1 counter-clockwise."""
        if self.rotors is None:
            return plus_layout(self.arm_m)
        positions = np.array([[r.x_m, r.y_m] for r in self.rotors])
        return positions, np.array([-1.0 if r.spin == 'ccw' else 1.0 for r in self.rotors])

    @property
    def mixer(self) -> np.ndarray:
        """Eq. (2), corrected (errata item 1)."""
        return mixer_matrix(*self.layout, self.torque_coefficient_m)

    def scaled(self, mass: float = 1.0, inertia: float = 1.0, drag: float = 1.0,
               c_tau: float = 1.0, thrust_coefficient: float = 1.0, kv: float = 1.0,
               motor_time_constant: float = 1.0) -> Airframe:
        """This airframe with its uncertain parameters multiplied by the given factors."""
        prop = self.propulsion
        return dataclasses.replace(
            self, mass_kg=self.mass_kg * mass,
            inertia_kg_m2=tuple(i * inertia for i in self.inertia_kg_m2),
            drag_n_s_m=tuple(k * drag for k in self.drag_n_s_m),
            torque_coefficient_m=self.torque_coefficient_m * c_tau,
            propulsion=dataclasses.replace(
                prop, thrust_coefficient=prop.thrust_coefficient * thrust_coefficient,
                kv_rad_s_per_v=prop.kv_rad_s_per_v * kv,
                time_constant_s=prop.time_constant_s * motor_time_constant))


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Load ``config/airframes/<name>.yaml`` or a path."""
    return config.load(Airframe, config.resolve(str(name_or_path), 'airframes'))
