"""The flight manager of N vehicles (states, commands, failsafes, references, land detector)
and the onboard stack around it, as the runner, the campaign and smc_node fly it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from quad_core.config import ConfigError, parse
from quad_core.types import REFERENCE, VehicleState
from quad_smc.flight import (
    LAND_STAGES,
    STATES,
    FlightConfig,
    FlightManager,
    FlightPlan,
    FlightState,
    Mission,
)
from quad_smc.onboard import Onboard
from quad_smc.scenario import SmcScenario
from quad_smc.trajectory import HelixConfig, build_trajectory

CONFIG = Path(__file__).resolve().parents[3] / 'config'
CFG = FlightConfig()
HELIX = build_trajectory(HelixConfig())
#: The nominal hover thrust of these vehicles, N.
HOVER_N = 10.0
#: The control period the missions are tabulated on, s.
PERIOD = 0.002


def states(*rows) -> VehicleState:
    """N vehicles at (position, velocity, yaw), level and still."""
    pos = np.array([r[0] for r in rows], dtype=float)
    vel = np.array([r[1] for r in rows], dtype=float)
    euler = np.zeros((len(rows), 3))
    euler[:, 2] = [r[2] for r in rows]
    return VehicleState(pos, vel, euler, np.zeros((len(rows), 3)))


def step(fm: FlightManager, t: float, s: VehicleState, age) -> tuple[np.ndarray, np.ndarray]:
    ref = np.empty(fm.n, REFERENCE)
    active = fm.step(t, s, np.broadcast_to(np.asarray(age, dtype=float), (fm.n,)).copy(), ref)
    return active, ref


def names(fm: FlightManager) -> list[str]:
    return [STATES[c].value for c in fm.states]


def test_commands_move_between_states_and_say_why_not():
    fm = FlightManager(CFG, Mission(HELIX, PERIOD), HOVER_N)
    here, yaw = np.zeros((1, 3)), np.zeros(1)
    assert fm.command('takeoff', 0.0, here, yaw)[1] == 'takeoff is not allowed in state disarmed'
    assert fm.command('fly', 0.0, here, yaw)[1] == "unknown command 'fly'"
    for name, after in (('arm', 'armed'), ('takeoff', 'takeoff'), ('start_mission', 'mission'),
                        ('hold', 'hold'), ('land', 'land'), ('kill', 'disarmed')):
        accepted, why = fm.command(name, 1.0, here, yaw)
        assert accepted[0] and why == f'{name}: now {after}'
    assert [(e.before, e.after) for e in fm.events] == [
        ('disarmed', 'armed'), ('armed', 'takeoff'), ('takeoff', 'mission'),
        ('mission', 'hold'), ('hold', 'land'), ('land', 'disarmed')]


def test_each_vehicle_of_a_batch_has_its_own_failsafe():
    fm = FlightManager(CFG, Mission(HELIX, PERIOD), HOVER_N, n=4, initial=FlightState.MISSION)
    s = states(((1.0, 0, 1), (0, 0, 0), 0.0), ((1.0, 0, 1), (0, 0, 0), 0.0),
               ((60.0, 0, 1), (0, 0, 0), 0.0), ((1.0, 0, 1), (0, 0, 0), 0.5))
    active, ref = step(fm, 1.0, s, [0.01, 0.2, 0.01, 3.0])
    assert names(fm) == ['mission', 'hold', 'land', 'land']
    assert [e.reason for e in fm.events] == ['pose stale', 'geofence', 'pose lost']
    assert [e.vehicle for e in fm.events] == [1, 2, 3]
    assert active.all()
    want = HELIX.sample(1.0)
    np.testing.assert_allclose(ref['position'][0], want.position[0])  # the mission at t − 0
    np.testing.assert_allclose(ref['position'][1], [1.0, 0.0, 1.0])  # hold where it was
    assert ref['yaw'][3] == 0.5


def test_a_landing_descends_fast_then_crawls_on_below_the_ground_until_landed():
    fm = FlightManager(CFG, Mission(HELIX, PERIOD), HOVER_N, initial=FlightState.ARMED)
    s = states(((0.0, 0.0, 1.0), (0, 0, 0), 0.2))
    fm.command('takeoff', 0.0, s.position, s.euler[:, 2])
    fm.command('land', 0.0, s.position, s.euler[:, 2])
    fast = (1.0 - CFG.land_crawl_altitude_m) / CFG.land_speed_m_s
    moving = states(((0.0, 0.0, 1.0), (0, 0, -0.2), 0.2))  # never still: never landed
    for t, z, vz in ((0.5 * fast, 1.0 - 0.5 * fast * CFG.land_speed_m_s, CFG.land_speed_m_s),
                     (fast + 1.0, CFG.land_crawl_altitude_m - CFG.land_crawl_speed_m_s,
                      CFG.land_crawl_speed_m_s),
                     (fast + 10.0, CFG.land_crawl_altitude_m - 10 * CFG.land_crawl_speed_m_s,
                      CFG.land_crawl_speed_m_s)):
        active, ref = step(fm, t, moving, 0.0)
        assert active[0] and fm.state == FlightState.LAND
        assert ref['position'][0, 2] == pytest.approx(z)
        assert ref['velocity'][0, 2] == pytest.approx(-vz)
    # Already below the crawl altitude: it crawls from where it is.
    fm.command('hold', 20.0, s.position * 0.5, s.euler[:, 2])
    fm.command('land', 20.0, s.position * 0.5, s.euler[:, 2])
    _, ref = step(fm, 21.0, moving, 0.0)
    assert ref['position'][0, 2] == pytest.approx(0.5 - CFG.land_crawl_speed_m_s)


def landing(thrust_n: float, *, stamps, vel=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), z=0.0,
            pose_age: float = 0.0, force: float | None = None
            ) -> tuple[FlightManager, list[tuple[float, str]]]:
    """A vehicle landing from t = 0, stepped at ``stamps`` with its estimate at height z with
    velocity ``vel`` and Euler rates ``rates``, its pose ``pose_age`` s old and the IMU's
    specific force along body z ``force``, the controller commanding ``thrust_n`` each step;
    the land detector's stage after each step."""
    fm = FlightManager(CFG, Mission(HELIX, PERIOD), HOVER_N, initial=FlightState.ARMED)
    here = np.array([[0.0, 0.0, z]])
    fm.command('takeoff', 0.0, here, np.zeros(1))
    fm.command('land', 0.0, here, np.zeros(1))
    s = VehicleState(here, np.array([vel], dtype=float), np.zeros((1, 3)),
                     np.array([rates], dtype=float))
    seen = []
    for t in stamps:
        ref = np.empty(1, REFERENCE)
        active = fm.step(t, s, np.full(1, pose_age), ref,
                         specific_force=None if force is None else np.array([force]))
        fm.commanded(np.array([thrust_n]))
        seen.append((t, LAND_STAGES[fm.memory['land_stage'][0]]
                     if active[0] else 'disarmed'))
    return fm, seen


