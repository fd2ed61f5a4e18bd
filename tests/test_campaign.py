"""``quad campaign`` end to end on a small campaign: summary, plots, re-runs, and Dask."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import yaml

from quad_tools import campaign, cli, plots

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'config'
SAMPLES, BATCH, LIMITED = 16, 8, 10
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(autouse=True)
def config_dir(monkeypatch):
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(CONFIG))


def write_campaign(folder: Path, **changes) -> Path:
    """A 3 s version of paper_helix_sensed, and a campaign over every swept dimension on it."""
    scenario = yaml.safe_load((CONFIG / 'scenarios' / 'paper_helix_sensed.yaml').read_text())
    scenario.update(duration_s=3.0, settle_s=1.0)
    (folder / 'short.yaml').write_text(yaml.safe_dump(scenario))
    campaign = {
        'scenario': str(folder / 'short.yaml'),
        'controllers': ['paper_robust', {'name': 'paper_table1', 'max_samples': LIMITED}],
        'samples': SAMPLES, 'seed': 11, 'batch_size': BATCH, 'worst': 3,
        'success': {'max_error_m': 0.05, 'rmse_m': 0.02},
        'sweep': {'mass': 0.2, 'inertia': 0.1, 'c_tau': 0.1, 'drag': 0.5,
                  'thrust_coefficient': 0.05, 'kv': 0.05, 'motor_time_constant': 0.2,
                  'impulse': {'axes': ['x', 'y', 'z'], 'peak_n': [-4.0, 4.0],
                              't_s': [1.5, 2.5]},
                  'noise_scale': [0.5, 2.0], 'mocap_latency_s': [0.0, 0.03]},
        **changes}
    path = folder / 'campaign.yaml'
    path.write_text(yaml.safe_dump(campaign, sort_keys=False))
    return path


@pytest.fixture(scope='module')
def local_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp('campaign')
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv('QUAD_CONFIG_DIR', str(CONFIG))
        path = write_campaign(folder)
        code = cli.main(['campaign', str(path), '--out', str(folder / 'out')])
    return code, path, folder / 'out'


def summary_of(out: Path) -> dict:
    return json.loads((out / 'summary.json').read_text())


def test_campaign_writes_summary_samples_and_plots(local_run, capfd):
    code, _, out = local_run
    assert code == 0
    summary = summary_of(out)
    assert (summary['samples'], summary['batch_size']) == (SAMPLES, BATCH)
    robust, table1 = summary['controllers']['paper_robust'], summary['controllers']['paper_table1']
    assert (robust['samples_run'], table1['samples_run']) == (SAMPLES, LIMITED)
    assert table1['samples_requested'] == SAMPLES
    for c in (robust, table1):
        assert c['success_rate'] == pytest.approx(c['succeeded'] / c['samples_run'])
        assert len(c['worst']) == 3
        worst = [(w['diverged'], w['max_error_m'] or float('inf')) for w in c['worst']]
        assert worst == sorted(worst, reverse=True)
        for curve in c['success_vs'].values():
            assert sum(curve['samples']) == c['samples_run']
    # The robust gains hold where Table 1's do not (errata item 6).
    assert robust['success_rate'] > table1['success_rate']
    for name in ('error_histogram', 'success_vs_uncertainty'):
        assert (out / 'plots' / f'{name}.png').read_bytes()[:8] == PNG_SIGNATURE


def test_samples_csv_agrees_with_the_summary(local_run):
    _, _, out = local_run
    summary = summary_of(out)
    with open(out / 'samples.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == SAMPLES
    for name, c in summary['controllers'].items():
        ran = [r for r in rows if r[f'{name}.success']]
        assert len(ran) == c['samples_run']
        assert all(int(r['index']) % BATCH < c['samples_run'] / (SAMPLES // BATCH) for r in ran)
        assert sum(r[f'{name}.success'] == 'True' for r in ran) == c['succeeded']
        assert sum(r[f'{name}.diverged'] == 'True' for r in ran) == c['diverged']
    # The samples of one batch share its impulse; the next batch draws its own.
    assert len({r['impulse_peak_n'] for r in rows[:BATCH]}) == 1
    assert rows[0]['impulse_peak_n'] != rows[BATCH]['impulse_peak_n']
    assert len({r['mass'] for r in rows}) == SAMPLES


def test_rerun_reproduces_the_worst_cases(local_run, monkeypatch):
    figures = []  # the figures take seconds each; test_cli checks them
    monkeypatch.setattr(plots, 'write_plots', lambda rec, folder: figures.append(folder))
    _, path, out = local_run
    summary = summary_of(out)
    for name in ('paper_robust', 'paper_table1'):
        worst = summary['controllers'][name]['worst'][0]
        code = cli.main(['campaign', str(path), '--out', str(out), '--rerun',
                         str(worst['index']), '--controller', name])
        assert code == 0
        folder = out / f"rerun_{worst['index']}_{name}"
        rerun = json.loads((folder / 'report.json').read_text())
        assert (folder / 'timeseries.csv').is_file() and figures[-1] == folder / 'plots'
        # The same flight alone as in its batch: the same numbers, to the last bit.
        for key in ('rmse_m', 'max_error_m', 'yaw_max_error_rad', 'diverged'):
            assert rerun[key] == worst[key], (name, key)
        sample = rerun['campaign_sample']
        assert sample['factors'] == worst['factors']
        assert sample['conditions'] == worst['conditions']
        assert sample['success'] == worst['success']
        impulse = worst['conditions']['impulse']
        assert [(d['axis'], d['peak_n'], d['t']) for d in rerun['disturbances']] == [
            (impulse['axis'], impulse['peak_n'], impulse['t_s'])]
    assert summary_of(out) == summary  # a re-run leaves the campaign's output alone


def test_rerun_of_a_sample_not_flown_is_bad_input(local_run, capfd):
    _, path, out = local_run
    # paper_table1 flies the first LIMITED / 2 samples of each of the two batches.
    code = cli.main(['campaign', str(path), '--out', str(out), '--rerun', str(LIMITED // 2),
                     '--controller', 'paper_table1'])
    assert code == cli.BAD_INPUT
    assert 'max_samples' in capfd.readouterr().err


def test_dask_two_workers_give_the_local_results(local_run, tmp_path, capfd):
    distributed = pytest.importorskip('distributed')
    _, path, out = local_run
    local = summary_of(out)
    local_csv = (out / 'samples.csv').read_text()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        code = cli.main(['campaign', str(path), '--out', str(out),
                         '--scheduler', cluster.scheduler_address])
    assert code == 0
    remote = summary_of(out)
    assert remote.pop('run')['scheduler'] == cluster.scheduler_address
    assert local.pop('run')['scheduler'] == 'local'
    assert remote == local
    assert (out / 'samples.csv').read_text() == local_csv
    assert 'campaign: 100 %' in capfd.readouterr().err


def test_unreachable_scheduler_is_bad_input(tmp_path, capfd, monkeypatch):
    monkeypatch.setattr(campaign, 'CONNECT_TIMEOUT_S', 1.0)
    path = write_campaign(tmp_path, samples=2, batch_size=2)
    code = cli.main(['campaign', str(path), '--out', str(tmp_path / 'out'),
                     '--scheduler', 'tcp://127.0.0.1:9'])
    assert code == cli.BAD_INPUT
    assert '--scheduler tcp://127.0.0.1:9: cannot connect' in capfd.readouterr().err


def test_bad_campaign_file_is_bad_input_naming_the_key(tmp_path, capfd):
    path = write_campaign(tmp_path, sweep={'mass': 2.0})
    code = cli.main(['campaign', str(path), '--out', str(tmp_path / 'out')])
    assert code == cli.BAD_INPUT
    err = capfd.readouterr().err
    assert f'{path}: sweep.mass: must be in [0, 0.9]' in err
    assert not (tmp_path / 'out').exists()


def test_zero_workers_is_bad_input(tmp_path, capfd):
    path = write_campaign(tmp_path, samples=2, batch_size=2)
    assert cli.main(['campaign', str(path), '--out', str(tmp_path / 'out'),
                     '--workers', '0']) == cli.BAD_INPUT
    assert '--workers: must be at least 1, got 0' in capfd.readouterr().err


def test_out_folder_of_something_else_is_not_replaced(tmp_path, capfd):
    path = write_campaign(tmp_path, samples=2, batch_size=2)
    keep = tmp_path / 'precious'
    keep.mkdir()
    (keep / 'notes.txt').write_text('keep me')
    assert cli.main(['campaign', str(path), '--out', str(keep)]) == cli.BAD_INPUT
    assert 'no summary.json' in capfd.readouterr().err
    assert (keep / 'notes.txt').read_text() == 'keep me'
