"""quad_tools.trajectory_metrics against evo itself, on trajectories generated here."""

from __future__ import annotations

import numpy as np
import pytest
from evo.core import metrics, sync
from evo.core.trajectory import PoseTrajectory3D
from scipy.spatial.transform import Rotation

from quad_tools import trajectory_metrics as tm

T0 = 1_700_000_000.0
AGREE = 1e-6  # the bound; the two agree to about 1e-15 here


def smooth_path(t: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random smooth 3D path and attitude: a few sines per axis."""
    rng = np.random.default_rng(seed)
    s = (t - T0)[:, None]
    amp, freq, phase = rng.uniform(0.2, 2, (3, 6)), rng.uniform(0.05, 0.8, (3, 6)), \
        rng.uniform(0, 6.3, (3, 6))
    position = np.stack([np.sum(amp[0, i * 2:i * 2 + 2] * np.sin(
        freq[0, i * 2:i * 2 + 2] * s + phase[0, i * 2:i * 2 + 2]), axis=1) for i in range(3)],
        axis=1)
    euler = np.column_stack([0.2 * np.sin(freq[1, 0] * s[:, 0] + phase[1, 0]),
                             0.2 * np.cos(freq[1, 1] * s[:, 0] + phase[1, 1]),
                             freq[1, 2] * 3 * s[:, 0]])
    q = Rotation.from_euler('xyz', euler).as_quat()[:, [3, 0, 1, 2]]
    return position, q


def estimate_of(t: np.ndarray, seed: int, transform: Rotation, scale: float,
                noise: float) -> tuple[np.ndarray, np.ndarray]:
    """The path seen in another frame (rotated, scaled, moved) with noise in every pose."""
    rng = np.random.default_rng(seed + 100)
    p, q = smooth_path(t, seed)
    p = scale * transform.apply(p) + [1.0, -2.0, 0.5] + rng.normal(0, noise, p.shape)
    r = transform * Rotation.from_quat(q[:, [1, 2, 3, 0]]) * Rotation.from_rotvec(
        rng.normal(0, noise, (len(q), 3)))
    return p, r.as_quat()[:, [3, 0, 1, 2]]


@pytest.fixture(scope='module')
def pair():
    """A 200 Hz reference and an irregular, sparser estimate of the same path, 3 s."""
    rng = np.random.default_rng(7)
    t_ref = T0 + np.arange(600) * 0.005
    t_est = T0 + np.sort(rng.uniform(-0.3, 3.3, 420))
    pr, qr = smooth_path(t_ref, 3)
    pe, qe = estimate_of(t_est, 3, Rotation.from_euler('xyz', [0.3, -0.2, 1.0]), 1.3, 0.01)
    return (t_ref, pr, qr), (t_est, pe, qe)


def evo_errors(ref, est, settings: tm.Settings) -> dict[str, np.ndarray]:
    """What evo_ape and evo_rpe compute for these settings."""
    traj_ref, traj_est = PoseTrajectory3D(*ref[1:], ref[0]), PoseTrajectory3D(*est[1:], est[0])
    traj_ref, traj_est = sync.associate_trajectories(
        traj_ref, traj_est, max_diff=settings.max_diff_s, offset_2=settings.offset_s)
    if settings.alignment != 'none':
        traj_est.align(traj_ref, correct_scale=settings.alignment == 'sim3')
    unit = metrics.Unit.frames if settings.delta_unit == 'frames' else metrics.Unit.meters
    out = {'t_ref': traj_ref.timestamps, 't_est': traj_est.timestamps}
    for name, relation in (('translation', metrics.PoseRelation.translation_part),
                           ('rotation', metrics.PoseRelation.rotation_angle_rad)):
        ape = metrics.APE(relation)
        ape.process_data((traj_ref, traj_est))
        rpe = metrics.RPE(relation, settings.delta, unit, all_pairs=settings.all_pairs)
        rpe.process_data((traj_ref, traj_est))
        out[f'ape_{name}'], out[f'rpe_{name}'] = ape.error, rpe.error
        out[f'ape_{name}_stats'] = ape.get_all_statistics()
    return out


@pytest.mark.parametrize('alignment,delta,unit,all_pairs', [
    ('none', 1, 'frames', False), ('se3', 5, 'frames', True), ('sim3', 0.4, 'meters', False),
    ('se3', 0.25, 'meters', True), ('sim3', 3, 'frames', False)])
def test_agrees_with_evo(pair, alignment, delta, unit, all_pairs):
    ref, est = pair
    settings = tm.Settings(max_diff_s=0.002, offset_s=0.0007, alignment=alignment,
                           delta=delta, delta_unit=unit, all_pairs=all_pairs)
    ours = tm.compare(tm.PoseSeries(*ref), tm.PoseSeries(*est), settings)
    theirs = evo_errors(ref, est, settings)
    assert 150 < len(ours.ape_translation_m) < 420  # some poses had no partner
    np.testing.assert_array_equal(ours.reference.t, theirs['t_ref'])
    np.testing.assert_array_equal(ours.estimate.t, theirs['t_est'])
    for name in ('ape_translation', 'ape_rotation', 'rpe_translation', 'rpe_rotation'):
        mine = getattr(ours, f'{name}_{"m" if name.endswith("translation") else "rad"}')
        assert mine.shape == theirs[name].shape, name
        np.testing.assert_allclose(mine, theirs[name], rtol=0, atol=AGREE, err_msg=name)
    for key, value in tm.statistics(ours.ape_translation_m).items():
        assert value == pytest.approx(theirs['ape_translation_stats'][key], abs=AGREE), key
    if alignment == 'sim3':
        assert ours.alignment.scale == pytest.approx(1 / 1.3, rel=1e-2)


def test_association_ties_duplicates_and_range_as_evo():
    stamps_1 = np.array([0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 0.52, 0.9, 2.0])
    stamps_2 = np.array([0.05, 0.05, 0.1, 0.2, 0.2, 0.25, 0.51, 1.0])
    for max_diff in (0.0, 0.01, 0.05, 0.5):
        for offset in (0.0, 0.025, -0.05):
            expected = sync.matching_time_indices(stamps_1, stamps_2, max_diff, offset)
            got = tm.matching_indices(stamps_1, stamps_2, max_diff, offset)
            assert [list(g) for g in got] == [list(e) for e in expected], (max_diff, offset)


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    r = Rotation.from_euler('zyx', [2.0, -0.4, 0.7]).as_matrix()
    y = 0.7 * x @ r.T + [3.0, 1.0, -2.0]
    r_fit, t_fit, c = tm.umeyama(x, y, with_scale=True)
    np.testing.assert_allclose(r_fit, r, atol=1e-12)
    np.testing.assert_allclose(t_fit, [3.0, 1.0, -2.0], atol=1e-12)
    assert c == pytest.approx(0.7, abs=1e-12)


def test_alignment_applies_to_attitude_too():
    t = T0 + np.arange(100) * 0.01
    p, q = smooth_path(t, 5)
    turn = Rotation.from_euler('z', 1.2)
    moved = tm.PoseSeries(t, turn.apply(p) + 5.0, (turn * Rotation.from_quat(
        q[:, [1, 2, 3, 0]])).as_quat()[:, [3, 0, 1, 2]])
    result = tm.compare(tm.PoseSeries(t, p, q), moved, tm.Settings(alignment='se3'))
    assert np.max(result.ape_translation_m) < 1e-9 and np.max(result.ape_rotation_rad) < 1e-7
    unaligned = tm.compare(tm.PoseSeries(t, p, q), moved, tm.Settings())
    assert np.min(unaligned.ape_rotation_rad) == pytest.approx(1.2, abs=1e-9)


def test_rotation_angle_is_accurate_near_zero_and_pi():
    for angle in (1e-9, 1e-4, 1.0, np.pi - 1e-6, np.pi):
        r = Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()[None]
        assert tm.rotation_angle(r)[0] == pytest.approx(angle, rel=1e-6, abs=1e-12)


def test_what_cannot_be_compared_is_an_error():
    t = T0 + np.arange(10) * 0.1
    line = np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)])
    q = np.tile([1.0, 0, 0, 0], (10, 1))
    with pytest.raises(tm.TrajectoryError, match='no matching stamps'):
        tm.compare(tm.PoseSeries(t, line, q, 'ref'), tm.PoseSeries(t + 5, line, q, 'est'))
    with pytest.raises(tm.TrajectoryError, match='degenerate'):
        tm.compare(tm.PoseSeries(t, line, q), tm.PoseSeries(t, line, q),
                   tm.Settings(alignment='se3'))
    with pytest.raises(tm.TrajectoryError, match='no pose pairs'):
        tm.compare(tm.PoseSeries(t, line, q), tm.PoseSeries(t, line, q),
                   tm.Settings(delta=20))
    with pytest.raises(ValueError, match='delta'):
        tm.Settings(delta=1.5)
    with pytest.raises(ValueError, match='align'):
        tm.Settings(alignment='umeyama')


def test_alignment_quaternion_of_any_rotation():
    """Every branch of the matrix-to-quaternion step (trace or a diagonal element largest)."""
    t = np.zeros(1)
    for rotvec in ([0.1, 0.2, 0.3], [3.0, 0.1, 0.0], [0.0, 3.1, 0.2], [0.1, 0.0, -3.0]):
        r = Rotation.from_rotvec(rotvec)
        moved = tm.Alignment('se3', r.as_matrix()).apply(
            tm.PoseSeries(t, np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0, 0.0]])))
        assert tm.rotation_angle((Rotation.from_quat(moved.quaternion[:, [1, 2, 3, 0]]).inv()
                                  * r).as_matrix())[0] < 1e-12
