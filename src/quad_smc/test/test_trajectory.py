"""Reference trajectories: eq. (14), derivatives, segment junctions and config validation."""

from __future__ import annotations

import copy
import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from quad_core.config import ConfigError, parse
from quad_smc.trajectory import (
    HelixConfig,
    HelixTrajectory,
    HoverConfig,
    SegmentsConfig,
    SegmentsTrajectory,
    Trajectory,
    TrajectoryConfig,
    build_trajectory,
)

PI = math.pi

#: A Fig. 10-like mission (errata, Section 4) with the paper's circle centres and radii. Lines
#: enter each circle at its bottom or top point, where the tangent is along x; the climb from the
#: 15 m circle to the 10 m one needs a stop, since a circle is left horizontally.
MISSION = {
    'start': [-10.0, 5.0, 0.0],
    'yaw_rad': 0.5,
    'segments': [
        {'type': 'takeoff', 'altitude_m': 15.0, 'duration_s': 6.0},                     # A-B
        {'type': 'hover', 'duration_s': 2.0},
        {'type': 'line', 'to': [-8.0, 5.0, 15.0], 'duration_s': 4.0, 'end_speed_m_s': 1.0},
        {'type': 'line', 'to': [-4.0, 5.0, 15.0], 'duration_s': 4.0},                   # B-C
        {'type': 'line', 'to': [5.0, 5.0, 15.0], 'duration_s': 6.0, 'end_speed_m_s': 2.0},  # C-D
        {'type': 'circle', 'center': [5.0, 10.0, 15.0], 'radius_m': 5.0, 'sweep_rad': PI,
         'duration_s': 2.5 * PI},                                                       # D-E
        {'type': 'line', 'to': [3.0, 15.0, 15.0], 'duration_s': 2.0, 'end_speed_m_s': 0.0},
        {'type': 'line', 'to': [3.0, 20.0, 10.0], 'duration_s': 5.0, 'end_speed_m_s': 0.0},
        {'type': 'line', 'to': [-5.0, 20.0, 10.0], 'duration_s': 8.0, 'end_speed_m_s': 2.0},  # E-F
        {'type': 'circle', 'center': [-5.0, 10.0, 10.0], 'radius_m': 10.0, 'sweep_rad': PI,
         'duration_s': 5.0 * PI},                                                       # F-G
        {'type': 'line', 'to': [-3.0, 0.0, 10.0], 'duration_s': 2.0, 'end_speed_m_s': 0.0},
        {'type': 'landing', 'duration_s': 10.0},                                        # G-H
    ],
}


@dataclass(frozen=True)
class Scenario:
    """A stand-in for a scenario file holding a tagged-union trajectory."""

    trajectory: TrajectoryConfig


def mission(**changes: dict) -> dict:
    """MISSION with segments replaced (``{index: segment}``) or inserted (``{index + 0.5: …}``)."""
    data = copy.deepcopy(MISSION)
    for key, seg in sorted(changes.get('segments', {}).items(), reverse=True):
        if isinstance(key, float):
            data['segments'].insert(int(key) + 1, seg)
        else:
            data['segments'][key] = seg
    return data


def build(data: dict) -> Trajectory:
    return build_trajectory(parse(SegmentsConfig, data, 'mission.yaml'))


def interior_times(traj: Trajectory, margin: float = 1e-3, per_segment: int = 41) -> np.ndarray:
    """Times inside every segment, away from junctions, where acceleration may jump."""
    if not isinstance(traj, SegmentsTrajectory):
        return np.linspace(0.0, 40.0, 201)
    edges = traj.breakpoints_s
    return np.concatenate([np.linspace(a + margin, b - margin, per_segment)
                           for a, b in itertools.pairwise(edges)])


TRAJECTORIES = {
    'helix-paper': lambda: build_trajectory(HelixConfig()),
    'helix-fast': lambda: build_trajectory(HelixConfig(2.0, -0.7, 1.0, 0.3, 0.1)),
    'hover': lambda: build_trajectory(HoverConfig(position=(1.0, -2.0, 0.7), yaw_rad=0.3)),
    'mission': lambda: build(MISSION),
}