def first(seen: list[tuple[float, str]], stage: str) -> float:
    return next(t for t, s in seen if s == stage)


def test_the_land_detector_goes_through_its_stages_each_held_for_its_time_from_the_stamps():
    """Still on the ground with the thrust at a fifth of hover: ground contact after a third of
    the trigger time, maybe landed after two, landed (motors off) after all of it, at the
    stamps, whether the steps are even or jittery (2 to 17 ms)."""
    third = CFG.land_trigger_time_s / 3
    even = np.arange(1, 400) * 0.005
    jittery = np.cumsum(np.resize([0.002, 0.017, 0.009, 0.013], 200))
    for stamps in (even, jittery):
        fm, seen = landing(0.2 * HOVER_N, stamps=stamps)
        stages = [s for _, s in seen]
        assert stages[0] == 'in air'
        order = [s for i, s in enumerate(stages) if i == 0 or s != stages[i - 1]]
        assert order == ['in air', 'ground contact', 'maybe landed', 'disarmed']
        step_s = np.diff(stamps).max()
        t0 = stamps[0]  # the conditions hold from the first step on
        for stage, k in (('ground contact', 1), ('maybe landed', 2), ('disarmed', 3)):
            assert t0 + k * third <= first(seen, stage) <= t0 + k * third + step_s
        assert fm.state == FlightState.DISARMED and fm.events[-1].reason == 'landed'


def test_the_land_detector_never_disarms_in_the_air_whatever_the_estimated_height():
    """The estimate says the vehicle is on (or under) the ground, still or nearly, but the
    controller asks for hover thrust: it flies, so it is not landed; nor while it descends at
    the crawl speed with little thrust."""
    stamps = np.arange(1, 2001) * 0.005  # 10 s
    for z, vel, thrust in ((0.0, (0, 0, 0), HOVER_N), (0.01, (0, 0, -0.05), 0.9 * HOVER_N),
                           (-0.5, (0, 0, 0), 0.6 * HOVER_N), (0.0, (0, 0, -0.2), 0.1 * HOVER_N)):
        fm, seen = landing(thrust, stamps=stamps, vel=vel, z=z)
        assert fm.state == FlightState.LAND, (z, vel, thrust)
        assert {s for _, s in seen} <= {'in air', 'ground contact'}


