"""The IMU and mocap models against the plant: specific force and body rates, noise and bias
statistics, mocap rate, latency and dropouts, seeding and batch reproduction."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quad_core.airframe import Airframe, load_airframe
from quad_core.config import ConfigError, parse
from quad_core.rotation import body_rates_from_euler, quat_from_euler
from quad_sim import params
from quad_sim.plant import ATT, RATE, ROTOR, VEL, Plant
from quad_sim.sensors import (
    ImuConfig,
    MocapConfig,
    MocapDropout,
    Sensing,
    SensorSuite,
    true_imu,
    true_pose,
)

PELICAN = load_airframe('pelican')  # config.config_root() finds config/
G = PELICAN.gravity_m_s2
RATE_HZ = 500.0
STEP_S = 1e-3
NO_IMU_ERRORS = ImuConfig(gyro_noise_rad_s=0, gyro_bias_rad_s=0, gyro_bias_walk_rad_s2=0,
                          accel_noise_m_s2=0, accel_bias_m_s2=0, accel_bias_walk_m_s3=0)


def make_plant(n: int = 1, model: str = 'rigid_body', ground: bool = False,
               airframe: Airframe = PELICAN) -> Plant:
    return Plant(model, params.pack([airframe] * n), np.zeros((0, 6)), STEP_S, ground)


def hovering(plant: Plant, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A hover state and the voltages that hold it."""
    x = plant.initial_state(np.array([0.0, 0.0, 2.0]), yaw=yaw, hovering=True)
    return x, x[:, ROTOR:] / PELICAN.propulsion.kv_rad_s_per_v


def imu_series(sensing: Sensing, n: int, steps: int, yaw: float = 0.0
               ) -> tuple[SensorSuite, np.ndarray, np.ndarray]:
    """(steps, n, 3) gyro and accel samples of n vehicles held at hover."""
    plant = make_plant(n)
    x, hold = hovering(plant, yaw)
    suite = SensorSuite(sensing, plant, RATE_HZ)
    gyro, accel = np.empty((steps, n, 3)), np.empty((steps, n, 3))
    for k in range(steps):
        t = k / RATE_HZ
        (sample,) = suite.step(t, x).imu
        gyro[k], accel[k] = sample.gyro, sample.accel
        plant.advance(x, hold, t, 2)
    return suite, gyro, accel


# --- the IMU ------------------------------------------------------------------------------------

def test_imu_at_rest_reads_plus_g_with_the_configured_noise():
    """Hovering level (yaw 0.7): the accelerometer averages (0, 0, +g) and the gyro 0, each
    with the configured per-sample standard deviation (within 5 %) and no bias."""
    imu = dataclasses.replace(NO_IMU_ERRORS, gyro_noise_rad_s=0.01, accel_noise_m_s2=0.2)
    _, gyro, accel = imu_series(Sensing(imu=imu, seed=1), n=200, steps=60, yaw=0.7)
    gyro, accel = gyro.reshape(-1, 3), accel.reshape(-1, 3)  # 12000 samples per axis
    np.testing.assert_allclose(accel.mean(axis=0), [0.0, 0.0, G], atol=4 * 0.2 / 110)
    np.testing.assert_allclose(gyro.mean(axis=0), 0.0, atol=4 * 0.01 / 110)
    np.testing.assert_allclose(accel.std(axis=0), 0.2, rtol=0.05)
    np.testing.assert_allclose(gyro.std(axis=0), 0.01, rtol=0.05)


def test_imu_on_the_ground_and_in_free_fall():
    """Rotors stopped: resting on the ground the accelerometer reads +g; falling (no drag) it
    reads 0."""
    sensing = Sensing(imu=NO_IMU_ERRORS)
    for ground, height, expected in ((True, 0.0, [0.0, 0.0, G]), (False, 50.0, [0.0] * 3)):
        plant = make_plant(ground=ground, airframe=PELICAN.scaled(drag=0.0))
        x = plant.initial_state(np.array([0.0, 0.0, height]), yaw=1.0)
        suite = SensorSuite(sensing, plant, RATE_HZ)
        for k in range(20):
            (sample,) = suite.step(k / RATE_HZ, x).imu
            np.testing.assert_allclose(sample.accel[0], expected, atol=1e-9)
            plant.advance(x, np.zeros((1, 4)), k / RATE_HZ, 2)
        assert (x[0, 2] == 0.0) == ground


