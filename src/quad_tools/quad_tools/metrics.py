"""Tracking metrics accumulated step by step, so a batch's memory does not grow with its length,
and the control-effort metrics of a recorded flight (``./quad compare``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from quad_core.rotation import wrap_angle


@njit(cache=True)
def accumulate(i: int, pos: np.ndarray, ref_pos: np.ndarray, yaw: float, ref_yaw: float,
               settled: bool, limit: float, sum_sq: np.ndarray, max_error: np.ndarray,
               max_yaw_error: np.ndarray, diverged: np.ndarray) -> None:
    """Fold one step of vehicle i into its sums: position (3,) and yaw against its reference."""
    err = math.sqrt((pos[0] - ref_pos[0]) ** 2 + (pos[1] - ref_pos[1]) ** 2
                    + (pos[2] - ref_pos[2]) ** 2)
    sum_sq[i] += err * err
    if not err <= limit:  # NaN counts as diverged
        diverged[i] = True
    if settled:
        max_error[i] = max(max_error[i], err if math.isfinite(err) else math.inf)
        yaw_err = abs(wrap_angle(yaw - ref_yaw))
        max_yaw_error[i] = max(max_yaw_error[i], yaw_err if math.isfinite(yaw_err) else math.inf)


@njit(cache=True)
def _accumulate(pos: np.ndarray, ref_pos: np.ndarray, yaw: np.ndarray, ref_yaw: np.ndarray,
                settled: bool, limit: float, sum_sq: np.ndarray, max_error: np.ndarray,
                max_yaw_error: np.ndarray, diverged: np.ndarray) -> None:
    for i in range(pos.shape[0]):
        accumulate(i, pos[i], ref_pos[i], yaw[i], ref_yaw[i], settled, limit, sum_sq,
                   max_error, max_yaw_error, diverged)


@dataclass
class BatchMetrics:
    """Per-vehicle RMSE, maximum errors after settle, and divergence."""

    n: int
    settle_s: float
    divergence_m: float
    sum_sq: np.ndarray = field(init=False)
    max_error: np.ndarray = field(init=False)
    max_yaw_error: np.ndarray = field(init=False)
    diverged: np.ndarray = field(init=False)
    steps: int = 0

    def __post_init__(self) -> None:
        self.sum_sq = np.zeros(self.n)
        self.max_error = np.zeros(self.n)
        self.max_yaw_error = np.zeros(self.n)
        self.diverged = np.zeros(self.n, dtype=bool)

    def update(self, t: float, position: np.ndarray, ref_position: np.ndarray,
               yaw: np.ndarray, ref_yaw: np.ndarray) -> None:
        """Fold in one step: positions (N, 3) and yaws (N,) against each vehicle's reference,
        (N, 3) and (N,)."""
        self.steps += 1
        _accumulate(position, ref_position, yaw, ref_yaw, t >= self.settle_s,
                    self.divergence_m, self.sum_sq, self.max_error, self.max_yaw_error,
                    self.diverged)

    @property
    def rmse(self) -> np.ndarray:
        """3D position RMSE over the whole run, m."""
        return np.sqrt(self.sum_sq / max(self.steps, 1))


def total_variation_v_per_s(voltage: np.ndarray, duration_s: float) -> float:
    """Chattering index: Σ_k Σ_i |V_i[k+1] − V_i[k]| over the four motor voltages (T, 4),
    per second of flight, V/s. A smooth law scores near the voltage swings the manoeuvre needs;
    a chattering one adds up every switch."""
    return float(np.abs(np.diff(voltage, axis=0)).sum() / duration_s)


def saturation_s(voltage: np.ndarray, voltage_max_v: float, period_s: float) -> float:
    """Seconds during which any motor was commanded at 0 V or at ``voltage_max_v``."""
    at_limit = (voltage <= 0.0) | (voltage >= voltage_max_v * (1.0 - 1e-9))
    return float(at_limit.any(axis=1).sum() * period_s)


def rmse_per_segment(error: np.ndarray, segment: np.ndarray, count: int) -> np.ndarray:
    """3D RMSE (count,) of the samples in each segment index; NaN for a segment never flown."""
    out = np.full(count, np.nan)
    for i in range(count):
        picked = error[segment == i]
        if len(picked):
            out[i] = math.sqrt(float(np.mean(picked ** 2)))
    return out


#: A vehicle higher than this has left the ground (a spin-up's micro-hop has not), m.
AIRBORNE_M = 0.01
#: ... and this close to z = 0 is on it (it may lift off by nanometres in the steps after the
#: plant's ground stopped it between two recorded ones), m.
ON_GROUND_M = 1e-6


def touchdown_speed_m_s(z: np.ndarray, vz: np.ndarray) -> float | None:
    """The true vertical speed at a flight's first ground contact, m/s, from the plant's truth:
    (T,) heights z (m) and vertical velocities vz (m/s) at the recorded steps. Contact is the
    first sample within :data:`ON_GROUND_M` of z = 0 once the vehicle has been above
    :data:`AIRBORNE_M` (the plant's ground stops a vehicle at 0), and its speed is |vz| at
    the sample before, the last one in the air, within one recorded step of the contact. None
    if the flight never comes down from the air (it stays up, or never leaves the ground)."""
    airborne = np.flatnonzero(z > AIRBORNE_M)
    if not len(airborne):
        return None
    down = np.flatnonzero(z[airborne[0]:] <= ON_GROUND_M)
    if not len(down):
        return None
    return float(abs(vz[airborne[0] + down[0] - 1]))
