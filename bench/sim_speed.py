"""Closed-loop simulation speed: one vehicle in real time, and a Monte Carlo batch.

Both fly the onboard stack the vehicle flies (``quad_smc.onboard.Onboard``: the flight manager
with its failsafes and the SMC), its plain steps in compiled calls of many steps
(``quad_tools.compiled_loop``). Measures, in one process:

a. One vehicle, ``rigid_body`` plant (RK4) and the SMC, both at 1 kHz, on the paper's helix:
   the real-time factor (simulated s / wall s, target >= 100x) and the wall time per step,
   against three baselines timed in the same run: a Python loop calling a trivial numba
   function once per step (the floor of any loop that steps from Python), the same flight with
   every step from Python (``simulate(..., compiled=False)``) and the plant alone (no
   controller, all steps in one compiled call).
b. A batch of N = 10,000 vehicles drawn from the scenario's uncertainty ranges, SMC at 500 Hz,
   plant at 1 ms: vehicle-steps per second (plant RK4 steps and control steps; target >= 4e6
   plant steps/s), against the same scenario flown with N = 1 and with every step from Python,
   and numba's threading layer.

Every kernel is compiled (warmed up) before anything is timed; each timing is the best of
``--repeats`` runs. Only ratios within one run are comparable: the host may be busy.

Run from the repository root::

    ./quad bench sim_speed [--duration 60] [--samples 10000] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import pstats
import sys
import time
from collections.abc import Callable

import numba
import numpy as np
from _common import host_load
from numba import njit

from quad_core.airframe import Airframe
from quad_sim import params
from quad_sim.disturbance import schedule
from quad_sim.plant import Plant
from quad_tools import sampling
from quad_tools.cli import progress_printer
from quad_tools.metrics import BatchMetrics
from quad_tools.runner import Setup, prepare, simulate
from quad_tools.scenario import Scenario, load_scenario

SCENARIO = 'paper_helix_robust'
REAL_TIME_TARGET = 100.0
BATCH_TARGET = 4e6


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', default=SCENARIO, help='base scenario (helix)')
    parser.add_argument('--duration', type=float, default=60.0,
                        help='single vehicle: simulated seconds')
    parser.add_argument('--rate', type=float, default=1000.0,
                        help='single vehicle: control rate, Hz (plant step 1 ms)')
    parser.add_argument('--samples', type=int, default=10000, help='Monte Carlo batch size N')
    parser.add_argument('--batch-duration', type=float, default=2.0,
                        help='Monte Carlo: simulated seconds')
    parser.add_argument('--batch-rate', type=float, default=500.0,
                        help='Monte Carlo: control rate, Hz (plant step 1 ms)')
    parser.add_argument('--seed', type=int, default=0, help='Monte Carlo seed')
    parser.add_argument('--threads', type=int, default=None,
                        help='numba threads for the batch (default: all, NUMBA_NUM_THREADS)')
    parser.add_argument('--repeats', type=int, default=3, help='timings: best of this many')
    parser.add_argument('--profile', action='store_true',
                        help='also cProfile one single-vehicle run (top functions)')
    parser.add_argument('--skip-batch', action='store_true', help='run part a only')
    return parser


# --- timing helpers ------------------------------------------------------------------------------

def best_of(repeats: int, run: Callable[[], object]) -> float:
    """Smallest wall time of ``repeats`` calls, s."""
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        walls.append(time.perf_counter() - start)
    return min(walls)


def timed_flights(setup: Setup, airframes: list[Airframe], repeats: int, label: str,
                  compiled: bool = True) -> tuple[float, float, BatchMetrics]:
    """Best wall time of ``repeats`` closed-loop runs, the CPU seconds of that run per wall
    second, and its metrics; the first run shows its progress. ``compiled`` false: every step
    from Python (the baseline of the compiled loop)."""
    best, metrics = (float('inf'), 0.0), None
    for i in range(repeats):
        show = progress_printer(label) if i == 0 else None
        start, cpu = time.perf_counter(), time.process_time()
        metrics, _ = simulate(setup, airframes, progress=show, compiled=compiled)
        wall = time.perf_counter() - start
        best = min(best, (wall, (time.process_time() - cpu) / wall))
    return best[0], best[1], metrics


def flight(scenario: Scenario, **changes: object) -> Setup:
    """The prepared scenario with some fields replaced; no disturbances, plant step 1 ms."""
    sc = dataclasses.replace(scenario, disturbances=(), plant_step_s=0.001, settle_s=0.0,
                             **changes)
    return prepare(dataclasses.replace(sc, settle_s=min(scenario.settle_s, sc.duration_s / 2)))


def warm_up(setup: Setup, airframes: list[Airframe]) -> None:
    """Compile every kernel this setup and batch size uses (numba compiles on the first call)."""
    short = dataclasses.replace(setup.scenario, duration_s=0.05, settle_s=0.0)
    simulate(Setup(short, setup.nominal, setup.trajectory, setup.controller), airframes)


def threading_layer() -> str:
    """numba's threading layer, or a note that no parallel kernel has run."""
    try:
        return numba.threading_layer()
    except ValueError:
        return 'none (no parallel kernel has run: the cached batch kernels are serial builds)'