def _tumbling(model: str) -> tuple[Plant, np.ndarray]:
    plant = make_plant(model=model)
    x = plant.initial_state(np.array([0.0, 0.0, 10.0]), velocity=np.array([1.0, -2.0, 0.5]))
    roll, pitch, yaw = 0.4, -0.3, 2.0
    if model == 'rigid_body':
        x[0, ATT:ATT + 4] = quat_from_euler(roll, pitch, yaw)
        x[0, RATE:RATE + 3] = (0.8, -1.1, 0.6)
    else:
        x[0, ATT:ATT + 3] = (roll, pitch, yaw)
        x[0, RATE:RATE + 3] = (0.8, -1.1, 0.6)
    x[0, ROTOR:] = (500.0, 520.0, 480.0, 510.0)
    return plant, x


@pytest.mark.parametrize('model', ['rigid_body', 'paper'])
def test_specific_force_and_rates_of_a_tumbling_vehicle(model):
    """Tilted, rotating, moving and with uneven rotors: R f + g equals the plant's dv/dt (central
    difference, 1e-5) and the gyro the body rates (W(φ, θ)·Euler rates for eq. (1))."""
    plant, x = _tumbling(model)
    gyro, accel = true_imu(plant, x, 0.0)
    _, quat = true_pose(plant, x)
    w, qx, qy, qz = quat[0]
    R = np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - w * qz), 2 * (qx * qz + w * qy)],
                  [2 * (qx * qy + w * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - w * qx)],
                  [2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), 1 - 2 * (qx * qx + qy * qy)]])
    h = 1e-3
    ahead, behind = x.copy(), x.copy()
    plant.advance(ahead, ahead[:, ROTOR:] / PELICAN.propulsion.kv_rad_s_per_v, 0.0, 1)
    back = Plant(model, plant.params, plant.disturbances, -h, False)
    back.advance(behind, behind[:, ROTOR:] / PELICAN.propulsion.kv_rad_s_per_v, 0.0, 1)
    dvdt = (ahead[0, VEL:VEL + 3] - behind[0, VEL:VEL + 3]) / (2 * h)
    np.testing.assert_allclose(R @ accel[0] + [0.0, 0.0, -G], dvdt, atol=1e-5)
    assert abs(accel[0, 2]) > 1.0 and np.abs(accel[0, :2]).max() > 0.05
    rates = x[0, RATE:RATE + 3]
    if model == 'paper':
        rates = body_rates_from_euler(x[0, ATT], x[0, ATT + 1], *x[0, RATE:RATE + 3])
    np.testing.assert_allclose(gyro[0], rates, rtol=0, atol=1e-12)


def test_gyro_and_accel_biases_are_constant_per_vehicle():
    """No random walk: each vehicle's error has a constant mean (the first and second halves
    agree), equal to its drawn bias; the biases across 400 vehicles have the configured std."""
    imu = dataclasses.replace(NO_IMU_ERRORS, gyro_noise_rad_s=0.002, gyro_bias_rad_s=0.01,
                              accel_noise_m_s2=0.02, accel_bias_m_s2=0.2)
    suite, gyro, accel = imu_series(Sensing(imu=imu, seed=2), n=400, steps=100)
    accel = accel - [0.0, 0.0, G]
    for series, bias, noise in ((gyro, suite.gyro_bias, 0.002), (accel, suite.accel_bias, 0.02)):
        tol = 5 * noise / math.sqrt(50)
        np.testing.assert_allclose(series[:50].mean(axis=0), bias, atol=tol)
        np.testing.assert_allclose(series[50:].mean(axis=0), bias, atol=tol)
        assert np.abs(series[-1] - series[0]).max() < 12 * noise  # it does not wander
    np.testing.assert_allclose(suite.gyro_bias.std(), 0.01, rtol=0.1)
    np.testing.assert_allclose(suite.accel_bias.std(), 0.2, rtol=0.1)


def test_bias_random_walk_grows_with_the_square_root_of_time():
    """With a walk of 0.01 rad/s/√s, the gyro bias spread over 1000 vehicles after 1 s is 0.01."""
    imu = dataclasses.replace(NO_IMU_ERRORS, gyro_bias_walk_rad_s2=0.01)
    suite, gyro, _ = imu_series(Sensing(imu=imu, seed=3), n=1000, steps=501)
    np.testing.assert_allclose(gyro[0], 0.0, atol=1e-12)  # no turn-on bias, no step yet
    np.testing.assert_allclose((gyro[-1] - gyro[0]).std(), 0.01, rtol=0.1)
    np.testing.assert_allclose(gyro[-1], suite.gyro_bias, atol=1e-12)


