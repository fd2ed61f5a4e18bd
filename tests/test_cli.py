"""``quad sim`` end to end on shortened scenarios: exit codes, report.json, timeseries, plots."""

from __future__ import annotations

import csv
import json
import math
import struct
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml

from quad_tools import campaign_report, cli, compare, evaluate, plots, replay, report
from quad_tools import scenario as tools_scenario
from quad_tools.fly import Flight
from quad_tools.report import write_report
from quad_tools.runner import Recording, prepare_file, simulate

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
DURATION_S, SETTLE_S = 5.0, 1.0
CHANNELS = ('x', 'y', 'z', 'theta', 'phi', 'psi')
REQUIRED = ('scenario', 'controller', 'duration_s', 'rmse_m', 'max_error_m', 'yaw_max_error_rad',
            'diverged', 'gain_check', 'disturbances')
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(autouse=True)
def config_dir(monkeypatch):
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(CONFIG))


def short_scenario(folder: Path, base: str, name: str, **changes) -> Path:
    """config/scenarios/<base>.yaml shortened to 5 s (1 s settle), written to folder/<name>.yaml."""
    data = yaml.safe_load((CONFIG / 'scenarios' / f'{base}.yaml').read_text())
    data.update({'duration_s': DURATION_S, 'settle_s': SETTLE_S, **changes})
    path = folder / f'{name}.yaml'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def strict_json(path: Path) -> dict:
    """Load report.json, failing on NaN / Infinity tokens (not JSON)."""
    def reject(token: str):
        raise AssertionError(f'{path} holds the non-JSON token {token}')
    return json.loads(path.read_text(), parse_constant=reject)


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path
    assert data[12:16] == b'IHDR', path
    assert data[-8:-4] == b'IEND', path
    return struct.unpack('>II', data[16:24])


@pytest.fixture
def no_plots(monkeypatch):
    """Skip the figures in runs that test something else (they take seconds each)."""
    written = []
    monkeypatch.setattr(plots, 'write_plots', lambda rec, folder: written.append(folder) or [])
    return written


@pytest.fixture(scope='module')
def helix_run(tmp_path_factory):
    """One full run of paper_helix, shortened, with its figures."""
    folder = tmp_path_factory.mktemp('helix')
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv('QUAD_CONFIG_DIR', str(CONFIG))
        path = short_scenario(folder, 'paper_helix', 'short_helix')
        out = folder / 'out'
        code = cli.main(['sim', str(path), '--out', str(out)])
    return code, out, path


# --- a plain run ---------------------------------------------------------------------------------

def test_sim_exits_0(helix_run):
    code, out, _ = helix_run
    assert code == 0
    assert (out / 'report.json').is_file()


def test_report_has_every_required_key(helix_run):
    _, out, path = helix_run
    report = strict_json(out / 'report.json')
    for key in REQUIRED:
        assert key in report, key
    assert report['scenario'] == path.stem
    assert report['controller'] == 'paper_table1'
    assert report['duration_s'] == DURATION_S
    assert report['diverged'] is False
    assert report['disturbances'] == []
    for key in ('rmse_m', 'max_error_m', 'yaw_max_error_rad'):
        assert isinstance(report[key], float) and 0.0 <= report[key] < 0.01, key
    assert set(report['gain_check']) == set(CHANNELS)
    for channel in CHANNELS:
        row = report['gain_check'][channel]
        assert set(row) == {'beta', 'bound', 'ok'}
        assert row['beta'] == 0.1  # Table 1
        assert row['ok'] is (row['beta'] >= row['bound'])


def test_timeseries_header_and_rows(helix_run):
    _, out, _ = helix_run
    with open(out / 'timeseries.csv', newline='') as f:
        rows = list(csv.reader(f))
    header, body = rows[0], np.array(rows[1:], dtype=float)
    for column in ('t', 'x', 'y', 'z', 'x_d', 'y_d', 'z_d', 'yaw', 'yaw_d', 'F', 'V1', 'V4',
                   's_x', 's_psi', 'error_3d'):
        assert column in header, column
    assert len(set(header)) == len(header)
    assert body.shape == (round(DURATION_S * 500), len(header))
    col = {name: body[:, i] for i, name in enumerate(header)}
    np.testing.assert_allclose(np.diff(col['t']), 1 / 500, rtol=1e-6)
    error = np.linalg.norm(np.column_stack([col['x'] - col['x_d'], col['y'] - col['y_d'],
                                            col['z'] - col['z_d']]), axis=1)
    np.testing.assert_allclose(col['error_3d'], error, atol=1e-8)


