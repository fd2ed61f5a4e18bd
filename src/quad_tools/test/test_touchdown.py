"""touchdown_speed_m_s: the true vertical speed at a flight's first ground contact."""

from __future__ import annotations

import numpy as np

from quad_tools.metrics import touchdown_speed_m_s


def test_the_speed_is_the_last_one_in_the_air_before_the_first_contact():
    z = np.array([0.0, 0.0, 0.5, 1.0, 0.4, 0.002, 0.0, 0.0, 0.3, 0.0])
    vz = np.array([0.0, 0.0, 1.0, 0.0, -0.5, -0.25, 0.0, 0.0, 0.2, 0.0])
    assert touchdown_speed_m_s(z, vz) == 0.25  # the first landing, not the second


def test_a_spin_up_hop_is_no_flight_and_a_nanometre_lift_after_contact_is_still_contact():
    # Micro-hops on the ground before takeoff; after touchdown the vehicle lifts by 4e-10 m.
    z = np.array([0.0, 1e-9, 0.0, 2e-6, 0.0, 0.5, 1e-4, 4e-10, 7e-10, 0.0])
    vz = np.array([0.0, 1e-6, 0.0, 1e-5, 0.0, -0.2, -0.21, 1e-6, -2e-6, 0.0])
    assert touchdown_speed_m_s(z, vz) == 0.21


def test_no_touchdown_is_none():
    assert touchdown_speed_m_s(np.zeros(5), np.zeros(5)) is None  # never left the ground
    assert touchdown_speed_m_s(np.full(5, 1.0), np.zeros(5)) is None  # never came down
    assert touchdown_speed_m_s(np.array([]), np.array([])) is None