def test_imu_rate_below_the_step_rate():
    """A 250 Hz IMU stepped at 500 Hz samples every other step, stamped with the step time."""
    plant = make_plant()
    x, _ = hovering(plant)
    suite = SensorSuite(Sensing(imu=dataclasses.replace(NO_IMU_ERRORS, rate_hz=250.0)), plant,
                        RATE_HZ)
    stamps = [s.t for k in range(100) for s in suite.step(k / RATE_HZ, x).imu]
    np.testing.assert_allclose(stamps, np.arange(50) / 250.0)


# --- mocap --------------------------------------------------------------------------------------

def mocap_frames(mocap: MocapConfig, n: int = 1, steps: int = 500, seed: int = 0,
                 plant: Plant | None = None, x: np.ndarray | None = None) -> list[tuple]:
    """(step time, frame) of every delivered frame, the vehicles hovering."""
    plant = plant or make_plant(n)
    if x is None:
        x, _ = hovering(plant, yaw=0.3)
    suite = SensorSuite(Sensing(mocap=mocap, seed=seed), plant, RATE_HZ)
    return [(k / RATE_HZ, f) for k in range(steps) for f in suite.step(k / RATE_HZ, x).mocap]


@pytest.mark.parametrize('latency', [0.0, 0.01, 0.005, 0.033])
def test_mocap_rate_and_latency(latency):
    """Frames captured every 10 ms, each delivered at the first step at or after its capture
    plus the latency, with its capture stamp; none delivered early or twice."""
    frames = mocap_frames(MocapConfig(latency_s=latency))
    stamps = np.array([f.stamp for _, f in frames])
    got = np.array([t for t, _ in frames])
    expected = np.arange(len(stamps)) * 0.01
    np.testing.assert_allclose(stamps, expected, atol=1e-12)
    assert len(stamps) == math.floor((0.998 - latency) / 0.01 + 1e-9) + 1
    np.testing.assert_allclose([f.arrival - f.stamp for _, f in frames], latency, atol=1e-12)
    assert np.all(got >= stamps + latency - 1e-9)
    assert np.all(got < stamps + latency + 1 / RATE_HZ - 1e-9)


def test_mocap_noise_matches_the_config():
    """Over 300 vehicles × 10 frames the position error std is 0.5 mm and the attitude error
    (rotation vector of q_true⁻¹ q_measured, per body axis) 2 mrad, within 5 %."""
    plant = make_plant(300)
    x, _ = hovering(plant, yaw=0.3)
    x[:, ATT:ATT + 4] = quat_from_euler(0.2, -0.1, 0.3)
    pos, quat = true_pose(plant, x)
    frames = mocap_frames(MocapConfig(), plant=plant, x=x, steps=51)
    assert len(frames) == 10
    dpos = np.concatenate([f.position - pos for _, f in frames])
    w, v = quat[:, 0:1], -quat[:, 1:]
    angles = []
    for _, f in frames:  # the vector part of conj(q) ⊗ q_meas, doubled: the small angle
        m0, mv = f.quaternion[:, 0:1], f.quaternion[:, 1:]
        angles.append(2 * (w * mv + m0 * v + np.cross(v, mv)))
    np.testing.assert_allclose(dpos.std(axis=0), 0.5e-3, rtol=0.05)
    np.testing.assert_allclose(np.concatenate(angles).std(axis=0), 2e-3, rtol=0.05)
    np.testing.assert_allclose(np.linalg.norm(frames[0][1].quaternion, axis=1), 1.0, atol=1e-12)


def test_dropout_bursts_drop_exactly_their_frames():
    """Frames captured in [0.2, 0.35) s and [0.6, 0.61) s are never delivered; all others are."""
    bursts = (MocapDropout(start_s=0.2, duration_s=0.15), MocapDropout(start_s=0.6,
                                                                        duration_s=0.01))
    frames = mocap_frames(MocapConfig(dropouts=bursts, latency_s=0.0))
    stamps = np.round([f.stamp for _, f in frames], 9)
    captured = np.round(np.arange(100) * 0.01, 9)
    lost = ((captured >= 0.2) & (captured < 0.35)) | (captured == 0.6)
    np.testing.assert_array_equal(stamps, captured[~lost])
    assert all(f.valid.all() for _, f in frames)


def test_dropout_probability():
    """p = 0.3 per frame and vehicle: about 30 % of 1000 vehicles' frames are marked lost; with
    p = 1 nothing is delivered at all."""
    frames = mocap_frames(MocapConfig(dropout_probability=0.3), n=1000, steps=51)
    valid = np.array([f.valid for _, f in frames])
    assert valid.shape == (10, 1000)
    assert abs(1 - valid.mean() - 0.3) < 0.02
    assert mocap_frames(MocapConfig(dropout_probability=1.0), n=3, steps=50) == []


