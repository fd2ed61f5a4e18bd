"""Packing airframes into the per-vehicle parameter rows the numba kernels read."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from quad_core.airframe import Airframe

MASS, GRAVITY, IX, IY, IZ, KX, KY, KZ, KF, KV, TAU, VMAX = range(12)
#: The 4×4 mixer of eq. (2), row-major, starts here.
MIXER = 12
SIZE = MIXER + 16


def pack(airframes: Sequence[Airframe]) -> np.ndarray:
    """(N, SIZE) parameter rows, one per vehicle of the batch."""
    rows = np.empty((len(airframes), SIZE))
    for row, a in zip(rows, airframes):
        prop = a.propulsion
        row[:MIXER] = (a.mass_kg, a.gravity_m_s2, *a.inertia_kg_m2, *a.drag_n_s_m,
                       prop.thrust_coefficient, prop.kv_rad_s_per_v, prop.time_constant_s,
                       prop.voltage_max_v)
        row[MIXER:] = a.mixer.ravel()
    return rows
