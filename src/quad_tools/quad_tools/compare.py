"""``./quad compare SCENARIO... --out DIR [--controllers a,b,c]``: every controller flown on every
scenario, same plant, sensing and disturbances; DIR/compare.md, DIR/compare.json and overlays.

Each scenario is flown once per controller by swapping its ``controller:`` key (any ``type:``),
on the scenario's true parameters, fully recorded.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from quad_core.config import ConfigError
from quad_sim.disturbance import Impulse
from quad_smc.trajectory import SegmentsTrajectory
from quad_tools import metrics, report
from quad_tools.evaluate import BAD_INPUT
from quad_tools.runner import Recording, Setup, prepare, simulate
from quad_tools.scenario import Scenario, load_scenario

#: Flown besides a scenario's own controller when --controllers is not given: the Pelican's
#: SMC presets (Table 1 law, synthesized gains, improved reaching law) and the two baselines.
DEFAULT_CONTROLLERS = ('pelican_table1', 'pelican_synth', 'pelican_robust', 'pelican_pid',
                       'pelican_se3')
#: The per-controller columns of compare.md, in order.
COLUMNS = ('rmse_m', 'max_error_m', 'peak_error_m', 'recovery_s', 'tv_v_per_s',
           'saturation_s', 'diverged')


@dataclasses.dataclass
class Flight:
    """One controller on one scenario: its metrics and its recording."""

    controller: str
    row: dict[str, Any]
    recording: Recording


def controllers_for(scenario: Scenario, chosen: Sequence[str] | None) -> list[str]:
    """The controllers to fly: the chosen ones, or the scenario's own and the defaults."""
    names = list(chosen) if chosen else [scenario.controller, *DEFAULT_CONTROLLERS]
    return list(dict.fromkeys(names))


def _segment_rmse(setup: Setup, rec: Recording) -> dict[str, float] | None:
    """RMSE per segment of a segmented mission, keyed 'index kind'; None otherwise."""
    traj = setup.trajectory
    if not isinstance(traj, SegmentsTrajectory):
        return None
    rmse = metrics.rmse_per_segment(rec.error, traj.segment_at(rec.t), len(traj.segment_names))
    return {f'{i} {kind}': float(v) for i, (kind, v) in enumerate(zip(traj.segment_names, rmse))}


def flight_row(setup: Setup, batch: metrics.BatchMetrics, rec: Recording) -> dict[str, Any]:
    """Every metric of one flight, as compare.json stores it."""
    sc = setup.scenario
    impulses = report.disturbance_response(setup, rec)
    peaks = [d['peak_error_m'] for d in impulses]
    recoveries = [d['recovery_s'] for d in impulses]
    prop = setup.nominal.propulsion
    return {
        'controller': setup.controller.name,
        **report.vehicle_summary(batch, 0),
        # Over every impulse: the largest peak, and the slowest recovery (None if one never
        # recovers); both None without impulses.
        'peak_error_m': max(peaks) if peaks and None not in peaks else None,
        'recovery_s': max(recoveries) if recoveries and None not in recoveries else None,
        'tv_v_per_s': metrics.total_variation_v_per_s(rec.voltage, sc.duration_s),
        'saturation_s': metrics.saturation_s(rec.voltage, prop.voltage_max_v,
                                             1.0 / sc.control_rate_hz),
        'disturbances': impulses,
        'segments_rmse_m': _segment_rmse(setup, rec),
        'gain_check': getattr(setup.controller, 'gain_check', None),
    }