# --- eq. (14) ------------------------------------------------------------------------------------

@pytest.mark.parametrize('t', [0.0, 1.3, 10.0, 47.5])
def test_helix_matches_eq_14(t: float) -> None:
    ref = build_trajectory(HelixConfig()).sample(t)
    expected = [0.05 * math.cos(0.2 * t), 0.05 * math.sin(0.2 * t), 0.2 + 0.001 * t]
    np.testing.assert_allclose(ref.position[0], expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ref.velocity[0], [-0.01 * math.sin(0.2 * t),
                                                 0.01 * math.cos(0.2 * t), 0.001], atol=1e-15)
    assert ref.yaw[0] == pytest.approx(PI / 3, abs=1e-15)
    assert ref.yaw_rate[0] == 0.0 and ref.yaw_acceleration[0] == 0.0


def test_helix_defaults_are_the_papers() -> None:
    cfg = parse(HelixConfig, {}, 'helix.yaml')
    assert (cfg.radius_m, cfg.angular_rate_rad_s, cfg.altitude_m, cfg.climb_rate_m_s) == (
        0.05, 0.2, 0.2, 0.001)
    assert cfg.yaw_rad == PI / 3


@pytest.mark.parametrize('name', TRAJECTORIES)
def test_sample_shapes(name: str) -> None:
    traj = TRAJECTORIES[name]()
    one, many = traj.sample(1.0), traj.sample(np.linspace(0.0, 3.0, 7))
    for ref, n in ((one, 1), (many, 7)):
        assert ref.position.shape == ref.velocity.shape == ref.acceleration.shape == (n, 3)
        assert ref.yaw.shape == ref.yaw_rate.shape == ref.yaw_acceleration.shape == (n,)
    np.testing.assert_array_equal(one.position[0], many.position[2])
    with pytest.raises(ValueError, match='1-D'):
        traj.sample(np.zeros((2, 2)))


# --- analytic derivatives ------------------------------------------------------------------------

@pytest.mark.parametrize('name', TRAJECTORIES)
def test_velocity_and_acceleration_are_derivatives(name: str) -> None:
    traj, h = TRAJECTORIES[name](), 1e-5
    t = interior_times(traj)
    lo, mid, hi = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
    np.testing.assert_allclose((hi.position - lo.position) / (2 * h), mid.velocity,
                               rtol=0, atol=1e-7)
    np.testing.assert_allclose((hi.velocity - lo.velocity) / (2 * h), mid.acceleration,
                               rtol=0, atol=1e-7)
    np.testing.assert_allclose((hi.yaw - lo.yaw) / (2 * h), mid.yaw_rate, atol=1e-9)


# --- segments ------------------------------------------------------------------------------------

def test_mission_builds_with_the_expected_segments() -> None:
    traj = build(MISSION)
    assert traj.segment_names == ['takeoff', 'hover', 'line', 'line', 'line', 'circle', 'line',
                                  'line', 'line', 'circle', 'line', 'landing']
    assert traj.duration_s == pytest.approx(49.0 + 7.5 * PI)
    mids = (traj.breakpoints_s[:-1] + traj.breakpoints_s[1:]) / 2
    np.testing.assert_array_equal(traj.segment_at(mids), np.arange(12))
    np.testing.assert_array_equal(traj.segment_at(np.array([-1.0, 0.0, 6.0, 1e3])),
                                  [0, 0, 1, 11])
    assert traj.segment_at(3.0).shape == (1,)