# --- seeding, batches, config -------------------------------------------------------------------

def _all_samples(sensing: Sensing, n: int, batch: int | None = None,
                 rows: np.ndarray | None = None) -> list[np.ndarray]:
    """Per vehicle: every IMU sample, then every pose it was delivered, with its stamp."""
    plant = make_plant(n)
    x, hold = hovering(plant)
    suite = SensorSuite(sensing, plant, RATE_HZ, batch=batch, rows=rows)
    imu, poses = [], [[] for _ in range(n)]
    for k in range(30):
        r = suite.step(k / RATE_HZ, x)
        imu += [np.hstack([s.gyro, s.accel]) for s in r.imu]
        for f in r.mocap:
            for i in np.flatnonzero(f.valid):
                poses[i].append(np.r_[f.stamp, f.position[i], f.quaternion[i]])
        plant.advance(x, hold, k / RATE_HZ, 2)
    imu = np.concatenate(imu, axis=1)
    return [np.concatenate([imu[i], *poses[i]]) for i in range(n)]


def test_same_seed_same_samples():
    """A seed fixes every draw; another seed changes them."""
    sensing = Sensing(mocap=MocapConfig(dropout_probability=0.2), seed=11)
    a, b = _all_samples(sensing, 2), _all_samples(sensing, 2)
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra, rb)
    c = _all_samples(dataclasses.replace(sensing, seed=12), 2)
    assert np.abs(a[0][:100] - c[0][:100]).max() > 1e-4


def test_rows_reproduce_a_batch_member():
    """Row 2 of a batch of 4, re-created alone with batch=4, rows=[2], gets the same noise,
    biases and dropouts (the rows keep 5, 3, 2 and 4 of 5 poses)."""
    sensing = Sensing(mocap=MocapConfig(dropout_probability=0.3), seed=5)
    whole = _all_samples(sensing, 4)
    alone = _all_samples(sensing, 1, batch=4, rows=np.array([2]))
    assert len(whole[2]) < len(whole[0])
    np.testing.assert_array_equal(alone[0], whole[2])
    assert np.abs(alone[0][:100] - whole[1][:100]).max() > 1e-4


def test_rates_above_the_step_rate_and_bad_rows_are_refused():
    """The suite only samples at step times: faster sensors and bad rows are errors."""
    plant = make_plant()
    with pytest.raises(ValueError, match='imu.rate_hz'):
        SensorSuite(Sensing(imu=ImuConfig(rate_hz=1000.0)), plant, RATE_HZ)
    with pytest.raises(ValueError, match='mocap.rate_hz'):
        SensorSuite(Sensing(mocap=MocapConfig(rate_hz=600.0)), plant, RATE_HZ)
    with pytest.raises(ValueError, match='rows'):
        SensorSuite(Sensing(), plant, RATE_HZ, batch=2, rows=np.array([2]))


def test_sensing_config_from_yaml():
    """A scenario's `sensing` mapping parses, bursts included; bad values name their key."""
    data = {'mode': 'realistic', 'seed': 4, 'imu': {'gyro_noise_rad_s': 0.001},
            'mocap': {'latency_s': 0.03, 'dropouts': [{'start_s': 1.0, 'duration_s': 0.3}]}}
    cfg = parse(Sensing, data, 'scenario.yaml', 'sensing')
    assert cfg.mocap.dropouts == (MocapDropout(1.0, 0.3),)
    assert cfg.imu.gyro_noise_rad_s == 0.001 and cfg.imu.rate_hz == 500.0
    with pytest.raises(ConfigError, match='sensing.mode'):
        parse(Sensing, {'mode': 'perfect'}, 'scenario.yaml', 'sensing')
    with pytest.raises(ConfigError, match=r'sensing.mocap.latency_s'):
        parse(Sensing, {'mocap': {'latency_s': -0.1}}, 'scenario.yaml', 'sensing')


# --- IMU timing: jitter, lost samples, stalls ----------------------------------------------------

FINE_HZ = 10000.0  # the headless runner's plant grid at a 0.1 ms step