def test_on_dead_reckoning_the_land_detector_reads_the_ground_carrying_the_weight():
    """With the pose lost the estimated velocity drifts (here 0.15 m/s down, as if still
    descending): ground contact is the IMU's specific force near g while the thrust is low.
    Falling (half g measured) or with hover thrust, or with no specific force known, it never
    lands; on the ground it lands after the trigger time, as with a pose."""
    g, drift = FlightConfig().land_support_g, (0.05, 0.1, -0.15)
    stamps = np.arange(1, 801) * 0.005  # 4 s
    lost = {'stamps': stamps, 'vel': drift, 'pose_age': 10 * CFG.land_timeout_s}
    fm, seen = landing(0.3 * HOVER_N, force=9.80665, **lost)
    assert fm.state == FlightState.DISARMED and fm.events[-1].reason == 'landed'
    assert first(seen, 'disarmed') == pytest.approx(CFG.land_trigger_time_s, abs=0.006)
    for thrust, force in ((0.3 * HOVER_N, 0.5 * 9.80665), (HOVER_N, 9.80665),
                          (0.3 * HOVER_N, (g - 0.01) * 9.80665), (0.3 * HOVER_N, None)):
        fm, seen = landing(thrust, force=force, **lost)
        assert fm.state == FlightState.LAND, (thrust, force)
        assert {s for _, s in seen} == {'in air'}, (thrust, force)
    # With a fresh pose the drift-free velocity decides, as before: this one is moving.
    fm, _ = landing(0.3 * HOVER_N, force=9.80665, stamps=stamps, vel=drift)
    assert fm.state == FlightState.LAND


def test_motion_resets_the_land_detector_and_each_stage_needs_its_own_conditions():
    stamps = np.arange(1, 801) * 0.005  # 4 s
    # Moving sideways, or rotating, or with a NaN thrust: at most ground contact.
    for kwargs in ({'vel': (0.6, 0.0, 0.0)}, {'rates': (0.0, 0.5, 0.0)}):
        fm, seen = landing(0.1 * HOVER_N, stamps=stamps, **kwargs)
        assert fm.state == FlightState.LAND
        assert {s for _, s in seen} <= {'in air', 'ground contact'}, kwargs
    fm, seen = landing(np.nan, stamps=stamps)
    assert fm.state == FlightState.LAND and seen[-1][1] == 'ground contact'
    # A bounce (one step at 0.3 m/s) just before the trigger time starts it all over.
    fm = FlightManager(CFG, Mission(HELIX, PERIOD), HOVER_N, initial=FlightState.ARMED)
    here = np.zeros((1, 3))
    fm.command('takeoff', 0.0, here, np.zeros(1))
    fm.command('land', 0.0, here, np.zeros(1))
    bounce = 0.9 * CFG.land_trigger_time_s
    for t in stamps:
        vz = -0.3 if abs(t - bounce) < 1e-9 else 0.0
        s = VehicleState(here, np.array([[0.0, 0.0, vz]]), np.zeros((1, 3)), np.zeros((1, 3)))
        fm.step(t, s, np.zeros(1), np.empty(1, REFERENCE))
        fm.commanded(np.array([0.1 * HOVER_N]))
    assert fm.events[-1].reason == 'landed'
    assert fm.events[-1].t == pytest.approx(bounce + 0.005 + CFG.land_trigger_time_s)


def test_landing_settings_are_checked_against_each_other():
    with pytest.raises(ConfigError, match='land_crawl_speed_m_s: must be at most land_speed'):
        parse(FlightConfig, {'land_speed_m_s': 0.3, 'land_crawl_speed_m_s': 0.4}, 'x.yaml')
    with pytest.raises(ConfigError, match='land_detect_vz_m_s: must be at most half'):
        parse(FlightConfig, {'land_detect_vz_m_s': 0.15}, 'x.yaml')
    with pytest.raises(ConfigError, match=r'land_low_thrust: must be in \[0.01, 0.9\]'):
        parse(FlightConfig, {'land_low_thrust': 1.5}, 'x.yaml')


def test_takeoff_is_the_minimum_jerk_climb_to_the_takeoff_altitude():
    fm = FlightManager(CFG, Mission(HELIX, PERIOD), HOVER_N, initial=FlightState.ARMED)
    fm.command('takeoff', 2.0, np.array([[0.5, 0.0, 0.1]]), np.array([0.3]))
    s = states(((0.5, 0.0, 0.1), (0, 0, 0), 0.3))
    heights = [step(fm, 2.0 + f * CFG.takeoff_duration_s, s, 0.0)[1]['position'][0, 2]
               for f in (0.0, 0.5, 1.0, 2.0)]
    assert heights == pytest.approx([0.1, 0.1 + 0.5 * (CFG.takeoff_altitude_m - 0.1),
                                     CFG.takeoff_altitude_m, CFG.takeoff_altitude_m])


