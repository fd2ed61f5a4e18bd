"""One onboard stack: the headless runner and the node suite fly the same ``Onboard``, so a
flight through its states and failsafes goes the same way in both.

``pelican_takeoff_mocap_loss`` starts disarmed on the ground; its flight plan arms, takes off and
starts the mission; the mocap then goes dark long enough for hold and then land; the pose comes
back during the descent and the land detector stops the motors. The node suite flies it in
lockstep over real Fast DDS (``./quad fly``), the controller logging each change of flight state
with its stamp.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from quad_tools import cli
from quad_tools.runner import prepare, simulate
from quad_tools.scenario import load_scenario

CONFIG = Path(__file__).resolve().parents[1] / 'config'
SCENARIO = CONFIG / 'scenarios' / 'pelican_takeoff_mocap_loss.yaml'
#: smc_node's log line of a change of flight state.
LOGGED = re.compile(r'flight state: (\w+) -> (\w+) at t = ([0-9.]+) s \(([\w ]+)\)')


@pytest.fixture(autouse=True)
def isolated(monkeypatch, env):
    """The project's config and a ROS domain of this test's own (conftest), loopback only."""
    monkeypatch.setenv('QUAD_CONFIG_DIR', os.environ.get('QUAD_CONFIG_DIR', str(CONFIG)))


def headless() -> list[tuple[str, str, int, str]]:
    """(from, to, control step, reason) of each change in ``./quad sim``'s flight."""
    scenario, _ = load_scenario(SCENARIO)
    setup = prepare(scenario)
    _, rec = simulate(setup, [scenario.true_params.apply(setup.nominal)], record=True)
    return [(e.before, e.after, round(e.t * scenario.control_rate_hz), e.reason)
            for e in rec.events]


def node_suite(out: Path) -> list[tuple[str, str, int, str]]:
    """The same from ``smc_node``'s log of a lockstep ``./quad fly``."""
    assert cli.main(['fly', str(SCENARIO), '--out', str(out)]) == 0
    rate = load_scenario(SCENARIO)[0].control_rate_hz
    log = (out / 'logs' / 'quad_smc.log').read_text()
    return [(a, b, round(float(t) * rate), why) for a, b, t, why in LOGGED.findall(log)]


def test_headless_and_node_suite_fly_the_same_flight_states_at_the_same_steps(tmp_path):
    expected = headless()
    assert [(a, b, why) for a, b, _, why in expected] == [
        ('disarmed', 'armed', 'arm'), ('armed', 'takeoff', 'takeoff'),
        ('takeoff', 'mission', 'start_mission'), ('mission', 'hold', 'pose stale'),
        ('hold', 'land', 'pose lost'), ('land', 'disarmed', 'landed')]
    assert node_suite(tmp_path / 'fly') == expected
