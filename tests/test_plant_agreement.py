"""The paper's eq. (1) plant against the rigid-body plant (errata item 10).

Eq. (1d)–(1f) drive the Euler angles as if their rates were the body rates. The rigid body has
(p, q, r) = W(φ, θ)·(φ̇, θ̇, ψ̇), with W − 1 of first order in the angles, so the two models'
angular dynamics differ by terms of the order (angle × rate). Both plants are flown open loop
with the same motor voltages, from the same hover, with the same smooth torque profiles:

- near hover (roll and pitch below ~2°, the yaw left alone), the gap is of third order in the
  tilt. It was measured at 0.29 mm after 5 s, while the vehicle travels 2.5 m; the bound asserted
  is 1 mm. Halving the tilt shrinks the gap about eightfold (also asserted, as ≥ 5×);
- at 15–25° of tilt with a small yaw swing, they drift apart by metres within 10 s (measured
  ~12 m; asserted > 3 m), as errata item 10 says.
"""

from __future__ import annotations

import numpy as np

from quad_core.airframe import Airframe, Propulsion
from quad_sim.params import pack
from quad_sim.plant import Plant

STEP = 1e-3
#: Voltages are updated every HOLD steps (a 100 Hz zero-order hold, as a controller would).
HOLD = 10

SMALL = Airframe(
    name='small', mass_kg=1.63, inertia_kg_m2=(0.02, 0.02, 0.04), drag_n_s_m=(0.1, 0.1, 0.1),
    arm_m=0.225, torque_coefficient_m=0.018,
    propulsion=Propulsion(thrust_coefficient=1e-5, kv_rad_s_per_v=75.5, time_constant_s=0.02,
                          voltage_max_v=11.1))


def fly_both(roll_deg: float, pitch_deg: float, yaw_deg: float, duration: float) -> dict:
    """Open-loop flight of both plants; returns {model: (T, 6) position and Euler angles}.

    Body torques I·A·w²·cos(w t) swing roll, pitch and yaw through A(1 − cos w t), i.e. from 0 to
    2A, at w = 2, 1.5 and 1 rad/s; the thrust stays at the weight.
    """
    params = pack([SMALL])
    alloc = np.linalg.inv(SMALL.mixer)
    ix, iy, iz = SMALL.inertia_kg_m2
    prop = SMALL.propulsion
    amp = np.radians([pitch_deg, roll_deg, yaw_deg])
    inertia = np.array([iy, ix, iz])
    w = np.array([1.5, 2.0, 1.0])
    out = {}
    for model in ('paper', 'rigid_body'):
        plant = Plant(model, params, np.zeros((0, 6)), step_s=STEP, ground_contact=False)
        x = plant.initial_state(np.array([0.0, 0.0, 10.0]), hovering=True)
        rows = []
        for i in range(round(duration / (HOLD * STEP))):
            t = i * HOLD * STEP
            torques = inertia * amp * w ** 2 * np.cos(w * t)
            lifts = alloc @ np.r_[SMALL.mass_kg * SMALL.gravity_m_s2, torques]
            assert np.all(lifts > 0) and np.all(lifts < prop.max_lift_n)
            voltage = np.sqrt(lifts / prop.thrust_coefficient) / prop.kv_rad_s_per_v
            plant.advance(x, voltage[None], t, HOLD)
            seen = plant.observe(x)
            rows.append(np.r_[seen.position[0], seen.euler[0]])
        out[model] = np.array(rows)
    return out


def position_gap(run: dict) -> np.ndarray:
    return np.linalg.norm(run['paper'][:, :3] - run['rigid_body'][:, :3], axis=1)


def test_models_agree_near_hover():
    """Tilt ≤ ~2°, 5 s: positions within 1 mm while the vehicle moves metres.

    Roll and pitch agree to third order in the tilt (measured 1.4e-5 rad; bound 5e-5). The yaw
    gap is of second order (measured 7.7e-4 rad; bound 1.5e-3): swinging roll and pitch out of
    phase makes the rigid body cone about z, which eq. (1f) with Ix = Iy cannot produce.
    """
    run = fly_both(1.0, 0.8, 0.0, 5.0)
    gap = position_gap(run)
    angle_gap = np.abs(run['paper'][:, 3:] - run['rigid_body'][:, 3:]).max(axis=0)
    tilt = np.degrees(np.abs(run['rigid_body'][:, 3:5]).max())
    travel = np.linalg.norm(run['rigid_body'][-1, :3] - run['rigid_body'][0, :3])
    print(f'near hover: gap {gap.max():.2e} m, angles {angle_gap} rad, tilt {tilt:.2f}°, '
          f'travel {travel:.2f} m')
    assert tilt < 2.2
    assert travel > 1.0
    assert gap.max() < 1e-3
    assert np.all(angle_gap[:2] < 5e-5)
    assert angle_gap[2] < 1.5e-3


def test_near_hover_gap_is_higher_order_in_tilt():
    """Eq. (1) is a small-angle approximation: halving the tilt shrinks the gap ≥ 5× (≈ 8×)."""
    small = position_gap(fly_both(0.5, 0.4, 0.0, 5.0))[-1]
    large = position_gap(fly_both(1.0, 0.8, 0.0, 5.0))[-1]
    print(f'gap at 1°: {small:.2e} m, at 2°: {large:.2e} m, ratio {large / small:.1f}')
    assert large / small > 5.0


def test_models_drift_apart_at_large_tilt():
    """Errata item 10: at 15–25° of tilt they are metres apart within 10 s of open-loop flight."""
    run = fly_both(10.0, 8.0, 5.0, 10.0)
    for model in run:
        tilt = np.degrees(np.abs(run[model][:, 3:5]).max())
        assert 15.0 < tilt < 25.0, (model, tilt)
    gap = position_gap(run)
    print(f'large tilt: gap {gap[-1]:.2f} m after 10 s ({gap[len(gap) // 2]:.2f} m after 5 s)')
    assert gap[-1] > 3.0
    # ... and this is not the near-hover gap scaled up: it is ~10⁴ times larger.
    assert gap[-1] > 1e3 * position_gap(fly_both(1.0, 0.8, 0.0, 5.0)).max()