def test_no_state_yet_keeps_the_motors_off_and_the_flight_state():
    fm = FlightManager(CFG, Mission(HELIX, PERIOD), HOVER_N, initial=FlightState.MISSION)
    active, _ = step(fm, 0.5, states(((0, 0, 0), (0, 0, 0), 0.0)), np.inf)
    assert not active[0] and fm.state == FlightState.MISSION and not fm.events


def test_the_mission_is_the_sampled_trajectory_on_its_grid_and_close_between():
    """On the grid (started at t = 2 s, across blocks, past the duration of any table) the
    record is the sampled one to the last bit of rounding; between two grid points (a
    jittery real-time stamp) it is within 1e-9 m, 1e-6 m/s and 1e-3 m/s² of the sample; two
    vehicles that started at different times each get their own."""
    mission = Mission(HELIX, PERIOD)
    grid = [0.0, PERIOD, 1.5, Mission.BLOCK * PERIOD, 3.998, 40.0]
    for elapsed in grid:
        table, rows = mission.rows(elapsed + 2.0, [2.0])
        exact = HELIX.sample(elapsed).records()[0]
        for name in REFERENCE.names:
            np.testing.assert_allclose(table[rows[0]][name], exact[name], rtol=1e-12,
                                       atol=1e-15)
    rng = np.random.default_rng(0)
    for elapsed in rng.uniform(0.0, 30.0, 200):
        table, rows = mission.rows(elapsed, [0.0])
        exact = HELIX.sample(elapsed).records()[0]
        got = table[rows[0]]
        for name, tol in (('position', 1e-9), ('velocity', 1e-6), ('acceleration', 1e-3),
                          ('yaw', 1e-9), ('yaw_rate', 1e-6)):
            np.testing.assert_allclose(got[name], exact[name], atol=tol, err_msg=name)
    table, rows = mission.rows(9.0, [8.9987, 0.0])
    np.testing.assert_allclose(table[rows[1]]['position'], HELIX.sample(9.0).position[0],
                               atol=1e-9)
    np.testing.assert_allclose(table[rows[0]]['position'], HELIX.sample(0.0013).position[0],
                               atol=1e-9)


def test_a_flight_plan_is_validated():
    plan = parse(FlightPlan, {'initial_state': 'disarmed', 'commands': [
        {'t_s': 0.5, 'command': 'arm'}, {'t_s': 1.0, 'command': 'takeoff'}]}, 'x.yaml',
        'flight_plan')
    assert [c.command for c in plan.commands] == ['arm', 'takeoff']
    with pytest.raises(ConfigError, match=r'flight_plan.commands\[0\].command'):
        parse(FlightPlan, {'commands': [{'t_s': 0.5, 'command': 'fly'}]}, 'x.yaml',
              'flight_plan')
    with pytest.raises(ConfigError, match='time order'):
        parse(FlightPlan, {'commands': [{'t_s': 2.0, 'command': 'arm'},
                                        {'t_s': 1.0, 'command': 'takeoff'}]}, 'x.yaml',
              'flight_plan')


def onboard(n: int, plan: FlightPlan) -> Onboard:
    scenario = parse(SmcScenario, {
        'airframe': str(CONFIG / 'airframes' / 'pelican.yaml'),
        'controller': str(CONFIG / 'controllers' / 'pelican_robust.yaml'),
        'duration_s': 10.0, 'trajectory': {'type': 'hover', 'position': [0.0, 0.0, 1.0]}},
        'scenario.yaml')
    return Onboard(scenario, CFG, False, plan, n)


def test_the_onboard_stack_runs_its_flight_plan_at_the_stamps():
    plan = FlightPlan('disarmed', tuple(parse(FlightPlan, {'commands': [
        {'t_s': 0.1, 'command': 'arm'}, {'t_s': 0.2, 'command': 'takeoff'}]}, 'x.yaml',
        'flight_plan').commands))
    ob = onboard(2, plan)
    ob.warm_up()
    ground = states(((0, 0, 0), (0, 0, 0), 0.0), ((1.0, 0, 0), (0, 0, 0), 0.0))
    seen = []
    for k in range(30):
        ob.on_truth(k * 0.01, ground)
        out = ob.step(k * 0.01)
        seen.append((STATES[out.flight_state[0]].value, bool(out.active[0])))
        assert np.all(np.isfinite(out.command['voltage']))
    assert seen[9] == ('disarmed', False) and seen[10] == ('armed', False)
    assert seen[20] == ('takeoff', True)
    assert [(e.t, e.vehicle, e.after) for e in ob.flight.events] == [
        (0.1, 0, 'armed'), (0.1, 1, 'armed'), (0.2, 0, 'takeoff'), (0.2, 1, 'takeoff')]
    # Each vehicle took off from where it stood.
    np.testing.assert_allclose(out.reference['position'][:, 0], [0.0, 1.0])
    assert np.all(out.command['thrust'] > 0.0)
