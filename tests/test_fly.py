"""The node suite closed loop over real Fast DDS, separate processes, in lockstep and real time.

Each test flies a few seconds with ``quad fly`` on its own ROS_DOMAIN_ID (LOCALHOST discovery)
and compares with the headless runner, reads the bag independently, or breaks something.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from quad_tools import cli, evaluate, plots
from quad_tools.fly import executable
from quad_tools.wiring import NodeSpec, params_file

CONFIG = Path(__file__).resolve().parents[1] / 'config'
SCENARIO = {
    'airframe': 'paper_table1', 'controller': 'paper_robust', 'plant': 'paper',
    'ground_contact': False, 'duration_s': 3.0, 'settle_s': 1.0,
    'trajectory': {'type': 'helix'}, 'true_params': {'mass': 1.2},
    'uncertainty': {'mass': 0.2, 'inertia': 0.1, 'c_tau': 0.1},
}


@pytest.fixture(autouse=True)
def isolated(monkeypatch, env):
    """The project's config and a ROS domain of this test's own (conftest), loopback only."""
    monkeypatch.setenv('QUAD_CONFIG_DIR', os.environ.get('QUAD_CONFIG_DIR', str(CONFIG)))


def scenario_file(folder: Path, name: str, **changes) -> Path:
    path = folder / f'{name}.yaml'
    path.write_text(yaml.safe_dump({**SCENARIO, **changes}, sort_keys=False))
    return path


def report(out: Path) -> dict:
    return json.loads((out / 'report.json').read_text())


def fly_and_sim(tmp_path: Path, path: Path) -> tuple[dict, dict]:
    assert cli.main(['fly', str(path), '--out', str(tmp_path / 'fly')]) == 0
    assert cli.main(['sim', str(path), '--out', str(tmp_path / 'sim')]) == 0
    return report(tmp_path / 'fly'), report(tmp_path / 'sim')


def test_lockstep_over_dds_matches_the_headless_run(tmp_path):
    flown, headless = fly_and_sim(tmp_path, scenario_file(tmp_path, 'ideal'))
    assert flown['flight']['outcome'] == 'completed'
    assert set(flown['flight']['exit_codes'].values()) == {0}
    assert abs(flown['rmse_m'] - headless['rmse_m']) < 1e-3
    assert abs(flown['max_error_m'] - headless['max_error_m']) < 1e-3
    assert flown['gain_check'] == headless['gain_check']


def test_realistic_sensing_over_dds_matches_the_headless_run(tmp_path):
    path = scenario_file(tmp_path, 'sensed', sensing={'mode': 'realistic', 'seed': 4})
    flown, headless = fly_and_sim(tmp_path, path)
    assert flown['flight']['outcome'] == 'completed'
    assert abs(flown['rmse_m'] - headless['rmse_m']) < 1e-3


def test_real_time_mode_flies_on_the_wall_clock(tmp_path):
    path = scenario_file(tmp_path, 'realtime', sensing={'mode': 'realistic', 'seed': 4})
    out = tmp_path / 'fly'
    assert cli.main(['fly', str(path), '--out', str(out), '--realtime']) == 0
    flown = report(out)
    flight = flown['flight']
    assert flight['mode'] == 'real time'
    # Paced on the wall clock: never ahead of it (how far behind is the machine's load).
    assert flight['realtime_factor'] <= 1.05
    # On a busy machine a relayed pose can come later than the controller's pose_timeout_s
    # (0.1 s): it holds, as a vehicle would, and the report says so; nothing else may go wrong.
    assert flight['outcome'] == 'completed' or all(
        f['reason'] == 'pose stale' for f in flight['failsafes']), flight
    # How many samples the controller answers in time is the machine's load (bench/node_latency
    # measures it): 6-11 mm RMSE here idle or beside three busy loops, against 10.8 mm headless,
    # but 30-180 mm with the 2 cores at a load average of 7, where the controller answered 190 of
    # 1500 IMU samples. So the test asks that it stays stable, not how close it tracks.
    assert not flown['diverged']


def test_demo_flies_the_node_suite_into_its_folder(tmp_path, monkeypatch):
    config = tmp_path / 'config'
    shutil.copytree(CONFIG, config)
    demo = yaml.safe_load((config / 'scenarios' / 'demo.yaml').read_text())
    demo.update(duration_s=3.0, settle_s=1.0)
    demo['disturbances'][0]['t_s'] = 1.5
    (config / 'scenarios' / 'demo.yaml').write_text(yaml.safe_dump(demo))
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(config))
    out = tmp_path / 'runs' / 'demo'
    (out / 'stale').mkdir(parents=True)
    (out / 'report.json').write_text('{}')  # a previous run's
    assert cli.main(['demo', '--out', str(out)]) == 0
    result = report(out)
    assert result['scenario'] == 'demo' and result['flight']['mode'] == 'lockstep'
    assert result['flight']['outcome'] == 'completed'
    assert result['disturbances'][0]['peak_error_m'] > 0
    assert (out / 'bag' / 'metadata.yaml').exists() and (out / 'plots' / 'tracking.png').exists()
    assert not (out / 'stale').exists()  # replaced on each run
    assert_clean_logs(out)
    # Every panel of every plot draws data: telemetry recorded at a fifth of the reference's
    # rate is drawn at its own samples, and the voltages as one mean line and its band.
    ev = evaluate.evaluate_bag(out / 'bag', str(config / 'scenarios' / 'demo.yaml'))
    figures = plots.figures(ev.recording)
    assert set(figures) == set(plots.FIGURES)
    for name, fig in figures.items():
        for ax in fig.axes:
            drawn = [line.get_xydata() for line in ax.get_lines()] if name != 'path_3d' else \
                [np.column_stack(line.get_data_3d()) for line in ax.get_lines()]
            assert any(len(d) > 1 and np.isfinite(d).all() for d in drawn), \
                f'{name}: {ax.get_ylabel()} draws nothing'
    voltage = figures['control_inputs'].axes[4]
    assert len(voltage.get_lines()) == 1 and len(voltage.collections) == 1  # mean and band
    plt.close('all')


def test_replay_reproduces_the_recorded_commands_and_shows_a_change(tmp_path):
    path = scenario_file(tmp_path, 'flown', sensing={'mode': 'realistic', 'seed': 2})
    flown = tmp_path / 'fly'
    assert cli.main(['fly', str(path), '--out', str(flown)]) == 0
    # The same controller on the recorded pose and IMU, at the recorded timing.
    same = tmp_path / 'same'
    assert cli.main(['replay', str(flown / 'bag'), '--out', str(same), '--check']) == 0
    result = json.loads((same / 'replay.json').read_text())
    # Every step answered and compared: 1500, and one more for each step the simulator re-sent.
    assert result['same'] and result['compared'] == result['steps'] >= 1500
    # A few steps may differ where the recorded controller took a pose a step late.
    assert result['differing_steps'] <= 0.05 * 1500
    assert (same / 'plots' / 'replay_voltages.png').exists()
    # A changed controller (the Table 1 gains) on the same log: the commands differ.
    changed = scenario_file(tmp_path, 'changed', controller='paper_table1',
                            sensing={'mode': 'realistic', 'seed': 2})
    other = tmp_path / 'other'
    assert cli.main(['replay', str(flown / 'bag'), '--out', str(other), '--scenario',
                     str(changed), '--rate', '0', '--check']) == 1
    result = json.loads((other / 'replay.json').read_text())
    assert not result['same'] and result['differing_steps'] > 1000


def test_replay_refuses_bad_input_naming_it(tmp_path, capsys):
    bag = tmp_path / 'bag'
    bag.mkdir()
    out = str(tmp_path / 'out')
    assert cli.main(['replay', str(bag), '--out', out]) == 2  # no params beside, no --scenario
    assert 'give --scenario' in capsys.readouterr().err
    assert cli.main(['replay', str(bag), '--out', out, '--rate', '-1']) == 2
    assert '--rate' in capsys.readouterr().err
    path = scenario_file(tmp_path, 'any')
    assert cli.main(['replay', str(bag), '--out', out, '--scenario', str(path)]) == 2
    assert str(bag) in capsys.readouterr().err  # not a bag
    assert not (tmp_path / 'out').exists()


def test_bag_reads_independently_with_the_recorded_counts(tmp_path):
    out = tmp_path / 'fly'
    assert cli.main(['fly', str(scenario_file(tmp_path, 'bagged')), '--out', str(out)]) == 0
    log = (out / 'logs' / 'recorder.log').read_text()
    counts = json.loads(log.split('summary: ')[-1].splitlines()[0])
    seen: dict[str, int] = {}
    with AnyReader([out / 'bag']) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            seen[connection.topic] = seen.get(connection.topic, 0) + 1
    assert seen == {topic: n for topic, n in counts.items() if n}
    # Lockstep: one command per simulator step, every one recorded (reliable end to end).
    assert seen['/quad_sim/ground_truth'] == 1500
    assert seen['/quad_smc/motor_command'] == 1500


def _kill_at(out: Path, node: str, progress: str) -> threading.Thread:
    """Kill ``node`` once the simulator logs ``progress`` (mid-flight, whatever the machine's
    speed)."""
    def kill() -> None:
        wait_for_line(out / 'logs' / 'quad_sim.log', progress)
        subprocess.run(['pkill', '-9', '-f', f'{out}/params/{node}.yaml'], check=False)
    thread = threading.Thread(target=kill, daemon=True)
    thread.start()
    return thread


def test_killing_the_controller_is_detected_and_recorded(tmp_path):
    path = scenario_file(tmp_path, 'killed', duration_s=60.0,
                         nodes={'quad_sim': {'lockstep_timeout_s': 1.0}})
    out = tmp_path / 'fly'
    killer = _kill_at(out, 'quad_smc', 'progress: 10 %')
    assert cli.main(['fly', str(path), '--out', str(out)]) == 0
    killer.join()
    flight = report(out)['flight']
    assert flight['outcome'] == 'controller lost'
    assert flight['exit_codes']['quad_sim'] == 3
    assert 'controller lost' in (out / 'logs' / 'quad_sim.log').read_text()


def test_a_stopped_pose_stream_triggers_the_failsafe(tmp_path):
    path = scenario_file(tmp_path, 'dropout', duration_s=4.0, sensing={
        'mode': 'realistic', 'mocap': {'dropouts': [{'start_s': 1.0, 'duration_s': 5.0}]}})
    out = tmp_path / 'fly'
    assert cli.main(['fly', str(path), '--out', str(out)]) == 0
    with AnyReader([out / 'bag']) as reader:
        states = [reader.deserialize(raw, c.msgtype).data for c, _, raw in
                  reader.messages([c for c in reader.connections
                                   if c.topic == '/quad_smc/flight_state'])]
    # Pose stale after 0.1 s: hold on the estimate; still lost after 2 s: land.
    assert states[:3] == ['mission', 'hold', 'land']
    flight = report(out)['flight']  # and the report says so, with when and why
    assert [(f['to'], f['reason']) for f in flight['failsafes']] == [
        ('hold', 'pose stale'), ('land', 'pose lost')]
    hold, land = (f['t_s'] for f in flight['failsafes'])
    # Both count from the last pose (just before 1 s): stale past pose_timeout_s (0.1 s), lost
    # past land_timeout_s (2 s).
    assert 1.0 < hold < 1.2 and land == pytest.approx(hold - 0.1 + 2.0, abs=0.01)
    assert flight['outcome'] == (f'failsafe: hold at t = {hold:.3f} s (pose stale), then land '
                                 f'at t = {land:.3f} s (pose lost)')


def run_simulator_alone(tmp_path: Path, name: str, **params) -> subprocess.CompletedProcess:
    """``sim_node`` on its own, as ``ros2 run`` starts it with a params file."""
    spec = NodeSpec('quad_sim', 'quad_sim', 'sim_node',
                    {'scenario': str(scenario_file(tmp_path, name)), **params})
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(params_file(spec)))
    return subprocess.run([*executable(spec), '--ros-args', '--params-file', str(path)],
                          capture_output=True, text=True, timeout=900)


def test_an_out_of_range_parameter_fails_the_node_naming_it(tmp_path):
    run = run_simulator_alone(tmp_path, 'bad', lockstep_timeout_s=-1.0)
    assert run.returncode == 2
    assert 'lockstep_timeout_s' in run.stderr


@pytest.mark.parametrize('lockstep', [True, False])
def test_a_simulator_without_a_controller_gives_up(tmp_path, lockstep):
    run = run_simulator_alone(tmp_path, 'alone', lockstep=lockstep, start_timeout_s=2.0)
    assert run.returncode == 4
    assert 'not ready within start_timeout_s' in run.stderr


def wait_for_line(log: Path, text: str, timeout_s: float = 120.0) -> None:
    """Until ``text`` is in ``log`` (a generous time-out, for a real hang only)."""
    deadline = time.monotonic() + timeout_s
    while not (log.exists() and text in log.read_text()):
        assert time.monotonic() < deadline, f'no {text!r} in {log} within {timeout_s:g} s'
        time.sleep(0.1)


def assert_clean_logs(out: Path) -> None:
    """Every node stopped cleanly: its closing 'sent:' line, and no traceback."""
    for log in (out / 'logs').glob('*.log'):
        text = log.read_text()
        assert 'Traceback' not in text and 'sent: {' in text, f'{log}:\n{text}'


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM, signal.SIGHUP],
                         ids=['SIGINT', 'SIGTERM', 'SIGHUP'])
def test_a_stop_signal_stops_every_node_and_keeps_the_bag(tmp_path, sig):
    path = scenario_file(tmp_path, 'interrupted', duration_s=60.0)
    out = tmp_path / 'fly'
    fly = subprocess.Popen(['python', '-m', 'quad_tools.cli', 'fly', str(path), '--out',
                            str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True)
    wait_for_line(out / 'logs' / 'quad_sim.log', 'progress')
    fly.send_signal(sig)
    output, _ = fly.communicate(timeout=120)
    flight = report(out)['flight']
    assert flight['outcome'] == 'interrupted', output
    assert set(flight['exit_codes'].values()) == {0}, output
    assert_clean_logs(out)
    left = subprocess.run(['pgrep', '-f', str(out / 'params')], capture_output=True, text=True)
    assert left.stdout == '', 'nodes left running'
    with AnyReader([out / 'bag']) as reader:
        assert reader.message_count > 0


def test_a_killed_recorder_ends_the_flight_and_its_bag_is_repaired(tmp_path):
    path = scenario_file(tmp_path, 'no_recorder', duration_s=60.0)
    out = tmp_path / 'fly'
    killer = _kill_at(out, 'recorder', 'progress: 10 %')
    assert cli.main(['fly', str(path), '--out', str(out)]) == 0
    killer.join()
    flight = report(out)['flight']
    assert flight['outcome'].startswith('recorder lost (killed by SIGKILL) at ')
    assert flight['exit_codes']['recorder'] == -signal.SIGKILL
    assert any('rewritten with summary and footer' in line for line in flight['bag_repair'])
    with AnyReader([out / 'bag']) as reader:  # readable as it is, without ./quad bag repair
        assert reader.message_count > 0


def test_a_recorded_topic_that_no_node_publishes_is_refused_before_the_flight(tmp_path, capsys):
    path = scenario_file(tmp_path, 'unpublished', sensing={'mode': 'realistic'},
                         record=['/quad_sim/ground_truth', '/quad_sim/mocap/pose'],
                         nodes={'quad_sim': {'mocap_udp_port': 51999}})
    out = tmp_path / 'fly'
    assert cli.main(['fly', str(path), '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert 'record: /quad_sim/mocap/pose: published by no node of this wiring' in err
    assert not (out / 'logs').exists()  # refused before any node started


def test_a_node_that_never_gets_ready_is_named_with_the_reason(tmp_path, capsys):
    # Long enough for every node to start and say what it waits for on a busy machine (2 s
    # was not: "quad_mocap_bridge (not heard from)"); the bridge then never gets ready.
    path = scenario_file(tmp_path, 'unready', nodes={
        'quad_sim': {'start_timeout_s': 20.0},
        'quad_mocap_bridge': {'ready_subscribers': ['/vrpn_mocap/quad/pose=9']}})
    out = tmp_path / 'fly'
    assert cli.main(['fly', str(path), '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert 'the flight suite not ready: not ready within start_timeout_s 20 s: waiting for ' in err
    assert re.search(r'quad_mocap_bridge \(waiting for /vrpn_mocap/quad/pose \(\d of 9 '
                     r'subscribers matched\)\)', err), err
    assert 'recorded nothing' not in err


def test_a_node_that_fails_to_load_is_named_with_the_reason(tmp_path, capsys):
    path = scenario_file(tmp_path, 'unloadable', nodes={'quad_smc': {'telemetry_every': 0}})
    assert cli.main(['fly', str(path), '--out', str(tmp_path / 'fly')]) == 2
    err = capsys.readouterr().err
    assert 'suite not ready: quad_smc exited with exit code 2 while loading: ' in err, err
    assert 'telemetry_every' in err


def test_launch_file_builds_the_same_suite_as_quad_fly():
    # launch and launch_ros are not on PyPI: check the file compiles and uses the shared wiring.
    source = (Path(__file__).resolve().parents[1] / 'src' / 'quad_tools' / 'launch'
              / 'fly.launch.py').read_text()
    compile(source, 'fly.launch.py', 'exec')
    assert 'from quad_tools.wiring import nodes' in source
    assert 'from quad_tools.scenario import load_scenario' in source
