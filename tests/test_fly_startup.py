"""How the suite's nodes start and stop: numba's cache filled by ``./quad setup``'s step, so that
no node compiles anything; a node still loading says so; a normal stop, however it comes, gives
exit 0 and no traceback."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path

import rclpy
import yaml
from test_fly import CONFIG, isolated, scenario_file, wait_for_line  # noqa: F401 (a fixture)

from quad_core import nodes
from quad_tools import cli

SLOW_NODE = r'''
import pathlib, sys, time
import rclpy
from quad_core import nodes

gate = pathlib.Path(sys.argv[1])

def make():
    while not gate.exists():  # loading, until the test lets it finish
        time.sleep(0.05)
    return rclpy.create_node('slow')

sys.exit(nodes.run(make, 'slow'))
'''
HUNG_NODE = r'''
import pathlib, sys, threading
from quad_core import nodes

class Hung(nodes.SuiteNode):
    def close(self):
        pathlib.Path(sys.argv[1]).write_text('closed')  # its own last work: done, in full

    def destroy_node(self):
        threading.Event().wait()  # the middleware's teardown, hung

def make():
    node = Hung('hung')
    node.create_timer(0.05, lambda: node.finish(0))
    return node

sys.exit(nodes.run(make, 'hung'))
'''
RUNNER = r'''
import sys
from quad_core.nodes import COMPILES  # counts from here on
from quad_tools import cli
assert cli.main(sys.argv[1:]) == 0
print('compiled:', COMPILES.count)
'''


def test_after_setups_step_no_node_and_no_run_compiles_anything(tmp_path, monkeypatch):
    """With an empty numba cache filled by setup's step alone (python -m quad_tools.precompile,
    as ./quad setup and the Dockerfile run it), neither starting and flying the nodes, on the
    demo's wiring and on ground truth, nor the headless runner and Monte Carlo compile a kernel
    (numba's compile events, counted in each process)."""
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'numba'))
    setup = subprocess.run([sys.executable, '-m', 'quad_tools.precompile'],
                           capture_output=True, text=True, timeout=3600)
    assert setup.returncode == 0, setup.stderr
    assert 'numba: 0 kernels' not in setup.stdout  # it did compile, into the empty cache
    config = tmp_path / 'config'
    shutil.copytree(CONFIG, config)
    demo = yaml.safe_load((config / 'scenarios' / 'demo.yaml').read_text())
    demo.update(duration_s=0.3, settle_s=0.1)
    (config / 'scenarios' / 'demo.yaml').write_text(yaml.safe_dump(demo))
    monkeypatch.setenv('QUAD_CONFIG_DIR', str(config))
    ideal = scenario_file(tmp_path, 'ideal', duration_s=0.3, settle_s=0.1)
    for scenario in ('demo', str(ideal)):
        out = tmp_path / Path(scenario).stem
        assert cli.main(['fly', scenario, '--out', str(out)]) == 0
        for log in sorted((out / 'logs').glob('*.log')):
            lines = [ln for ln in log.read_text().splitlines() if 'numba: ' in ln]
            assert len(lines) == 2 and all('numba: 0 kernels compiled' in ln for ln in lines), \
                f'{log}: {lines}'  # loaded, and at exit
    runner = subprocess.run([sys.executable, '-c', RUNNER, 'sim', 'demo', '--out',
                             str(tmp_path / 'mc'), '--samples', '64'],
                            capture_output=True, text=True, timeout=600)
    assert runner.returncode == 0 and 'compiled: 0' in runner.stdout, runner.stderr


def test_a_node_still_loading_says_so_and_stops_cleanly(tmp_path, env):
    script, gate, log = tmp_path / 'slow.py', tmp_path / 'gate', tmp_path / 'slow.log'
    script.write_text(SLOW_NODE)
    for sig, loaded in ((signal.SIGINT, False), (signal.SIGTERM, True)):
        gate.unlink(missing_ok=True)
        with log.open('w') as out:
            node = subprocess.Popen([sys.executable, str(script), str(gate)], env=env,
                                    stdout=out, stderr=subprocess.STDOUT)
        wait_for_line(log, 'still loading after ')
        if loaded:
            gate.touch()
            wait_for_line(log, 'loaded in ')
        node.send_signal(sig)  # a stop while loading interrupts it
        assert node.wait(60) == 0
        text = log.read_text()
        assert 'Traceback' not in text and ('sent: {' in text) == loaded, text


def test_a_hung_teardown_is_bounded_with_every_stack_in_the_log(tmp_path, env):
    """The node's work done (its last messages acknowledged, its own close finished), a teardown
    hung in the middleware ends the process by itself with TEARDOWN_HUNG and says where."""
    script, closed = tmp_path / 'hung.py', tmp_path / 'closed'
    script.write_text(HUNG_NODE)
    node = subprocess.run([sys.executable, str(script), str(closed)], env=env, timeout=120,
                          capture_output=True, text=True)  # for a real hang only
    assert node.returncode == nodes.TEARDOWN_HUNG, node.stderr
    assert closed.read_text() == 'closed'
    assert 'sent: {' in node.stderr
    assert f'Timeout (0:00:{nodes.TEARDOWN_S:02.0f})!' in node.stderr, node.stderr
    assert 'in destroy_node' in node.stderr and 'in _teardown' in node.stderr, node.stderr


def test_a_node_shut_down_from_elsewhere_stops_without_a_traceback(env):
    """rclpy's context shut down under a spinning node (as its own signal handler did, racing
    with KeyboardInterrupt): a normal stop, exit 0."""
    def make() -> rclpy.node.Node:
        node = rclpy.create_node('shut_down')
        node.create_timer(0.01, rclpy.shutdown)
        return node
    assert nodes.run(make, 'shut_down') == 0