def imu_timeline(imu: ImuConfig, seconds: float, seed: int = 3) -> list[tuple[float, float]]:
    """(delivered at, stamp) of every IMU sample, stepping to each instant the suite names, as
    the headless runner does."""
    plant = make_plant()
    x, _ = hovering(plant)
    suite = SensorSuite(Sensing(imu=imu, seed=seed), plant, FINE_HZ)
    out, t = [], 0.0
    while t < seconds:
        out += [(t, s.t) for s in suite.step(t, x).imu]
        t = math.ceil((suite.next_time() - 1e-9) * FINE_HZ) / FINE_HZ
    return out


def test_nominal_timing_samples_on_the_grid_at_once():
    got = imu_timeline(NO_IMU_ERRORS, 0.2)
    np.testing.assert_allclose([s for _, s in got], np.arange(100) / RATE_HZ, atol=1e-12)
    assert all(t == s for t, s in got)


def test_jitter_moves_each_instant_within_its_bound_and_keeps_the_order():
    period = 1.0 / RATE_HZ
    got = imu_timeline(dataclasses.replace(NO_IMU_ERRORS, jitter=0.3), 4.0)
    stamps = np.array([s for _, s in got])
    offsets = stamps / period - np.arange(len(stamps))
    assert len(stamps) == 2000 and np.all(np.diff(stamps) > 0.35 * period)
    assert np.abs(offsets).max() <= 0.3 + 1e-6 + FINE_HZ**-1 / period  # on the 0.1 ms grid
    # Spread, and unbiased but for the grid: a sample is taken at the first 0.1 ms step at or
    # after its instant, 0.025 periods late on average.
    assert np.abs(offsets).max() > 0.25 and 0.0 < offsets.mean() < 0.05


def test_lost_samples_leave_gaps_at_their_rate():
    got = imu_timeline(dataclasses.replace(NO_IMU_ERRORS, drop_probability=0.05), 10.0)
    assert 0.04 < 1.0 - len(got) / 5000 < 0.06
    gaps = np.round(np.diff([s for _, s in got]) * RATE_HZ)
    assert set(gaps) <= {1.0, 2.0, 3.0, 4.0}


def test_a_stall_delivers_its_samples_together_at_its_end():
    imu = dataclasses.replace(NO_IMU_ERRORS, bursts_per_s=5.0, burst_duration_s=0.02)
    got = imu_timeline(imu, 10.0)
    late = [(t, s) for t, s in got if t > s + 1e-9]
    # 5 stalls a second of 20 ms: about a tenth of the samples are held back, each to the
    # end of its stall, so they arrive in groups of up to 20 ms / 2 ms = 10.
    assert 0.06 < len(late) / len(got) < 0.14
    assert max(t - s for t, s in late) <= 0.02 + 1e-9
    arrivals, counts = np.unique([t for t, _ in late], return_counts=True)
    assert counts.max() == 10 and len(arrivals) > 30
    assert [s for _, s in got] == sorted(s for _, s in got)  # in stamp order


def test_timing_is_seeded_and_validated():
    imu = dataclasses.replace(NO_IMU_ERRORS, jitter=0.3, drop_probability=0.05,
                              bursts_per_s=2.0)
    assert imu_timeline(imu, 1.0, seed=5) == imu_timeline(imu, 1.0, seed=5)
    assert imu_timeline(imu, 1.0, seed=5) != imu_timeline(imu, 1.0, seed=6)
    for key, bad in (('jitter', 0.5), ('drop_probability', -0.1), ('bursts_per_s', 1e3),
                     ('burst_duration_s', 0.0)):
        with pytest.raises(ConfigError, match=rf'sensing\.imu\.{key}'):
            parse(Sensing, {'imu': {key: bad}}, 'scenario.yaml', 'sensing')


def test_each_instant_keeps_its_noise_whatever_the_timing():
    """A lost sample's noise is drawn and dropped with it, so the others see the same noise
    as at a fixed rate: a comparison of timings is not one of noise draws."""
    noisy = ImuConfig(gyro_bias_walk_rad_s2=0.0, accel_bias_walk_m_s3=0.0)
    plant = make_plant()
    x, _ = hovering(plant)
    samples = {}
    lossy = dataclasses.replace(noisy, drop_probability=0.2)
    for label, imu in (('fixed', noisy), ('lossy', lossy)):
        suite = SensorSuite(Sensing(imu=imu, seed=8), plant, RATE_HZ)
        samples[label] = {round(s.t * RATE_HZ): s.gyro[0].copy()
                          for k in range(500) for s in suite.step(k / RATE_HZ, x).imu}
    kept = samples['lossy']
    assert 350 < len(kept) < 450
    for k, gyro in kept.items():
        np.testing.assert_array_equal(gyro, samples['fixed'][k])
