"""``./quad`` subcommands: ``sim`` (headless), ``fly`` and ``demo`` (the node suite), ``eval``,
``replay``, ``bag``, ``compare``, ``campaign`` and ``faults``."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from quad_core.config import ConfigError, resolve
from quad_core.scenario import load_sections
from quad_smc.scenario import SmcScenario
from quad_tools import (
    campaign_report,
    compare,
    evaluate,
    faults,
    plots,
    replay,
    report,
    sampling,
)
from quad_tools.bag.cli import main_bag
from quad_tools.fly import fly
from quad_tools.runner import prepare_file, simulate
from quad_tools.scenario import check_memory, load_scenario

#: Exit code for bad input (a bad scenario, preset or airframe, or bad arguments).
BAD_INPUT = 2


def progress_printer(label: str) -> Callable[[float], None]:
    """Print progress to stderr every 10 %, with the elapsed time."""
    start, shown = time.monotonic(), [-1]

    def show(fraction: float) -> None:
        tenth = int(fraction * 10)
        if tenth > shown[0]:
            shown[0] = tenth
            print(f'{label}: {tenth * 10:3d} % ({time.monotonic() - start:.1f} s)',
                  file=sys.stderr, flush=True)
    return show


def run_sim(scenario_arg: str, out: Path, samples: int | None, seed: int) -> dict:
    """Run a scenario (optionally as a Monte Carlo batch) and write everything to ``out``."""
    setup, path, notes = prepare_file(scenario_arg)
    check_memory(setup.scenario, path)
    report.check_output(out)
    for note in notes:
        print(note, file=sys.stderr)
    scenario = setup.scenario
    nominal = setup.nominal
    monte_carlo = None
    if samples is None:
        airframes = [scenario.true_params.apply(nominal)]
    else:
        draws = sampling.draw(scenario.uncertainty, samples, seed)
        batch, _ = simulate(setup, [p.apply(nominal) for p in draws],
                            progress=progress_printer(f'{path.stem} ×{samples}'))
        monte_carlo = report.monte_carlo_summary(batch, seed)
        worst = int(np.argmax(np.where(batch.diverged, np.inf, batch.max_error)))
        monte_carlo['worst'] = {'index': worst, **vars(draws[worst])}
        airframes = [draws[worst].apply(nominal)]
        rows = (np.array([worst]), samples)
    metrics, rec = simulate(setup, airframes, record=True, progress=progress_printer(path.stem),
                            sensor_rows=None if samples is None else rows)
    result = report.build_report(setup, path.stem, report.vehicle_summary(metrics, 0), rec,
                                 monte_carlo)
    report.replace_output(out)
    report.write_report(result, out / 'report.json')
    report.write_timeseries(rec, out / 'timeseries.csv')
    plots.write_plots(rec, out / 'plots')
    return result


def run_fly(scenario_arg: str, out: Path, lockstep: bool = True) -> dict:
    """Fly the node suite on a scenario, record it to ``out/bag`` and evaluate the bag."""
    setup, path, _ = prepare_file(scenario_arg)  # the airframe and controller files too
    check_memory(setup.scenario, path)  # its bag is evaluated into memory
    report.replace_output(out)
    mode = 'lockstep' if lockstep else 'real time'
    flight = fly(setup.scenario, path, out,
                 progress_printer(f'{path.stem} (node suite, {mode})'), lockstep)
    summary = {'outcome': flight.outcome, 'mode': mode, 'exit_codes': flight.exit_codes,
               'wall_s': flight.wall_s, 'realtime_factor': flight.realtime_factor,
               'failsafes': flight.failsafes, 'bag_repair': flight.bag_repair}
    try:
        ev = evaluate.evaluate_bag(out / 'bag', str(path))
    except evaluate.EvalError as exc:  # nothing to evaluate: the flight never got going
        result = {'scenario': path.stem, 'flight': summary, 'error': str(exc)}
        report.write_report(result, out / 'report.json')
        why = 'recorded nothing to evaluate' if flight.outcome == 'completed' else \
            f'{flight.outcome}; nothing to evaluate'
        raise ConfigError(f'{path}: the flight {why}: {exc}') from exc
    for note in ev.notes:
        print(note, file=sys.stderr)
    ev.report['flight'] = summary
    evaluate.write_evaluation(ev, out)
    return ev.report


def _headline(result: dict) -> str:
    def mm(v: float | None) -> str:
        return 'n/a' if v is None else f'{v * 1000:.3g} mm'
    lines = [f"{result['scenario']} ({result['controller']}, {result['plant']} plant): "
             f"RMSE {mm(result['rmse_m'])}, max error after settle {mm(result['max_error_m'])}, "
             f"diverged: {result['diverged']}"]
    if result['gain_check'] is not None:
        failed = [c for c, row in result['gain_check'].items() if not row['ok']]
        verdict = 'fails for ' + ', '.join(failed) if failed else 'all channels hold'
        lines.append(f'gain check: {verdict}')
    for d in result['disturbances']:
        recovery = 'never' if d['recovery_s'] is None else f"{d['recovery_s']:.3g} s"
        lines.append(f"impulse {d['peak_n']:g} N on {d['axis']} at {d['t']:g} s: peak error "
                     f"{mm(d['peak_error_m'])}, recovery {recovery}")
    if 'flight' in result:
        f = result['flight']
        factor = f"{f['realtime_factor']:.2f}x" if f['realtime_factor'] else 'n/a'
        lines.append(f"node suite ({f['mode']}): {f['outcome']}, {factor} real time while "
                     f"stepping, exit codes {f['exit_codes']}")
    if 'monte_carlo' in result:
        mc = result['monte_carlo']
        lines.append(f"monte carlo: {mc['samples']} samples, {mc['diverged']} diverged, max "
                     f"error {mm(mc['max_error_m']['max'])} (p95 {mm(mc['max_error_m']['p95'])})")
    return '\n'.join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='quad', description=__doc__)
    sub = parser.add_subparsers(dest='command', required=True)
    sim = sub.add_parser('sim', help='run a scenario headless')
    sim.add_argument('scenario', help='a path, or a name in config/scenarios/')
    sim.add_argument('--out', type=Path, required=True, help='output folder (replaced)')
    sim.add_argument('--samples', type=int, help='Monte Carlo: parameter sets to draw')
    sim.add_argument('--seed', type=int, default=0, help='Monte Carlo seed')
    sub.add_parser('bag', help='bag tools: quad bag repair BAG', add_help=False)
    evaluate.add_arguments(sub.add_parser('eval', help='report, timeseries and plots of a '
                                                      'recorded flight (a rosbag2 bag)'))
    compare.add_arguments(sub.add_parser('compare', help='fly several controllers on the same '
                                                         'scenarios: compare.md, .json, plots'))
    campaign_report.add_arguments(sub.add_parser(
        'campaign', help='robustness campaign: sweep uncertainty, disturbances and sensing '
                         'for each controller, locally or on a Dask scheduler'))
    fly_ = sub.add_parser('fly', help='fly the node suite, record a bag, evaluate')
    fly_.add_argument('scenario', help='a path, or a name in config/scenarios/')
    fly_.add_argument('--out', type=Path, required=True, help='output folder (replaced)')
    fly_.add_argument('--realtime', action='store_true',
                      help='step on the wall clock instead of in lockstep with the controller')
    replay.add_arguments(sub.add_parser('replay', help="a recorded flight's pose and IMU into a "
                                                      'fresh controller; commands compared'))
    faults_ = sub.add_parser('faults', help='the fault-injection matrix: faults.md and '
                                             'faults.json, a verdict per fault')
    faults_.add_argument('--out', type=Path, default=faults.DEFAULT_OUT,
                         help=f'output folder (replaced; default {faults.DEFAULT_OUT})')
    faults_.add_argument('--suite', action='store_true',
                         help='also fly the rows that kill a node, through the node suite')
    faults_.add_argument('--matrix', help='the matrix file (default config/faults.yaml)')
    demo = sub.add_parser('demo', help='the README demo: config/scenarios/demo.yaml flown by '
                                       'the node suite')
    demo.add_argument('--out', type=Path, default=Path('runs/demo'))
    return parser


def output_marker(args: argparse.Namespace) -> str | None:
    """The file that marks a folder as this subcommand's previous output (None: ``--out`` is a
    folder that runs are added to, as ``campaign --rerun`` does)."""
    if args.command == 'campaign':
        return None if args.rerun is not None else 'summary.json'
    return {'replay': 'replay.json', 'compare': 'compare.json',
            'faults': 'faults.json'}.get(args.command, 'report.json')


def preflight(args: argparse.Namespace) -> None:
    """The checks that need no work, before any: the output folder, and the scenario and
    controller files a subcommand would otherwise find bad only after flying something."""
    report.check_output(args.out, output_marker(args))
    if args.command == 'compare':
        for name in args.scenarios:
            check_memory(*load_scenario(name))
        for name in args.controllers or ():
            try:
                resolve(name, 'controllers')
            except ConfigError as exc:
                raise ConfigError(f'--controllers {name}: {exc}') from exc
    if args.command == 'replay' and args.scenario:
        load_sections(SmcScenario, args.scenario)


def one_line(exc: BaseException) -> str:
    """An error message on one line (YAML and nested errors may span several)."""
    return ' '.join(str(exc).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns 0 when the run completes (diverged or not), 2 on bad input."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['bag']:
        return main_bag(argv[1:])
    args = _parser().parse_args(argv)
    if args.command == 'demo':
        args.scenario = 'demo'
    try:
        preflight(args)
    except (ConfigError, ValueError) as exc:
        print(f'quad {args.command}: error: {one_line(exc)}', file=sys.stderr)
        return BAD_INPUT
    if args.command == 'eval':
        return evaluate.main_eval(args)
    if args.command == 'replay':
        return replay.main_replay(args, progress_printer('replay'))
    if args.command == 'compare':
        return compare.main_compare(args)
    if args.command == 'campaign':
        return campaign_report.main_campaign(args, progress_printer)
    if args.command == 'faults':
        return faults.main_faults(args.out, args.suite, args.matrix)
    try:
        if args.command in ('fly', 'demo'):
            result = run_fly(args.scenario, args.out, not getattr(args, 'realtime', False))
        else:
            result = run_sim(args.scenario, args.out, args.samples, args.seed)
    except (ConfigError, ValueError) as exc:
        print(f'quad {args.command}: error: {one_line(exc)}', file=sys.stderr)
        return BAD_INPUT
    print(_headline(result))
    print(f'wrote {args.out}/report.json, timeseries.csv and plots/')
    return 0


if __name__ == '__main__':
    sys.exit(main())
