"""Baseline: the geometric SE(3) controller of Lee et al., as RotorPy implements it
(``rotorpy.controllers.quadrotor_control.SE3Control``, ``type: se3`` in ``config/controllers/``).

RotorPy is an optional dependency (``pip install rotorpy==3.0.0``), imported only when an SE(3)
controller is built. The adapter does not re-implement the law: it builds RotorPy's state and
flat-output dicts from our typed values, calls its ``update`` one vehicle at a time, and maps its
collective thrust and body moment onto our wrench (F, τ1 about y, τ2 about x, τ3), which goes
through the inverse of eq. (2) and the voltage limiter like every other controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from quad_core.airframe import Airframe
from quad_core.config import spec
from quad_core.mixer import allocation, limiter, rotor_params
from quad_core.rotation import body_rates_from_euler, euler_from_quat, quat_from_euler
from quad_core.types import COMMAND, VehicleState, records

#: SE3Control's gravity, hard-coded in RotorPy, m/s².
ROTORPY_GRAVITY = 9.81


@dataclass(frozen=True)
class Se3Config:
    """SE3Control's gains; the defaults are RotorPy 3.0.0's."""

    name: str = spec()
    #: k_x per world axis (RotorPy's ``kp_pos``), 1/s².
    position_p: tuple[float, ...] = spec((6.5, 6.5, 15.0), low=0.0, high=1e4, length=3,
                                         unit='1/s²')
    #: k_v per world axis (``kd_pos``), 1/s.
    position_d: tuple[float, ...] = spec((4.0, 4.0, 9.0), low=0.0, high=1e4, length=3,
                                         unit='1/s')
    #: k_R (``kp_att``), 1/s².
    attitude_p: float = spec(310.0, low=0.0, high=1e5, unit='1/s²')
    #: k_Ω (``kd_att``), 1/s.
    attitude_d: float = spec(57.0, low=0.0, high=1e4, unit='1/s')


def import_se3() -> type:
    """RotorPy's SE3Control class, or a ValueError saying how to install it."""
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
    except ImportError as exc:
        raise ValueError(f'controller type se3 needs RotorPy, which is not installed ({exc}); '
                         'install the optional extra with `pip install rotorpy==3.0.0`') from exc
    return SE3Control


def rotorpy_params(nominal: Airframe, cfg: Se3Config) -> dict[str, Any]:
    """RotorPy's ``quad_params`` for our airframe: our rotor layout and spins, k_m = c_τ k_f
    (so RotorPy's allocation is our eq. (2)), no aerodynamic extras, and the attitude gains."""
    prop = nominal.propulsion
    positions, spins = nominal.layout
    ix, iy, iz = nominal.inertia_kg_m2
    return {
        'mass': nominal.mass_kg, 'Ixx': ix, 'Iyy': iy, 'Izz': iz,
        'Ixy': 0.0, 'Ixz': 0.0, 'Iyz': 0.0, 'c_Dx': 0.0, 'c_Dy': 0.0, 'c_Dz': 0.0,
        'num_rotors': 4,
        'rotor_pos': {f'r{i + 1}': np.array([x, y, 0.0]) for i, (x, y) in enumerate(positions)},
        'rotor_directions': np.asarray(spins, dtype=float),
        'rotor_speed_min': 0.0, 'rotor_speed_max': prop.kv_rad_s_per_v * prop.voltage_max_v,
        'k_eta': prop.thrust_coefficient,
        'k_m': nominal.torque_coefficient_m * prop.thrust_coefficient,
        'k_d': 0.0, 'k_z': 0.0, 'k_flap': 0.0, 'tau_m': prop.time_constant_s,
        'kp_att': cfg.attitude_p, 'kd_att': cfg.attitude_d,
    }


def rotorpy_state(state: VehicleState, i: int) -> dict[str, np.ndarray]:
    """Vehicle i as SE3Control's state dict: quaternion [x, y, z, w], body rates."""
    roll, pitch, yaw = state.euler[i]
    w, x, y, z = quat_from_euler(roll, pitch, yaw)
    rates = body_rates_from_euler(roll, pitch, *state.euler_rate[i])
    return {'x': state.position[i], 'v': state.velocity[i], 'q': np.array([x, y, z, w]),
            'w': np.array(rates)}