# --- baselines -----------------------------------------------------------------------------------

@njit(cache=True)
def _trivial(x: np.ndarray, t: float) -> None:
    x[0] += t


def trivial_loop(steps: int) -> None:
    """A Python loop calling a trivial numba function once per step: the per-step floor."""
    x = np.zeros(17)
    for k in range(steps):
        _trivial(x, k * 1e-3)


def plant_alone(setup: Setup, airframes: list[Airframe]) -> Callable[[], None]:
    """The plant alone at the scenario's step, motors held at the hover voltage, in one call."""
    sc = setup.scenario
    plant = Plant(sc.plant, params.pack(airframes), schedule(()), sc.plant_step_s,
                  sc.ground_contact)
    p = plant.params
    hover = np.sqrt(p[:, params.MASS] * p[:, params.GRAVITY] / 4 / p[:, params.KF])
    hover /= p[:, params.KV]
    voltage = np.repeat(hover[:, None], 4, axis=1)
    steps = round(sc.duration_s * sc.control_rate_hz) * sc.substeps

    def run() -> None:
        plant.advance(plant.initial_state(np.array([0.0, 0.0, 1.0]), hovering=True), voltage,
                      0.0, steps)
    return run


# --- a. one vehicle in real time -----------------------------------------------------------------

def single_vehicle(args: argparse.Namespace, base: Scenario) -> None:
    setup = flight(base, plant='rigid_body', control_rate_hz=args.rate,
                   duration_s=args.duration)
    sc = setup.scenario
    airframes = [sc.true_params.apply(setup.nominal)]
    steps = round(sc.duration_s * sc.control_rate_hz)
    print(f'a. single vehicle: {args.scenario}, rigid_body plant RK4 {sc.plant_step_s * 1e3:g} '
          f'ms, SMC {sc.control_rate_hz:g} Hz, {sc.duration_s:g} s simulated ({steps} steps)')
    warm_up(setup, airframes)
    trivial_loop(10)
    floor = best_of(args.repeats, lambda: trivial_loop(steps))
    plant_only = best_of(args.repeats, plant_alone(setup, airframes))
    wall, _, metrics = timed_flights(setup, airframes, args.repeats, 'single vehicle')
    stepped = timed_flights(setup, airframes, 1, 'every step from Python', compiled=False)[0]
    per_step = wall / steps
    verdict = 'meets' if sc.duration_s / wall >= REAL_TIME_TARGET else 'MISSES'
    rows = [('python loop + trivial njit call', floor), ('plant alone (hover voltage)', plant_only),
            ('every step from Python', stepped), ('closed loop (simulate)', wall)]
    for label, w in rows:
        print(f'   {label:32s} {w:8.3f} s wall  {w / steps * 1e6:7.2f} us/step  '
              f'{sc.duration_s / w:8.1f}x real time')
    print(f'   real-time factor {sc.duration_s / wall:.1f}x ({verdict} the {REAL_TIME_TARGET:g}x '
          f'target), {per_step * 1e6:.2f} us per control step')
    print(f'   ratio: every step from Python / compiled loop = {stepped / wall:.1f}, '
          f'closed loop / plant alone = {wall / plant_only:.2f} '
          f'(plant share {plant_only / wall:.0%})')
    print(f'   sanity: RMSE {metrics.rmse[0] * 1e3:.2f} mm, diverged {bool(metrics.diverged[0])}')
    if args.profile:
        profile(setup, airframes)