def test_report_metrics_match_the_timeseries(helix_run):
    _, out, _ = helix_run
    report = strict_json(out / 'report.json')
    with open(out / 'timeseries.csv', newline='') as f:
        reader = csv.DictReader(f)
        rows = [(float(r['t']), float(r['error_3d'])) for r in reader]
    t, error = np.array(rows).T
    assert report['rmse_m'] == pytest.approx(math.sqrt(np.mean(error**2)), rel=1e-6)
    assert report['max_error_m'] == pytest.approx(error[t >= SETTLE_S].max(), rel=1e-6)


def test_the_five_figures_are_valid_pngs(helix_run):
    _, out, _ = helix_run
    pngs = sorted((out / 'plots').glob('*.png'))
    assert len(pngs) == 5
    assert {p.stem for p in pngs} == set(plots.FIGURES)
    for p in pngs:
        width, height = png_size(p)
        assert width > 100 and height > 100, p


def test_the_headline_is_printed(tmp_path, capsys, no_plots):
    path = short_scenario(tmp_path, 'paper_helix', 'headline')
    assert cli.main(['sim', str(path), '--out', str(tmp_path / 'out')]) == 0
    printed = capsys.readouterr().out
    assert 'headline' in printed
    assert 'gain check' in printed


def test_out_dir_is_replaced(tmp_path, no_plots):
    out = tmp_path / 'out'
    (out / 'plots').mkdir(parents=True)
    (out / 'report.json').write_text('{}')  # a previous run's output
    (out / 'stale.txt').write_text('old')
    (out / 'plots' / 'old.png').write_bytes(b'x')
    path = short_scenario(tmp_path, 'paper_helix', 'replace')
    assert cli.main(['sim', str(path), '--out', str(out)]) == 0
    assert not (out / 'stale.txt').exists()
    assert not (out / 'plots' / 'old.png').exists()
    assert (out / 'report.json').is_file()
    assert no_plots == [out / 'plots']


# --- bad input -----------------------------------------------------------------------------------

def test_bad_scenario_exits_2_naming_file_and_key(tmp_path, capsys):
    path = short_scenario(tmp_path, 'paper_helix', 'bad', duration_s=-1.0)
    out = tmp_path / 'out'
    assert cli.main(['sim', str(path), '--out', str(out)]) == cli.BAD_INPUT == 2
    err = capsys.readouterr().err
    assert str(path) in err
    assert 'duration_s' in err
    assert not out.exists()  # nothing written for bad input


