"""``./quad campaign``'s outputs: summary.json, samples.csv, plots, and the command itself."""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from quad_core.config import ConfigError
from quad_tools import campaign_plots, plots, report
from quad_tools.campaign import (
    Outcome,
    Plan,
    Progress,
    batch_conditions,
    conditions_dict,
    fly_sample,
    load_plan,
    run,
    sample_factors,
)
from quad_tools.campaign_config import FACTORS, SuccessBounds
from quad_tools.scenario import check_memory

#: Exit code for bad input.
BAD_INPUT = 2
#: Bins of the success-against-uncertainty curves.
BINS = 8


def success(outcome: Outcome, bounds: SuccessBounds) -> np.ndarray:
    """(n,) no divergence and every bound met (a NaN metric fails)."""
    ok = ~outcome.diverged & (outcome.max_error <= bounds.max_error_m)
    if bounds.rmse_m is not None:
        ok &= outcome.rmse <= bounds.rmse_m
    if bounds.yaw_max_error_rad is not None:
        ok &= outcome.yaw_max_error <= bounds.yaw_max_error_rad
    return ok


def sample_table(plan: Plan, n: int) -> dict[str, np.ndarray]:
    """Per sample, for the first n: index, batch, the factors and the batch's draws."""
    campaign = plan.campaign
    index = np.arange(n)
    batch = index // campaign.batch_size
    factors = [sample_factors(campaign, i) for i in range(n)]
    table = {'index': index, 'batch': batch,
             **{name: np.array([f[name] for f in factors]) for name in FACTORS}}
    conds = [batch_conditions(campaign, b) for b in range(int(batch[-1]) + 1)]
    if campaign.sweep.impulse is not None:
        table['impulse_axis'] = np.array([conds[b].impulse.axis for b in batch])
        table['impulse_peak_n'] = np.array([conds[b].impulse.peak_n for b in batch])
        table['impulse_t_s'] = np.array([conds[b].impulse.t_s for b in batch])
    if campaign.sweep.noise_scale is not None:
        table['noise_scale'] = np.array([conds[b].noise_scale for b in batch])
    if campaign.sweep.mocap_latency_s is not None:
        table['mocap_latency_s'] = np.array([conds[b].mocap_latency_s for b in batch])
    return table


def swept_ranges(plan: Plan) -> dict[str, tuple[float, float]]:
    """The swept dimensions of ``sample_table`` and their ranges."""
    sweep = plan.campaign.sweep
    ranges = {name: (1.0 - s, 1.0 + s) for name, s in sweep.spans.items() if s > 0}
    if sweep.impulse is not None:
        ranges['impulse_peak_n'] = tuple(sweep.impulse.peak_n)
        ranges['impulse_t_s'] = tuple(sweep.impulse.t_s)
    for key in ('noise_scale', 'mocap_latency_s'):
        if getattr(sweep, key) is not None:
            ranges[key] = tuple(getattr(sweep, key))
    return {k: r for k, r in ranges.items() if r[1] > r[0]}


def _stats(values: np.ndarray, diverged: np.ndarray) -> dict[str, float]:
    v = np.where(diverged | ~np.isfinite(values), np.inf, values)
    return {'median': float(np.median(v)), 'p95': float(np.percentile(v, 95, method='higher')),
            'max': float(np.max(v))}


def _binned(values: np.ndarray, ok: np.ndarray, low: float, high: float) -> dict[str, list]:
    edges = np.linspace(low, high, BINS + 1)
    which = np.clip(np.searchsorted(edges, values, side='right') - 1, 0, BINS - 1)
    counts = np.bincount(which, minlength=BINS)
    hits = np.bincount(which, weights=ok.astype(float), minlength=BINS)
    rate = [float(h / c) if c else None for h, c in zip(hits, counts)]
    return {'edges': edges.tolist(), 'samples': counts.tolist(), 'success_rate': rate}


