"""Our closed loop against RotorPy's, side by side in one process, on the same 10 s circle.

Measures wall time per simulated second, the ratio between the two (ours faster by N x), and
each one's 3D position RMSE as a sanity check, on a horizontal circle (radius 1 m, one lap per
10 s, 1 m up, yaw 0) flown from on the circle at speed:

- RotorPy (PyPI ``rotorpy``): ``SE3Control`` on its ``Multirotor``, stepped by its
  ``rotorpy.simulate.simulate`` (which also runs its IMU, motion-capture and null-estimator
  models every step) and, as a second figure, by a bare loop of controller and vehicle steps.
  Its vehicle integrates each step with scipy's ``solve_ivp`` (RK45). Controller and vehicle
  both run at ``--rate``.
- Ours: the ``paper_robust`` SMC on the ``rigid_body`` plant (RK4) with
  ``config/airframes/pelican.yaml``, controller at ``--rate``, plant step 1 ms.

By default RotorPy flies the same Pelican (mass, inertia, arm, "+" rotors, thrust and yaw
coefficients, 20 ms motor lag, top rotor speed; its rotor drag set to match our linear drag at
hover); ``--rotorpy-vehicle hummingbird`` flies its stock Hummingbird instead. Both sides are
warmed up (numba compiles, RotorPy imports and one short run) before anything is timed.

Run from the repository root (needs ``pip install rotorpy``)::

    ./quad bench rotorpy_compare [--duration 10] [--rate 1000]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import sys
import time
import warnings
from collections.abc import Callable
from importlib import metadata
from types import ModuleType

import numpy as np
from _common import host_load

from quad_core.airframe import Airframe, load_airframe
from quad_sim.scenario import TrueParams
from quad_sim.sensors import Sensing
from quad_smc.se3 import Se3Config, rotorpy_params
from quad_smc.trajectory import HelixConfig
from quad_tools.runner import Setup, prepare, simulate
from quad_tools.scenario import load_scenario

#: Flight time of the short warm-up runs, s.
WARM_UP_S = 0.05
#: The maximum error counts from here on (both start level, so the first second is transient).
SETTLE_S = 1.0


@dataclasses.dataclass(frozen=True)
class Circle:
    """A horizontal counter-clockwise circle about the z axis, starting at (r, 0, z)."""

    radius_m: float
    period_s: float
    altitude_m: float

    @property
    def omega(self) -> float:
        return 2 * math.pi / self.period_s


@dataclasses.dataclass
class Result:
    """One simulator's timing and tracking."""

    label: str
    wall_s: float
    sim_s: float
    rmse_m: float
    #: Largest 3D error from SETTLE_S on, m.
    max_error_m: float
    note: str = ''

    @property
    def wall_per_sim_s(self) -> float:
        return self.wall_s / self.sim_s


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=10.0, help='simulated seconds')
    parser.add_argument('--rate', type=float, default=1000.0,
                        help='controller rate and RotorPy step, Hz (our plant step: 1 ms)')
    parser.add_argument('--radius', type=float, default=1.0, help='circle radius, m')
    parser.add_argument('--period', type=float, default=10.0, help='seconds per lap')
    parser.add_argument('--altitude', type=float, default=1.0, help='circle height, m')
    parser.add_argument('--repeats', type=int, default=3, help='our timing: best of this many')
    parser.add_argument('--rotorpy-repeats', type=int, default=1,
                        help='RotorPy timings: best of this many')
    parser.add_argument('--rotorpy-vehicle', choices=('pelican', 'hummingbird'),
                        default='pelican', help='RotorPy vehicle parameters')
    return parser


# --- ours ----------------------------------------------------------------------------------------