def fly_one(scenario: Scenario, controller: str) -> Flight:
    """Fly one controller on the scenario (its true parameters), fully recorded."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # low-gain warnings: the gain check reports them
        try:
            setup = prepare(dataclasses.replace(scenario, controller=controller))
        except ConfigError:
            raise
        except ValueError as exc:
            raise ConfigError(f'--controllers {controller}: {exc}') from exc
    airframe = scenario.true_params.apply(setup.nominal)
    batch, rec = simulate(setup, [airframe], record=True)
    return Flight(controller, flight_row(setup, batch, rec), rec)


def compare_scenario(name_or_path: str,
                     chosen: Sequence[str] | None) -> tuple[dict, list[Flight], list[float]]:
    """Every controller on one scenario: its compare.json entry, the flights and the impulse
    times."""
    scenario, path = load_scenario(name_or_path)
    flights = []
    for name in controllers_for(scenario, chosen):
        print(f'compare: {path.stem} with {name}', file=sys.stderr, flush=True)
        flights.append(fly_one(scenario, name))
    entry = {'scenario': path.stem, 'duration_s': scenario.duration_s,
             'paper': dataclasses.asdict(scenario.paper) if scenario.paper else None,
             'results': [f.row for f in flights]}
    impulses = sorted(d.t_s for d in scenario.disturbances if isinstance(d, Impulse))
    return entry, flights, impulses


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return 'n/a'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    return f'{value:.4g}' if isinstance(value, float) else str(value)


def markdown(entries: list[dict]) -> str:
    """compare.md: one table per scenario, the paper's figures first, then per-segment RMSE."""
    lines = ['# Controllers compared', '',
             'Errors are 3D position errors in m against the reference; `peak_error_m` and '
             '`recovery_s` are per impulse as in report.json (back within '
             f'{report.RECOVERY_BAND_M:g} m and staying); `tv_v_per_s` is the chattering index, '
             'the total variation of the four motor voltages per second of flight (V/s); '
             '`saturation_s` the seconds any motor was commanded at 0 V or at its limit.', '']
    for entry in entries:
        lines += [f"## {entry['scenario']}", '', '| controller | ' + ' | '.join(COLUMNS) + ' |',
                  '|---' * (len(COLUMNS) + 1) + '|']
        paper = entry['paper']
        if paper is not None:
            cells = {'peak_error_m': paper['peak_error_m'], 'recovery_s': paper['recovery_s']}
            lines.append(f"| paper ({paper['source']}) | "
                         + ' | '.join('' if cells.get(c) is None else _cell(cells[c])
                                      for c in COLUMNS) + ' |')
        for row in entry['results']:
            lines.append(f"| {row['controller']} | "
                         + ' | '.join(_cell(row[c]) for c in COLUMNS) + ' |')
        lines.append('')
        segments = entry['results'][0]['segments_rmse_m']
        if segments:
            lines += ['RMSE per segment (m):', '',
                      '| controller | ' + ' | '.join(segments) + ' |',
                      '|---' * (len(segments) + 1) + '|']
            for row in entry['results']:
                lines.append(f"| {row['controller']} | "
                             + ' | '.join(_cell(v) for v in row['segments_rmse_m'].values())
                             + ' |')
            lines.append('')
    return '\n'.join(lines)


def run_compare(scenarios: Sequence[str], out: Path,
                chosen: Sequence[str] | None = None) -> list[dict]:
    """Fly, then write compare.json, compare.md and plots/<scenario>_error.png to ``out``."""
    from quad_tools import plots  # matplotlib only once there is something to draw
    done = [compare_scenario(s, chosen) for s in scenarios]
    entries = [entry for entry, _, _ in done]
    report.replace_output(out, marker='compare.json')
    report.write_report({'scenarios': entries}, out / 'compare.json')
    (out / 'compare.md').write_text(markdown(entries))
    (out / 'plots').mkdir()
    for entry, flights, impulses in done:
        plots.error_overlay({f.row['controller']: f.recording for f in flights}, impulses,
                            f"{entry['scenario']}: 3D position error",
                            out / 'plots' / f"{entry['scenario']}_error.png")
    return entries


def headline(entries: list[dict]) -> str:
    """One line per controller and scenario, for the terminal."""
    lines = []
    for entry in entries:
        for row in entry['results']:
            lines.append(f"{entry['scenario']} {row['controller']}: RMSE {_cell(row['rmse_m'])} m"
                         f", peak {_cell(row['peak_error_m'])} m, recovery "
                         f"{_cell(row['recovery_s'])} s, TV {_cell(row['tv_v_per_s'])} V/s, "
                         f"diverged {_cell(row['diverged'])}")
    return '\n'.join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``quad compare`` arguments."""
    parser.add_argument('scenarios', nargs='+', help='paths, or names in config/scenarios/')
    parser.add_argument('--out', type=Path, required=True, help='output folder (replaced)')
    parser.add_argument('--controllers', type=_names,
                        help='comma-separated controller files (names in config/controllers/ '
                             "or paths); default: each scenario's own, then "
                             + ', '.join(DEFAULT_CONTROLLERS))


def _names(text: str) -> list[str]:
    names = [item.strip() for item in text.split(',') if item.strip()]
    if not names:
        raise argparse.ArgumentTypeError('give at least one controller name')
    return names


def main_compare(args: argparse.Namespace) -> int:
    """Run ``quad compare``; 0 when every flight completes (diverged or not), 2 on bad input."""
    try:
        entries = run_compare(args.scenarios, args.out, args.controllers)
    except (ConfigError, ValueError) as exc:
        print(f'quad compare: error: {exc}', file=sys.stderr)
        return BAD_INPUT
    print(headline(entries))
    print(f'wrote {args.out}/compare.md, compare.json and plots/')
    return 0