def summarise(plan: Plan, outcomes: dict[str, Outcome], campaign_arg: str,
              out: Path) -> dict[str, Any]:
    """Every key of summary.json but ``run``."""
    c = plan.campaign
    table = sample_table(plan, c.samples)
    ranges = swept_ranges(plan)
    controllers = {}
    for name, o in outcomes.items():
        n, ok = len(o.index), success(o, c.success)
        order = np.lexsort((o.index, -np.nan_to_num(o.max_error, nan=np.inf),
                            -o.diverged.astype(int)))
        controllers[name] = {
            'samples_requested': c.samples, 'samples_run': n, 'succeeded': int(ok.sum()),
            'success_rate': float(ok.mean()), 'diverged': int(o.diverged.sum()),
            'max_error_m': _stats(o.max_error, o.diverged), 'rmse_m': _stats(o.rmse, o.diverged),
            'worst': [_worst(plan, o, ok, int(i), name, campaign_arg, out)
                      for i in order[:c.worst]],
            'success_vs': {k: _binned(table[k][o.index], ok, *r) for k, r in ranges.items()}}
    return {'campaign': plan.path.stem, 'scenario': plan.campaign.scenario,
            'seed': c.seed, 'samples': c.samples, 'batch_size': c.batch_size,
            'duration_s': plan.scenario.duration_s, 'settle_s': plan.scenario.settle_s,
            'success_bounds': vars(c.success), 'controllers': controllers}


def _worst(plan: Plan, o: Outcome, ok: np.ndarray, k: int, name: str, campaign_arg: str,
           out: Path) -> dict[str, Any]:
    """Entry k of the outcome, as a worst case."""
    i, batch = int(o.index[k]), int(o.index[k]) // plan.campaign.batch_size
    return {'index': i, 'batch': batch, 'rmse_m': float(o.rmse[k]),
            'max_error_m': float(o.max_error[k]), 'yaw_max_error_rad': float(o.yaw_max_error[k]),
            'diverged': bool(o.diverged[k]), 'success': bool(ok[k]),
            'factors': sample_factors(plan.campaign, i),
            'conditions': conditions_dict(batch_conditions(plan.campaign, batch)),
            'rerun': f'./quad campaign {campaign_arg} --out {out} --rerun {i} --controller {name}'}


def write(plan: Plan, outcomes: dict[str, Outcome], summary: dict[str, Any], out: Path) -> None:
    """summary.json, samples.csv and plots/ into ``out``."""
    report.write_report(summary, out / 'summary.json')
    table = sample_table(plan, plan.campaign.samples)
    columns = {**table}
    for name, o in outcomes.items():
        ok = success(o, plan.campaign.success)
        for key, values in (('rmse_m', o.rmse), ('max_error_m', o.max_error),
                            ('diverged', o.diverged), ('success', ok)):
            padded = np.full(plan.campaign.samples, '', dtype=object)
            padded[o.index] = values
            columns[f'{name}.{key}'] = padded
    with open(out / 'samples.csv', 'w', newline='', encoding='utf-8') as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        writer.writerows(zip(*columns.values()))
    (out / 'plots').mkdir()
    campaign_plots.error_histogram(outcomes, plan.campaign.success,
                                   out / 'plots' / 'error_histogram.png')
    campaign_plots.success_vs_uncertainty(summary, out / 'plots' / 'success_vs_uncertainty.png')


def headline(summary: dict[str, Any]) -> str:
    """One line per controller: survival and error distribution."""
    lines = [f"{summary['campaign']}: {summary['samples']} samples of {summary['scenario']}, "
             f"seed {summary['seed']}"]
    for name, c in summary['controllers'].items():
        e = c['max_error_m']
        lines.append(f"{name}: {c['succeeded']}/{c['samples_run']} succeeded "
                     f"({100 * c['success_rate']:.1f} %), {c['diverged']} diverged; max error "
                     f"median {_mm(e['median'])}, p95 {_mm(e['p95'])}, worst sample "
                     f"{c['worst'][0]['index']}")
    if 'run' in summary:
        r = summary['run']
        lines.append(f"{r['scheduler']}: {r['wall_s']:.1f} s, {r['samples_per_s']:.1f} samples/s")
    return '\n'.join(lines)


def _mm(value: float | None) -> str:
    if value is None or np.isnan(value):
        return 'n/a'
    return '∞ (diverged)' if np.isinf(value) else f'{value * 1000:.3g} mm'


def rerun_folder(out: Path, index: int, name: str) -> Path:
    """Where ``--rerun`` writes sample ``index`` of controller ``name``."""
    return out / f'rerun_{index}_{name}'


