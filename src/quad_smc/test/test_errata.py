"""One test (or more) per item of the errata to the paper: each correction holds in the code.

Names follow the items: ``test_item1_...`` for errata item 1, and so on.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from quad_core.airframe import Airframe, Propulsion, load_airframe
from quad_core.config import ConfigError
from quad_core.mixer import allocation_matrix, plus_layout, rotor_params
from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_core.types import COMMAND, ReferenceSample
from quad_sim import params
from quad_sim.disturbance import schedule
from quad_sim.plant import Plant
from quad_sim.scenario import TrueParams
from quad_smc import smc
from quad_smc.controller import SmcPreset, load_preset, pack_params
from quad_smc.differentiator import transition
from quad_smc.gains import CHANNELS, SynthesisBounds, Uncertainty, switching_gain_bounds
from quad_smc.reaching import LAWS, switching_term
from quad_tools.runner import prepare, simulate
from quad_tools.scenario import load_scenario

REPO = Path(__file__).resolve().parents[3]
CONFIG = REPO / 'config'
PI = math.pi


@pytest.fixture(autouse=True)
def config_dir(monkeypatch):
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(CONFIG))


def table1() -> Airframe:
    return load_airframe(CONFIG / 'airframes' / 'paper_table1.yaml')


def small_preset(**changes) -> SmcPreset:
    base = SmcPreset(name='errata', lambdas=(0.5, 0.5, 1.0, 0.3, 0.3, 0.3), gains='fixed',
                     beta=(0.1,) * 6, synthesis=SynthesisBounds(beta0=(0.05,) * 6))
    return dataclasses.replace(base, **changes)


def packed(preset: SmcPreset | None = None, frame: Airframe | None = None) -> np.ndarray:
    """The PARAMS record the SMC's stages read."""
    preset = preset or small_preset()
    return pack_params(preset, frame or table1(), np.asarray(preset.beta), 0.05)[0]


def rotors(frame: Airframe | None = None) -> np.ndarray:
    """The ROTORS record of the allocation and the limiter."""
    frame = frame or table1()
    return rotor_params(frame.mixer, frame.propulsion)[0]


def reference(position=(0.0, 0.0, 1.0), yaw: float = 0.0, yaw_rate: float = 0.0) -> np.ndarray:
    """One hover REFERENCE record."""
    zero = np.zeros(3)
    return ReferenceSample(np.array(position, dtype=float), zero, zero, np.array(yaw),
                           np.array(yaw_rate), np.array(0.0)).records(1)[0]


def control_step(c, t: float, pos, vel, euler, rates, ref, mem) -> np.ndarray:
    """The five stages of one vehicle at t, from its MEMORY record ``mem``; its COMMAND."""
    out = np.empty(1, COMMAND)
    smc.control_step(c, rotors(), t, *(np.asarray(v, dtype=float) for v in (pos, vel, euler,
                                                                            rates)),
                     ref, mem, out[0], True)
    return out[0]


# --- item 1: the mixer of eq. (2) ----------------------------------------------------------------

def printed_mixer(l: float, c: float) -> np.ndarray:  # noqa: E741 - the paper's symbol
    """Eq. (2) exactly as printed, with row τ2 = [1 0 −l l]."""
    return np.array([[1, 1, 1, 1], [-l, l, 0, 0], [1, 0, -l, l], [-c, -c, c, c]], dtype=float)


def test_item1_mixer_row_tau2_is_0_0_minus_l_l():
    frame = table1()
    l = frame.arm_m  # noqa: E741
    np.testing.assert_array_equal(frame.mixer[2], [0.0, 0.0, -l, l])
    # The other rows are as printed.
    printed = printed_mixer(l, frame.torque_coefficient_m)
    np.testing.assert_allclose(frame.mixer[[0, 1, 3]], printed[[0, 1, 3]], atol=0)


def test_item1_plus_layout_torques():
    frame = table1()
    l, c = frame.arm_m, frame.torque_coefficient_m  # noqa: E741
    rng = np.random.default_rng(1)
    for f in rng.uniform(0.0, 10.0, (20, 4)):
        f1, f2, f3, f4 = f
        np.testing.assert_allclose(frame.mixer @ f, [
            f.sum(),
            l * (f2 - f1),  # τ1 about body y: rotors 1 (+l, 0) and 2 (−l, 0)
            l * (f4 - f3),  # τ2 about body x: rotors 3 (0, −l) and 4 (0, +l)
            c * (-f1 - f2 + f3 + f4),  # τ3: 1, 2 counter-clockwise; 3, 4 clockwise
        ], rtol=1e-13, atol=1e-13)


def test_item1_torques_are_the_lever_arms_cross_the_lifts():
    """Σ rᵢ × (0, 0, fᵢ) in the body frame: τ1 is its y part, τ2 its x part."""
    frame = table1()
    positions, _ = plus_layout(frame.arm_m)
    r = np.column_stack([positions, np.zeros(4)])
    rng = np.random.default_rng(2)
    for f in rng.uniform(0.0, 10.0, (10, 4)):
        torque = np.cross(r, np.column_stack([np.zeros((4, 2)), f])).sum(axis=0)
        wrench = frame.mixer @ f
        np.testing.assert_allclose([wrench[2], wrench[1]], torque[:2], atol=1e-13)