def profile(setup: Setup, airframes: list[Airframe], top: int = 12) -> None:
    """cProfile one closed-loop run and print the functions with the most own time."""
    prof = cProfile.Profile()
    prof.enable()
    simulate(setup, airframes)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats('tottime').print_stats(top)
    lines = [ln for ln in out.getvalue().splitlines() if ln.strip()]
    print('   cProfile (tottime; profiling inflates Python-side costs):')
    for line in lines[-(top + 1):]:
        print(f'     {line}')


# --- b. Monte Carlo batch ------------------------------------------------------------------------

def batch(args: argparse.Namespace, base: Scenario) -> None:
    setup = flight(base, plant='rigid_body', control_rate_hz=args.batch_rate,
                   duration_s=args.batch_duration)
    sc = setup.scenario
    draws = sampling.draw(sc.uncertainty, args.samples, args.seed)
    fleet = [d.apply(setup.nominal) for d in draws]
    one = fleet[:1]
    control_steps = round(sc.duration_s * sc.control_rate_hz)
    plant_steps = control_steps * sc.substeps
    print(f'b. Monte Carlo: N = {len(fleet)}, rigid_body plant RK4 {sc.plant_step_s * 1e3:g} ms, '
          f'SMC {sc.control_rate_hz:g} Hz, {sc.duration_s:g} s simulated')
    if args.threads is not None:
        numba.set_num_threads(args.threads)
    warm_up(setup, one)
    warm_up(setup, fleet[:max(64, min(len(fleet), 256))])
    print(f'   numba threading layer: {threading_layer()}, threads: '
          f'{numba.get_num_threads()} (NUMBA_NUM_THREADS {numba.config.NUMBA_NUM_THREADS})')
    single = best_of(args.repeats, lambda: simulate(setup, one))
    print(f'   before the batch: {host_load()}')
    wall, cores, metrics = timed_flights(setup, fleet, args.repeats, f'N = {len(fleet)}')
    print(f'   after the batch: {host_load()}; the batch used {cores:.2f} CPU s per wall s '
          f'({numba.get_num_threads()} threads)')
    single = min(single, best_of(args.repeats, lambda: simulate(setup, one)))
    _batch_report(len(fleet), plant_steps, control_steps, single, wall)
    stepped = timed_flights(setup, fleet, 1, 'every step from Python', compiled=False)[0]
    print(f'   every step from Python: {stepped:8.3f} s wall '
          f'{len(fleet) * plant_steps / stepped:12,.0f} vehicle plant-steps/s; the compiled loop '
          f'is {stepped / wall:.2f}x as fast')
    print(f'   sanity: {int(metrics.diverged.sum())} of {len(fleet)} diverged, worst RMSE '
          f'{np.nanmax(metrics.rmse) * 1e3:.2f} mm')


def _batch_report(n: int, plant_steps: int, control_steps: int, single: float,
                  wall: float) -> None:
    rate_1, rate_n = plant_steps / single, n * plant_steps / wall
    verdict = 'meets' if rate_n >= BATCH_TARGET else 'MISSES'
    print(f'   N = 1      {single:8.3f} s wall  {rate_1:12,.0f} vehicle plant-steps/s  '
          f'{control_steps / single:12,.0f} vehicle control-steps/s')
    print(f'   N = {n:<6d} {wall:8.3f} s wall  {rate_n:12,.0f} vehicle plant-steps/s  '
          f'{n * control_steps / wall:12,.0f} vehicle control-steps/s')
    print(f'   batch speed-up per vehicle-step (N = {n} vs N = 1): {rate_n / rate_1:.1f}x; '
          f'{verdict} the {BATCH_TARGET:,.0f} plant-steps/s target')


def main() -> int:
    args = _parser().parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # keep stdout in step with progress on stderr
    base, _ = load_scenario(args.scenario)
    print(f'numpy {np.__version__}, numba {numba.__version__}, '
          f'python {sys.version.split()[0]}; {host_load()}')
    single_vehicle(args, base)
    if not args.skip_batch:
        batch(args, base)
    return 0


if __name__ == '__main__':
    sys.exit(main())