def test_mission_is_continuous_at_every_junction() -> None:
    traj = build(MISSION)
    joints = traj.breakpoints_s[1:-1]
    before, after = traj.sample(np.nextafter(joints, -np.inf)), traj.sample(joints)
    np.testing.assert_allclose(before.position, after.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(before.velocity, after.velocity, rtol=0, atol=1e-9)


def test_mission_start_and_end_hold_at_rest() -> None:
    traj = build(MISSION)
    ref = traj.sample(np.array([-5.0, 0.0, traj.duration_s, traj.duration_s + 5.0]))
    np.testing.assert_allclose(ref.position, [[-10, 5, 0], [-10, 5, 0], [-3, 0, 0], [-3, 0, 0]],
                               atol=1e-9)
    np.testing.assert_allclose(ref.velocity, 0.0, atol=1e-12)
    np.testing.assert_allclose(ref.acceleration[[0, 3]], 0.0, atol=0)
    assert np.all(ref.yaw == 0.5)


def segment_samples(traj: SegmentsTrajectory, i: int, n: int = 101):
    a, b = traj.breakpoints_s[i], traj.breakpoints_s[i + 1]
    return traj.sample(np.linspace(a, np.nextafter(b, -np.inf), n))


def test_takeoff_is_minimum_jerk() -> None:
    traj = build(MISSION)
    ref = segment_samples(traj, 0)
    np.testing.assert_allclose(ref.position[:, :2], [[-10, 5]] * 101, atol=0)
    np.testing.assert_allclose(ref.velocity[[0, -1]], 0.0, atol=1e-9)
    np.testing.assert_allclose(ref.acceleration[[0, -1]], 0.0, atol=1e-9)
    assert ref.position[50, 2] == pytest.approx(7.5)
    assert ref.velocity[50, 2] == pytest.approx(15 / 8 * 15 / 6)   # peak 15L/(8T) at T/2


def test_accelerated_lines_have_constant_acceleration() -> None:
    traj = build(MISSION)
    for i, accel in ((2, [0.25, 0, 0]), (4, [1 / 6, 0, 0]), (6, [1.0, 0, 0]), (10, [-1.0, 0, 0])):
        ref = segment_samples(traj, i)
        np.testing.assert_allclose(ref.acceleration, [accel] * 101, rtol=0, atol=1e-12)


def test_uniform_line_has_constant_velocity() -> None:
    ref = segment_samples(build(MISSION), 3)
    np.testing.assert_allclose(ref.velocity, [[1.0, 0.0, 0.0]] * 101, atol=1e-12)
    np.testing.assert_allclose(ref.acceleration, 0.0, atol=1e-12)


@pytest.mark.parametrize('i, center, radius', [(5, (5, 10, 15), 5.0), (9, (-5, 10, 10), 10.0)])
def test_circles_are_uniform_and_horizontal(i: int, center: tuple, radius: float) -> None:
    ref = segment_samples(build(MISSION), i)
    rel = ref.position - np.array(center, dtype=float)
    np.testing.assert_allclose(np.hypot(rel[:, 0], rel[:, 1]), radius, atol=1e-12)
    np.testing.assert_allclose(rel[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ref.velocity, axis=1), 2.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ref.acceleration, axis=1), 4.0 / radius, atol=1e-12)
    turn = np.cross(ref.velocity, ref.acceleration)[:, 2]
    assert np.all(turn > 0)   # counter-clockwise seen from above