def test_item1_corrected_mixer_is_invertible_and_allocation_inverts_it():
    frame = table1()
    alloc = allocation_matrix(frame.mixer)
    np.testing.assert_allclose(alloc @ frame.mixer, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(frame.mixer @ alloc, np.eye(4), atol=1e-12)
    assert np.linalg.cond(frame.mixer) < 1e3
    # The allocation stage's matrix is that inverse.
    np.testing.assert_allclose(rotors()['allocation'], alloc, atol=1e-15)


def test_item1_printed_row_gives_a_roll_torque_without_a_lever_arm():
    frame = table1()
    l, c = frame.arm_m, frame.torque_coefficient_m  # noqa: E741
    rotor1_alone = np.array([1.0, 0.0, 0.0, 0.0])
    # Rotor 1 sits on the body x axis (y = 0): its lift has no lever arm about x.
    assert plus_layout(l)[0][0, 1] == 0.0
    assert printed_mixer(l, c)[2] @ rotor1_alone == 1.0  # printed: 1 N·m of roll from 1 N
    assert frame.mixer[2] @ rotor1_alone == 0.0  # corrected: none


# --- item 2: eq. (4c) ----------------------------------------------------------------------------

def eq3(F: float, theta: float, phi: float, psi: float) -> tuple[float, float, float]:
    """Eq. (3a)–(3c)."""
    return (F * (math.cos(psi) * math.sin(theta) * math.cos(phi) + math.sin(psi) * math.sin(phi)),
            F * (math.sin(psi) * math.sin(theta) * math.cos(phi) - math.sin(phi) * math.cos(psi)),
            F * math.cos(theta) * math.cos(phi))


def wide_row() -> np.ndarray:
    return packed(small_preset(tilt_max_rad=1.4, min_vertical_force=0.01))


def test_item2_coordinate_converter_inverts_eq_3():
    c = wide_row()
    rng = np.random.default_rng(3)
    for _ in range(500):
        F = rng.uniform(5.0, 60.0)
        theta, phi = rng.uniform(-1.0, 1.0, 2)
        psi = rng.uniform(-PI, PI)
        fx, fy, fz = eq3(F, theta, phi, psi)
        assert fz > c['fz_min']  # the floor does not act
        sp = smc.converter(c, (fx, fy, fz), psi, 0.3)
        assert sp.thrust == pytest.approx(F, rel=1e-9)  # (4a)
        assert sp.pitch == pytest.approx(theta, abs=1e-9)  # (4b)
        assert sp.roll == pytest.approx(phi, abs=1e-9)  # (4c)
        assert sp.yaw == 0.3


def test_item2_printed_4c_does_not_recover_phi():
    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(200):
        F, theta, phi = rng.uniform(5.0, 60.0), *rng.uniform(-1.0, 1.0, 2)
        psi = rng.uniform(-PI, PI)
        if min(abs(math.remainder(psi - PI / 4, PI)), abs(phi)) < 0.2:
            continue  # sinψ = cosψ, or no roll at all: the typo is invisible there
        fx, fy, fz = eq3(F, theta, phi, psi)
        printed = math.atan(math.cos(theta) * (fx * math.sin(psi) - fy * math.sin(psi)) / fz)
        corrected = math.atan(math.cos(theta) * (fx * math.sin(psi) - fy * math.cos(psi)) / fz)
        assert corrected == pytest.approx(phi, abs=1e-9)
        worst = max(worst, abs(printed - phi))
    assert worst > 0.3


def test_item2_fx_cos_plus_fy_sin_confirms_4b():
    rng = np.random.default_rng(5)
    for F, theta, phi, psi in rng.uniform(-1.0, 1.0, (50, 4)) * (10, 1, 1, 3) + (20, 0, 0, 0):
        fx, fy, _ = eq3(F, theta, phi, psi)
        assert fx * math.cos(psi) + fy * math.sin(psi) == pytest.approx(
            F * math.sin(theta) * math.cos(phi), abs=1e-12)
        assert fx * math.sin(psi) - fy * math.cos(psi) == pytest.approx(F * math.sin(phi),
                                                                        abs=1e-12)


def test_item2_converter_uses_the_measured_yaw():
    c = wide_row()
    fx, fy, fz = eq3(20.0, 0.2, -0.3, 1.0)
    right = smc.converter(c, (fx, fy, fz), 1.0, 0.0)
    wrong = smc.converter(c, (fx, fy, fz), 0.0, 0.0)
    assert (right.pitch, right.roll) == pytest.approx((0.2, -0.3), abs=1e-12)
    assert abs(wrong.pitch - 0.2) > 0.05


# --- item 3: e10 = φ̇ − φ̇_d ----------------------------------------------------------------------

def one_step(c: np.ndarray, euler, rates, yaw_rate_d: float, filt) -> np.ndarray:
    """The attitude surfaces (s_θ, s_φ, s_ψ) with the filter already started at ``filt`` =
    (θ_c, θ̇_c, φ_c, φ̇_c), at the time of its previous call (so it does not advance)."""
    mem = np.zeros(1, smc.MEMORY)[0]
    mem['theta_c'], mem['dtheta_c'], mem['phi_c'], mem['dphi_c'] = filt
    mem['t'], mem['started'] = 1.0, True
    out = control_step(c, 1.0, [0.01, -0.02, 1.03], [0.05, 0.02, -0.01], euler, rates,
                       reference(yaw=0.4, yaw_rate=yaw_rate_d), mem)
    return out['attitude_surface']


def test_item3_phi_surface_uses_the_roll_rate_and_the_filtered_roll_rate():
    c = packed()
    lam_theta, lam_phi, lam_psi = c['lam'][[smc.THETA, smc.PHI, smc.PSI]]
    euler, rates = (0.05, -0.03, 0.45), (0.2, -0.1, 0.3)
    filt = (0.01, 0.04, -0.02, 0.07)
    s_theta, s_phi, s_psi = one_step(c, euler, rates, 0.9, filt)
    assert s_phi == pytest.approx((rates[0] - filt[3]) + lam_phi * (euler[0] - filt[2]),
                                  rel=1e-12)
    assert s_theta == pytest.approx((rates[1] - filt[1]) + lam_theta * (euler[1] - filt[0]),
                                    rel=1e-12)
    assert s_psi == pytest.approx((rates[2] - 0.9) + lam_psi * (euler[2] - 0.4), rel=1e-12)


def test_item3_phi_surface_ignores_the_yaw_rate_reference():
    c = packed()
    euler, rates, filt = (0.05, -0.03, 0.45), (0.2, -0.1, 0.3), (0.01, 0.04, -0.02, 0.07)
    base = one_step(c, euler, rates, 0.0, filt)
    with_yaw_rate = one_step(c, euler, rates, 1.5, filt)
    assert with_yaw_rate[1] == base[1]  # s_φ
    assert with_yaw_rate[2] == pytest.approx(base[2] - 1.5, rel=1e-12)  # s_ψ


def test_item3_phi_surface_moves_with_roll_rate_and_filter_rate():
    c = packed()
    euler, rates, filt = (0.05, -0.03, 0.45), [0.2, -0.1, 0.3], [0.01, 0.04, -0.02, 0.07]
    base = one_step(c, euler, rates, 0.5, filt)[1]  # s_φ
    faster = one_step(c, euler, [rates[0] + 0.25, *rates[1:]], 0.5, filt)[1]
    assert faster - base == pytest.approx(0.25, rel=1e-9)
    filt_rate = one_step(c, euler, rates, 0.5, [*filt[:3], filt[3] + 0.25])[1]
    assert filt_rate - base == pytest.approx(-0.25, rel=1e-9)


# --- items 4 and 9: Table 1 units and values -----------------------------------------------------

def test_item4_airframe_keys_carry_si_units():
    units = {f.name: f.metadata.get('unit', '') for f in dataclasses.fields(Airframe)}
    assert units['inertia_kg_m2'].startswith('kg·m²')
    assert units['drag_n_s_m'].startswith('N·s/m')
    assert units['torque_coefficient_m'] == 'm'
    assert units['mass_kg'] == 'kg'
    assert units['arm_m'] == 'm'


def test_item4_and_9_table1_airframe_loads_with_table1_values():
    frame = table1()
    assert frame.mass_kg == 2.0
    assert frame.gravity_m_s2 == 9.8
    assert frame.inertia_kg_m2 == (1.25, 1.25, 2.5)  # kg·m², unusually large (item 9)
    assert frame.drag_n_s_m == (0.012, 0.012, 0.012)  # N·s/m
    assert frame.arm_m == 0.35
    assert frame.torque_coefficient_m == 0.035  # m
    text = (CONFIG / 'airframes' / 'paper_table1.yaml').read_text()
    assert 'unusual' in text and 'errata item 9' in text


def test_item4_table1_preset_has_table1_gains():
    preset = load_preset(CONFIG / 'controllers' / 'paper_table1.yaml')
    assert preset.lambdas == (0.5, 0.5, 1.0, 0.3, 0.3, 0.3)
    assert preset.beta == (0.1,) * 6
    assert preset.reaching_law == 'sign'  # item 7: the paper's law stays the default
    assert SmcPreset.__dataclass_fields__['reaching_law'].default == 'sign'


# --- item 5: the corrected gain bound ------------------------------------------------------------

#: A small example with round numbers, distinct per axis.
FRAME5 = Airframe(
    name='item5', mass_kg=2.0, inertia_kg_m2=(1.0, 2.0, 4.0), drag_n_s_m=(0.1, 0.2, 0.4),
    arm_m=0.3, torque_coefficient_m=0.02, gravity_m_s2=10.0,
    propulsion=Propulsion(thrust_coefficient=2e-5, kv_rad_s_per_v=100.0, time_constant_s=0.01))
LAMBDA5 = np.array([1.0, 2.0, 3.0, 0.5, 0.25, 2.0])
B0 = (0.5, 0.6, 0.7, 0.01, 0.02, 0.03)


def bound5(uncertainty: Uncertainty, v_bar=(0.0, 0.0, 0.0), a_bar=(0.0, 0.0, 0.0),
           **synthesis) -> np.ndarray:
    syn = SynthesisBounds(beta0=B0, **{'velocity_error_m_s': 0.0, 'rate_error_rad_s': 0.0,
                                       'rate_rad_s': 0.0, 'angle_accel_rad_s2': 0.0,
                                       **synthesis})
    return switching_gain_bounds(FRAME5, LAMBDA5, uncertainty, syn, np.array(v_bar),
                                 np.array(a_bar))


def test_item5_gravity_enters_the_z_bound():
    got = bound5(Uncertainty(mass=0.1))
    # |m − m̂|max = 0.2 kg; g = 10: z needs 2 N more; x and y (no ẍ_d, no error) none.
    np.testing.assert_allclose(got, [0.5, 0.6, 0.7 + 0.2 * 10.0, 0.01, 0.02, 0.03], rtol=1e-12)


def test_item5_mass_term_in_z_is_g_plus_lambda_e_plus_a():
    got = bound5(Uncertainty(mass=0.1), a_bar=(0.5, 0.0, 0.25), velocity_error_m_s=0.2)
    np.testing.assert_allclose(got[:3], [0.5 + 0.2 * (1.0 * 0.2 + 0.5),
                                         0.6 + 0.2 * (2.0 * 0.2),
                                         0.7 + 0.2 * (10.0 + 3.0 * 0.2 + 0.25)], rtol=1e-12)


def test_item5_drag_multiplies_desired_speed_plus_velocity_error():
    got = bound5(Uncertainty(drag=0.5), v_bar=(0.0, 1.0, 2.0), velocity_error_m_s=0.3)
    # |k − k̂|max · (v̄ + |e|): nonzero in x even though v̄_x = 0 (printed (13) gives 0 there).
    np.testing.assert_allclose(got[:3], [0.5 + 0.05 * 0.3, 0.6 + 0.1 * 1.3, 0.7 + 0.2 * 2.3],
                               rtol=1e-12)
    np.testing.assert_allclose(got[3:], B0[3:], rtol=1e-12)


def test_item5_psi_is_divided_by_one_minus_the_c_tau_uncertainty():
    np.testing.assert_allclose(bound5(Uncertainty(c_tau=0.5))[5], 0.03 / 0.5, rtol=1e-12)
    got = bound5(Uncertainty(c_tau=0.5), rate_error_rad_s=0.2)
    # Iz · δ · λ6 |e12| in the numerator, then / (1 − δ).
    assert got[5] == pytest.approx((0.03 + 4.0 * 0.5 * 2.0 * 0.2) / 0.5, rel=1e-12)
    np.testing.assert_allclose(got[:5], B0[:5], rtol=1e-12)


def test_item5_attitude_bound_by_hand():
    got = bound5(Uncertainty(inertia=0.1), rate_error_rad_s=0.2, rate_rad_s=0.5,
                 angle_accel_rad_s2=3.0)
    ix, iy, iz = FRAME5.inertia_kg_m2
    theta = 0.01 + iy * 0.1 * (0.5 * 0.2 + 3.0) + (ix + iz) * 0.1 * 0.25
    phi = 0.02 + ix * 0.1 * (0.25 * 0.2 + 3.0) + (iy + iz) * 0.1 * 0.25
    psi = 0.03 + iz * 0.1 * (2.0 * 0.2) + (ix + iy) * 0.1 * 0.25
    np.testing.assert_allclose(got[3:], [theta, phi, psi], rtol=1e-12)


def corners(*ranges):
    """Every corner of the boxes [−r, r] (multilinear terms peak there)."""
    return np.array(list(itertools.product(*[(-r, r) for r in ranges]))).T


def position_rates(axis: int, beta: float, unc: Uncertainty, v_bar, a_bar, ev) -> np.ndarray:
    """sign(s)·ṡ of eq. (8) under (9), (11) at every corner, true m, k within their ranges."""
    m_hat, k_hat = FRAME5.mass_kg, FRAME5.drag_n_s_m[axis]
    g = FRAME5.gravity_m_s2 if axis == 2 else 0.0
    lam = LAMBDA5[axis]
    dm, dk, a, e, v, sgn = corners(unc.mass, unc.drag, a_bar, ev, v_bar, 1.0)
    m, k = m_hat * (1 + dm), k_hat * (1 + dk)
    velocity = v + e
    force = m_hat * (g + a - lam * e) + k_hat * velocity - beta * sgn
    s_dot = (force - k * velocity) / m - g + lam * e - a
    return sgn * s_dot, m


def test_item5_corrected_bound_makes_v_decrease_in_every_position_channel():
    unc = Uncertainty(mass=0.2, drag=0.5)
    v_bar, a_bar, ev = (0.3, 0.4, 0.2), (0.5, 0.6, 0.1), 0.25
    beta = bound5(unc, v_bar, a_bar, velocity_error_m_s=ev)
    for axis in range(3):
        rate, m = position_rates(axis, beta[axis], unc, v_bar[axis], a_bar[axis], ev)
        assert np.all(rate <= -B0[axis] / m + 1e-12), CHANNELS[axis]  # ≤ −β0|s|/m


def test_item5_printed_bound_fails_in_z():
    unc = Uncertainty(mass=0.2, drag=0.5)
    v_bar, a_bar, ev = 0.3, 0.1, 0.25
    # Eq. (13) as printed: no gravity, drag on v̄ only.
    printed = B0[2] + FRAME5.mass_kg * 0.2 * (LAMBDA5[2] * ev + a_bar) + 0.4 * 0.5 * v_bar
    rate, m = position_rates(2, printed, unc, v_bar, a_bar, ev)
    assert np.any(rate > 0.0)  # s_z can grow: not even attractive


def attitude_rates(channel: int, beta: float, unc: Uncertainty, ew, rate, ang) -> np.ndarray:
    """sign(s)·ṡ of eq. (8d)–(8f) under (10), (11) at every corner of I, c_τ, rates, errors."""
    ix_h, iy_h, iz_h = FRAME5.inertia_kg_m2
    lam = LAMBDA5[channel]
    di_x, di_y, di_z, dc, w1, w2, acc, e, sgn = corners(unc.inertia, unc.inertia, unc.inertia,
                                                        unc.c_tau, rate, rate, ang, ew, 1.0)
    ix, iy, iz = ix_h * (1 + di_x), iy_h * (1 + di_y), iz_h * (1 + di_z)
    if channel == 3:  # θ: w1 = φ̇, w2 = ψ̇
        tau = iy_h * (acc - lam * e) + (ix_h - iz_h) * w1 * w2 - beta * sgn
        return sgn * ((tau + (iz - ix) * w1 * w2) / iy + lam * e - acc), iy
    if channel == 4:  # φ: w1 = θ̇, w2 = ψ̇
        tau = ix_h * (acc - lam * e) + (iz_h - iy_h) * w1 * w2 - beta * sgn
        return sgn * ((tau + (iy - iz) * w1 * w2) / ix + lam * e - acc), ix
    # ψ: w1 = φ̇, w2 = θ̇; the delivered yaw torque is scaled by c_τ/ĉ_τ = 1 + dc.
    tau = iz_h * (acc - lam * e) + (iy_h - ix_h) * w1 * w2 - beta * sgn
    return sgn * (((1 + dc) * tau + (ix - iy) * w1 * w2) / iz + lam * e - acc), iz


def test_item5_corrected_bound_makes_v_decrease_in_every_attitude_channel():
    unc = Uncertainty(inertia=0.1, c_tau=0.2)
    ew, rate, ang = 0.2, 0.5, 3.0
    beta = bound5(unc, rate_error_rad_s=ew, rate_rad_s=rate, angle_accel_rad_s2=ang)
    for channel in (3, 4, 5):
        # The ψ bound takes |ψ̈_d| as yaw_accel_bar (0 here): the reference yaw is constant.
        r, inertia = attitude_rates(channel, beta[channel], unc, ew, rate,
                                    ang if channel < 5 else 0.0)
        assert np.all(r <= -B0[channel] / inertia + 1e-12), CHANNELS[channel]


def test_item5_psi_bound_without_the_c_tau_division_fails():
    unc = Uncertainty(c_tau=0.5)
    beta = bound5(unc)[5] * (1 - 0.5)  # β0 alone, not divided by (1 − δ)
    r, iz = attitude_rates(5, beta, unc, 0.0, 0.0, 0.0)
    assert np.any(r > -B0[5] / iz + 1e-9)


# --- item 6: Table 1's β cannot hold ±20 % mass --------------------------------------------------

@pytest.fixture(scope='module')
def uncertain_helix():
    """paper_helix_uncertain, shortened to 20 s (5 s settle), with its low-gain warnings."""
    mp = pytest.MonkeyPatch()
    mp.setenv('QUAD_CONFIG_DIR', str(CONFIG))
    try:
        scenario, _ = load_scenario('paper_helix_uncertain')
        with pytest.warns(UserWarning) as caught:
            setup = prepare(dataclasses.replace(scenario, duration_s=20.0))
    finally:
        mp.undo()
    assert any('beta_z' in str(w.message) for w in caught)
    runs = {}
    for factor in (1.0, 1.2, 0.8):
        runs[factor] = simulate(setup, [TrueParams(mass=factor).apply(setup.nominal)],
                                record=True)
    return setup, runs


def test_item6_z_bound_is_about_0_4_kg_times_g():
    scenario, _ = load_scenario('paper_helix_uncertain')
    assert scenario.uncertainty.mass == 0.2
    with pytest.warns(UserWarning) as caught:
        setup = prepare(scenario)
    frame = setup.nominal
    weight_range = frame.mass_kg * scenario.uncertainty.mass * frame.gravity_m_s2  # 0.4 kg · g
    z = setup.controller.gain_check['z']
    assert z['bound'] >= weight_range
    assert z['bound'] < weight_range + 0.5  # "plus terms": small next to 3.9 N
    assert z['beta'] == 0.1
    assert z['ok'] is False
    assert any('beta_z' in str(w.message) for w in caught)


def test_item6_nominal_scenario_passes_the_gain_check():
    setup = prepare(load_scenario('paper_helix')[0])
    assert all(row['ok'] for row in setup.controller.gain_check.values())


def test_item6_nominal_mass_tracks_the_helix_within_a_millimetre(uncertain_helix):
    _, runs = uncertain_helix
    metrics, rec = runs[1.0]
    assert not metrics.diverged[0]
    assert metrics.max_error[0] < 1e-3
    assert np.nanmax(rec.error) < 1e-3


@pytest.mark.parametrize('factor,direction', [(1.2, -1.0), (0.8, 1.0)])
def test_item6_off_nominal_mass_drifts_away(uncertain_helix, factor, direction):
    _, runs = uncertain_helix
    metrics, rec = runs[factor]
    assert metrics.diverged[0]
    assert rec.error[-1] > 1.0
    # Heavier sinks, lighter climbs, and the error keeps growing.
    dz = rec.position[:, 2] - rec.ref_position[:, 2]
    assert direction * dz[-1] > 1.0
    quarter = len(dz) // 4
    assert np.all(np.diff(np.abs(dz[quarter::quarter])) > 0)


# --- item 7: reaching laws -----------------------------------------------------------------------

S_VALUES = (-3.0, -0.05, -1e-3, 0.0, 2e-3, 0.04, 0.5, 7.0)


def reference_term(law: str, s: float, beta: float, shape: float, w: float) -> float:
    sgn = (s > 0) - (s < 0)
    if law == 'sign':
        return beta * sgn
    if law == 'sat':
        return beta * max(-1.0, min(1.0, s / shape))
    if law == 'tanh':
        return beta * math.tanh(s / shape)
    if law == 'proportional':
        return beta * sgn + shape * s
    return shape * math.sqrt(abs(s)) * sgn + w  # super_twisting


@pytest.mark.parametrize('law', sorted(LAWS))
def test_item7_switching_term_values(law):
    for s in S_VALUES:
        for beta, shape, w in ((0.1, 0.05, 0.0), (2.0, 0.5, -0.3)):
            got = switching_term(s, beta, LAWS[law], shape, w)
            assert got == pytest.approx(reference_term(law, s, beta, shape, w), rel=1e-14,
                                        abs=1e-15), (law, s, beta, shape, w)


def test_item7_every_documented_law_is_selectable():
    assert set(LAWS) == {'sign', 'sat', 'tanh', 'proportional', 'super_twisting'}
    for law in LAWS:
        preset = small_preset(reaching_law=law, law_shape=(0.1,) * 6)
        assert packed(preset)['law'] == LAWS[law]


def test_item7_super_twisting_integrates_beta_sign_s():
    preset = small_preset(reaching_law='super_twisting', law_shape=(0.2,) * 6,
                          beta=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6))
    c, mem = packed(preset), np.zeros(1, smc.MEMORY)[0]
    pos, vel = np.array([0.1, -0.2, 1.3]), np.array([0.0, 0.1, 0.0])
    euler, rates = np.array([0.02, -0.01, 0.1]), np.array([0.01, 0.02, -0.03])
    first = control_step(c, 0.0, pos, vel, euler, rates, reference(), mem)
    np.testing.assert_array_equal(mem['integral'], 0.0)  # nothing has passed yet
    s = np.concatenate([first['position_surface'], first['attitude_surface']])
    # ẇ = β sign(s): over the 3 ms to the next call, with s held.
    control_step(c, 0.003, pos, vel, euler, rates, reference(), mem)
    np.testing.assert_allclose(mem['integral'], np.asarray(preset.beta) * np.sign(s) * 0.003,
                               rtol=1e-12)