def write_rerun(plan: Plan, index: int, out: Path, progress: Callable[[str], Progress]
                ) -> list[dict]:
    """Sample ``index`` alone for each planned controller, into ``out/rerun_<index>_<name>/``:
    report.json (with a ``campaign_sample`` block), timeseries.csv and plots/."""
    c, results = plan.campaign, []
    for entry in plan.entries():
        if not plan.flies(entry, index):
            raise ConfigError(f'--rerun {index}: {entry.name} did not fly that sample '
                              f'(max_samples: the first {dict(plan.batches(entry)).get(0)} '
                              f'of each batch)')
    for entry in plan.entries():
        setup, metrics, rec = fly_sample(plan, entry.name, index,
                                         progress(f'{entry.name} sample {index}'))
        summary = report.vehicle_summary(metrics, 0)
        result = report.build_report(setup, f'{plan.path.stem}[{index}]', summary, rec, None)
        batch = index // c.batch_size
        ok = success(Outcome(np.array([index]), metrics.rmse, metrics.max_error,
                             metrics.max_yaw_error, metrics.diverged), c.success)
        result['campaign_sample'] = {'campaign': str(plan.path), 'index': index, 'batch': batch,
                                     'success': bool(ok[0]),
                                     'factors': sample_factors(c, index),
                                     'conditions': conditions_dict(batch_conditions(c, batch))}
        folder = rerun_folder(out, index, entry.name)
        report.replace_output(folder)
        report.write_report(result, folder / 'report.json')
        report.write_timeseries(rec, folder / 'timeseries.csv')
        plots.write_plots(rec, folder / 'plots')
        print(f"{entry.name} sample {index}: RMSE {_mm(summary['rmse_m'])}, max error after "
              f"settle {_mm(summary['max_error_m'])}, diverged: {summary['diverged']}, "
              f"success: {bool(ok[0])}; wrote {folder}/")
        results.append(result)
    return results


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``quad campaign`` arguments."""
    parser.add_argument('campaign', help='a path, or a name in config/campaigns/')
    parser.add_argument('--out', type=Path, required=True,
                        help='output folder (replaced; with --rerun, a rerun_* folder is added)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='run the batches as tasks on this Dask scheduler (tcp://host:8786)')
    parser.add_argument('--workers', type=int, metavar='N',
                        help='local processes, each flying one batch at a time (default: one '
                             'per core)')
    parser.add_argument('--rerun', type=int, metavar='INDEX',
                        help='re-run sample INDEX alone, fully recorded')
    parser.add_argument('--controller', action='append', default=[], metavar='NAME',
                        help='only this controller of the campaign (repeatable)')


def main_campaign(args: argparse.Namespace, progress: Callable[[str], Progress]) -> int:
    """Run ``quad campaign``; 0 when it completes (whatever the success rates), 2 on bad input."""
    try:
        if args.workers is not None and args.workers < 1:
            raise ConfigError(f'--workers: must be at least 1, got {args.workers}')
        plan = load_plan(args.campaign, args.controller)
        for note in plan.notes:
            print(note, file=sys.stderr)
        if args.rerun is not None:
            if not 0 <= args.rerun < plan.campaign.samples:
                raise ConfigError(f'--rerun: must be a sample index in [0, '
                                  f'{plan.campaign.samples - 1}], got {args.rerun}')
            check_memory(plan.scenario, plan.path)  # a rerun records the whole flight
            for entry in plan.entries():
                report.check_output(rerun_folder(args.out, args.rerun, entry.name))
            write_rerun(plan, args.rerun, args.out, progress)
            return 0
        report.replace_output(args.out, marker='summary.json')
        start = time.monotonic()
        outcomes = run(plan, args.scheduler, progress(f'{plan.path.stem} campaign'),
                       args.workers)
        wall = time.monotonic() - start
    except (ConfigError, ValueError) as exc:
        print(f'quad campaign: error: {exc}', file=sys.stderr)
        return BAD_INPUT
    summary = summarise(plan, outcomes, args.campaign, args.out)
    summary['run'] = {'scheduler': args.scheduler or 'local',
                      'workers': None if args.scheduler else args.workers or os.cpu_count(),
                      'wall_s': wall,
                      'samples_per_s': sum(len(o.rmse) for o in outcomes.values()) / wall}
    write(plan, outcomes, summary, args.out)
    print(headline(summary))
    print(f'wrote {args.out}/summary.json, samples.csv and plots/')
    return 0
