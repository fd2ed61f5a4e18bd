"""``./quad campaign``: the robustness campaign, locally on the batch simulator or on Dask.

Every sample is derived from (campaign seed, sample index) alone: its true vehicle from the
sample's own random stream, and what its batch shares (the impulse, the sensor noise scale and
latency, the sensor noise seed) from the stream of its batch, index // batch_size. The batch
simulator has one disturbance schedule and one sensor configuration per batch, so the samples of
a batch share those draws; the sensor noise rows are those of the full batch, so a sample sees
the same noise alone (``--rerun``), in a shorter last batch, or for a controller with
``max_samples``. Every controller flies the same samples.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from quad_core import config
from quad_core.airframe import load_airframe
from quad_core.config import ConfigError
from quad_sim.disturbance import Impulse
from quad_tools.campaign_config import FACTORS, Campaign, ControllerEntry
from quad_tools.metrics import BatchMetrics
from quad_tools.runner import Recording, Setup, prepare, simulate
from quad_tools.scenario import Scenario, load_scenario

#: Independent random streams of a campaign seed: per sample, per batch.
SAMPLE_STREAM, BATCH_STREAM = 0, 1
Progress = Callable[[float], None]
#: How long ``--scheduler`` waits for the scheduler to answer.
CONNECT_TIMEOUT_S = 20.0


# --- what each sample and batch is --------------------------------------------------------------

@dataclass(frozen=True)
class Conditions:
    """What the samples of one batch share."""

    #: The swept impulse, replacing the scenario's impulses; None without an impulse sweep.
    impulse: Impulse | None
    #: Factor on every white-noise σ of the IMU and the mocap.
    noise_scale: float
    #: Mocap latency, s; None keeps the scenario's.
    mocap_latency_s: float | None
    #: The sensor noise seed of the batch.
    sensor_seed: int


def sample_factors(campaign: Campaign, index: int) -> dict[str, float]:
    """The true-vehicle factors of sample ``index`` (every factor is drawn, so turning one
    range on or off leaves the others' draws unchanged)."""
    u = np.random.default_rng([campaign.seed, SAMPLE_STREAM, index]).uniform(
        -1.0, 1.0, len(FACTORS))
    spans = campaign.sweep.spans
    return {name: 1.0 + float(v) * spans[name] for name, v in zip(FACTORS, u)}


def _between(pair: tuple[float, ...], u: float) -> float:
    return pair[0] + u * (pair[1] - pair[0])


def batch_conditions(campaign: Campaign, batch: int) -> Conditions:
    """The draws that batch ``batch`` shares, always drawn in the same order."""
    rng = np.random.default_rng([campaign.seed, BATCH_STREAM, batch])
    u = rng.random(5)
    seed = int(rng.integers(2**63 - 1))
    sweep = campaign.sweep
    impulse = None
    if sweep.impulse is not None:
        imp = sweep.impulse
        impulse = Impulse(t_s=_between(imp.t_s, u[2]),
                          axis=imp.axes[min(int(u[0] * len(imp.axes)), len(imp.axes) - 1)],
                          peak_n=_between(imp.peak_n, u[1]), width_s=imp.width_s)
    noise = 1.0 if sweep.noise_scale is None else _between(sweep.noise_scale, u[3])
    latency = None if sweep.mocap_latency_s is None else _between(sweep.mocap_latency_s, u[4])
    return Conditions(impulse, noise, latency, seed)


def batch_scenario(scenario: Scenario, cond: Conditions) -> Scenario:
    """The base scenario with a batch's impulse and sensing."""
    disturbances = scenario.disturbances
    if cond.impulse is not None:
        kept = tuple(d for d in disturbances if not isinstance(d, Impulse))
        disturbances = (*kept, cond.impulse)
    sensing = scenario.sensing
    if sensing.mode == 'realistic':
        k, imu, mocap = cond.noise_scale, sensing.imu, sensing.mocap
        imu = dataclasses.replace(imu, gyro_noise_rad_s=imu.gyro_noise_rad_s * k,
                                  accel_noise_m_s2=imu.accel_noise_m_s2 * k)
        latency = mocap.latency_s if cond.mocap_latency_s is None else cond.mocap_latency_s
        mocap = dataclasses.replace(mocap, position_noise_m=mocap.position_noise_m * k,
                                    attitude_noise_rad=mocap.attitude_noise_rad * k,
                                    latency_s=latency)
        sensing = dataclasses.replace(sensing, imu=imu, mocap=mocap, seed=cond.sensor_seed)
    return dataclasses.replace(scenario, disturbances=disturbances, sensing=sensing)


# --- the plan: the campaign file checked against its scenario and controllers --------------------

@dataclass
class Plan:
    """A campaign ready to run: its base scenario and one prepared setup per controller."""

    campaign: Campaign
    path: Path
    scenario: Scenario
    setups: dict[str, Setup]
    #: Gain warnings from preparing the controllers.
    notes: list[str]

    def entries(self) -> list[ControllerEntry]:
        return [c for c in self.campaign.controllers if c.name in self.setups]

    def batches(self, entry: ControllerEntry) -> list[tuple[int, int]]:
        """(batch index, how many of its first samples) one controller flies. With
        ``max_samples`` they are the first few of every batch, so that a controller flying
        fewer samples still meets every batch's impulse and sensing draws."""
        total, size = self.campaign.samples, self.campaign.batch_size
        full = [min(size, total - b * size) for b in range(-(-total // size))]
        wanted = self.campaign.samples_for(entry)
        if wanted == total:
            return list(enumerate(full))
        share, extra = divmod(wanted, len(full))
        counts = [min(f, share + (b < extra)) for b, f in enumerate(full)]
        return [(b, n) for b, n in enumerate(counts) if n]

    def flies(self, entry: ControllerEntry, index: int) -> bool:
        """Whether this controller flies sample ``index``."""
        batch, row = divmod(index, self.campaign.batch_size)
        return row < dict(self.batches(entry)).get(batch, 0)


def load_plan(name_or_path: str, only: Sequence[str] = ()) -> Plan:
    """Load a campaign and check it against its scenario; ``only`` picks controllers."""
    path = config.resolve(str(name_or_path), 'campaigns')
    campaign = config.load(Campaign, path)
    unknown = sorted(set(only) - {c.name for c in campaign.controllers})
    if unknown:
        raise ConfigError(f'--controller {unknown[0]}: not in {path} controllers')
    scenario, _ = load_scenario(campaign.scenario)
    try:
        if campaign.duration_s is not None:
            scenario = _replace(scenario, 'duration_s', duration_s=campaign.duration_s)
        _check_sweep(campaign, scenario)
    except ValueError as exc:
        raise ConfigError(f'{path}: {exc}') from exc
    setups, notes = {}, []
    for i, entry in enumerate(campaign.controllers):
        if only and entry.name not in only:
            continue
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            try:
                setups[entry.name] = prepare(dataclasses.replace(scenario,
                                                                 controller=entry.name))
            except ValueError as exc:  # ConfigError included: it names the controller file
                raise ConfigError(f'{path}: controllers[{i}]: {exc}') from exc
        notes += [f'warning: {w.message}' for w in caught]
    return Plan(campaign, path, scenario, setups, notes)


def _replace(scenario: Scenario, key: str, **changes: object) -> Scenario:
    try:
        return dataclasses.replace(scenario, **changes)
    except ValueError as exc:
        raise ValueError(f'{key}: {exc}') from exc


def _check_sweep(campaign: Campaign, scenario: Scenario) -> None:
    """Every corner of the sweep must make a valid scenario and a vehicle that can hover."""
    sweep = campaign.sweep
    if sweep.impulse is not None and sweep.impulse.t_s[1] >= scenario.duration_s:
        raise ValueError(f'sweep.impulse.t_s: must end before duration_s '
                         f'({scenario.duration_s:g} s), got {list(sweep.impulse.t_s)}')
    for key in ('noise_scale', 'mocap_latency_s'):
        if getattr(sweep, key) is not None and scenario.sensing.mode != 'realistic':
            raise ValueError(f'sweep.{key}: needs realistic sensing in the scenario '
                             f'{campaign.scenario}, which has sensing: ideal')
    if sweep.mocap_latency_s is not None:
        try:
            batch_scenario(scenario, Conditions(None, 1.0, sweep.mocap_latency_s[1], 0))
        except ValueError as exc:
            raise ValueError(f'sweep.mocap_latency_s: {exc}') from exc
    nominal = load_airframe(scenario.airframe)
    fastest = nominal.propulsion.time_constant_s * (1 - sweep.motor_time_constant)
    if fastest < scenario.plant_step_s:
        raise ValueError(f'sweep.motor_time_constant: the fastest motor lag {fastest:g} s '
                         f'must be at least plant_step_s {scenario.plant_step_s:g} s')
    try:
        nominal.scaled(mass=1 + sweep.mass, thrust_coefficient=1 - sweep.thrust_coefficient,
                       kv=1 - sweep.kv)
    except ValueError as exc:
        raise ValueError(f'sweep: the heaviest, weakest corner cannot hover: {exc}') from exc


# --- running -------------------------------------------------------------------------------------

def run_batch(setup: Setup, campaign: Campaign, batch: int, count: int) -> BatchMetrics:
    """Fly the first ``count`` samples of batch ``batch``: the unit of work, local or remote.

    It runs on one numba thread: a campaign is parallel across batches (processes), and the
    batch kernels' per-step thread barriers cost 3-10x on a machine with other load (measured:
    64 vehicles, 12 s sensed, 2.3 s on one thread against 7-23 s on two, on 2 busy cores).
    """
    first = batch * campaign.batch_size
    scenario = batch_scenario(setup.scenario, batch_conditions(campaign, batch))
    airframes = [setup.nominal.scaled(**sample_factors(campaign, i))
                 for i in range(first, first + count)]
    threads = numba.get_num_threads()
    numba.set_num_threads(1)  # for this thread only
    try:
        metrics, _ = simulate(dataclasses.replace(setup, scenario=scenario), airframes,
                              sensor_rows=(np.arange(count), campaign.batch_size))
    finally:
        numba.set_num_threads(threads)
    return metrics


@dataclass
class Outcome:
    """One controller's metrics, one entry per sample it flew, in sample order."""

    #: Sample indices.
    index: np.ndarray
    rmse: np.ndarray
    max_error: np.ndarray
    yaw_max_error: np.ndarray
    diverged: np.ndarray

    @classmethod
    def join(cls, parts: Sequence[tuple[int, BatchMetrics]], batch_size: int) -> Outcome:
        """From (batch index, its metrics), each the first samples of its batch."""
        index = np.concatenate([b * batch_size + np.arange(m.n) for b, m in parts])
        return cls(index, *(np.concatenate([getattr(m, k) for _, m in parts])
                            for k in ('rmse', 'max_error', 'max_yaw_error', 'diverged')))


def run(plan: Plan, scheduler: str | None = None, progress: Progress | None = None,
        workers: int | None = None) -> dict[str, Outcome]:
    """Every controller's samples: batches on ``workers`` local processes (default: one per
    core), or as Dask tasks on ``scheduler``."""
    tasks = [(e.name, b, n) for e in plan.entries() for b, n in plan.batches(e)]
    total = sum(n for *_, n in tasks)
    done: dict[tuple[str, int], BatchMetrics] = {}
    flown = 0
    for (name, b, n), metrics in (_local(plan, tasks, workers or os.cpu_count() or 1)
                                  if scheduler is None
                                  else _distributed(plan, tasks, scheduler)):
        done[name, b] = metrics
        flown += n
        if progress is not None:
            progress(flown / total)
    return {e.name: Outcome.join([(b, done[e.name, b]) for b, _ in plan.batches(e)],
                                 plan.campaign.batch_size)
            for e in plan.entries()}


def _local(plan: Plan, tasks: list[tuple[str, int, int]], workers: int):
    if workers == 1:
        for name, b, n in tasks:
            yield (name, b, n), run_batch(plan.setups[name], plan.campaign, b, n)
        return
    # spawn: forking a process whose numba thread pool is running is unsafe.
    context = multiprocessing.get_context('spawn')
    with ProcessPoolExecutor(min(workers, len(tasks)), mp_context=context) as pool:
        futures = {pool.submit(run_batch, plan.setups[name], plan.campaign, b, n): (name, b, n)
                   for name, b, n in tasks}
        for future in as_completed(futures):
            yield futures[future], future.result()


def _distributed(plan: Plan, tasks: list[tuple[str, int, int]], address: str):
    """The same batches as Dask tasks; results come back as they finish."""
    try:
        from distributed import Client
        from distributed import as_completed as completed
    except ImportError as exc:
        raise ConfigError('--scheduler: needs the distributed extra '
                          '(pip install -r requirements/distributed.txt)') from exc
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except OSError as exc:
        raise ConfigError(f'--scheduler {address}: cannot connect: {exc}') from exc
    with client:
        futures = {client.submit(run_batch, plan.setups[name], plan.campaign, b, n,
                                 pure=False): (name, b, n) for name, b, n in tasks}
        for future in completed(futures):
            yield futures[future], future.result()


def fly_sample(plan: Plan, name: str, index: int, progress: Progress | None = None
               ) -> tuple[Setup, BatchMetrics, Recording]:
    """Sample ``index`` of controller ``name`` alone, fully recorded: the same flight as in
    its batch (the same factors, batch draws and sensor noise rows)."""
    campaign = plan.campaign
    batch, row = divmod(index, campaign.batch_size)
    setup = plan.setups[name]
    scenario = batch_scenario(setup.scenario, batch_conditions(campaign, batch))
    run_setup = dataclasses.replace(setup, scenario=scenario)
    metrics, rec = simulate(run_setup, [setup.nominal.scaled(**sample_factors(campaign, index))],
                            record=True, progress=progress,
                            sensor_rows=(np.array([row]), campaign.batch_size))
    return run_setup, metrics, rec


def conditions_dict(cond: Conditions) -> dict:
    """A batch's conditions as summary.json and report.json write them."""
    imp = cond.impulse
    return {'impulse': None if imp is None else {'axis': imp.axis, 'peak_n': imp.peak_n,
                                                 't_s': imp.t_s, 'width_s': imp.width_s},
            'noise_scale': cond.noise_scale, 'mocap_latency_s': cond.mocap_latency_s,
            'sensor_seed': cond.sensor_seed}
