"""Robustness campaign throughput: batches on one numba thread per process, against batches on
numba's thread pool in one process.

Measures, in one process, the same batches of a campaign (default ``paper_helix``, cut to
``--batches`` batches of ``--batch-size`` samples and ``--duration`` s, one controller) flown
three ways:

a. baseline: one after the other in this process, each batch on numba's threads (all cores),
   as ``./quad sim --samples`` runs its batch;
b. ``campaign.run`` with one worker: the same, but each batch on one numba thread;
c. ``campaign.run`` with one worker process per core (the ``./quad campaign`` default).

It prints samples per second, the ratios against (a), and checks that all three give the same
metrics to the last bit. Only ratios within one run are comparable: the host may be busy.

Run from the repository root::

    ./quad bench campaign_speed [--batches 4] [--batch-size 64] [--duration 20]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numba
import numpy as np

from quad_tools import campaign
from quad_tools.campaign import Outcome, batch_conditions, batch_scenario, sample_factors
from quad_tools.runner import simulate


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--campaign', default='paper_helix', help='campaign file or name')
    parser.add_argument('--controller', default='paper_robust')
    parser.add_argument('--batches', type=int, default=4)
    parser.add_argument('--batch-size', type=int, default=64)
    parser.add_argument('--duration', type=float, default=20.0, help='simulated s per sample')
    return parser


def _threaded(plan: campaign.Plan, name: str) -> Outcome:
    """The baseline: each batch in this process on numba's whole thread pool."""
    setup, c = plan.setups[name], plan.campaign
    parts = []
    for b, n in plan.batches(plan.entries()[0]):
        scenario = batch_scenario(setup.scenario, batch_conditions(c, b))
        airframes = [setup.nominal.scaled(**sample_factors(c, b * c.batch_size + i))
                     for i in range(n)]
        metrics, _ = simulate(dataclasses.replace(setup, scenario=scenario), airframes,
                              sensor_rows=(np.arange(n), c.batch_size))
        parts.append(metrics)
    return Outcome.join(parts)


def _timed(label: str, samples: int, fn) -> tuple[Outcome, float]:
    start = time.perf_counter()
    out = fn()
    wall = time.perf_counter() - start
    print(f'{label:<46} {wall:7.1f} s  {samples / wall:7.1f} samples/s', flush=True)
    return out, wall


def main() -> None:
    args = _parser().parse_args()
    plan = campaign.load_plan(args.campaign, [args.controller])
    entry = next(e for e in plan.campaign.controllers if e.name == args.controller)
    entry = dataclasses.replace(entry, max_samples=None)
    c = dataclasses.replace(plan.campaign, controllers=(entry,), batch_size=args.batch_size,
                            samples=args.batches * args.batch_size)
    setup = plan.setups[args.controller]
    setup = dataclasses.replace(setup, scenario=dataclasses.replace(
        setup.scenario, duration_s=args.duration, settle_s=args.duration / 2))
    plan = dataclasses.replace(plan, campaign=c, setups={args.controller: setup})
    cores = os.cpu_count() or 1
    print(f'{c.samples} samples ({args.batches} batches of {args.batch_size}), '
          f'{args.duration:g} s each, {args.controller}; {cores} cores, load average '
          f'{os.getloadavg()[0]:.2f} at start')
    campaign.run_batch(setup, c, 0, 2)  # compile / load every kernel before timing
    base, t_base = _timed(f'a. in process, {numba.get_num_threads()} numba threads per batch',
                          c.samples, lambda: _threaded(plan, args.controller))
    one, t_one = _timed('b. campaign.run, 1 worker, 1 thread per batch', c.samples,
                        lambda: campaign.run(plan, workers=1)[args.controller])
    many, t_many = _timed(f'c. campaign.run, {cores} worker processes', c.samples,
                          lambda: campaign.run(plan, workers=cores)[args.controller])
    same = all(np.array_equal(getattr(base, k), getattr(o, k), equal_nan=True)
               for o in (one, many) for k in ('rmse', 'max_error', 'yaw_max_error', 'diverged'))
    print(f'speed-up against (a): b {t_base / t_one:.2f}x, c {t_base / t_many:.2f}x; '
          f'identical metrics: {same}; numba threading layer {numba.threading_layer()}; '
          f'load average {os.getloadavg()[0]:.2f} at end')


if __name__ == '__main__':
    main()