def reaching_run(tmp_path: Path, law: str, shape) -> tuple[np.ndarray, np.ndarray]:
    """|s_z| of a hover 0.5 m below the start (λ3 = 1: s_z(0) = 0.5), Table 1 vehicle."""
    data = yaml.safe_load((CONFIG / 'controllers' / 'paper_table1.yaml').read_text())
    data.update(name=law, reaching_law=law)
    if shape is not None:
        data['law_shape'] = [shape] * 6
    path = tmp_path / f'{law}.yaml'
    path.write_text(yaml.safe_dump(data))
    hover = yaml.safe_dump({'airframe': 'paper_table1', 'controller': str(path),
                            'plant': 'paper', 'ground_contact': False, 'duration_s': 4.0,
                            'trajectory': {'type': 'hover', 'position': [0.0, 0.0, 1.0]},
                            'start_on_reference': False, 'start_position': [0.0, 0.0, 1.5]})
    (tmp_path / 'hover.yaml').write_text(hover)
    setup = prepare(load_scenario(tmp_path / 'hover.yaml')[0])
    _, rec = simulate(setup, [setup.nominal], record=True)
    return rec.t, np.abs(rec.surface[:, 2])


def test_item7_proportional_reaches_faster_than_sign_with_the_same_beta(tmp_path):
    t, sign_s = reaching_run(tmp_path, 'sign', None)
    _, prop_s = reaching_run(tmp_path, 'proportional', 2.0)
    s0 = sign_s[0]
    assert s0 == pytest.approx(0.5, rel=1e-9)
    assert prop_s[0] == pytest.approx(s0, rel=1e-9)
    at_2s = np.searchsorted(t, 2.0)
    # sign(): only β/m drives the reaching, so s_z is still large at 2 s and at the end.
    assert sign_s[at_2s] > 0.3 * s0
    # −k s − β sign(s): exponential reaching.
    assert prop_s[at_2s] < 0.01 * s0
    reach = 0.05 * s0
    assert np.any(prop_s < reach)
    assert t[np.argmax(prop_s < reach)] < 2.0
    assert not np.any(sign_s < reach)  # not within the whole 4 s