def our_setup(args: argparse.Namespace, circle: Circle) -> Setup:
    """'demo' re-aimed at the circle: Pelican, paper_robust, rigid body, nominal parameters,
    on the true state (RotorPy's SE3Control gets the true state too)."""
    base, _ = load_scenario('demo')
    trajectory = HelixConfig(radius_m=circle.radius_m, angular_rate_rad_s=circle.omega,
                             altitude_m=circle.altitude_m, climb_rate_m_s=0.0, yaw_rad=0.0)
    scenario = dataclasses.replace(
        base, airframe='pelican', controller='paper_robust', trajectory=trajectory,
        duration_s=args.duration, disturbances=(), true_params=TrueParams(),
        settle_s=settle(args.duration), plant='rigid_body', start_on_reference=True,
        control_rate_hz=args.rate, plant_step_s=0.001, sensing=Sensing(), nodes=None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        setup = prepare(scenario)
    for w in caught:
        print(f'   warning (ours): {w.message}')
    return setup


def run_ours(args: argparse.Namespace, circle: Circle) -> Result:
    setup = our_setup(args, circle)
    airframes = [setup.scenario.true_params.apply(setup.nominal)]
    short = dataclasses.replace(setup.scenario, duration_s=WARM_UP_S, settle_s=0.0)
    simulate(Setup(short, setup.nominal, setup.trajectory, setup.controller), airframes)
    best = math.inf
    for _ in range(args.repeats):
        start = time.perf_counter()
        metrics, _ = simulate(setup, airframes)
        best = min(best, time.perf_counter() - start)
    sc = setup.scenario
    note = (f'SMC {sc.control_rate_hz:g} Hz, RK4 {sc.plant_step_s * 1e3:g} ms x {sc.substeps}, '
            f'diverged {bool(metrics.diverged[0])}')
    return Result('ours: paper_robust SMC + rigid_body', best, sc.duration_s,
                  float(metrics.rmse[0]), float(metrics.max_error[0]), note)


def settle(duration: float) -> float:
    """When the maximum error starts counting, s."""
    return min(SETTLE_S, duration / 2)


# --- RotorPy -------------------------------------------------------------------------------------

def import_rotorpy() -> dict[str, ModuleType] | str:
    """RotorPy's modules, or why they cannot be imported."""
    try:
        from rotorpy import simulate as rp_simulate
        from rotorpy.controllers import quadrotor_control
        from rotorpy.estimators import nullestimator
        from rotorpy.sensors import external_mocap, imu
        from rotorpy.trajectories import circular_traj
        from rotorpy.vehicles import hummingbird_params, multirotor
        from rotorpy.wind import default_winds
        from rotorpy.world import World
    except Exception as exc:  # noqa: BLE001 - any import failure means "cannot run RotorPy"
        return f'{type(exc).__name__}: {exc}'
    return {'simulate': rp_simulate, 'control': quadrotor_control, 'estimator': nullestimator,
            'mocap': external_mocap, 'imu': imu, 'traj': circular_traj,
            'params': hummingbird_params, 'vehicle': multirotor, 'wind': default_winds,
            'World': World}


def pelican_params(stock: dict, pelican: Airframe) -> dict:
    """RotorPy parameters for our Pelican (``quad_smc.se3.rotorpy_params``, SE3Control's
    default gains), on RotorPy's own vehicle: a rotor drag k_d whose sum over the rotors at
    hover equals our linear drag k, and no lift or flapping terms."""
    hover = math.sqrt(pelican.mass_kg * pelican.gravity_m_s2 / 4
                      / pelican.propulsion.thrust_coefficient)
    k_drag = float(np.mean(pelican.drag_n_s_m)) / 4 / hover
    return {**copy.deepcopy(stock), **rotorpy_params(pelican, Se3Config(name='se3')),
            'k_d': k_drag, 'k_z': k_drag, 'k_h': 0.0}


def rotorpy_objects(rp: dict, params: dict, circle: Circle, rate: float) -> dict:
    """Vehicle, controller, trajectory and the per-step models ``simulate`` needs."""
    hover = math.sqrt(params['mass'] * 9.81 / params['num_rotors'] / params['k_eta'])
    initial = {'x': np.array([circle.radius_m, 0.0, circle.altitude_m]),
               'v': np.array([0.0, circle.radius_m * circle.omega, 0.0]),
               'q': np.array([0.0, 0.0, 0.0, 1.0]), 'w': np.zeros(3), 'wind': np.zeros(3),
               'rotor_speeds': np.full(params['num_rotors'], hover)}
    freq = 1.0 / circle.period_s
    traj = rp['traj'].ThreeDCircularTraj(
        center=np.array([0.0, 0.0, circle.altitude_m]),
        radius=np.array([circle.radius_m, circle.radius_m, 0.0]),
        freq=np.array([freq, freq, 0.0]))
    return {'initial': initial,
            'vehicle': rp['vehicle'].Multirotor(params, initial_state=initial, aero=True),
            'controller': rp['control'].SE3Control(params), 'trajectory': traj,
            'world': rp['World'].empty((-10.0, 10.0, -10.0, 10.0, -10.0, 10.0)),
            'wind': rp['wind'].NoWind(), 'imu': rp['imu'].Imu(sampling_rate=rate),
            'mocap': rp['mocap'].MotionCapture(sampling_rate=rate, with_artifacts=False),
            'estimator': rp['estimator'].NullEstimator()}


def rotorpy_simulate(rp: dict, o: dict, duration: float, dt: float) -> tuple[float, float]:
    """RotorPy's own ``simulate``; returns the position RMSE and the maximum error after
    settling, against its flat outputs."""
    out = rp['simulate'].simulate(o['world'], o['initial'], o['vehicle'], o['controller'],
                                  o['trajectory'], o['wind'], o['imu'], o['mocap'],
                                  o['estimator'], duration, dt, 0.25, False, terminate=False)
    t, state, _, flat = out[:4]
    status = out[8]
    if status is not None and 'Timeout' not in status.value:
        print(f'   RotorPy simulate stopped early: {status.value}')
    return _errors(t, np.linalg.norm(state['x'] - flat['x'], axis=1), duration)


def rotorpy_bare(rp: dict, o: dict, duration: float, dt: float) -> tuple[float, float]:
    """Only trajectory, controller and vehicle steps; returns the RMSE and maximum error."""
    state = {k: np.array(v, dtype=float) for k, v in o['initial'].items()}
    steps = round(duration / dt)
    errors = np.empty(steps)
    for k in range(steps):
        t = k * dt
        flat = o['trajectory'].update(t)
        control = o['controller'].update(t, state, flat)
        errors[k] = np.linalg.norm(state['x'] - flat['x'])
        state = o['vehicle'].step(state, control, dt)
    return _errors(np.arange(steps) * dt, errors, duration)


def _errors(t: np.ndarray, error: np.ndarray, duration: float) -> tuple[float, float]:
    """RMSE over the run and the maximum from the settle time on."""
    return float(np.sqrt(np.mean(error ** 2))), float(error[t >= settle(duration)].max())


def time_rotorpy(run: Callable[[float], tuple[float, float]], duration: float,
                 repeats: int) -> tuple[float, tuple[float, float]]:
    """Best wall time of ``repeats`` runs, after one warm-up run, and the last run's errors."""
    run(WARM_UP_S)
    best, errors = math.inf, (math.nan, math.nan)
    for _ in range(repeats):
        start = time.perf_counter()
        errors = run(duration)
        best = min(best, time.perf_counter() - start)
    return best, errors


def run_rotorpy(args: argparse.Namespace, rp: dict, circle: Circle) -> list[Result]:
    stock = rp['params'].quad_params
    params = stock if args.rotorpy_vehicle == 'hummingbird' else pelican_params(
        stock, load_airframe('pelican'))
    dt = 1.0 / args.rate
    note = (f'SE3Control {args.rate:g} Hz, solve_ivp '
            f'{rp["vehicle"].Multirotor(params).integrator_kwargs["method"]} per '
            f'{dt * 1e3:g} ms step, {args.rotorpy_vehicle}')
    results = []
    for label, stepper in (('RotorPy: simulate()', rotorpy_simulate),
                           ('RotorPy: bare step loop', rotorpy_bare)):
        def run(duration: float, stepper: Callable = stepper) -> tuple[float, float]:
            return stepper(rp, rotorpy_objects(rp, params, circle, args.rate), duration, dt)
        wall, (rmse, max_error) = time_rotorpy(run, args.duration, args.rotorpy_repeats)
        results.append(Result(label, wall, args.duration, rmse, max_error, note))
    return results


# --- report --------------------------------------------------------------------------------------

def report(ours: Result, theirs: list[Result]) -> None:
    after = f'max mm t>={settle(ours.sim_s):g}s'
    print(f'   {"":38s} {"wall s":>8s} {"wall s / sim s":>15s} {"RMSE mm":>9s} {after:>14s}')
    for r in [*theirs, ours]:
        print(f'   {r.label:38s} {r.wall_s:8.3f} {r.wall_per_sim_s:15.4f} '
              f'{r.rmse_m * 1e3:9.2f} {r.max_error_m * 1e3:14.2f}   {r.note}')
    for r in theirs:
        print(f'   ours faster than {r.label}: x{r.wall_per_sim_s / ours.wall_per_sim_s:.0f}')


def _versions() -> str:
    names = ('numpy', 'numba', 'scipy', 'rotorpy')
    found = []
    for name in names:
        try:
            found.append(f'{name} {metadata.version(name)}')
        except metadata.PackageNotFoundError:
            found.append(f'{name} (not installed)')
    return ', '.join(found)


def main() -> int:
    args = _parser().parse_args()
    sys.stdout.reconfigure(line_buffering=True)
    circle = Circle(args.radius, args.period, args.altitude)
    print(f'{_versions()}; {host_load()}')
    print(f'circle: radius {circle.radius_m:g} m, {circle.period_s:g} s per lap '
          f'({circle.radius_m * circle.omega:.3g} m/s), z = {circle.altitude_m:g} m, yaw 0, '
          f'{args.duration:g} s simulated, started on the circle at speed')
    start = time.perf_counter()
    rp = import_rotorpy()
    if isinstance(rp, str):
        print(f'   RotorPy cannot be imported ({rp}); install it with `pip install rotorpy`. '
              'Timing ours only.')
        print(f'   ours: {run_ours(args, circle).wall_per_sim_s:.4f} wall s per simulated s')
        return 1
    print(f'   RotorPy import: {time.perf_counter() - start:.2f} s (not timed below)')
    theirs = run_rotorpy(args, rp, circle)
    ours = run_ours(args, circle)
    report(ours, theirs)
    return 0


if __name__ == '__main__':
    sys.exit(main())
