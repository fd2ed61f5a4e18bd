"""Lockstep is lossless and deterministic: ten short flights in a row, on the mocap's two paths
(the simulator's PoseStamped through the bridge, and its Vicon UDP stream through the bridge's
parser), each checked topic by topic against what its publisher says it sent, and replayed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_fly import isolated, scenario_file  # noqa: F401 (isolated: a fixture)
from test_fly_udp import free_port

from quad_tools import cli
from quad_tools.bag.reader import iter_raw
from quad_tools.fly import fly
from quad_tools.scenario import load_scenario

FLIGHTS = 10
STEPS = 200  # 0.4 s at 500 Hz


def sent(out: Path) -> dict[str, int]:
    """Messages each node says it sent, by topic (its closing 'sent:' log line)."""
    counts: dict[str, int] = {}
    for log in (out / 'logs').glob('*.log'):
        line = next(ln for ln in log.read_text().splitlines() if 'sent: {' in ln)
        counts.update(json.loads(line.split('sent: ', 1)[1].split('; numba')[0]))
    return counts


def logged(out: Path, node: str, prefix: str) -> int:
    """The number after ``prefix`` in a node's log."""
    text = (out / 'logs' / f'{node}.log').read_text()
    return int(text.split(prefix, 1)[1].split()[0])


@pytest.mark.parametrize('flight', range(FLIGHTS))
def test_every_message_sent_is_recorded_and_replays_the_same(tmp_path, flight):
    udp = flight % 2 == 1
    path = scenario_file(tmp_path, f'flight{flight}', duration_s=STEPS / 500, settle_s=0.1,
                         sensing={'mode': 'realistic', 'seed': flight},
                         nodes={'quad_sim': {'mocap_udp_port': free_port()}} if udp else None)
    out = tmp_path / 'fly'
    result = fly(*load_scenario(path), out)
    assert result.outcome == 'completed' and set(result.exit_codes.values()) == {0}, result
    by_topic: dict[str, list[int]] = {}
    for channel, _, message in iter_raw(out / 'bag'):
        by_topic.setdefault(channel.topic, []).append(message.sequence)
    counts = sent(out)
    for topic, sequences in by_topic.items():
        # every message its publisher sent, each once, in order (DDS sequence numbers 1..n)
        assert sequences == list(range(1, counts[topic] + 1)), topic
    assert set(by_topic) == set(load_scenario(path)[0].record)
    assert counts['/quad_sim/ground_truth'] == counts['/quad_sim/imu'] == STEPS
    assert counts['/quad_smc/motor_command'] == STEPS  # every step's IMU sample answered
    # and every pose the simulator sent reached the bridge, which relayed it
    relayed = counts['/vrpn_mocap/quad/pose']
    assert relayed == (logged(out, 'quad_sim', 'udp: ') if udp
                       else counts['/quad_sim/mocap/pose']) == STEPS // 5 - 1
    replay = tmp_path / 'replay'
    assert cli.main(['replay', str(out / 'bag'), '--out', str(replay), '--rate', '0',
                     '--check']) == 0
    replayed = json.loads((replay / 'replay.json').read_text())
    assert replayed['compared'] == replayed['steps'] == STEPS