def rotorpy_flat(ref: np.ndarray) -> dict[str, Any]:
    """One REFERENCE record as SE3Control's flat outputs (jerk and snap zero: it does not use
    them)."""
    zero = np.zeros(3)
    return {'x': ref['position'], 'x_dot': ref['velocity'], 'x_ddot': ref['acceleration'],
            'x_dddot': zero, 'x_ddddot': zero, 'yaw': float(ref['yaw']),
            'yaw_dot': float(ref['yaw_rate']), 'yaw_ddot': float(ref['yaw_acceleration'])}


class Se3Adapter:
    """RotorPy's SE3Control behind our controller interface, one vehicle at a time.

    SE3Control keeps no state between calls, so it needs no time step: every call is exact
    whatever time passed since the previous one."""

    def __init__(self, name: str, law: Any, nominal: Airframe) -> None:
        self.name = name
        #: The real ``SE3Control`` instance (stateless between steps).
        self.law = law
        self._rotors = rotor_params(nominal.mixer, nominal.propulsion)[0]
        self._mass = nominal.mass_kg
        self.reset(1)

    def reset(self, n: int) -> None:
        """SE3Control keeps no state; only the batch size matters."""
        self._n = n

    def restart(self, rows: np.ndarray) -> None:
        """Nothing to restart: SE3Control keeps no state."""

    def update(self, t: float, state: VehicleState, ref: np.ndarray,
               active: np.ndarray) -> np.ndarray:
        """One control step; a vehicle with a non-finite state, or not active, gets 0 V."""
        out = records(COMMAND, self._n)
        out['voltage'] = out['rotor_speed'] = 0.0
        for i in range(self._n):
            s = rotorpy_state(state, i)
            if active[i] and all(np.isfinite(v).all() for v in s.values()):
                self._vehicle(t, s, rotorpy_flat(ref[i]), out[i])
        return out

    def _vehicle(self, t: float, state: dict, flat: dict, out: np.ndarray) -> None:
        """SE3Control's stages into one COMMAND record: the force F_des = m ẍ_cmd, its thrust
        and attitude, its body-rate command and moment, then our allocation and limiter."""
        cmd = self.law.update(t, state, flat)
        moment = cmd['cmd_moment']
        out['force'] = self._mass * cmd['cmd_acc']
        out['thrust'] = cmd['cmd_thrust']
        qx, qy, qz, qw = cmd['cmd_q']
        out['attitude_setpoint'] = euler_from_quat(qw, qx, qy, qz)
        out['body_rate'] = cmd['cmd_w']
        out['torque'] = moment[1], moment[0], moment[2]  # (τ1 about y, τ2 about x, τ3)
        rotors = allocation(self._rotors, float(out['thrust']), tuple(out['torque']))
        motors = limiter(self._rotors, rotors.rotor_speed)
        out['lift'], out['voltage'], out['rotor_speed'] = (rotors.lift, motors.voltage,
                                                           motors.rotor_speed)


def build_se3(cfg: Se3Config, nominal: Airframe) -> Se3Adapter:
    """RotorPy's SE3Control for the nominal airframe, with the configured gains."""
    if abs(nominal.gravity_m_s2 - ROTORPY_GRAVITY) > 1e-6:
        raise ValueError(f'controller type se3: RotorPy assumes g = {ROTORPY_GRAVITY} m/s², '
                         f'the airframe {nominal.name} has {nominal.gravity_m_s2:g}')
    law = import_se3()(rotorpy_params(nominal, cfg))
    # RotorPy takes only the attitude gains as parameters; the position gains are attributes.
    law.kp_pos = np.asarray(cfg.position_p, dtype=float)
    law.kd_pos = np.asarray(cfg.position_d, dtype=float)
    law.kp_vel = 0.1 * law.kp_pos  # as its constructor derives it (unused by cmd_motor_speeds)
    return Se3Adapter(cfg.name, law, nominal)