# --- item 8: the command filter ------------------------------------------------------------------

WN, ZETA, DT = 8.0, 1.0, 0.002


def filter_row(wn: float = WN, zeta: float = ZETA) -> np.ndarray:
    preset = small_preset(command_filter=dataclasses.replace(
        small_preset().command_filter, natural_frequency_rad_s=wn, damping=zeta))
    return packed(preset)


def run_filter(c: np.ndarray, targets: np.ndarray, dt: float = DT) -> np.ndarray:
    """(θ_c, θ̇_c, θ̈_c) of the θ filter fed ``targets`` every dt, started on the first."""
    mem = np.zeros(1, smc.MEMORY)[0]
    phi = transition(c['filter_frequency'], c['filter_damping'], dt)
    out = np.empty((len(targets), 3))
    for k, target in enumerate(targets):
        sp = smc.AttitudeSetpoint(0.0, 0.0, float(target), 0.0)
        theta, _ = smc.command_filter(c, mem, sp, dt if k else 0.0, k == 0, phi)
        out[k] = theta
    return out


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series: the reference the
    filter's closed form is checked against."""
    norm = np.linalg.norm(a, np.inf)
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    scaled = a / 2.0**squarings
    result, term = np.eye(len(a)), np.eye(len(a))
    for k in range(1, 20):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def test_item8_expm_of_a_rotation_generator():
    for angle in (0.0, 0.3, 1.0, 2.5, 10.0, -7.0):
        got = expm(np.array([[0.0, -angle], [angle, 0.0]]))
        want = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_item8_expm_of_diagonal_and_nilpotent_matrices():
    np.testing.assert_allclose(expm(np.diag([1.0, -2.0, 0.5])),
                               np.diag(np.exp([1.0, -2.0, 0.5])), rtol=1e-13)
    np.testing.assert_allclose(expm(np.array([[0.0, 3.0], [0.0, 0.0]])),
                               [[1.0, 3.0], [0.0, 1.0]], atol=1e-15)