def test_bad_nested_key_exits_2_naming_its_path(tmp_path, capsys):
    path = short_scenario(tmp_path, 'paper_helix', 'bad_nested',
                          trajectory={'type': 'helix', 'radius': 0.05})
    assert cli.main(['sim', str(path), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert str(path) in err
    assert 'trajectory.radius' in err


def test_bad_referenced_preset_exits_2(tmp_path, capsys):
    preset = tmp_path / 'bad_preset.yaml'
    preset.write_text(yaml.safe_dump({'name': 'p', 'lambdas': [1.0] * 6, 'beta': [0.1] * 6,
                                      'reaching_law': 'sat'}))
    path = short_scenario(tmp_path, 'paper_helix', 'bad_ref', controller=str(preset))
    assert cli.main(['sim', str(path), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert str(preset) in err
    assert 'law_shape' in err


def test_unknown_scenario_name_exits_2(tmp_path, capsys):
    assert cli.main(['sim', 'no_such_scenario', '--out', str(tmp_path / 'out')]) == 2
    assert 'no_such_scenario' in capsys.readouterr().err


def test_missing_out_argument_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(['sim', 'paper_helix'])
    assert info.value.code == 2
    assert '--out' in capsys.readouterr().err


# --- Monte Carlo ---------------------------------------------------------------------------------

def monte_carlo(tmp_path: Path, scenario: Path, samples: int, seed: int, tag: str) -> dict:
    out = tmp_path / f'mc_{tag}'
    assert cli.main(['sim', str(scenario), '--out', str(out), '--samples', str(samples),
                     '--seed', str(seed)]) == 0
    return strict_json(out / 'report.json')


def test_monte_carlo_summary(tmp_path, no_plots):
    path = short_scenario(tmp_path, 'paper_helix_robust', 'mc')
    report = monte_carlo(tmp_path, path, 20, 1, 'a')
    mc = report['monte_carlo']
    assert mc['samples'] == 20
    assert mc['seed'] == 1
    assert mc['diverged'] == 0
    err = mc['max_error_m']
    assert set(err) >= {'max', 'p95', 'median'}
    assert 0.0 < err['median'] <= err['p95'] <= err['max'] < 0.05
    # The recorded flight is the worst sample.
    assert report['max_error_m'] == pytest.approx(err['max'], rel=1e-9)


def test_monte_carlo_same_seed_same_results(tmp_path, no_plots):
    path = short_scenario(tmp_path, 'paper_helix_robust', 'mc_seed')
    first = monte_carlo(tmp_path, path, 12, 7, 'first')
    second = monte_carlo(tmp_path, path, 12, 7, 'second')
    assert first['monte_carlo'] == second['monte_carlo']
    assert first['rmse_m'] == second['rmse_m']


def test_monte_carlo_needs_every_corner(tmp_path, capsys, no_plots):
    path = short_scenario(tmp_path, 'paper_helix_uncertain', 'corners')
    spans = yaml.safe_load(path.read_text())['uncertainty']
    corners = 2 ** sum(1 for v in spans.values() if v > 0)
    assert corners == 8
    assert cli.main(['sim', str(path), '--out', str(tmp_path / 'out'), '--samples',
                     str(corners - 5)]) == 2
    err = capsys.readouterr().err
    assert '--samples' in err
    assert str(corners) in err
    assert not (tmp_path / 'out').exists()


def test_monte_carlo_with_diverged_samples_writes_null_not_nan(tmp_path, no_plots):
    path = short_scenario(tmp_path, 'paper_helix_uncertain', 'mc_diverge')
    report = monte_carlo(tmp_path, path, 8, 0, 'div')  # strict_json: no NaN / Infinity
    mc = report['monte_carlo']
    assert 0 < mc['diverged'] <= 8
    assert mc['max_error_m']['max'] is None  # a diverged sample's error is unbounded
    assert report['diverged'] is True
    assert report['gain_check']['z']['ok'] is False


# --- disturbances and non-finite runs ------------------------------------------------------------

IMPULSE = {'type': 'impulse', 't_s': 2.0, 'axis': 'z', 'peak_n': 7.6, 'width_s': 0.1}


def test_impulse_reports_peak_error_and_recovery(tmp_path, no_plots):
    path = short_scenario(tmp_path, 'paper_helix', 'impulse', disturbances=[IMPULSE])
    out = tmp_path / 'out'
    assert cli.main(['sim', str(path), '--out', str(out)]) == 0
    report = strict_json(out / 'report.json')
    (row,) = report['disturbances']
    assert row['t'] == IMPULSE['t_s']
    assert row['axis'] == 'z'
    assert row['peak_n'] == IMPULSE['peak_n']
    assert isinstance(row['peak_error_m'], float) and 0.01 < row['peak_error_m'] < 1.0
    assert isinstance(row['recovery_s'], float)
    assert 0.0 < row['recovery_s'] < DURATION_S - IMPULSE['t_s']
    # The peak is the largest error from the impulse on, and more than before it.
    with open(out / 'timeseries.csv', newline='') as f:
        rows = [(float(r['t']), float(r['error_3d'])) for r in csv.DictReader(f)]
    t, error = np.array(rows).T
    assert row['peak_error_m'] == pytest.approx(error[t >= IMPULSE['t_s']].max(), rel=1e-6)
    assert error[t < IMPULSE['t_s']].max() < row['peak_error_m'] / 5


def test_impulse_on_a_diverging_vehicle_never_recovers(tmp_path, no_plots):
    path = short_scenario(tmp_path, 'paper_helix_uncertain', 'impulse_div',
                          disturbances=[IMPULSE])
    out = tmp_path / 'out'
    assert cli.main(['sim', str(path), '--out', str(out)]) == 0
    report = strict_json(out / 'report.json')
    assert report['diverged'] is True
    (row,) = report['disturbances']
    assert row['recovery_s'] is None
    assert row['peak_error_m'] > 1.0


def test_unstable_plant_step_is_bad_input(tmp_path, capsys):
    # A 10 ms RK4 step is unstable for the 2 ms motor lag: refused before it can blow up.
    path = short_scenario(tmp_path, 'paper_helix', 'blowup', control_rate_hz=100.0,
                          plant_step_s=0.01)
    assert cli.main(['sim', str(path), '--out', str(tmp_path / 'out')]) == cli.BAD_INPUT
    err = capsys.readouterr().err
    assert 'blowup.yaml' in err and 'plant_step_s' in err and '0.002' in err
    assert not (tmp_path / 'out').exists()


def test_non_finite_numbers_are_written_as_null(tmp_path):
    report_path = tmp_path / 'report.json'
    write_report({'rmse_m': math.nan, 'max_error_m': math.inf,
                         'disturbances': [{'peak_error_m': -math.inf, 'recovery_s': 1.5}]},
                        report_path)
    text = report_path.read_text()
    for token in ('NaN', 'Infinity'):
        assert token not in text
    data = strict_json(report_path)
    assert data['rmse_m'] is None and data['max_error_m'] is None
    assert data['disturbances'] == [{'peak_error_m': None, 'recovery_s': 1.5}]


def test_out_that_is_not_a_previous_run_is_refused(tmp_path, capsys):
    path = short_scenario(tmp_path, 'paper_helix', 'short')
    precious = tmp_path / 'precious'
    precious.mkdir()
    (precious / 'notes.txt').write_text('keep me')
    assert cli.main(['sim', str(path), '--out', str(precious)]) == cli.BAD_INPUT
    assert 'refusing to replace' in capsys.readouterr().err
    assert (precious / 'notes.txt').read_text() == 'keep me'


# --- bad input to every subcommand: one line, exit 2, before any work ---------------------------

BINARY = b'\x89PNG\r\n\x1a\n\x00\xff\xfe' + bytes(range(256))
#: Each subcommand's arguments for a scenario file S and an output folder O (None: it takes no
#: scenario of its own there); `tmp` for the campaign file and the bag it would read.
COMMANDS = {
    'sim': lambda s, o, tmp: ['sim', str(s), '--out', str(o)],
    'fly': lambda s, o, tmp: ['fly', str(s), '--out', str(o)],
    'demo': lambda s, o, tmp: ['demo', '--out', str(o)],
    'compare': lambda s, o, tmp: ['compare', str(s), '--out', str(o), '--controllers',
                                  'paper_robust'],
    'campaign': lambda s, o, tmp: ['campaign', str(campaign_file(tmp, s)), '--out', str(o)],
    'campaign --rerun': lambda s, o, tmp: ['campaign', str(campaign_file(tmp, s)), '--out',
                                           str(o), '--rerun', '0'],
    'eval': lambda s, o, tmp: ['eval', str(tmp / 'bag'), '--scenario', str(s), '--out', str(o)],
    'replay': lambda s, o, tmp: ['replay', str(tmp / 'bag'), '--scenario', str(s), '--out',
                                 str(o)],
}
#: Bad inputs: what each does to the scenario file or the output folder, and what the one-line
#: error must name besides the file.
FAULTS = {
    'out_is_a_file': 'file, not a folder',
    'out_is_not_a_previous_run': 'not a previous run',
    'out_under_a_file': 'is a file',
    'binary_scenario': 'not a UTF-8 text file',
    'unknown_airframe': 'airframe: no_such_frame',
    'unknown_controller': 'controller: no_such_controller',
    'too_long_for_memory': 'duration_s: 100000 s',
}
#: Those that do not apply: eval and replay do not record the scenario's duration (they read a
#: bag), and a campaign records whole flights only with --rerun.
NOT_APPLICABLE = {('eval', 'too_long_for_memory'), ('replay', 'too_long_for_memory'),
                  ('campaign', 'too_long_for_memory')}


def campaign_file(folder: Path, scenario: Path) -> Path:
    path = folder / 'campaign.yaml'
    path.write_text(yaml.safe_dump({
        'scenario': str(scenario), 'controllers': ['paper_robust'], 'samples': 4, 'seed': 0,
        'batch_size': 4, 'success': {'max_error_m': 0.05, 'rmse_m': 0.02}}))
    return path


@pytest.fixture
def no_work(monkeypatch):
    """Fail where a subcommand would start its work: simulate, fly, read a bag, run a campaign."""
    def started(*args, **kwargs):
        raise AssertionError('work started before the input was checked')
    for module, name in ((cli, 'simulate'), (cli, 'fly'), (compare, 'simulate'),
                         (campaign_report, 'run'), (campaign_report, 'write_rerun'),
                         (replay, 'load_flight'), (evaluate, 'load_recording')):
        monkeypatch.setattr(module, name, started)


def faulty_input(tmp_path: Path, command: str, fault: str,
                 monkeypatch) -> tuple[Path, Path, str]:
    """The scenario file, the output folder and the file the error must name, for a fault."""
    config = tmp_path / 'config'  # the demo reads config/scenarios/demo.yaml: a copy to break
    (config / 'scenarios').mkdir(parents=True)
    for sub in CONFIG.iterdir():
        if sub.name != 'scenarios':
            (config / sub.name).symlink_to(sub)
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(config))
    monkeypatch.setattr(tools_scenario, 'available_bytes', lambda: 2**30, raising=False)
    changes = {'unknown_airframe': {'airframe': 'no_such_frame'},
               'unknown_controller': {'controller': 'no_such_controller'},
               'too_long_for_memory': {'duration_s': 100000.0}}.get(fault, {})
    scenario = short_scenario(config / 'scenarios', 'paper_helix', 'demo', **changes)
    if fault == 'binary_scenario':
        scenario.write_bytes(BINARY)
    out = tmp_path / 'out'
    named = scenario
    if fault == 'out_is_a_file':
        out.write_text('keep me')
        named = out
    elif fault == 'out_is_not_a_previous_run':
        # --rerun adds to any folder; the rerun folder it would replace is the one checked.
        named = out / 'rerun_0_paper_robust' if command == 'campaign --rerun' else out
        named.mkdir(parents=True)
        (named / 'notes.txt').write_text('keep me')
    elif fault == 'out_under_a_file':
        (tmp_path / 'file').write_text('keep me')
        out = named = tmp_path / 'file' / 'out'
    return scenario, out, str(named)


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else b''
            for p in sorted(folder.rglob('*')) if 'config' not in p.parts}


@pytest.mark.parametrize('fault', FAULTS)
@pytest.mark.parametrize('command', COMMANDS)
def test_bad_input_is_one_line_exit_2_before_any_work(command, fault, tmp_path, monkeypatch,
                                                      capsys, no_work):
    """Every subcommand, every kind of bad file or output folder: a one-line error naming the
    file and the key, exit 2, nothing flown, read or written, and nothing deleted."""
    if (command, fault) in NOT_APPLICABLE:
        pytest.skip('this command does not record the scenario')
    scenario, out, named = faulty_input(tmp_path, command, fault, monkeypatch)
    argv = COMMANDS[command](scenario, out, tmp_path)
    campaign = tmp_path / 'campaign.yaml'
    before = tree(tmp_path)
    assert cli.main(argv) == cli.BAD_INPUT == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert named in lines[0] or (command.startswith('campaign') and str(campaign) in lines[0])
    assert FAULTS[fault] in lines[0], lines[0]
    assert captured.out == ''
    assert tree(tmp_path) == before  # nothing written, nothing deleted


def test_bag_repair_of_something_that_is_not_a_bag_is_one_line_exit_2(tmp_path, capsys):
    binary = tmp_path / 'file.mcap'
    binary.write_bytes(BINARY)
    for target in (binary, tmp_path / 'missing', tmp_path):
        assert cli.main(['bag', 'repair', str(target)]) == 2
        lines = capsys.readouterr().err.splitlines()
        assert len(lines) == 1 and str(target) in lines[0], lines
    assert binary.read_bytes() == BINARY


def test_the_previous_runs_folder_of_another_command_is_not_replaced(tmp_path, capsys, no_work):
    """A marker is the command's own result file: a compare folder (compare.json) is not a
    `quad sim` output, and is kept."""
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'compare.json').write_text('{}')
    path = short_scenario(tmp_path, 'paper_helix', 'other')
    assert cli.main(['sim', str(path), '--out', str(out)]) == 2
    assert 'no report.json' in capsys.readouterr().err
    assert (out / 'compare.json').read_text() == '{}'


def test_an_empty_out_folder_is_used(tmp_path, no_plots):
    out = tmp_path / 'empty'
    out.mkdir()
    path = short_scenario(tmp_path, 'paper_helix', 'empty_out', duration_s=2.0)
    assert cli.main(['sim', str(path), '--out', str(out)]) == 0
    assert (out / 'report.json').is_file()


def test_the_memory_estimate_covers_a_recorded_run(tmp_path):
    """The memory a recorded run holds grows by at most BYTES_PER_STEP a control step (the
    simulation and the timeseries.csv table; the plots are decimated), and by not much less:
    measured 799 bytes."""
    peaks = {}
    for duration in (2.0, 6.0):
        path = short_scenario(tmp_path, 'pelican_disturbance_x', f'mem_{duration:g}',
                              duration_s=duration, disturbances=[])
        setup, _, _ = prepare_file(str(path))
        airframes = [setup.scenario.true_params.apply(setup.nominal)]
        simulate(setup, airframes, record=True)  # compiled and warm
        tracemalloc.start()
        _, rec = simulate(setup, airframes, record=True)
        report.write_timeseries(rec, tmp_path / 'timeseries.csv')
        peaks[duration] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        del rec
    per_step = (peaks[6.0] - peaks[2.0]) / (4.0 * setup.scenario.control_rate_hz)
    assert 0.85 * tools_scenario.BYTES_PER_STEP < per_step <= tools_scenario.BYTES_PER_STEP


def test_a_duration_that_fits_is_not_refused(tmp_path):
    scenario, path = tools_scenario.load_scenario(short_scenario(tmp_path, 'paper_helix', 'fits'))
    tools_scenario.check_memory(scenario, path)
    assert tools_scenario.recording_bytes(scenario) == 2500 * tools_scenario.BYTES_PER_STEP


# --- a flight that stops before settle_s ---------------------------------------------------------

def test_a_flight_that_disarms_before_settle_gives_a_report_with_a_note(tmp_path, monkeypatch,
                                                                        capsys, no_plots):
    """`quad fly` on a flight whose bag ends (disarmed) at 0.6 s, before the scenario's 1 s
    settle_s: exit 0 and a report whose after-settle metrics are null, with the reason."""
    from test_eval_cli import recording_to_bag
    path = short_scenario(tmp_path, 'paper_helix', 'stops_early')
    setup, _, _ = prepare_file(str(path))
    _, rec = simulate(setup, [setup.scenario.true_params.apply(setup.nominal)], record=True)
    k = 300  # 0.6 s at 500 Hz
    early = Recording(rec.t[:k], rec.state[:k], rec.reference.at(slice(0, k)), rec.command[:k])

    def flown(scenario, scenario_path, out, progress, lockstep):
        recording_to_bag(early, out / 'bag')
        return Flight(outcome='completed', exit_codes={}, wall_s=1.0, realtime_factor=1.0)
    monkeypatch.setattr(cli, 'fly', flown)
    out = tmp_path / 'out'
    assert cli.main(['fly', str(path), '--out', str(out)]) == 0
    result = strict_json(out / 'report.json')
    assert result['max_error_m'] is None and result['yaw_max_error_rad'] is None
    (note,) = result['notes']
    assert 'before settle_s' in note and '1 s' in note
    assert result['rmse_m'] is not None and result['rmse_m'] < 0.01
    assert 'before settle_s' in capsys.readouterr().err
