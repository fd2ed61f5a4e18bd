"""Tracking metrics accumulated step by step, so a batch's memory does not grow with its length."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from quad_core.rotation import wrap_angle


@njit(cache=True)
def _accumulate(pos: np.ndarray, ref_pos: np.ndarray, yaw: np.ndarray, ref_yaw: float,
                settled: bool, limit: float, sum_sq: np.ndarray, max_error: np.ndarray,
                max_yaw_error: np.ndarray, diverged: np.ndarray) -> None:
    for i in range(pos.shape[0]):
        err = math.sqrt((pos[i, 0] - ref_pos[0]) ** 2 + (pos[i, 1] - ref_pos[1]) ** 2
                        + (pos[i, 2] - ref_pos[2]) ** 2)
        sum_sq[i] += err * err
        if not err <= limit:  # NaN counts as diverged
            diverged[i] = True
        if settled:
            max_error[i] = max(max_error[i], err if math.isfinite(err) else math.inf)
            yaw_err = abs(wrap_angle(yaw[i] - ref_yaw))
            max_yaw_error[i] = max(max_yaw_error[i],
                                   yaw_err if math.isfinite(yaw_err) else math.inf)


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
               yaw: np.ndarray, ref_yaw: float) -> None:
        """Fold in one step: positions (N, 3) and yaws (N,) against the reference."""
        self.steps += 1
        _accumulate(position, ref_position, yaw, ref_yaw, t >= self.settle_s,
                    self.divergence_m, self.sum_sq, self.max_error, self.max_yaw_error,
                    self.diverged)

    @property
    def rmse(self) -> np.ndarray:
        """3D position RMSE over the whole run, m."""
        return np.sqrt(self.sum_sq / max(self.steps, 1))
