"""The controller's estimator on a replayed mocap file with occlusion gaps, against the ground
truth the file was made from: a Nexus Segments CSV (mm, degrees, helical angles) of a known
trajectory with a 0.2 s occlusion and scattered lost frames, read back, conditioned, and
applied to the estimator at its stamps with a noisy, biased 500 Hz IMU computed from the same
trajectory. The velocity error is printed (``-s``) and bounded."""

from __future__ import annotations

import math

import numpy as np

from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_core.types import VehicleState
from quad_mocap_bridge import sources
from quad_mocap_bridge.conditioning import PoseConditioner
from quad_mocap_bridge.replay import schedule
from quad_smc.estimator import EstimatorConfig, StateEstimator

G = 9.80665
MOCAP_HZ, IMU_HZ, DURATION_S = 100, 500, 6.0
GAP = range(300, 320)  # frames 301–320: 0.2 s occluded


def truth(t: float) -> tuple[np.ndarray, ...]:
    """(position, velocity, acceleration, euler, euler rates) of a Lissajous flight with
    rolling, pitching and a steady yaw turn: up to 1.5 m/s and 2.3 m/s²."""
    w = np.array([1.5, 1.1, 0.7])
    amp = np.array([1.0, 1.0, 0.2])
    p = amp * np.sin(w * t) + [0.0, 0.0, 1.0]
    v, a = amp * w * np.cos(w * t), -amp * w**2 * np.sin(w * t)
    e = np.array([0.2 * math.sin(2.1 * t), 0.2 * math.sin(1.7 * t + 0.5), 0.3 * t])
    de = np.array([0.42 * math.cos(2.1 * t), 0.34 * math.cos(1.7 * t + 0.5), 0.3])
    return p, v, a, e, de


def rotation(e: np.ndarray) -> np.ndarray:
    w, x, y, z = quat_from_euler(*e)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def write_nexus(path) -> None:
    """The trajectory as Vicon Nexus would export it: helical angles in degrees, mm."""
    rows = ['Segments', str(MOCAP_HZ), ',,quad:quad,,,,,',
            'Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ', ',,deg,deg,deg,mm,mm,mm']
    for k in range(round(DURATION_S * MOCAP_HZ)):
        if k in GAP or k % 37 == 36:
            rows.append(f'{k + 1},0,,,,,,')
            continue
        p, _, _, e, _ = truth(k / MOCAP_HZ)
        w, *v = quat_from_euler(*e)
        angle = 2 * math.atan2(np.linalg.norm(v), w)
        helical = np.degrees(angle * np.array(v) / max(np.linalg.norm(v), 1e-300))
        rows.append(f'{k + 1},0,' + ','.join(f'{c:.6f}' for c in helical) + ','
                    + ','.join(f'{c:.4f}' for c in p * 1000))
    path.write_text('\n'.join(rows) + '\n')


def test_estimator_on_a_replayed_file_with_gaps(tmp_path):
    write_nexus(tmp_path / 'flight.csv')
    rec = sources.read(tmp_path / 'flight.csv')
    assert len(rec.gaps) == len(GAP) + sum(1 for k in range(600) if k % 37 == 36 and
                                           k not in GAP)
    poses = list(schedule(rec, 0.0, False, start_ns=0, latency_s=0.0))
    rng = np.random.default_rng(3)
    gyro_bias, accel_bias = rng.normal(0, 5e-3, 3), rng.normal(0, 0.1, 3)
    p, v, _, e, de = truth(0.0)
    est = StateEstimator(EstimatorConfig(), 1, G, 0.0, VehicleState(
        p[None], v[None], e[None], de[None]))
    conditioner = PoseConditioner()
    errors, in_gap, i = [], [], 0
    for k in range(1, round(DURATION_S * IMU_HZ)):
        t = k / IMU_HZ
        while i < len(poses) and poses[i].stamp_ns * 1e-9 <= t + 1e-9:
            pose = poses[i].frame.poses
            if pose:
                got = conditioner.condition(poses[i].stamp_ns * 1e-9, pose[0].position,
                                            pose[0].quaternion, received=t)
                assert got is not None
                est.mocap(got.stamp, got.position[None], got.quaternion[None])
            i += 1
        p, v, a, e, de = truth(t)
        gyro = np.array(body_rates_from_euler(*e[:2], *de)) + gyro_bias
        accel = rotation(e).T @ (a + [0.0, 0.0, G]) + accel_bias
        est.imu(t, (gyro + rng.normal(0, 7.6e-3, 3))[None], (accel + rng.normal(0, 0.089, 3))
                [None])
        error = np.linalg.norm(est.state().velocity[0] - v)
        if t >= 1.0:  # after the biases have settled
            errors.append(error)
            in_gap.append(GAP.start / MOCAP_HZ <= t < GAP.stop / MOCAP_HZ + 0.05)
    errors, in_gap = np.array(errors), np.array(in_gap)
    rmse, worst_gap = float(np.sqrt(np.mean(errors**2))), float(errors[in_gap].max())
    print(f'velocity error: RMSE {rmse * 1e3:.1f} mm/s over {DURATION_S - 1:g} s, worst '
          f'{worst_gap * 1e3:.1f} mm/s through the 0.2 s occlusion, '
          f'{conditioner.counters.published} poses, {len(rec.gaps)} occluded samples')
    assert conditioner.counters.rejected() == 0
    assert rmse < 0.015  # measured 5.1 mm/s
    assert worst_gap < 0.04  # measured 13.1 mm/s
    assert all(n[0] == 0 for n in est.rejected.values())