def test_clockwise_circle() -> None:
    data = {'start': [0.0, 0.0, 1.0], 'segments': [
        {'type': 'line', 'to': [2.0, 0.0, 1.0], 'duration_s': 2.0, 'end_speed_m_s': 2.0},
        {'type': 'circle', 'center': [2.0, -1.0, 1.0], 'radius_m': 1.0, 'sweep_rad': -PI / 2,
         'duration_s': PI / 4}]}
    traj = build(data)
    end = traj.sample(np.array([traj.duration_s, traj.duration_s + 1.0]))
    np.testing.assert_allclose(end.position, [[3.0, -1.0, 1.0]] * 2, atol=1e-12)
    np.testing.assert_allclose(end.velocity[0], [0.0, -2.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(end.velocity[1], 0.0)   # then holds the final point


# --- bounds of eq. (13) --------------------------------------------------------------------------

def test_helix_bounds_are_analytic() -> None:
    cfg = HelixConfig(radius_m=2.0, angular_rate_rad_s=-0.7, climb_rate_m_s=0.3)
    helix = build_trajectory(cfg)
    r, w = 2.0, 0.7
    v_bar, a_bar = helix.bounds(60.0)
    np.testing.assert_allclose(v_bar, [r * w, r * w, 0.3], rtol=1e-15)
    np.testing.assert_allclose(a_bar, [r * w * w, r * w * w, 0.0], rtol=1e-15)
    dense_v, dense_a = Trajectory.bounds(helix, 60.0)
    np.testing.assert_allclose(dense_v, v_bar, rtol=1e-6)
    np.testing.assert_allclose(dense_a, a_bar, rtol=1e-6)
    short_v, _ = helix.bounds(1.0)   # phase 0.7 rad < π/2: x velocity peaks at the end
    np.testing.assert_allclose(short_v, [r * w * math.sin(w), r * w, 0.3], rtol=1e-15)
    np.testing.assert_allclose(Trajectory.bounds(helix, 1.0)[0], short_v, rtol=1e-12)
    assert isinstance(helix, HelixTrajectory)


def test_paper_helix_bounds() -> None:
    v_bar, a_bar = build_trajectory(HelixConfig()).bounds()
    np.testing.assert_allclose(v_bar, [0.01, 0.01, 0.001], rtol=1e-15)
    np.testing.assert_allclose(a_bar, [0.002, 0.002, 0.0], rtol=1e-15)


def test_mission_bounds() -> None:
    v_bar, a_bar = build(MISSION).bounds()
    np.testing.assert_allclose(v_bar, [2.0, 2.0, 15 * 15 / (8 * 6)], rtol=1e-6)
    np.testing.assert_allclose(a_bar, [1.0, 1.2, 10 / math.sqrt(3) * 15 / 36], rtol=1e-6)


def test_bounds_need_a_finite_horizon() -> None:
    with pytest.raises(ValueError, match='finite'):
        build_trajectory(HoverConfig(position=(0.0, 0.0, 1.0))).bounds()
    v_bar, a_bar = build_trajectory(HoverConfig(position=(0.0, 0.0, 1.0))).bounds(10.0)
    assert not v_bar.any() and not a_bar.any()


# --- validation ----------------------------------------------------------------------------------

BAD = {
    'circle off the rim': (
        {5: {'type': 'circle', 'center': [5.0, 10.2, 15.0], 'radius_m': 5.0, 'sweep_rad': PI,
             'duration_s': 2.5 * PI}},
        r'segments\[5\] \(circle\): starts 0.2 m off the rim'),
    'line not tangent to the circle': (
        {6: {'type': 'line', 'to': [5.0, 18.0, 15.0], 'duration_s': 2.0, 'end_speed_m_s': 0.0}},
        r'segments\[6\] \(line\): velocity jumps by 2 m/s.*along the incoming'),
    'circle entered at the wrong speed': (
        {5: {'type': 'circle', 'center': [5.0, 10.0, 15.0], 'radius_m': 5.0, 'sweep_rad': PI,
             'duration_s': 10.0}},
        r'segments\[5\] \(circle\): velocity jumps .* entered tangentially'),
    'circle entered the wrong way round': (
        {5: {'type': 'circle', 'center': [5.0, 10.0, 15.0], 'radius_m': 5.0, 'sweep_rad': -PI,
             'duration_s': 2.5 * PI}},
        r'segments\[5\] \(circle\): velocity jumps by 4 m/s'),
    'hover while moving': (
        {3.5: {'type': 'hover', 'duration_s': 1.0}},
        r'segments\[4\] \(hover\): velocity jumps by 1 m/s'),
    'landing from a circle': (
        {6: {'type': 'landing', 'duration_s': 5.0}},
        r'segments\[6\] \(landing\): velocity jumps .* must start at rest'),
    'uniform line of the wrong duration': (
        {3: {'type': 'line', 'to': [-4.0, 5.0, 15.0], 'duration_s': 5.0}},
        r'segments\[3\] \(line\): uniform motion .* set duration_s to 4\b'),
    'uniform line from rest': (
        {2: {'type': 'line', 'to': [-8.0, 5.0, 15.0], 'duration_s': 4.0}},
        r'segments\[2\] \(line\): starts at rest.*end_speed_m_s'),
    'line that overshoots': (
        {3: {'type': 'line', 'to': [-7.0, 5.0, 15.0], 'duration_s': 4.0, 'end_speed_m_s': 1.0}},
        r'segments\[3\] \(line\): would reverse'),
    'zero-length line': (
        {2: {'type': 'line', 'to': [-10.0, 5.0, 15.0], 'duration_s': 4.0, 'end_speed_m_s': 1.0}},
        r'segments\[2\] \(line\): ends where it starts'),
    'takeoff downwards': (
        {1: {'type': 'takeoff', 'altitude_m': 10.0, 'duration_s': 4.0}},
        r'segments\[1\] \(takeoff\): climbs to 10 m from z = 15 m'),
    'negative duration': (
        {1: {'type': 'hover', 'duration_s': -2.0}},
        r'mission.yaml: segments\[1\].duration_s: must be in \(0, '),
    'negative end speed': (
        {2: {'type': 'line', 'to': [-8.0, 5.0, 15.0], 'duration_s': 4.0, 'end_speed_m_s': -1.0}},
        r'segments\[2\].end_speed_m_s: must be in \[0, '),
    'unknown segment type': (
        {1: {'type': 'spiral', 'duration_s': 2.0}},
        r'segments\[1\].type: must be one of takeoff, landing, hover, line, circle'),
    'unknown key': (
        {1: {'type': 'hover', 'duration': 2.0}},
        r'segments\[1\].duration: unknown key'),
    'zero sweep': (
        {5: {'type': 'circle', 'center': [5.0, 10.0, 15.0], 'radius_m': 5.0, 'sweep_rad': 0.0,
             'duration_s': 2.0}},
        r'segments\[5\] \(circle\): sweep_rad must be non-zero'),
    'circle at the wrong height': (
        {5: {'type': 'circle', 'center': [5.0, 10.0, 14.0], 'radius_m': 5.0, 'sweep_rad': PI,
             'duration_s': 2.5 * PI}},
        r'segments\[5\] \(circle\): starts 1 m off the rim'),
}


@pytest.mark.parametrize('case', BAD)
def test_bad_mission_is_refused(case: str) -> None:
    changes, message = BAD[case]
    with pytest.raises(ConfigError, match=message):
        build(mission(segments=changes))


def test_empty_mission_is_refused() -> None:
    with pytest.raises(ConfigError, match='mission.yaml: segments: give at least one'):
        build({'segments': []})


def test_errors_name_the_file_and_the_key_through_a_tagged_union() -> None:
    bad = mission(segments=BAD['circle off the rim'][0])
    with pytest.raises(ConfigError, match=r'^scenario.yaml: trajectory: segments\[5\] \(circle\)'):
        parse(Scenario, {'trajectory': {'type': 'segments', **bad}}, 'scenario.yaml')
    with pytest.raises(ConfigError, match=r'trajectory.segments\[1\].duration_s'):
        parse(Scenario, {'trajectory': {'type': 'segments', **mission(
            segments={1: {'type': 'hover', 'duration_s': 0.0}})}}, 'scenario.yaml')
    with pytest.raises(ConfigError, match='trajectory.type: must be one of helix, hover, segm'):
        parse(Scenario, {'trajectory': {'type': 'lissajous'}}, 'scenario.yaml')


def test_tagged_union_builds_each_kind() -> None:
    for body, kind in (({'type': 'helix'}, HelixTrajectory),
                       ({'type': 'hover', 'position': [0, 0, 0.7]}, Trajectory),
                       ({'type': 'segments', **MISSION}, SegmentsTrajectory)):
        traj = build_trajectory(parse(Scenario, {'trajectory': body}, 's.yaml').trajectory)
        assert isinstance(traj, kind)
    with pytest.raises(TypeError):
        build_trajectory('helix')   # type: ignore[arg-type]