@pytest.mark.parametrize('zeta', [0.1, 0.7, 1.0 - 1e-9, 1.0, 1.0 + 1e-9, 1.5, 5.0])
@pytest.mark.parametrize('wn_dt', [1e-4, 0.016, 0.3, 2.0, 15.0])
def test_item8_closed_form_transition_is_the_matrix_exponential(zeta, wn_dt):
    a = np.array([[0.0, 1.0], [-WN**2, -2 * zeta * WN]])
    dt = wn_dt / WN
    got = np.reshape(transition(WN, zeta, dt), (2, 2))
    want = expm(a * dt)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())


def test_item8_closed_form_stays_finite_far_beyond_the_bandwidth():
    for zeta in (0.1, 1.0, 5.0):
        phi = transition(2000.0, zeta, 1.0)  # ωn·dt = 2000
        assert np.all(np.isfinite(phi)) and np.all(np.abs(phi) < 1e-12)


def test_item8_a_held_target_is_the_filters_rest_point():
    # Φ (x − (θ_d, 0)) + (θ_d, 0): at rest on θ_d, it stays there for any dt.
    c = filter_row()
    mem = np.zeros(1, smc.MEMORY)[0]
    sp = smc.AttitudeSetpoint(0.0, 0.0, 0.25, 0.0)
    smc.command_filter(c, mem, sp, 0.0, True, transition(WN, ZETA, 0.0))
    for dt in (1e-4, 0.002, 0.02, 0.5):
        theta, _ = smc.command_filter(c, mem, sp, dt, False, transition(WN, ZETA, dt))
        assert tuple(theta) == pytest.approx((0.25, 0.0, 0.0), abs=1e-15)


