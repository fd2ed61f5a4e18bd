"""Dryden gusts: seeded, of the configured intensity and correlation, and summed by the plant's
force schedule with the impulses."""

from __future__ import annotations

import numpy as np
import pytest

from quad_sim.disturbance import DrydenGust, Impulse, dryden_velocity, force_at, schedule


def test_dryden_is_reproducible_from_its_seed():
    a, b = DrydenGust(duration_s=5.0, seed=4), DrydenGust(duration_s=5.0, seed=5)
    np.testing.assert_array_equal(dryden_velocity(a), dryden_velocity(a))
    assert not np.allclose(dryden_velocity(a), dryden_velocity(b))


def test_dryden_has_the_configured_intensity_and_correlation_time():
    # Short length scales so that 2000 s hold hundreds of correlation times.
    gust = DrydenGust(duration_s=2000.0, sigma_m_s=(1.0, 2.0, 0.5),
                      length_scale_m=(10.0, 10.0, 5.0), airspeed_m_s=5.0, sample_s=0.02)
    v = dryden_velocity(gust)
    np.testing.assert_allclose(v.std(axis=0), gust.sigma_m_s, rtol=0.1)
    # u is first order: its autocorrelation at lag τ = L/V = 2 s is e^-1.
    u = v[:, 0] - v[:, 0].mean()
    lag = 100
    assert np.mean(u[:-lag] * u[lag:]) / u.var() == pytest.approx(np.exp(-1.0), abs=0.08)


def test_gust_force_is_drag_on_the_gust_added_to_impulses_in_its_window():
    gust = DrydenGust(t_s=1.0, duration_s=2.0, drag_n_s_m=(0.1, 0.2, 0.3), sample_s=0.01)
    v = dryden_velocity(gust)
    sched = schedule([Impulse(t_s=1.5, axis='x', peak_n=2.0, width_s=0.2), gust])
    np.testing.assert_allclose(force_at(sched, 1.25), v[25] * [0.1, 0.2, 0.3], rtol=1e-12)
    mid = 0.5 * (v[60] + v[61]) * [0.1, 0.2, 0.3]  # halfway between samples: interpolated
    np.testing.assert_allclose(force_at(sched, 1.605), mid + [2.0 * np.sin(np.pi * 0.525), 0, 0],
                               rtol=1e-9)
    assert force_at(sched, 0.5) == (0.0, 0.0, 0.0)
    assert force_at(sched, 3.5) == (0.0, 0.0, 0.0)