def test_item8_filter_tracks_a_sinusoid_with_the_documented_lag():
    omega, amp = 0.5, 0.1
    t = np.arange(0, 20.0, DT)
    out = run_filter(filter_row(), amp * np.sin(omega * t))
    late = t > 5.0
    lag = 2 * ZETA / WN  # documented in differentiator.py
    np.testing.assert_allclose(out[late, 0], amp * np.sin(omega * (t[late] - lag)),
                               atol=0.01 * amp)
    # Against the exact frequency response H(jω) = ωn² / (jω + ωn)² (critically damped).
    h = WN**2 / (1j * omega + WN) ** 2
    exact = amp * abs(h) * np.sin(omega * t + np.angle(h))
    np.testing.assert_allclose(out[late, 0], exact[late], atol=1e-3 * amp)


@pytest.mark.parametrize('dt', [DT, DT / 10])
def test_item8_filter_rate_and_acceleration_are_its_derivatives(dt):
    t = np.arange(0, 10.0, dt)
    out = run_filter(filter_row(), 0.2 * np.sin(0.8 * t) + 0.05 * np.cos(2.3 * t), dt)
    pos, vel, acc = out.T
    inner = slice(50, -50)
    np.testing.assert_allclose(np.gradient(pos, dt)[inner], vel[inner],
                               atol=1e-3 * np.abs(vel).max())
    # θ̈_c jumps at each sample with the held input (by ωn² Δθ_d), so the differences of θ̇_c
    # match it to O(ωn² θ̇_d dt).
    jump = WN**2 * (0.2 * 0.8 + 0.05 * 2.3) * dt  # ωn² · max|θ̇_d| · dt
    np.testing.assert_allclose(np.gradient(vel, dt)[inner], acc[inner], atol=jump)


def test_item8_step_settles_at_the_step_value_without_overshoot():
    targets = np.full(int(5.0 / DT), 0.3)
    targets[0] = 0.0  # the filter starts at rest on its first target
    out = run_filter(filter_row(), targets)
    assert tuple(out[0]) == (0.0, 0.0, 0.0)
    assert out[-1, 0] == pytest.approx(0.3, abs=1e-9)
    assert abs(out[-1, 1]) < 1e-9
    assert abs(out[-1, 2]) < 1e-7
    assert np.all(out[:, 0] <= 0.3 + 1e-12)  # ζ = 1: critically damped


def test_item8_filter_is_stable_for_a_large_bandwidth_times_step():
    c = filter_row(wn=1500.0, zeta=0.7)  # ωn·dt = 15
    ad = np.reshape(transition(1500.0, 0.7, 0.01), (2, 2))
    assert np.all(np.abs(np.linalg.eigvals(ad)) < 1.0)
    out = run_filter(c, np.r_[0.0, np.full(200, -0.4)], 0.01)
    assert out[-1, 0] == pytest.approx(-0.4, abs=1e-9)


# --- item 10: two plants -------------------------------------------------------------------------

def scenario_file(tmp_path: Path, **changes) -> Path:
    data = {'airframe': 'paper_table1', 'controller': 'paper_table1', 'duration_s': 2.0,
            'trajectory': {'type': 'helix'}, **changes}
    path = tmp_path / 'plant.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


def test_item10_plant_is_selectable_per_scenario(tmp_path):
    assert load_scenario(scenario_file(tmp_path))[0].plant == 'rigid_body'  # the default
    assert load_scenario(scenario_file(tmp_path, plant='paper'))[0].plant == 'paper'
    assert load_scenario(scenario_file(tmp_path, plant='rigid_body'))[0].plant == 'rigid_body'


def test_item10_unknown_plant_is_a_config_error(tmp_path):
    path = scenario_file(tmp_path, plant='mujoco')
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    assert 'plant: must be one of rigid_body, paper' in message
    assert "'mujoco'" in message


def tilted_open_loop(model: str, seconds: float) -> np.ndarray:
    """Euler angles after flying a tilted, spinning vehicle open loop at hover voltages."""
    frame = table1()
    plant = Plant(model, params.pack([frame]), schedule(()), 1e-3, False)
    x = plant.initial_state(np.zeros(3), hovering=True)
    euler, euler_rates = (0.3, -0.25, 0.2), (0.1, 0.05, 0.4)
    if model == 'paper':
        x[0, 6:9], x[0, 10:13] = euler, euler_rates
    else:
        x[0, 6:10] = quat_from_euler(*euler)
        x[0, 10:13] = body_rates_from_euler(euler[0], euler[1], *euler_rates)
    np.testing.assert_allclose(plant.observe(x).euler_rate[0], euler_rates, atol=1e-12)
    speed = x[0, 13]
    voltage = np.full((1, 4), speed / frame.propulsion.kv_rad_s_per_v)
    plant.advance(x, voltage, 0.0, round(seconds / 1e-3))
    return plant.observe(x).euler[0]


def test_item10_the_two_plants_are_different_models():
    paper, rigid = tilted_open_loop('paper', 2.0), tilted_open_loop('rigid_body', 2.0)
    assert np.all(np.isfinite(paper)) and np.all(np.isfinite(rigid))
    assert np.max(np.abs(paper - rigid)) > 1e-2


def test_item10_the_runner_flies_the_scenarios_plant(tmp_path):
    recs = {}
    for plant in ('paper', 'rigid_body'):
        scenario, _ = load_scenario(scenario_file(tmp_path, plant=plant, ground_contact=False))
        setup = prepare(scenario)
        metrics, recs[plant] = simulate(setup, [setup.nominal], record=True)
        assert not metrics.diverged[0]
        assert np.nanmax(recs[plant].error) < 2e-3
    # Same controller and reference, different plants: different flights.
    assert not np.allclose(recs['paper'].euler, recs['rigid_body'].euler, rtol=0, atol=1e-9)
